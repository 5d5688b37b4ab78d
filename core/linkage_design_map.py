"""Design maps of a linkage-described finger: the exact KSM over a grid of designs.

The linkage counterpart of ``core.design_map`` for a config with a ``linkage:``
section (``core.linkage_config``). ``--vary PATH=START:STOP UNIT:N[:log]``
varies any numeric quantity of the chosen mechanism's description by its YAML
path (``linkage.springs.return_2.stiffness``, ``actuator.stiffness``,
``linkage.contacts.c_2.object_point[1]``, ``bodies.link_2.points.B_1[0]``);
paths resolve against the mechanism's merged description (the base with its
overrides). Every design runs the exact KSM along the config's sweep and keeps
one row: the varied values and the diagnostics of ``core.linkage_study.diagnose``
(the command of each contact's first establishment, the closing order, the
released contacts, the smallest compressive force of each contact while
established and its normal force at the end), or, for a design that cannot be
compiled or solved, the reason. A failed design is a row, never a crashed map.

Two ways to a design's arrays, with the same rows:

* fast path, when every varied quantity is a number of the ``Linkage`` arrays
  that changes neither topology nor body geometry (joint stiffness and rest
  angle, spring stiffness and free length, actuator stiffness, contact
  stiffness and object point): the base is compiled once and each design
  patches copies of the arrays, then closes the loops at rest again
  (``core.linkage_config.close_at_rest``: q_closed, the assembly mode and the
  cut joints' branch offsets w0 follow the rest angles; q_rest mirrors the tree
  joints' rest angles; the torque scale follows the actuator's stiffness);
* otherwise every design's description is compiled (``core.linkage_config``).

Chunks, Parquet parts (``DIR/design_map/part-XXXXX.parquet`` with the spec
hash and units in the field metadata), resume, Dask and the manifest are
``core.design_map``'s: a ``LinkageGridSpec`` brings its own rows, schema and
warm-up. Units: SI ([m], [rad], [N*m/rad], [N/m], [N], the command's unit).
"""
from __future__ import annotations

import copy
import difflib
import hashlib
import json
import math
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import pyarrow as pa

from core import design_map as dm
from core.config import ANGLE, LENGTH, LINEAR_STIFFNESS, TORSIONAL_STIFFNESS, ConfigError, Dimension
from core.design_map import GridSpecError, NON_NEGATIVE, POSITIVE
from core.linkage_config import (
    CommandSweep, CompiledLinkage, LinkageStudyConfig, RestClosureError, _Reader, check_held,
    close_at_rest, rest_pose,
)
from core.linkage_study import LinkageRun, diagnose, format_command

FORMAT = 1  # bump when the layout of a linkage map's part changes
_COMMAND_UNITS = {"rho0": "m", "angle0": "rad", "torque": "N*m"}


# --- quantities that can be varied ---------------------------------------------
@dataclass(frozen=True)
class LinkageQuantity:
    """A numeric entry of a mechanism's description: its canonical path (the
    column name), the keys to it in the description, its dimension and bound,
    and, for the fast path, the ``Linkage`` entries it sets ((array, index), ...)."""

    name: str
    keys: tuple
    dimension: Dimension
    bound: str | None = None
    patch: tuple = ()          # () : the design is recompiled
    default: Any = None        # the value when the key is absent (a joint's stiffness, rest)

    @property
    def fields(self) -> tuple[str, ...]:  # core.design_map.Axis.canonical
        return (self.name,)

    @property
    def fast(self) -> bool:
        return bool(self.patch)


def _path(keys) -> str:
    out = "linkage"
    for k in keys:
        out += f"[{k}]" if isinstance(k, int) else f".{k}"
    return out


def quantities(cl: CompiledLinkage) -> dict[str, LinkageQuantity]:
    """Every numeric quantity of ``cl``'s description, by canonical path."""
    v, names, lk = cl.values, cl.names, cl.linkage
    joints = list(names.joints)
    m = len(names.tree_joints)
    # Without given coordinates, psi is chosen at the rest angles: they change the topology.
    rest_fast = "coordinates" in v or not names.cut_joints
    out: list[LinkageQuantity] = []
    for body, b in (v.get("bodies") or {}).items():
        for point in (b.get("points") or {}):
            for i in (0, 1):
                out.append(LinkageQuantity(_path(("bodies", body, "points", point, i)),
                                           ("bodies", body, "points", point, i), LENGTH))
    for joint in (v.get("joints") or {}):
        j = joints.index(joint)
        out.append(LinkageQuantity(_path(("joints", joint, "stiffness")), ("joints", joint, "stiffness"),
                                   TORSIONAL_STIFFNESS, NON_NEGATIVE, (("k_joint", j),), "0 N*m/rad"))
        rest = (("rest_joint", j),) + ((("q_rest", j),) if j < m else ())
        out.append(LinkageQuantity(_path(("joints", joint, "rest")), ("joints", joint, "rest"), ANGLE,
                                   None, rest if rest_fast else (), "0 rad"))
    for spring in (v.get("springs") or {}):
        s = names.springs.index(spring)
        out.append(LinkageQuantity(_path(("springs", spring, "stiffness")), ("springs", spring, "stiffness"),
                                   LINEAR_STIFFNESS, NON_NEGATIVE, (("sp_k", s),)))
        out.append(LinkageQuantity(_path(("springs", spring, "free_length")),
                                   ("springs", spring, "free_length"), LENGTH, NON_NEGATIVE,
                                   (("sp_len0", s),)))
    if names.actuator != "torque":
        dim = LINEAR_STIFFNESS if names.actuator == "prismatic" else TORSIONAL_STIFFNESS
        out.append(LinkageQuantity(_path(("actuator", "stiffness")), ("actuator", "stiffness"), dim,
                                   POSITIVE, (("act_k", 0), ("scale", 1))))
    for contact in (v.get("contacts") or {}):
        c = names.contacts.index(contact)
        out.append(LinkageQuantity(_path(("contacts", contact, "stiffness")),
                                   ("contacts", contact, "stiffness"), LINEAR_STIFFNESS, POSITIVE,
                                   (("ct_k", c),)))
        for i in (0, 1):
            out.append(LinkageQuantity(_path(("contacts", contact, "object_point", i)),
                                       ("contacts", contact, "object_point", i), LENGTH, None,
                                       (("ct_anchor", (c, i)),)))
    return {q.name: q for q in out}


def _canonical_path(text: str, mechanism: str) -> str:
    key = "".join(text.split())
    for prefix in (f"mechanisms.{mechanism}.", "linkage."):
        if key.startswith(prefix):
            return "linkage." + key[len(prefix):]
    return "linkage." + key


def lookup(cl: CompiledLinkage, mechanism: str):
    """``name -> LinkageQuantity`` for core.design_map.parse_vary; an unknown path is a
    GridSpecError naming it and the most similar valid paths."""
    table = quantities(cl)

    def find(name: str) -> LinkageQuantity:
        path = _canonical_path(name, mechanism)
        if path in table:
            return table[path]
        points = [p for p in table if p.startswith(path + "[")]
        if points:
            raise GridSpecError(f"{name.strip()!r} is a point: vary one of its components "
                                f"{' or '.join(p[len('linkage.'):] for p in points)}")
        near = difflib.get_close_matches(path, table, n=6, cutoff=0.6)
        near += [p for p in table if path.rsplit(".", 1)[-1] in p and p not in near][:6 - len(near)]
        hint = f"; similar: {', '.join(near)}" if near else \
            f"; numeric paths look like {', '.join(list(table)[-3:])}"
        raise GridSpecError(f"unknown quantity {name.strip()!r} in mechanism {mechanism} "
                            f"(not a numeric entry of its description){hint}")

    return find


def _get(values: dict, q: LinkageQuantity):
    node = values
    for k in q.keys:
        if isinstance(k, int):
            node = node[k]
        elif isinstance(node, dict) and k in node:
            node = node[k]
        else:
            return q.default
    return node


def _set(values: dict, q: LinkageQuantity, value: float) -> None:
    node = values
    for k in q.keys[:-1]:
        node = node[k]
    node[q.keys[-1]] = f"{value!r} {q.dimension.si}"


# --- the grid -------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class LinkageGridSpec:
    """Everything that determines a linkage map's rows: the mechanism's merged
    description, the sweep of the command, the varied axes (first slowest, C
    order) and the chunking. Plain data: it travels to Dask workers, which
    compile the base once per process."""

    file: str
    mechanism: str
    description: str
    values: dict
    sweep: CommandSweep
    command: str
    axes: tuple
    chunk_size: int = 0
    base_values: tuple = ()  # each axis' value in the base description [SI]

    def __post_init__(self):
        if not self.axes:
            raise GridSpecError("a design map needs at least one --vary")
        seen = set()
        for axis in self.axes:
            if axis.name in seen:
                raise GridSpecError(f"--vary {axis.name} is given twice")
            seen.add(axis.name)
        if self.chunk_size == 0:
            object.__setattr__(self, "chunk_size", dm.default_chunk_size(self.n_designs))
        if self.chunk_size < 1:
            raise GridSpecError(f"chunk size must be at least 1, got {self.chunk_size}")

    # -- the grid (as core.design_map.GridSpec) --
    shape = dm.GridSpec.shape
    n_designs = dm.GridSpec.n_designs
    n_chunks = dm.GridSpec.n_chunks
    chunk_range = dm.GridSpec.chunk_range
    varied = dm.GridSpec.varied

    @property
    def fast(self) -> bool:
        """Whether every design is the base's arrays patched (module docstring)."""
        return all(a.quantity.fast for a in self.axes)

    def grid(self) -> np.ndarray:
        """The command grid of every sweep (as core.linkage_config.CommandSweep.grid)."""
        return self.sweep.grid()

    def canonical(self) -> dict:
        return {
            "format": FORMAT, "metrics": METRICS_SOURCE, "kind": "linkage",
            "mechanism": self.mechanism, "base": self.values,
            "axes": [a.canonical() for a in self.axes],
            "sweep": [self.command, self.sweep.start, self.sweep.stop, self.sweep.points],
            "chunk_size": self.chunk_size,
        }

    def spec_hash(self) -> str:
        digest = self.__dict__.get("_hash")
        if digest is None:
            text = json.dumps(self.canonical(), sort_keys=True, separators=(",", ":"))
            digest = hashlib.sha256(text.encode()).hexdigest()
            object.__setattr__(self, "_hash", digest)
        return digest

    def __getstate__(self):
        return {k: v for k, v in self.__dict__.items() if k != "_hash"}

    def __setstate__(self, state):
        self.__dict__.update(state)

    # -- the hooks core.design_map calls --
    def run_chunk(self, index: int) -> dict:
        return run_chunk(self, index)

    def schema(self) -> pa.Schema:
        return schema(self)

    def warm_up(self) -> float:
        return warm_up()

    def column_units(self) -> dict[str, str]:
        return column_units(self)

    def manifest_grid(self) -> dict:
        """The grid as core.design_map.manifest_study records it."""
        return {
            "linkage": True, "fast_path": self.fast,
            "axes": [{"name": a.name, "unit": a.quantity.dimension.si, "start": a.start,
                      "stop": a.stop, "n": a.n, "spacing": a.spacing, "base": b}
                     for a, b in zip(self.axes, self.base_values)],
            "sweep": {"command": self.command, "start": self.sweep.start, "stop": self.sweep.stop,
                      "points": self.sweep.points, "unit": _COMMAND_UNITS[self.command]},
        }


def grid_spec(cfg: LinkageStudyConfig, mechanism: str | None, varies: Sequence[str],
              chunk_size: int = 0, points: int | None = None) -> LinkageGridSpec:
    """The spec of a map of ``cfg`` around ``mechanism`` (default: the first), varying
    ``varies`` (texts ``PATH=START:STOP UNIT:N[:log]``); ``points`` overrides the
    sweep's number of points. Raises GridSpecError."""
    names = list(cfg.mechanisms)
    name = names[0] if mechanism is None else mechanism
    if name not in cfg.mechanisms:
        raise GridSpecError(f"no mechanism {name!r} in {cfg.path}; choose one of: {', '.join(names)}")
    cl = cfg.mechanisms[name]
    find = lookup(cl, name)
    axes = tuple(dm.parse_vary(v, find) for v in varies)
    sweep = cfg.sweep if points is None else replace(cfg.sweep, points=int(points))
    base = []
    for a in axes:
        raw = _get(cl.values, a.quantity)
        base.append(_Reader(str(cfg.path)).quantity(raw, a.name, a.quantity.dimension))
    return LinkageGridSpec(str(cfg.path), name, cl.description, copy.deepcopy(cl.values), sweep,
                           cfg.command, axes, chunk_size, tuple(base))


# --- one design -------------------------------------------------------------------
_BASE: dict[str, CompiledLinkage] = {}  # spec hash -> the base compiled once per process
_BASE_POSE: dict[str, tuple] = {}  # spec hash -> the base's Work posed at rest (rest_pose)
_KINEMATIC = ("rest_joint", "q_rest")  # the patched arrays the rest pose depends on


def compile_values(spec: LinkageGridSpec, values: dict) -> CompiledLinkage:
    """Compile one description dict of the spec's mechanism (core.linkage_config).
    Raises ConfigError."""
    return _Reader(spec.file).compile(spec.mechanism, spec.description, values, spec.sweep)


def base_linkage(spec: LinkageGridSpec) -> CompiledLinkage:
    """The spec's base mechanism, compiled once per process."""
    digest = spec.spec_hash()
    if digest not in _BASE:
        _BASE.clear()
        _BASE[digest] = compile_values(spec, copy.deepcopy(spec.values))
    return _BASE[digest]


def recompiled(spec: LinkageGridSpec, design: dict[str, float]) -> CompiledLinkage:
    """Design ``design`` (path -> value [SI]) by compiling its description."""
    values = copy.deepcopy(spec.values)
    for a in spec.axes:
        _set(values, a.quantity, design[a.name])
    return compile_values(spec, values)


def patched(spec: LinkageGridSpec, base: CompiledLinkage, design: dict[str, float]) -> CompiledLinkage:
    """Design ``design`` as the base's arrays patched (the fast path). Raises
    RestClosureError where the patched linkage cannot rest (the caller recompiles
    to name the reason as the config check does)."""
    lk = base.linkage
    arrays: dict[str, np.ndarray] = {}
    for a in spec.axes:
        value = design[a.name]
        for name, index in a.quantity.patch:
            target = arrays.setdefault(name, getattr(lk, name).copy())
            if name == "scale":  # the torque scale of the tolerances (core.linkage_config)
                value = _torque_scale(lk, design[a.name])
            target[index] = value
    lk = lk._replace(**arrays)
    if any(name in arrays for name in _KINEMATIC):
        lk, q_closed, mode, gap = close_at_rest(lk)
        return replace(base, linkage=lk, psi_rest=lk.q_rest[lk.psi_idx].copy(), q_closed=q_closed,
                       mode_sign=mode, rest_gap=gap)
    # Stiffnesses, free lengths and object points leave the rest pose (q_closed, the
    # assembly mode, w0) the base's: only the check that every DOF is held is redone,
    # at the base's posed Work (the same arrays close_at_rest would pose again).
    digest = spec.spec_hash()
    if digest not in _BASE_POSE:
        _BASE_POSE.clear()
        _BASE_POSE[digest] = rest_pose(base.linkage)[1]
    wk = type(_BASE_POSE[digest])(*(a.copy() for a in _BASE_POSE[digest]))
    check_held(lk, wk, base.rest_gap)
    return replace(base, linkage=lk)


def _torque_scale(lk, k: float) -> float:
    """``Linkage.scale[1]`` for an actuator of stiffness ``k`` (as core.linkage_config)."""
    from core.model.linkage.arrays import PRISMATIC

    torque = k * lk.scale[0] ** 2 if int(lk.act_kind[0]) == PRISMATIC else k
    return max(torque, 1e-300)


def _model_failure(spec: LinkageGridSpec, exc) -> str:
    u = getattr(exc, "rho0", None)
    where = f" at {format_command(spec, u)}" if u is not None and math.isfinite(u) else ""
    cause = "the linkage leaves its workspace (its loops cannot close)" \
        if type(exc).__name__ == "WorkspaceExit" else "no static equilibrium found"
    return f"{type(exc).__name__}: {cause}{where}"


def lean_run(spec, cl: CompiledLinkage, rows: np.ndarray) -> LinkageRun:
    """A run with only the columns ``core.linkage_study.diagnose`` reads, derived at the
    rows it reads (the first, the events and those with a contact): the same values
    as ``run_columns`` there, NaN elsewhere."""
    from core.model.linkage import ksm, points

    lk = cl.linkage
    state = rows[:, ksm.R_STATE].astype(np.int64)
    is_event = rows[:, ksm.R_EVENT] == 1.0
    need = (state != 0) | is_event
    need[0] = True
    blocks = points.layout(lk)
    derived = np.full((rows.shape[0], sum(blocks.values())), np.nan)
    derived[need] = points.evaluate(lk, rows[need], cl.mode_sign)
    start = dict(zip(blocks, np.cumsum([0, *blocks.values()])[:-1]))
    cols = {spec.command: (rows[:, ksm.R_U].copy(), "", ""), "contact_state": (state, "", ""),
            "is_event": (is_event, "", "")}
    for k, b in enumerate(cl.names.phalanges):
        cols[f"phalanx_{b}"] = (derived[:, start["phalanx"] + k], "rad", "")
    for c, name in enumerate(cl.names.contacts):
        cols[f"f_n_{name}"] = (derived[:, start["contact"] + 5 * c + 3], "N", "")
    return LinkageRun("ksm", cl.name, "", rows, cols)


def design_row(spec: LinkageGridSpec, design: dict[str, float], *, fast: bool | None = None) -> dict:
    """One row of the map (metric columns) for ``design`` (path -> value [SI]).
    ``fast`` (default: ``spec.fast``) patches the base's arrays instead of compiling."""
    from core.model.errors import ModelError
    from core.model.linkage import api

    fast = spec.fast if fast is None else fast
    try:
        try:
            cl = patched(spec, base_linkage(spec), design) if fast else recompiled(spec, design)
        except RestClosureError:
            cl = recompiled(spec, design)  # names why, as the config check does
        rows = api.ksm_rows(cl.linkage, cl.q_closed, cl.mode_sign, spec.grid())
        return metrics_row(spec, diagnose(spec, cl, lean_run(spec, cl, rows)))
    except ConfigError as exc:
        return failed_row(spec, f"ConfigError: {exc}")
    except ModelError as exc:
        return failed_row(spec, _model_failure(spec, exc))
    except Exception as exc:  # noqa: BLE001: a failed design is a row, never a crashed map
        return failed_row(spec, f"internal error: {type(exc).__name__}: {exc}")


# --- the row ---------------------------------------------------------------------
def metric_columns(spec: LinkageGridSpec) -> dict[str, tuple[str, str, str]]:
    """Metric column -> (unit, Arrow type, description), in row order."""
    cmd, unit = spec.command, _COMMAND_UNITS[spec.command]
    contacts = list((spec.values.get("contacts") or {}))
    cols = {}
    for c in contacts:
        cols[f"{cmd}_established_{c}"] = (unit, "float64", f"{cmd} where contact {c} is first "
                                          "established (located event); null if never")
    cols["closing_order"] = ("1", "string", "contacts in the order they are established, "
                             "' -> '-separated; empty if none")
    cols["released"] = ("1", "string", "contacts released by a tensile normal force (ejection), "
                        "', '-separated in event order; empty if none")
    for c in contacts:
        cols[f"min_compressive_force_{c}_N"] = ("N", "float64", f"smallest -f_n of contact {c} while "
                                                "established (> 0: compressive); null if never")
    for c in contacts:
        cols[f"grasp_f_n_{c}_N"] = ("N", "float64", f"normal object force of contact {c} at the "
                                    "sweep's end (negative = compressive; 0 if not established)")
    cols["failure"] = ("1", "string", "why the design could not be compiled or solved; null if it was")
    return cols


def metrics_row(spec: LinkageGridSpec, d: dict) -> dict:
    """The metric columns of the diagnostics ``d`` of ``core.linkage_study.diagnose``."""
    row = {}
    for c in d["min_compressive_force_N"]:
        first = next((e for e in d["events"] if e["contact"] == c and e["event"] == "established"), None)
        row[f"{spec.command}_established_{c}"] = None if first is None else first[spec.command]
    row["closing_order"] = " -> ".join(d["closing_order"])
    row["released"] = ", ".join(d["released"])
    for c, v in d["min_compressive_force_N"].items():
        row[f"min_compressive_force_{c}_N"] = v
    for c, v in d["grasp_f_n_N"].items():
        row[f"grasp_f_n_{c}_N"] = v
    row["failure"] = None
    return row


def failed_row(spec: LinkageGridSpec, reason: str) -> dict:
    row = {name: None for name in metric_columns(spec)}
    row["failure"] = reason
    return row


# --- chunks and parts --------------------------------------------------------------
_WARMUP_SECONDS: float | None = None


def warm_up() -> float:
    """Load (or compile) the generic model's kernels in this process once: seconds spent
    (one short KSM sweep of configs/three-phalanx.yaml and its diagnostics)."""
    global _WARMUP_SECONDS
    if _WARMUP_SECONDS is None:
        from core.linkage_config import load_linkage_config

        t0 = time.perf_counter()
        cfg = load_linkage_config(Path(__file__).resolve().parents[1] / "configs" / "three-phalanx.yaml")
        spec = grid_spec(cfg, None, ["linkage.actuator.stiffness=0.2:0.2 N*m/rad:1"], points=5)
        design_row(spec, {spec.axes[0].name: 0.2})
        _WARMUP_SECONDS = time.perf_counter() - t0
    return _WARMUP_SECONDS


def run_chunk(spec: LinkageGridSpec, index: int) -> dict:
    """The rows of chunk ``index``: column -> values, plus ``"_seconds"`` (provenance)."""
    t0 = time.perf_counter()
    designs = spec.chunk_range(index)
    varied = spec.varied(designs)
    rows = [design_row(spec, {name: float(v[k]) for name, v in varied.items()})
            for k in range(len(designs))]
    columns = {"design": np.asarray(designs, dtype=np.int64), **varied}
    for name in metric_columns(spec):
        columns[name] = [row[name] for row in rows]
    columns["_seconds"] = time.perf_counter() - t0
    return columns


def column_units(spec: LinkageGridSpec) -> dict[str, str]:
    units = {"design": "1"}
    units.update({a.name: a.quantity.dimension.si for a in spec.axes})
    units.update({name: unit for name, (unit, _, _) in metric_columns(spec).items()})
    return units


def schema(spec: LinkageGridSpec) -> pa.Schema:
    about = {"design": "design index in the grid (C order: the first --vary varies slowest)"}
    about.update({a.name: f"varied quantity {a.name} of mechanism {spec.mechanism}" for a in spec.axes})
    types = {"design": pa.int64(), **{a.name: pa.float64() for a in spec.axes}}
    for name, (_, kind, text) in metric_columns(spec).items():
        types[name], about[name] = getattr(pa, kind)(), text
    units = column_units(spec)
    return pa.schema([pa.field(n, types[n], metadata={"unit": units[n], "description": about[n]})
                      for n in units])


def run_design_map(spec: LinkageGridSpec, out_dir, **options) -> dm.MapRun:
    """Compute the chunks of ``spec`` missing in ``out_dir/design_map`` (core.design_map.run_design_map)."""
    return dm.run_design_map(spec, out_dir, **options)


load_design_map = dm.load_design_map


manifest_study = dm.manifest_study
write_manifest = dm.write_manifest

#: Identifies the code that computes a row: a map computed by other code is another map.
METRICS_SOURCE = dm._metrics_source("linkage_design_map.py", "core.linkage_design_map")
