"""Studies of a linkage-described finger: sweeps, QSM runs, checks, written as datasets.

The generic counterpart of ``core.runs`` and ``core.study_output`` for configs with a ``linkage:``
section (``core.linkage_config``). A run is a table of named columns, each
with its unit and description: the command, every joint angle (``theta_<joint>``,
tree and cut joints), each phalanx's angle relative to the previous one
(``phalanx_<body>``), the contact state (``contact_<c>``, a bitmask in
``contact_state``), per contact its point, forces (Eq. 19) and depth, the
actuator's length or angle and its force or torque, S, T and K_M, and V.
A QSM run also carries the exact KSM at its points (``ksm_*``) and the
discrepancies (``err_*``). Written as Parquet (``core.datasets`` metadata
keys) and MCAP (state and a ``foxglove.SceneUpdate`` of every body).

Model failures become one-line errors naming the file, the mechanism and the
commanded value: leaving the linkage's workspace or no equilibrium found is a
``StudyFailed`` (exit 3). Units: SI, radians.
"""
from __future__ import annotations

import json
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from core.config import ConfigError
from core.linkage_config import COMMANDS, CompiledLinkage, LinkageStudyConfig
from core.model.errors import ModelError, WorkspaceExit
from core.model.variant_names import DEFAULT_VARIANT as PAPER_VARIANT
from core.runs import StudyFailed, compile_in_children
from core.study_output import machine_info, resolved_yaml, tool_version
from core.study_plan import StudyInputError, canonical_variants, step_label

#: [rad] errors below this are at the generic KSM reference's own accuracy (each point is
#: polished to round-off, ~1e-12 rad): left out of the fitted orders of the variants.
ERROR_FLOOR_RAD = 1e-11

_UNIT = {"rho0": "m", "angle0": "rad", "torque": "N*m"}
_ACT = {"prismatic": (("rho", "m", "actuator length rho"), ("tau_rho", "N", "actuator force k_rho (rho - rho0)")),
        "rotary": (("motor_angle", "rad", "motor joint angle"), ("motor_torque", "N*m", "motor torque k_a (angle0 - angle)")),
        "torque": (("motor_angle", "rad", "motor joint angle"), ("motor_torque", "N*m", "motor torque (the command)"))}


def command_unit(cfg: LinkageStudyConfig) -> str:
    return _UNIT[cfg.command]


def format_command(cfg: LinkageStudyConfig, u: float) -> str:
    """A command value for messages, in the unit a designer reads (mm, deg, N*m)."""
    if cfg.command == "rho0":
        return f"rho0 = {u * 1e3:.6g} mm"
    if cfg.command == "angle0":
        return f"angle0 = {math.degrees(u):.6g} deg"
    return f"torque = {u:.6g} N*m"


# --- a run -------------------------------------------------------------------
@dataclass
class LinkageRun:
    """One run of a mechanism: its rows (``core.model.linkage.ksm.R_*``) and named columns."""

    kind: str                     # "ksm" or "qsm"
    mechanism: str
    name: str                     # file stem
    rows: np.ndarray
    columns: dict                 # name -> (values, unit, description)
    step: float | None = None
    variant: str | None = None    # QSM variant (core.model.variant_names.VARIANTS)
    timings: dict = field(default_factory=dict)
    diagnostics: dict | None = None

    def __len__(self):
        return self.rows.shape[0]

    def values(self, name):
        return self.columns[name][0]


def run_columns(cfg: LinkageStudyConfig, cl: CompiledLinkage, rows: np.ndarray) -> dict:
    """The named columns of a run's rows (module docstring)."""
    from core.model.linkage import ksm, points

    lk, names = cl.linkage, cl.names
    m, C = lk.tj_parent.shape[0], lk.ct_body.shape[0]
    n = lk.psi_idx.shape[0]
    derived = points.evaluate(lk, rows, cl.mode_sign)
    cols = {"step_index": (np.arange(rows.shape[0], dtype=np.int64), "1", "row number in the run, from 0"),
            cfg.command: (rows[:, ksm.R_U].copy(), command_unit(cfg), f"commanded {cfg.command} of the actuator")}
    for k, j in enumerate(names.tree_joints):
        role = "generalized coordinate" if j in names.coordinates else "dependent joint (loop closure)"
        cols[f"angle_{j}"] = (rows[:, ksm.R_Q + k].copy(), "rad", f"angle of joint {j} ({role})")
    state = rows[:, ksm.R_STATE].astype(np.int64)
    block = iter(np.split(derived, np.cumsum(list(points.layout(lk).values()))[:-1], axis=1))
    V, act, cut, phal, contact, S, T, K = (next(block) for _ in range(8))
    for k, j in enumerate(names.cut_joints):
        cols[f"angle_{j}"] = (cut[:, k], "rad", f"angle of joint {j} (closes a loop)")
    for k, b in enumerate(names.phalanges):
        cols[f"phalanx_{b}"] = (phal[:, k], "rad", f"angle of phalanx {b} relative to the previous one")
    cols["contact_state"] = (state, "1", "bitmask of established contacts (bit i: contact i, in config order)")
    for c, cname in enumerate(names.contacts):
        cols[f"contact_{cname}"] = (((state >> c) & 1).astype(bool), "1", f"contact {cname} established")
    cols["is_event"] = (rows[:, ksm.R_EVENT] == 1.0, "1", "row inserted at a located contact event (exact KSM)")
    cols["newton_iterations"] = (rows[:, ksm.R_ITER].astype(np.int64), "1", "Newton iterations spent on this row")
    cols["residual_norm"] = (rows[:, ksm.R_RES].copy(), "N*m", "|S|_inf at the row")
    (a_name, a_unit, a_desc), (f_name, f_unit, f_desc) = _ACT[names.actuator]
    cols[a_name] = (act[:, 0], a_unit, a_desc)
    cols[f_name] = (act[:, 1], f_unit, f_desc)
    for c, cname in enumerate(names.contacts):
        for k, (what, unit, desc) in enumerate((
                ("x", "m", "contact point x (base frame)"), ("y", "m", "contact point y (base frame)"),
                ("f_t", "N", "tangential object force in the phalanx frame (Eq. 19)"),
                ("f_n", "N", "normal object force in the phalanx frame, negative = compressive (Eq. 19)"),
                ("depth", "m", "depth of the object point behind the contact line (>= 0 once reached)"))):
            cols[f"{what}_{cname}"] = (contact[:, 5 * c + k], unit, f"{desc}, contact {cname}")
    t_unit = {"rho0": "rad/m", "angle0": "rad/rad", "torque": "rad/(N*m)"}[cfg.command]
    for a, j in enumerate(names.coordinates):
        cols[f"S_{j}"] = (S[:, a], "N*m", f"static residual S along {j} (Eq. 2)")
    for a, j in enumerate(names.coordinates):
        cols[f"T_{j}"] = (T[:, a], t_unit, f"transmission d{j}/d{cfg.command} (Eq. 11)")
    k = 0
    for a in range(n):
        for b in range(a, n):
            ja, jb = names.coordinates[a], names.coordinates[b]
            cols[f"K_M_{ja}_{jb}"] = (K[:, k], "N*m/rad", f"generalized stiffness K_M[{ja}, {jb}] (Sect. 3.2.6)")
            k += 1
    cols["V"] = (V[:, 0], "J", "total potential energy V")
    return cols


def _model_call(cfg, mechanism, model, fn, *args, **kwargs):
    """Call the generic model; its failures become errors naming file, mechanism and command."""
    try:
        t0 = time.perf_counter()
        out = fn(*args, **kwargs)
        return out, time.perf_counter() - t0
    except ModelError as exc:
        u = getattr(exc, "rho0", None)
        where = f" at {format_command(cfg, u)}" if u is not None and math.isfinite(u) else ""
        cause = "the linkage leaves its workspace (its loops cannot close)" \
            if isinstance(exc, WorkspaceExit) else "no static equilibrium found"
        raise StudyFailed(str(cfg.path), mechanism, model, _Described(f"{cause}{where}")) from exc


class _Described(ModelError):
    pass


def run_ksm(cfg: LinkageStudyConfig, mechanism: str, *, exact: bool = True) -> LinkageRun:
    """The exact KSM of ``mechanism`` along the config's sweep, with its diagnostics."""
    from core.model.linkage import api

    cl = cfg.mechanisms[mechanism]
    rows, seconds = _model_call(cfg, mechanism, "ksm", api.ksm_rows, cl.linkage, cl.q_closed,
                                cl.mode_sign, cfg.sweep.grid(), exact=exact)
    cols = run_columns(cfg, cl, rows)
    run = LinkageRun("ksm", mechanism, f"ksm_{mechanism}" + ("" if exact else "_paper"), rows, cols,
                     timings={"compute_s": seconds, "points": int(rows.shape[0])})
    run.diagnostics = diagnose(cfg, cl, run)
    return run


def qsm_grid(cfg: LinkageStudyConfig, step: float) -> np.ndarray:
    """The command grid of a QSM run at ``step``: the config's sweep range in equal steps."""
    sw = cfg.sweep
    span = sw.stop - sw.start
    count = int(round(abs(span) / step))
    if count < 1:
        raise StudyInputError(f"QSM step {step:g} does not fit in the sweep of {cfg.path}")
    return sw.start + math.copysign(step, span) * np.arange(count + 1)


def qsm_run_name(cfg: LinkageStudyConfig, mechanism: str, step: float, variant: str = PAPER_VARIANT) -> str:
    """File stem of a QSM run: qsm_<m>_<step>, with _<variant> for another variant than the paper's."""
    stem = f"qsm_{mechanism}_{_step_label(cfg, step)}"
    return stem if variant == PAPER_VARIANT else f"{stem}_{variant}"


def run_qsm(cfg: LinkageStudyConfig, mechanism: str, step: float, variant: str = PAPER_VARIANT) -> LinkageRun:
    """The QSM ``variant`` (default: the paper's) of ``mechanism`` at ``step`` from the KSM
    start, with the exact KSM at every QSM point as reference (``ksm_*`` and ``err_*``)."""
    return run_qsm_variants(cfg, mechanism, step, [variant])[0]


def run_qsm_variants(cfg: LinkageStudyConfig, mechanism: str, step: float,
                     variants=(PAPER_VARIANT,)) -> list[LinkageRun]:
    """One QSM run per variant (``core.model.linkage.qsm_variants``) at ``step``, all from
    the same KSM start and each with the exact KSM at its rows as reference: the KSM
    along the grid (computed once) at the grid rows and, at each row of a located event,
    the KSM at that command. Each run's compute time is measured on its own."""
    from core.model.linkage import api

    cl = cfg.mechanisms[mechanism]
    grid = qsm_grid(cfg, step)
    ref_rows, ref_s = _model_call(cfg, mechanism, "ksm", api.ksm_rows, cl.linkage, cl.q_closed,
                                  cl.mode_sign, grid, exact=True)
    ref_rows = ref_rows[ref_rows[:, 1] == 0.0]
    runs = []
    for variant in variants:
        rows, seconds = _model_call(cfg, mechanism, f"qsm-{variant}", api.qsm_variant_rows, cl.linkage,
                                    ref_rows[0], cl.mode_sign, grid, variant)
        reference = _reference_at_rows(cfg, mechanism, rows, ref_rows)
        cols = run_columns(cfg, cl, rows)
        ref = run_columns(cfg, cl, reference)
        for name in [f"angle_{j}" for j in cl.names.joints] + [f"phalanx_{b}" for b in cl.names.phalanges]:
            values, unit, desc = ref[name]
            cols[f"ksm_{name}"] = (values, unit, f"exact KSM: {desc}")
            cols[f"err_{name}"] = (cols[name][0] - values, unit, f"QSM - KSM: {desc}")
        runs.append(LinkageRun("qsm", mechanism, qsm_run_name(cfg, mechanism, step, variant), rows, cols,
                               step=step, variant=variant,
                               timings={"compute_s": seconds, "reference_s": ref_s,
                                        "points": int(rows.shape[0])}))
    return runs


def _reference_at_rows(cfg, mechanism, rows: np.ndarray, grid_ref: np.ndarray) -> np.ndarray:
    """The exact KSM rows at every row of a QSM run (``run_qsm_variants``)."""
    from core.model.linkage import api

    events = rows[:, 1] == 1.0
    if not events.any():
        return grid_ref
    cl = cfg.mechanisms[mechanism]
    at = np.concatenate([grid_ref[:1, 0], rows[events, 0]])
    extra, _ = _model_call(cfg, mechanism, "ksm", api.ksm_rows, cl.linkage, cl.q_closed, cl.mode_sign,
                           at, exact=True)
    extra = extra[extra[:, 1] == 0.0]
    if extra.shape[0] != at.size or not np.array_equal(extra[:, 0], at):
        raise StudyFailed(str(cfg.path), mechanism, "ksm", _Described("the KSM reference missed a QSM event row"))
    out = np.empty_like(rows)
    out[~events], out[events] = grid_ref, extra[1:]
    return out


def _step_label(cfg: LinkageStudyConfig, step: float) -> str:
    if cfg.command == "rho0":
        return step_label(step)
    if cfg.command == "angle0":
        return f"{float(f'{math.degrees(step):.12g}'):g}deg"
    return f"{float(f'{step:.12g}'):g}Nm"


# --- diagnostics -------------------------------------------------------------
def diagnose(cfg: LinkageStudyConfig, cl: CompiledLinkage, run: LinkageRun) -> dict:
    """The design diagnostics of a KSM run: the closing sequence as the order of contact
    events with how each phalanx moved before each, contacts released by a tensile
    force, the smallest compressive force of each contact while established, and the
    grasp forces at the end of the sweep. Force margins count grid rows only: at a located
    event the normal force of the contact just made is zero by construction."""
    c = run.columns
    u = c[cfg.command][0]
    state = c["contact_state"][0]
    events, prev, start = [], 0, 0
    phal = {b: c[f"phalanx_{b}"][0] for b in cl.names.phalanges}
    for i in np.flatnonzero(c["is_event"][0]):
        changed = int(state[i]) ^ int(state[i - 1] if i > 0 else 0)
        for k, name in enumerate(cl.names.contacts):
            if changed >> k & 1:
                kind = "established" if state[i] >> k & 1 else "released"
                moved = {b: float(v[i] - v[start]) for b, v in phal.items()}
                events.append({"contact": name, "event": kind, cfg.command: float(u[i]),
                               "phalanx_change_rad": moved})
        start = i
    grasp, margins, where = {}, {}, {}
    grid = c["is_event"][0] == 0  # at a located event the force of the contact just made is 0
    for k, name in enumerate(cl.names.contacts):
        on = (state >> k & 1).astype(bool)
        f_n = c[f"f_n_{name}"][0]
        held = on & grid
        margins[name] = where[name] = None
        if held.any():
            i = int(np.flatnonzero(held)[np.argmin(-f_n[held])])
            margins[name], where[name] = float(-f_n[i]), float(u[i])
        grasp[name] = float(f_n[-1]) if on[-1] else 0.0
    order = [e["contact"] for e in events if e["event"] == "established"]
    return {"closing_order": order, "events": events,
            "released": [e["contact"] for e in events if e["event"] == "released"],
            "min_compressive_force_N": margins, f"min_compressive_force_{cfg.command}": where,
            "grasp_f_n_N": grasp,
            "rest_gap_m": cl.rest_gap, "coordinates": list(cl.names.coordinates)}


def diagnostics_summary(cfg: LinkageStudyConfig, d: dict) -> list[str]:
    lines = []
    if d["events"]:
        seq = "; ".join(f"{e['contact']} {e['event']} at {format_command(cfg, e[cfg.command])}"
                        for e in d["events"])
        lines.append(f"contact events: {seq}")
    else:
        lines.append("no contact over the sweep")
    lines.append("closing order: " + (" -> ".join(d["closing_order"]) or "none"))
    for e in d["events"]:
        if e["event"] == "established":
            moved = ", ".join(f"{b} {math.degrees(v):+.3g} deg" for b, v in e["phalanx_change_rad"].items())
            lines.append(f"before {e['contact']}: phalanges moved {moved} (since the previous event)")
    at = d[f"min_compressive_force_{cfg.command}"]
    margins = ", ".join(f"{k} {v:.4g} N at {format_command(cfg, at[k])}"
                        for k, v in d["min_compressive_force_N"].items() if v is not None)
    if margins:
        lines.append(f"ejection margins (least compressive normal force on the grid while established): {margins}")
    if d["released"]:
        lines.append("released by a tensile normal force (ejection): " + ", ".join(d["released"]))
    grasp = ", ".join(f"{k} {v:.4g} N" for k, v in d["grasp_f_n_N"].items())
    lines.append(f"normal forces at the end of the sweep (negative = compressive): {grasp}")
    return lines


# --- writing -----------------------------------------------------------------
def _provenance(cfg, study, extra):
    import datetime as dt

    from core import kernels
    return {"tool": "finger", "version": tool_version(), "study": study,
            "config": {"path": str(cfg.path), "sha256": cfg.sha256}, "kernels": kernels.mode(),
            "created_utc": dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds"), **extra}


def _entry(cfg, study, fmt, run: LinkageRun, **extra):
    out = {"format": fmt, "study": study, "config_sha256": cfg.sha256, "config_path": str(cfg.path),
           "tool_version": tool_version(), "kind": run.kind, "mechanism": run.mechanism,
           "model": run.kind, "step": run.step, "step_label": _step_label(cfg, run.step) if run.step else None,
           "rows": len(run), "timings": run.timings, "linkage": True}
    if run.kind == "qsm":
        out["variant"] = run.variant
    if run.diagnostics is not None:
        out["diagnostics"] = run.diagnostics
    return {**out, **extra}


def write_run(session, cfg: LinkageStudyConfig, run: LinkageRun, study: str, machine=None,
              config_yaml: str | None = None) -> None:
    """Stage the Parquet table and the MCAP recording of one run in ``session``.
    ``config_yaml``: ``resolved_yaml(cfg)``, dumped once by a study of several runs."""
    from core.linkage_datasets import write_linkage_mcap, write_linkage_parquet

    if config_yaml is None:
        config_yaml = resolved_yaml(cfg)
    prov = _provenance(cfg, study, {"run": {"kind": run.kind, "mechanism": run.mechanism,
                                            "step": run.step, "variant": run.variant, "rows": len(run)},
                                    "timings": run.timings, "machine": machine or machine_info()})
    name = f"{run.name}.parquet"
    write_linkage_parquet(session.stage(name), run.columns, config_yaml=config_yaml, provenance=prov,
                          diagnostics=run.diagnostics)
    session.add(name, _entry(cfg, study, "parquet", run))
    name = f"{run.name}.mcap"
    info = write_linkage_mcap(session.stage(name), cfg, cfg.mechanisms[run.mechanism], run,
                              config_yaml=config_yaml, provenance=prov)
    session.add(name, _entry(cfg, study, "mcap", run, frames=info["frames"]))


def choose_kernels(path, mechanisms=None, model: str = "ksm", steps=None,
                   variants: int = 1) -> str | None:
    """Fix the kernel mode (``core.kernels.choose``) for a run on the linkage config at
    ``path``, from its size (``run_work``, read from the file itself: loading the config
    closes the linkage's loops with the kernels, so the mode must be fixed before).
    ``model``: "ksm" or "qsm" (a sweep or an error study, ``steps`` [SI] as given on the
    command line, else the config's, ``variants`` QSM variants), or anything else for a
    run that always needs the compiled kernels (a report). None, and nothing fixed, when
    the file does not say (loading it then reports why)."""
    from core import kernels

    if model in ("ksm", "qsm"):
        try:
            work = run_work(path, mechanisms, model, steps, variants)
        except Exception:  # noqa: BLE001 - any problem is the config loader's to report
            return None
        mode = kernels.choose(work * kernels.LINKAGE_WEIGHT, groups=("linkage",))
    else:
        mode = kernels.compiled_run()
    # When compiled, the generic model's kernels the cache lacks compile in two children at
    # once, and this process only loads them.
    compile_in_children([], groups=("linkage",))
    return mode


def run_work(path, mechanisms=None, model: str = "ksm", steps=None, variants: int = 1) -> int:
    """The size of a run on the linkage config at ``path`` in equilibria or QSM steps (as
    ``core.study_plan.run_work`` counts the paper's): the KSM's points, or each QSM
    step's points with their exact KSM reference, for each of ``variants``, times the
    mechanisms. Raises ConfigError."""
    from core.linkage_config import sweep_and_steps
    from core.model.grid import qsm_run_points

    sweep, config_steps, names = sweep_and_steps(path)
    count = len(mechanisms or names)
    if model != "qsm":
        return sweep.points * count
    return 2 * qsm_run_points(sweep.start, sweep.stop, steps or config_steps) * variants * count


def select_mechanisms(cfg: LinkageStudyConfig, names=None) -> list[str]:
    names = list(names or cfg.mechanisms)
    for n in names:
        if n not in cfg.mechanisms:
            raise StudyInputError(f"{cfg.path}: no mechanism {n!r}; mechanisms: {', '.join(cfg.mechanisms)}")
    return names


def planned_runs(cfg, mechanisms, model, steps, exact, variants=(PAPER_VARIANT,)) -> list[str]:
    """File stems of the runs of a sweep (or error study): KSM per mechanism, or QSM per
    mechanism, step and variant."""
    names = select_mechanisms(cfg, mechanisms)
    if model == "ksm":
        return [f"ksm_{m}" + ("" if exact else "_paper") for m in names]
    steps = list(steps or cfg.qsm_steps)
    if not steps:
        raise StudyInputError(f"{cfg.path}: no QSM step given (--step or qsm.steps)")
    labels = [_step_label(cfg, s) for s in steps]
    if len(set(labels)) != len(labels):
        raise StudyInputError(f"two QSM steps have the same file name: {', '.join(labels)}")
    return [qsm_run_name(cfg, m, s, v) for m in names for s in steps for v in variants]


def sweep_study(cfg: LinkageStudyConfig, out, *, mechanisms=None, model="ksm", steps=None,
                exact=True, overwrite=False, progress=None, variant=None):
    """Every run of the sweep, written as Parquet + MCAP with the manifest in ``out``;
    a QSM sweep runs ``variant`` (default: the paper's). Returns the manifest entries."""
    from core.output import OutputSession

    variant = canonical_variants([variant or PAPER_VARIANT])[0]
    stems = planned_runs(cfg, mechanisms, model, steps, exact, [variant])
    files = [f"{s}.{ext}" for s in stems for ext in ("parquet", "mcap")]
    machine = machine_info()
    from core import kernels

    study = {"study": "sweep", "model": model, "linkage": True, "kernels": kernels.mode(),
             "config_path": str(cfg.path), "config_sha256": cfg.sha256, "tool_version": tool_version(),
             "machine": machine}
    if model == "qsm":
        study["variant"] = variant
    config_yaml = resolved_yaml(cfg)
    with OutputSession(Path(out), overwrite, study) as session:
        session.claim(files)
        for m in select_mechanisms(cfg, mechanisms):
            runs = [run_ksm(cfg, m, exact=exact)] if model == "ksm" else \
                [run_qsm(cfg, m, s, variant) for s in (steps or cfg.qsm_steps)]
            for run in runs:
                if progress:
                    progress(f"computed {run.name}")
                write_run(session, cfg, run, "sweep", machine, config_yaml)
                if progress:
                    progress(f"wrote {run.name}")
        session.commit()
        return session.entries


#: Columns of ``variants_<m>.parquet``, one row per (step, variant); the phalanx errors
#: (``max_abs_err_phalanx_<b>``, ``end_abs_err_phalanx_<b>``) follow per phalanx.
VARIANT_SUMMARY = {
    "variant": ("", "QSM variant (core.model.variant_names.VARIANTS); paper = the paper's algorithm"),
    "steps": ("1", "QSM steps of the run (grid points - 1)"),
    "rows": ("1", "rows of the run, located contact events included"),
    "events": ("1", "contact events located inside a step (variants with event), written as rows"),
    "newton_iterations": ("1", "corrector Newton iterations of the run (0 without corrector)"),
    "max_abs_err_phalanx": ("rad", "largest |QSM - KSM| of any phalanx angle over the grid rows"),
    "fitted_order": ("1", "observed order: least-squares slope of log max_abs_err_phalanx against log "
                          f"step over this variant's steps, errors above {ERROR_FLOOR_RAD:g} rad only; "
                          "NaN when fewer than two remain"),
}


def error_study(cfg: LinkageStudyConfig, out, *, mechanism=None, steps=None, overwrite=False,
                progress=None, variants=None, variant_runs=True):
    """The QSM at each step against the exact KSM (Fig. 6 for any linkage): one run per step
    (and per variant) and a summary ``error_<m>.parquet`` of the paper's QSM (max |QSM - KSM|
    of every joint and phalanx angle); with ``variants``, also ``variants_<m>.parquet`` (one
    row per step and variant: errors, events, iterations and fitted order, its measured
    wall times in the provenance and the manifest). ``variant_runs`` False writes the runs
    of the paper's QSM only. Returns (manifest entries, error columns, variant columns or None)."""
    from core.output import OutputSession

    m = mechanism or next(iter(cfg.mechanisms))
    select_mechanisms(cfg, [m])
    steps = list(steps or cfg.qsm_steps)
    names = canonical_variants(variants or [PAPER_VARIANT])
    written = [v for v in names if variant_runs or v == PAPER_VARIANT]
    stems = planned_runs(cfg, [m], "qsm", steps, True, written)
    files = [f"{s}.{ext}" for s in stems for ext in ("parquet", "mcap")]
    files += [f"error_{m}.parquet"] * (PAPER_VARIANT in names) + [f"variants_{m}.parquet"] * bool(variants)
    machine = machine_info()
    study = {"study": "error-study", "mechanism": m, "linkage": True, "config_path": str(cfg.path),
             "config_sha256": cfg.sha256, "tool_version": tool_version(), "machine": machine,
             "variants": names}
    paper, records = [], []
    config_yaml = resolved_yaml(cfg)
    with OutputSession(Path(out), overwrite, study) as session:
        session.claim(files)
        for s in steps:
            for run in run_qsm_variants(cfg, m, s, names):
                if progress:
                    progress(f"computed {run.name}")
                if run.variant in written:
                    write_run(session, cfg, run, "error-study", machine, config_yaml)
                if run.variant == PAPER_VARIANT:
                    paper.append(run)
                records.append(_variant_record(cfg, m, run))
        cols = _write_error_summary(session, cfg, m, paper, machine, config_yaml) if paper else None
        vcols = (_write_variant_summary(session, cfg, m, records, machine, config_yaml)
                 if variants else None)
        session.commit()
        return session.entries, cols, vcols


def _error_columns(cfg, runs) -> dict:
    summary = {"step": [], "points": [], "compute_s": []}
    for run in runs:
        summary["step"].append(run.step)
        summary["points"].append(len(run))
        summary["compute_s"].append(run.timings["compute_s"])
        for name, (values, unit, desc) in run.columns.items():
            if name.startswith("err_"):
                summary.setdefault(f"max_abs_{name}", []).append(float(np.nanmax(np.abs(values))))
    unit = command_unit(cfg)
    cols = {"step": (np.array(summary.pop("step")), unit, "QSM increment of the command"),
            "points": (np.array(summary.pop("points"), np.int64), "1", "QSM points"),
            "compute_s": (np.array(summary.pop("compute_s")), "s", "measured wall time of the QSM run (provenance)")}
    for name, values in summary.items():
        cols[name] = (np.array(values), "rad", f"largest |QSM - KSM| of {name[len('max_abs_err_'):]} over the run")
    return cols


def _write_error_summary(session, cfg, m, runs, machine, config_yaml: str) -> dict:
    """Stage ``error_<m>.parquet`` (one row per step of the paper's QSM); returns its columns."""
    from core.linkage_datasets import write_linkage_parquet

    cols = _error_columns(cfg, runs)
    name = f"error_{m}.parquet"
    write_linkage_parquet(session.stage(name), cols, config_yaml=config_yaml,
                          provenance=_provenance(cfg, "error-study", {"machine": machine}))
    session.add(name, {"format": "parquet", "study": "error-study", "kind": "error", "mechanism": m,
                       "rows": len(runs), "config_sha256": cfg.sha256, "linkage": True})
    return cols


def _variant_record(cfg, m, run: LinkageRun) -> dict:
    """One (step, variant) of the variant error study: errors over the grid rows."""
    grid = ~run.columns["is_event"][0]
    phalanges = cfg.mechanisms[m].names.phalanges
    err = {b: np.abs(run.columns[f"err_phalanx_{b}"][0][grid]) for b in phalanges}
    record = {"variant": run.variant, "step": run.step, "steps": int(grid.sum() - 1), "rows": len(run),
              "events": int((~grid).sum()), "newton_iterations": int(run.columns["newton_iterations"][0].sum()),
              "max_abs_err_phalanx": float(max(e.max() for e in err.values())),
              "compute_s": run.timings["compute_s"]}
    for b, e in err.items():
        record[f"max_abs_err_phalanx_{b}"] = float(e.max())
        record[f"end_abs_err_phalanx_{b}"] = float(e[-1])
    return record


def variant_orders(records) -> dict:
    """variant -> the observed order of its largest phalanx error over the steps (None if
    not measurable: fewer than two steps with errors above ``ERROR_FLOOR_RAD``)."""
    from core.variant_study import fit_order  # imports kernels: only once the mode is fixed

    out = {}
    for name in dict.fromkeys(r["variant"] for r in records):
        mine = [r for r in records if r["variant"] == name]
        out[name] = fit_order([r["step"] for r in mine], [r["max_abs_err_phalanx"] for r in mine],
                              ERROR_FLOOR_RAD)
    return out


def variant_columns(cfg, m, records) -> dict:
    """The columns of ``variants_<m>.parquet`` (``VARIANT_SUMMARY``, then per phalanx) from the
    records of ``_variant_record``; wall times stay out (they go to the provenance)."""
    orders = variant_orders(records)
    unit = command_unit(cfg)
    cols = {"variant": (np.array([r["variant"] for r in records]), *VARIANT_SUMMARY["variant"]),
            "step": (np.array([r["step"] for r in records]), unit, "QSM increment of the command")}
    for key in ("steps", "rows", "events", "newton_iterations"):
        cols[key] = (np.array([r[key] for r in records], np.int64), *VARIANT_SUMMARY[key])
    cols["max_abs_err_phalanx"] = (np.array([r["max_abs_err_phalanx"] for r in records]),
                                   *VARIANT_SUMMARY["max_abs_err_phalanx"])
    for b in cfg.mechanisms[m].names.phalanges:
        for kind, what in (("max", "largest"), ("end", "last grid row's")):
            key = f"{kind}_abs_err_phalanx_{b}"
            cols[key] = (np.array([r[key] for r in records]), "rad", f"{what} |QSM - KSM| of phalanx {b}")
    cols["fitted_order"] = (np.array([math.nan if orders[r["variant"]] is None else orders[r["variant"]]
                                      for r in records]), *VARIANT_SUMMARY["fitted_order"])
    return cols


def _write_variant_summary(session, cfg, m, records, machine, config_yaml: str) -> dict:
    """Stage ``variants_<m>.parquet``; its wall times go to the provenance and the manifest."""
    from core.linkage_datasets import write_linkage_parquet

    cols = variant_columns(cfg, m, records)
    paper = {r["step"]: r["compute_s"] / max(1, r["steps"]) for r in records if r["variant"] == PAPER_VARIANT}
    timings = [{"variant": r["variant"], "step": r["step"], "wall_time_s": r["compute_s"],
                "time_per_step_s": r["compute_s"] / max(1, r["steps"]),
                "cost_ratio_to_paper": (r["compute_s"] / max(1, r["steps"]) / paper[r["step"]]
                                        if paper.get(r["step"]) else None)} for r in records]
    name = f"variants_{m}.parquet"
    write_linkage_parquet(session.stage(name), cols, config_yaml=config_yaml,
                          provenance=_provenance(cfg, "error-study", {"machine": machine,
                                                                      "variant_timings": timings}))
    session.add(name, {"format": "parquet", "study": "error-study", "kind": "variants", "mechanism": m,
                       "rows": len(records), "config_sha256": cfg.sha256, "linkage": True,
                       "timings": timings})
    return cols


# --- check -------------------------------------------------------------------
def check_lines(cfg: LinkageStudyConfig, mechanisms=None) -> list[str]:
    """What ``finger check`` prints for a linkage config (a trial KSM sweep per mechanism)."""
    lines = []
    for m in select_mechanisms(cfg, mechanisms):
        cl = cfg.mechanisms[m]
        n = cl.names
        lines.append(f"mechanism {m}: {cl.description}".rstrip(": "))
        lines.append(f"  linkage             {len(n.bodies) - 1} moving bodies, {len(n.joints)} joints "
                     f"({len(n.cut_joints)} closing loops: {', '.join(n.cut_joints) or 'none'}), "
                     f"{len(n.coordinates)} degrees of freedom")
        lines.append(f"  coordinates psi     {', '.join(n.coordinates)} "
                     f"(rest {', '.join(f'{v:.4f}' for v in cl.psi_rest)} rad)")
        closed = ", ".join(f"{j} {cl.q_closed[k]:.4f}" for k, j in enumerate(n.tree_joints)
                           if j not in n.coordinates)
        lines.append(f"  rest pose           loops closed at {closed or '-'} rad; the stated rest "
                     f"angles leave a gap of {cl.rest_gap * 1e3:.4g} mm")
        run = run_ksm(cfg, m)
        for k, line in enumerate(diagnostics_summary(cfg, run.diagnostics)):
            lines.append(f"  {'sweep' if k == 0 else '':<19} {line}")
    return lines
