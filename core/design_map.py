"""Design maps: the exact KSM (Sect. 3.3.2) over a grid of designs, run on Dask.

A map varies one or more design quantities of a base mechanism over a grid
(``--vary NAME=START:STOP:N``), runs the full KSM sweep along the config's
rho0 grid for every design, and keeps one row per design: the varied
quantities and the design diagnostics of ``core.diagnostics`` (the rho0 of
each contact event, the closing sequence, the th_q change before the first
contact, the minimum ejection margins of Eq. 22, the grasp forces at the last
rho0, a workspace exit and, for a design that cannot be solved, the reason).
A failed design is a row, never a crashed study.

Work is cut into chunks of consecutive designs. Each chunk is one task (on a
``distributed.LocalCluster``, an existing cluster, or in this process) and one
Parquet file ``DIR/design_map/part-XXXXX.parquet``, written by the process that
drives the map, so workers need no shared file system. A run writes each part
into ``DIR/.design_map.pending/`` as it is computed and, when every chunk has
run, moves them into ``design_map/`` with the manifest in one transaction
(``core.output``), removing the parts of another map only then: an interrupted
run leaves the folder's map and manifest as they were. Every part carries the
hash of the grid spec: a map that is run again resumes, computing only the
chunks that are in neither folder; parts of another spec are replaced only on
request. The rows do not depend on where a chunk ran: a serial run writes the
same rows, and the same bytes.

Units: every value is SI (lengths [m], angles [rad], torsional stiffnesses
[N*m/rad], linear stiffnesses [N/m], forces [N]); each column's unit and
description are in the Parquet field metadata and ``column_units(spec)``.
"""
from __future__ import annotations

import ast
import hashlib
import json
import math
import os
import time
import typing
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Callable, Iterable, Sequence

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from core import diagnostics as _diagnostics
from core.config import (
    DIMENSION_OF_UNIT, LINEAR_STIFFNESS, Dimension, QuantityError, parse_quantity,
)
from core.model.design import NON_NEGATIVE, PARAMETERS, POSITIVE, FingerDesign
from core.output import OutputError, remove_leftovers

FORMAT = 1  # bump when the layout of a part file changes
SUBDIR = "design_map"
#: Where the parts a run computes wait until the run commits them into SUBDIR
#: (an interrupted run leaves them there; the next run of the same grid resumes).
PENDING = ".design_map.pending"
#: Most designs in a map: 10^6 designs x 201 rho0 take about half an hour on 2 cores.
MAX_DESIGNS = 1_000_000
#: Most chunks (parts) in a map: part file names have five digits.
MAX_CHUNKS = 100_000
PART_GLOB = "part-*.parquet"
META_KEY = b"finger.design_map"


# --- quantities that can be varied --------------------------------------------
@dataclass(frozen=True)
class Quantity:
    """A design quantity a map can vary: its column name, the FingerDesign
    fields it sets (``k_c`` sets both contact stiffnesses), its dimension and
    the bound the config imposes on it."""

    name: str
    fields: tuple[str, ...]
    dimension: Dimension
    bound: str | None = None


#: ``k_c``: the config's one object stiffness for both contacts.
_BOTH_CONTACTS = Quantity("k_c", ("k_c_p", "k_c_q"), LINEAR_STIFFNESS, NON_NEGATIVE)


def _quantities() -> dict[str, Quantity]:
    """Every parameter of the schema (``core.model.design.PARAMETERS``), with its
    dimension and bound, plus ``k_c``."""
    table = {}
    for param in PARAMETERS:
        if param.name == "k_c_p":
            table["k_c"] = _BOTH_CONTACTS
        table[param.name] = Quantity(param.name, (param.name,), DIMENSION_OF_UNIT[param.unit],
                                     param.bound)
    return table


#: Canonical name -> quantity. Every FingerDesign field is here, plus k_c.
QUANTITIES = _quantities()


def _aliases() -> dict[str, str]:
    """Dotted config paths (``stiffness.k_p``, ``object.p_c[0]``, ``object.p_c.x``) -> canonical
    name, from the config place of each parameter of the schema."""
    aliases = {"object.k_c": "k_c"}
    for param in PARAMETERS:
        aliases[f"{param.section}.{param.key}"] = param.name
        if param.point:
            key, index = param.point
            aliases[f"{param.section}.{key}.{'xy'[index]}"] = param.name
    aliases.update({f"finger.{k}": v for k, v in list(aliases.items())})
    return aliases


ALIASES = _aliases()
_DRAWING_ONLY = ("n", "geometry.n", "finger.geometry.n")


class GridSpecError(ValueError):
    """A ``--vary`` spec that cannot be used; the message names the spec."""


def quantity(name: str) -> Quantity:
    """The quantity called ``name`` (a FingerDesign field, ``k_c`` or a dotted
    config path). Raises GridSpecError naming it."""
    key = name.strip()
    if key in QUANTITIES:
        return QUANTITIES[key]
    if key in ALIASES:
        return QUANTITIES[ALIASES[key]]
    if key in _DRAWING_ONLY:
        raise GridSpecError(f"{name!r} is a drawing dimension (Fig. 2b) and enters no "
                            "equation: varying it changes nothing")
    raise GridSpecError(f"unknown quantity {name!r}; vary one of: {', '.join(QUANTITIES)} "
                        "(or a config path such as stiffness.k_p, object.k_c, object.p_c[0])")


# --- the grid ------------------------------------------------------------------
SPACINGS = ("lin", "log")


@dataclass(frozen=True)
class Axis:
    """One varied quantity: ``n`` values from ``start`` to ``stop`` (both
    included, SI), evenly spaced (``lin``) or in geometric progression (``log``)."""

    quantity: Quantity
    start: float
    stop: float
    n: int
    spacing: str = "lin"

    @property
    def name(self) -> str:
        return self.quantity.name

    def values(self) -> np.ndarray:
        """The axis' values [SI unit of its dimension]."""
        if self.n == 1:
            return np.array([self.start])
        if self.spacing == "log":
            return np.geomspace(self.start, self.stop, self.n)
        return np.linspace(self.start, self.stop, self.n)

    def canonical(self) -> list:
        """What identifies the axis in the spec hash (floats kept exact by repr)."""
        return [self.name, list(self.quantity.fields), self.start, self.stop, self.n, self.spacing]


def parse_vary(text: str, lookup: Callable[[str], Quantity] | None = None) -> Axis:
    """Parse ``NAME=START:STOP:N`` (optionally ``:log``) into an Axis.

    START and STOP carry units (``k_p=0.1 N*mm/rad:10 N*mm/rad:50``); a bare
    START takes STOP's unit (``k_1=0:5 N*mm/rad:11``). The values must respect
    the bound the config imposes on the quantity. ``lookup`` finds the quantity
    NAME names (default: ``quantity``). Raises GridSpecError.
    """
    spec = str(text)
    if "=" not in spec:
        raise GridSpecError(f"--vary {spec!r}: expected NAME=START:STOP:N "
                            "(e.g. k_p=0.1 N*mm/rad:10 N*mm/rad:50)")
    name, _, ranges = spec.partition("=")
    try:
        q = (lookup or quantity)(name)
    except GridSpecError as exc:
        raise GridSpecError(f"--vary {spec!r}: {exc}") from None
    parts = [s.strip() for s in ranges.split(":")]
    spacing = "lin"
    if len(parts) == 4 and parts[3] in SPACINGS:
        spacing = parts.pop()
    if len(parts) != 3:
        raise GridSpecError(f"--vary {spec!r}: expected NAME=START:STOP:N[:log], "
                            f"got {len(parts)} ':'-separated fields after '='")
    start_text, stop_text, n_text = parts
    start, stop = _endpoints(spec, q, start_text, stop_text)
    n = _count(spec, n_text)
    if n == 1 and start != stop:
        raise GridSpecError(f"--vary {spec!r}: N = 1 needs START = STOP")
    if spacing == "log" and not (start > 0 and stop > 0):
        raise GridSpecError(f"--vary {spec!r}: a log-spaced axis needs START and STOP > 0")
    return Axis(q, start, stop, n, spacing)


def _endpoints(spec: str, q: Quantity, start_text: str, stop_text: str) -> tuple[float, float]:
    """START and STOP in SI, START defaulting to STOP's unit, bounds checked."""
    values = []
    for label, text, default in (("STOP", stop_text, None),
                                 ("START", start_text, _unit_of(stop_text))):
        try:
            value = parse_quantity(text, q.dimension, default_unit=default)
        except QuantityError as exc:
            raise GridSpecError(f"--vary {spec!r}: {label} {text!r} {exc}") from None
        if q.bound == POSITIVE and not value > 0:
            raise GridSpecError(f"--vary {spec!r}: {label} {text!r}: {q.name} must be positive")
        if q.bound == NON_NEGATIVE and value < 0:
            raise GridSpecError(f"--vary {spec!r}: {label} {text!r}: {q.name} must be "
                                "positive or zero")
        values.append(value)
    stop, start = values
    return start, stop


def _unit_of(text: str) -> str | None:
    """The unit written in ``text`` ("5 N*mm/rad" -> "N*mm/rad"), if any."""
    from core import units

    try:
        _, _, written = units.parse(text)
    except units.UnitError:  # unreadable: parse_quantity reports it
        return None
    return written or None


def _count(spec: str, text: str) -> int:
    try:
        n = int(text) if len(text) <= 20 else None
    except ValueError:
        n = None
    if n is None:
        raise GridSpecError(f"--vary {spec!r}: N {text[:20]!r} is not a whole number") from None
    if not 1 <= n <= MAX_DESIGNS:
        raise GridSpecError(f"--vary {spec!r}: N must be at least 1 and at most "
                            f"{MAX_DESIGNS}, got {n}")
    return n


def default_chunk_size(n_designs: int) -> int:
    """Designs per task: about 64 tasks, at most 250 designs (about 0.5 s of
    KSM each), so scheduling (~ms per task) stays below 1% while the last
    chunk leaves little idle time. Depends on the grid only, so a map can be
    resumed on any cluster."""
    return max(1, min(250, math.ceil(n_designs / 64)))


@dataclass(frozen=True)
class GridSpec:
    """Everything that determines a map's rows: the base design, its name, the
    varied axes (first axis slowest, C order), the rho0 grid [m] of every
    sweep and the chunking."""

    base: FingerDesign
    mechanism: str
    axes: tuple[Axis, ...]
    rho0_start: float
    rho0_stop: float
    rho0_points: int
    chunk_size: int = 0  # 0: default_chunk_size

    def __post_init__(self):
        if not self.axes:
            raise GridSpecError("a design map needs at least one --vary")
        seen: dict[str, str] = {}
        for axis in self.axes:
            for f in axis.quantity.fields:
                if f in seen:
                    raise GridSpecError(f"--vary {axis.name} and --vary {seen[f]} both set {f}")
                seen[f] = axis.name
        if self.n_designs > MAX_DESIGNS:
            raise GridSpecError(f"the grid has {self.n_designs} designs; a map has at most "
                                f"{MAX_DESIGNS}")
        if self.chunk_size == 0:
            object.__setattr__(self, "chunk_size", default_chunk_size(self.n_designs))
        if self.chunk_size < 1:
            raise GridSpecError(f"chunk size must be at least 1, got {self.chunk_size}")
        if self.n_chunks > MAX_CHUNKS:
            raise GridSpecError(f"{self.n_designs} designs in chunks of {self.chunk_size} make "
                                f"{self.n_chunks} chunks; a map has at most {MAX_CHUNKS} "
                                "(use a larger --chunk-size)")

    @property
    def shape(self) -> tuple[int, ...]:
        return tuple(a.n for a in self.axes)

    @property
    def n_designs(self) -> int:
        return math.prod(self.shape)  # Python ints: no overflow before the limit is checked

    @property
    def n_chunks(self) -> int:
        return math.ceil(self.n_designs / self.chunk_size)

    def rho0s(self) -> np.ndarray:
        """The rho0 grid of every sweep [m] (as core.config.Sweep.rho0_grid)."""
        return np.linspace(self.rho0_start, self.rho0_stop, self.rho0_points)

    def chunk_range(self, index: int) -> range:
        """Design indices of chunk ``index``."""
        start = index * self.chunk_size
        return range(start, min(start + self.chunk_size, self.n_designs))

    def varied(self, designs: Iterable[int]) -> dict[str, np.ndarray]:
        """Varied quantity name -> its value [SI] for each design index."""
        idx = np.unravel_index(np.asarray(list(designs), dtype=np.int64), self.shape)
        return {a.name: a.values()[i] for a, i in zip(self.axes, idx)}

    def design(self, index: int) -> FingerDesign:
        """The FingerDesign of design ``index``."""
        values = self.varied([index])
        changes = {f: float(values[a.name][0]) for a in self.axes for f in a.quantity.fields}
        return self.base.replace(**changes)

    def design_vectors(self, designs: Iterable[int]) -> np.ndarray:
        """(m, N_PARAMS) parameter vectors ``p`` of the given designs."""
        return np.array([self.design(i).as_vector() for i in designs])

    def canonical(self) -> dict:
        """The spec as plain JSON data; its hash identifies the map's rows."""
        return {
            "format": FORMAT,
            "metrics": METRICS_SOURCE,
            "columns": list(METRIC_COLUMNS),
            "mechanism": self.mechanism,
            "base": [float(x) for x in self.base.as_vector()],
            "axes": [a.canonical() for a in self.axes],
            "rho0": [self.rho0_start, self.rho0_stop, self.rho0_points],
            "chunk_size": self.chunk_size,
        }

    def spec_hash(self) -> str:
        text = json.dumps(self.canonical(), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()


def grid_spec(config, mechanism: str | None, varies: Sequence[str],
              chunk_size: int = 0) -> GridSpec:
    """The GridSpec of a map of ``config`` (a core.config.StudyConfig) around
    ``mechanism`` (default: the config's first), varying ``varies`` (texts
    ``NAME=START:STOP:N``). Raises GridSpecError."""
    names = list(config.mechanisms)
    name = names[0] if mechanism is None else mechanism
    if name not in config.mechanisms:
        raise GridSpecError(f"no mechanism {name!r} in {config.path}; "
                            f"choose one of: {', '.join(names)}")
    axes = tuple(parse_vary(v) for v in varies)
    sweep = config.sweep
    return GridSpec(config.mechanisms[name].design, name, axes,
                    sweep.rho0_start, sweep.rho0_stop, sweep.points, chunk_size)


# --- per-design metrics ------------------------------------------------------
# A row is core.diagnostics.diagnose_design(p, rho0s), field for field: the
# same names, units and classification as ``finger check`` and the sweeps.
# ``design_metrics`` is the one place that turns a design into a row.
CLOSING_CLASSES = _diagnostics.CLOSING_CLASSES
SEQUENTIAL_TOL = _diagnostics.SEQUENTIAL_TOL_RAD  # [rad]
_UNIT_SUFFIXES = {"_m": "m", "_rad": "rad", "_N": "N"}  # Diagnostics names carry their unit
#: What the map's figures and docs rely on; every other field is described by its name.
_DESCRIPTIONS = {
    "first_contact_rho0_m": "rho0 where the first contact (p) is established; null if never",
    "second_contact_rho0_m": "rho0 where the second contact (q) is established; null if never",
    "closing_class": "closing sequence before the first contact: sequential (|d th_q| < "
                     "closing_tolerance_rad), simultaneous (|d th_q| >= simultaneous_ratio "
                     "|d th_p|) or coupled",
    "theta_q_change_before_first_contact_rad": "th_q at the first contact (or the sweep's end) "
                                               "minus th_q at its start: 0 when one phalanx "
                                               "closes at a time",
    "grasp_f_np_N": "normal object force at p at the last rho0 solved (negative = compressive)",
    "grasp_f_nq_N": "normal object force at q at the last rho0 solved (negative = compressive)",
    "grasp_actuator_force_N": "actuator force k_rho (rho - rho0) at the last rho0 solved",
    "failure": "why the sweep stopped early (exception type and message); null if it did not",
}
_ARROW_TYPES = {bool: "bool_", int: "int64", float: "float64", str: "string"}


def _arrow_type(hint) -> str:
    """Arrow type name of a Diagnostics field annotation (``float | None`` -> float64)."""
    kinds = [a for a in typing.get_args(hint) if a is not type(None)] or [hint]
    if len(kinds) != 1 or kinds[0] not in _ARROW_TYPES:
        raise TypeError(f"core.diagnostics.Diagnostics: unsupported field type {hint!r}")
    return _ARROW_TYPES[kinds[0]]


def _metric_columns() -> dict[str, tuple[str, str, str]]:
    """Diagnostics field -> (unit from its name's suffix, Arrow type, description)."""
    hints = typing.get_type_hints(_diagnostics.Diagnostics)
    columns = {}
    for f in fields(_diagnostics.Diagnostics):
        unit = next((u for s, u in _UNIT_SUFFIXES.items() if f.name.endswith(s)), "1")
        about = _DESCRIPTIONS.get(f.name, f"core.diagnostics.Diagnostics.{f.name}")
        columns[f.name] = (unit, _arrow_type(hints[f.name]), about)
    return columns


#: Metric column -> (unit, Arrow type, description), in row order after the varied quantities.
METRIC_COLUMNS: dict[str, tuple[str, str, str]] = _metric_columns()


def _sources(module: Path, root: Path) -> set[Path]:
    """``module`` and every file of the ``core`` package it imports, transitively
    (read from the import statements, so the result never depends on what
    else the process happened to import)."""
    seen: set[Path] = set()
    todo = [module]
    while todo:
        path = todo.pop()
        if path in seen:
            continue
        seen.add(path)
        package = path.parent
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.ImportFrom) and node.level:
                base = package
                for _ in range(node.level - 1):
                    base = base.parent
                parts = node.module.split(".") if node.module else []
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and (node.module or "").startswith("core."):
                base, parts, names = root.parent, node.module.split("."), [a.name for a in node.names]
            else:
                continue
            target = base.joinpath(*parts)
            for candidate in [target.with_suffix(".py"), target / "__init__.py",
                              *(target / f"{n}.py" for n in names)]:
                if candidate.is_file() and root in candidate.parents:
                    todo.append(candidate)
    return seen


def _metrics_source(module: str = "diagnostics.py",
                    label: str = "core.diagnostics.diagnose_design") -> str:
    """Identifies the code that computes a row: core/diagnostics.py (or ``module``
    of core) and the model files it imports. A map computed by other code is
    another map."""
    root = Path(__file__).resolve().parent
    digest = hashlib.sha256()
    for source in sorted(_sources(root / module, root)):
        digest.update(source.relative_to(root).as_posix().encode())
        digest.update(source.read_bytes())
    return f"{label}/{digest.hexdigest()[:16]}"


METRICS_SOURCE = _metrics_source()


def design_metrics(p: np.ndarray, rho0s: np.ndarray) -> dict:
    """One map row for the design ``p`` along ``rho0s`` [m]: the fields of
    ``core.diagnostics.diagnose_design`` (exact KSM), which already turns a
    model failure into its ``failure`` field. Anything else it raises (a bug)
    becomes the row's failure too, so one design never stops a map."""
    try:
        found = _diagnostics.diagnose_design(p, rho0s)
    except Exception as exc:  # noqa: BLE001: a failed design is a row, never a crashed study
        row = {name: (False if kind == "bool_" else None)
               for name, (_, kind, _) in METRIC_COLUMNS.items()}
        row["failure"] = f"internal error: {type(exc).__name__}: {exc}"
        return row
    return {name: getattr(found, name) for name in METRIC_COLUMNS}


# --- one chunk -------------------------------------------------------------------
_WARMUP_SECONDS: float | None = None


def warm_up(spec=None) -> float:
    """Load (or compile) the numba kernels in this process once: seconds spent.

    Runs one short KSM sweep and one metric extraction so that every compiled
    function a chunk uses is in memory before the first chunk is timed. A spec
    that is not a GridSpec (core.linkage_design_map) warms its own kernels."""
    global _WARMUP_SECONDS
    if spec is not None and not isinstance(spec, GridSpec):
        return spec.warm_up()
    if _WARMUP_SECONDS is None:
        from core.model.design import paper_design
        t0 = time.perf_counter()
        design_metrics(paper_design("c").as_vector(), np.linspace(0.015, 0.035, 5))
        _WARMUP_SECONDS = time.perf_counter() - t0
    return _WARMUP_SECONDS


def run_chunk(spec: GridSpec, index: int) -> dict:
    """The rows of chunk ``index``: column name -> list of values, plus
    ``"_seconds"`` (compute time, provenance only). Never raises for a design:
    a design that fails is a row whose ``failure`` names the reason. A spec
    that is not a GridSpec (core.linkage_design_map) computes its own rows."""
    if not isinstance(spec, GridSpec):
        return spec.run_chunk(index)
    t0 = time.perf_counter()
    designs = spec.chunk_range(index)
    rho0s = spec.rho0s()
    rows = [design_metrics(p, rho0s) for p in spec.design_vectors(designs)]
    columns = {"design": np.asarray(designs, dtype=np.int64), **spec.varied(designs)}
    for name in METRIC_COLUMNS:
        columns[name] = [row[name] for row in rows]
    columns["_seconds"] = time.perf_counter() - t0
    return columns


# --- part files ------------------------------------------------------------------
def column_units(spec: GridSpec) -> dict[str, str]:
    """Every column of the map -> its unit."""
    if not isinstance(spec, GridSpec):  # core.linkage_design_map: its own columns
        return spec.column_units()
    units = {"design": "1"}
    units.update({a.name: a.quantity.dimension.si for a in spec.axes})
    units.update({name: unit for name, (unit, _, _) in METRIC_COLUMNS.items()})
    return units


def column_descriptions(spec: GridSpec) -> dict[str, str]:
    """Every column of the map -> what it holds."""
    text = {"design": "design index in the grid (C order: the first --vary varies slowest)"}
    text.update({a.name: f"varied quantity {a.name} (sets {', '.join(a.quantity.fields)})"
                 for a in spec.axes})
    text.update({name: about for name, (_, _, about) in METRIC_COLUMNS.items()})
    return text


def _schema(spec: GridSpec) -> pa.Schema:
    if not isinstance(spec, GridSpec):  # core.linkage_design_map: its own columns
        return spec.schema()
    units, about = column_units(spec), column_descriptions(spec)
    types = {"design": pa.int64(), **{a.name: pa.float64() for a in spec.axes}}
    types.update({name: getattr(pa, kind)() for name, (_, kind, _) in METRIC_COLUMNS.items()})
    return pa.schema([pa.field(n, types[n], metadata={"unit": units[n], "description": about[n]})
                      for n in units])


def part_path(directory: Path, index: int) -> Path:
    return directory / f"part-{index:05d}.parquet"


def _part_table(spec: GridSpec, index: int, columns: dict) -> pa.Table:
    schema = _schema(spec)
    r = spec.chunk_range(index)
    meta = {"spec_hash": spec.spec_hash(), "chunk": index, "n_chunks": spec.n_chunks,
            "designs": [r.start, r.stop], "spec": spec.canonical()}
    table = pa.table({f.name: pa.array(columns[f.name], type=f.type) for f in schema},
                     schema=schema)
    return table.replace_schema_metadata({META_KEY: json.dumps(meta).encode()})


def write_part(directory: Path, spec: GridSpec, index: int, columns: dict) -> Path:
    """Write chunk ``index`` into ``directory`` (the pending folder) atomically
    (temporary name in the same folder, then rename)."""
    path = part_path(directory, index)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        pq.write_table(_part_table(spec, index, columns), tmp)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def _part_meta(path: Path) -> dict | None:
    try:
        meta = pq.read_schema(path).metadata or {}
        return json.loads(meta[META_KEY])
    except Exception:  # unreadable or not a part of a map: treated as foreign
        return None


def resumable_chunks(out_dir: str | os.PathLike, spec: GridSpec) -> set[int]:
    """Chunks of this spec already computed under ``out_dir``: committed or pending."""
    out = Path(out_dir)
    return done_chunks(out / SUBDIR, spec) | done_chunks(out / PENDING, spec)


def done_chunks(directory: Path, spec: GridSpec) -> set[int]:
    """Chunks of this spec (same hash, same design range) written in ``directory``."""
    digest, done = spec.spec_hash(), set()
    for index in range(spec.n_chunks):
        path = part_path(directory, index)
        if not path.exists():
            continue
        meta = _part_meta(path)
        r = spec.chunk_range(index)
        if meta and meta.get("spec_hash") == digest and meta.get("designs") == [r.start, r.stop]:
            done.add(index)
    return done


def foreign_parts(directory: Path, spec: GridSpec) -> list[Path]:
    """Part files under ``directory`` that do not belong to ``spec`` (another
    grid, config or chunking, or an index past its last chunk)."""
    digest, foreign = spec.spec_hash(), []
    for path in sorted(directory.glob(PART_GLOB)):
        meta = _part_meta(path)
        if not meta or meta.get("spec_hash") != digest or meta.get("chunk", -1) >= spec.n_chunks:
            foreign.append(path)
    return foreign


class MapExistsError(OutputError):
    """The output folder holds a design map of another spec (invalid input, exit 2)."""

    def __init__(self, path: Path, also: int = 0, why: str = "another grid or config"):
        more = f" (and {also} more parts)" if also else ""
        super().__init__(f"{path}{more}: part of a design map of {why}; "
                         "use --overwrite to replace it or -o to write elsewhere")


def _why_foreign(path: Path, spec: GridSpec) -> str:
    """What differs between the map a part belongs to and ``spec``."""
    theirs = (_part_meta(path) or {}).get("spec")
    if not isinstance(theirs, dict):
        return "another grid or config"
    ours = spec.canonical()
    differ = [k for k in ours if theirs.get(k) != ours[k]]
    if differ == ["metrics"]:
        return "the same grid computed by other model code (finger was changed since)"
    return f"another grid or config (differs in: {', '.join(differ) or 'format'})"


def _prepare(out_dir: Path, spec: GridSpec, overwrite: bool) -> list[Path]:
    """Create the pending folder, drop what killed runs left and pending parts of
    another grid (an abandoned run's), and return the committed parts of another
    map, which the commit removes; without ``overwrite`` they are refused instead."""
    pending = out_dir / PENDING
    try:
        pending.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"{out_dir}: cannot create the output folder ({exc.strerror})") from None
    for folder in (out_dir, out_dir / SUBDIR, pending):
        remove_leftovers(folder)
    for path in foreign_parts(pending, spec):
        path.unlink()
    foreign = foreign_parts(out_dir / SUBDIR, spec)
    if foreign and not overwrite:
        raise MapExistsError(foreign[0], len(foreign) - 1, _why_foreign(foreign[0], spec))
    return foreign


# --- running a map ---------------------------------------------------------------
@dataclass
class MapRun:
    """What a run did. Timings [s] are provenance, never part of the rows."""

    directory: Path
    spec_hash: str
    n_designs: int
    n_chunks: int
    computed: list[int] = field(default_factory=list)
    reused: list[int] = field(default_factory=list)
    failed_chunks: dict[int, str] = field(default_factory=dict)
    engine: str = "serial"
    workers: int = 1
    startup_seconds: float = 0.0
    warmup_seconds: dict[str, float] = field(default_factory=dict)
    compute_seconds: float = 0.0  # wall time from the first submission to the last part
    chunk_seconds: float = 0.0  # sum of the chunks' own compute times
    study: dict = field(default_factory=dict)  # the manifest's record (manifest_study)

    @property
    def complete(self) -> bool:
        return not self.failed_chunks and len(self.computed) + len(self.reused) == self.n_chunks


Progress = Callable[[int, int], None]  # (chunks finished, chunks to compute)


def run_design_map(spec: GridSpec, out_dir: str | os.PathLike, *, serial: bool = False,
                   scheduler: str | None = None, n_workers: int | None = None,
                   overwrite: bool = False, progress: Progress | None = None,
                   provenance: dict | None = None) -> MapRun:
    """Compute every chunk of ``spec`` not yet under ``out_dir`` and commit the map.

    ``serial`` runs in this process; otherwise on Dask: an existing cluster at
    ``scheduler`` (``tcp://HOST:PORT``) or a LocalCluster of ``n_workers``
    (default: one per core) single-threaded worker processes. ``progress`` is
    called after each chunk. A chunk whose task itself fails (a lost worker) is
    reported in ``MapRun.failed_chunks`` and left for a resumed run. Parts of
    another map in the folder raise MapExistsError unless ``overwrite``. When
    the chunks have run, ``write_manifest`` commits the parts and the manifest
    (its record ``MapRun.study``, with ``provenance``); an interruption before
    leaves the computed parts pending for the next run.
    """
    out = Path(out_dir)
    foreign = _prepare(out, spec, overwrite)
    done = resumable_chunks(out, spec)
    pending = [i for i in range(spec.n_chunks) if i not in done]
    run = MapRun(out / SUBDIR, spec.spec_hash(), spec.n_designs, spec.n_chunks, reused=sorted(done))
    if serial and pending:
        _run_serial(spec, out / PENDING, pending, run, progress)
    elif pending:
        _run_dask(spec, out / PENDING, pending, run, progress, scheduler, n_workers)
    run.computed.sort()
    run.study = manifest_study(spec, run, **(provenance or {}))
    write_manifest(out, spec, run.study, foreign)
    return run


def _finish_chunk(spec, directory, index, columns, run, progress, total):
    run.chunk_seconds += columns.pop("_seconds")
    write_part(directory, spec, index, columns)
    run.computed.append(index)
    if progress:
        progress(len(run.computed), total)


def _run_serial(spec, directory, pending, run, progress):
    run.engine, run.workers = "serial", 1
    run.warmup_seconds = {"local": warm_up(spec)}
    t0 = time.perf_counter()
    for index in pending:
        _finish_chunk(spec, directory, index, run_chunk(spec, index), run, progress, len(pending))
    run.compute_seconds = time.perf_counter() - t0


def _run_dask(spec, directory, pending, run, progress, scheduler, n_workers):
    from distributed import as_completed

    t0 = time.perf_counter()
    client, cluster = _connect(scheduler, n_workers, spec)
    try:
        run.engine = scheduler or "LocalCluster"
        run.workers = len(client.scheduler_info()["workers"])
        run.warmup_seconds = _warm_workers(client, spec)
        run.startup_seconds = time.perf_counter() - t0
        t1 = time.perf_counter()
        digest = run.spec_hash[:12]
        futures = {client.submit(run_chunk, spec, i, key=f"design-map-{digest}-{i:05d}",
                                 pure=False): i for i in pending}
        try:
            for future in as_completed(futures):
                index = futures[future]
                if future.status != "finished":
                    run.failed_chunks[index] = _describe(future.exception())
                    continue
                _finish_chunk(spec, directory, index, future.result(), run, progress,
                              len(pending))
                future.release()
        finally:
            client.cancel(list(futures))
        run.compute_seconds = time.perf_counter() - t1
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def _describe(exc) -> str:
    return f"{type(exc).__name__}: {exc}" if exc is not None else "task did not finish"


def _connect(scheduler: str | None, n_workers: int | None, spec=None):
    """A Dask client: to ``scheduler``, or to a new LocalCluster (returned too)."""
    from distributed import Client

    if scheduler:
        return Client(scheduler, timeout="20s"), None
    cluster = local_cluster(n_workers, spec)
    return Client(cluster), cluster


def local_cluster(n_workers: int | None = None, spec=None):
    """A ``distributed.LocalCluster`` of ``n_workers`` (default: one per core)
    single-threaded worker processes, sharing this process' numba cache.

    The kernels are loaded (or compiled into the on-disk cache) here first,
    and workers get this process' NUMBA_CACHE_DIR, so each worker only reads
    the cache instead of compiling again. Worker profiling is off."""
    import dask
    from distributed import LocalCluster

    warm_up(spec)
    env = {k: os.environ[k] for k in ("NUMBA_CACHE_DIR",) if k in os.environ}
    # The workers' statistical profiler samples every thread's stack every 10
    # ms; the kernels hold the GIL, so each sample stalls the task (measured:
    # 3x slower chunks). Our own cluster runs without it.
    with dask.config.set({"distributed.worker.profile.enabled": False}):
        return LocalCluster(n_workers=n_workers or os.cpu_count() or 1, threads_per_worker=1,
                            processes=True, dashboard_address=None, env=env)


class WarmUp:
    """Dask worker plugin: ``warm_up`` once per worker when it joins (not per task)."""

    name = "finger-design-map-warm-up"
    spec = None  # the map's spec: what to warm (warm_up)

    def setup(self, worker):
        warm_up(self.spec)

    def teardown(self, worker):
        pass


def _warm_workers(client, spec=None) -> dict[str, float]:
    """Register the warm-up plugin and return each worker's warm-up time [s]."""
    from distributed.diagnostics.plugin import WorkerPlugin

    plugin = type("FingerWarmUp", (WarmUp, WorkerPlugin), {"spec": spec})()
    client.register_plugin(plugin, name=WarmUp.name)
    return client.run(warm_up, spec)


# --- reading a map ---------------------------------------------------------------
def load_design_map(out_dir: str | os.PathLike):
    """The map written under ``out_dir/design_map`` as (DataFrame sorted by
    design, units dict, part metadata). Raises FileNotFoundError if there is none."""
    import pandas as pd

    directory = Path(out_dir) / SUBDIR
    paths = sorted(directory.glob(PART_GLOB))
    if not paths:
        raise FileNotFoundError(f"no design map under {directory}")
    tables = [pq.read_table(p) for p in paths]
    hashes = {json.loads(t.schema.metadata[META_KEY])["spec_hash"] for t in tables}
    if len(hashes) != 1:
        raise ValueError(f"{directory} mixes parts of {len(hashes)} different grids")
    schema = tables[0].schema
    units = {f.name: (f.metadata or {}).get(b"unit", b"").decode() for f in schema}
    frame = pd.concat([t.to_pandas() for t in tables], ignore_index=True)
    frame = frame.sort_values("design", kind="stable").reset_index(drop=True)
    return frame, units, json.loads(schema.metadata[META_KEY])


# --- manifest --------------------------------------------------------------------
def manifest_study(spec: GridSpec, run: MapRun, **provenance) -> dict:
    """The manifest's record of a map run: the grid, the engine and the
    measured timings [s] (provenance; the rows never depend on them). A spec
    that is not a GridSpec (core.linkage_design_map) records its own grid."""
    if not isinstance(spec, GridSpec):
        grid = spec.manifest_grid()
    else:
        grid = {
            "axes": [{"name": a.name, "sets": list(a.quantity.fields),
                      "unit": a.quantity.dimension.si, "start": a.start, "stop": a.stop,
                      "n": a.n, "spacing": a.spacing} for a in spec.axes],
            "rho0": {"start": spec.rho0_start, "stop": spec.rho0_stop,
                     "points": spec.rho0_points, "unit": "m"}}
    return {
        "study": "design-map", **provenance,
        "mechanism": spec.mechanism, "spec_hash": run.spec_hash, **grid,
        "designs": spec.n_designs, "chunk_size": spec.chunk_size, "chunks": spec.n_chunks,
        "chunks_computed": len(run.computed), "chunks_reused": len(run.reused),
        "chunks_failed": {str(k): v for k, v in sorted(run.failed_chunks.items())},
        "complete": run.complete, "engine": run.engine, "workers": run.workers,
        "timings_s": {"startup": run.startup_seconds, "warm_up": run.warmup_seconds,
                      "compute_wall": run.compute_seconds, "chunks_sum": run.chunk_seconds},
        "columns": column_units(spec),
    }


def write_manifest(out_dir: str | os.PathLike, spec: GridSpec, study: dict,
                   foreign: Sequence[Path] = ()) -> Path:
    """Commit the map (``core.output``): move its pending parts into
    ``out_dir/design_map``, remove the ``foreign`` parts (of another map) and
    list every part in ``out_dir/manifest.json``, keeping the entries of the
    folder's other studies; all of it or nothing. Returns the manifest's path."""
    from core.output import OutputSession, file_sha256

    out = Path(out_dir)
    failed = 0
    with OutputSession(out, overwrite=True, study=study) as session:
        adopted = set()
        for index in range(spec.n_chunks):
            path = _part_of_map(out, index)
            if path is None:
                continue
            name = f"{SUBDIR}/{path.name}"
            if path.parent.name == PENDING:
                session.adopt(name, path)  # replaces a foreign part of that name, if any
                adopted.add(name)
            table = pq.read_table(path, columns=["failure"])
            n_failed = table.num_rows - table.column("failure").null_count
            failed += n_failed
            r = spec.chunk_range(index)
            session.add(name, {
                "kind": "design_map", "mechanism": spec.mechanism, "chunk": index,
                "designs": [r.start, r.stop], "rows": table.num_rows, "failed_designs": n_failed,
                "spec_hash": spec.spec_hash(), "bytes": path.stat().st_size,
                "sha256": file_sha256(path)})
        for path in foreign:
            if f"{SUBDIR}/{path.name}" not in adopted:
                session.remove(f"{SUBDIR}/{path.name}")
        study["failed_designs"] = failed
        manifest = session.commit()
    _remove_if_empty(out / PENDING)
    return manifest


def _part_of_map(out: Path, index: int) -> Path | None:
    """Chunk ``index``'s part: pending (just computed) or committed, or None."""
    for folder in (out / PENDING, out / SUBDIR):
        path = part_path(folder, index)
        if path.exists():
            return path
    return None


def _remove_if_empty(folder: Path) -> None:
    try:
        folder.rmdir()
    except OSError:  # not empty (a concurrent run's parts) or gone
        pass
