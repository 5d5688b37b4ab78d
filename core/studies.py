"""Studies: the runs a researcher asks for, computed, timed and written to disk.

* ``run_sweep``: the rho0 sweep of a config for some mechanisms, with the KSM
  (exact contact events by default, or the paper's end-of-step switching) or
  the paper's QSM at given steps; every QSM run carries the exact KSM at each
  of its points as reference.
* ``run_error_study``: the paper's Fig. 6 study, one QSM run per step (and
  per QSM variant asked for), each with the exact KSM at every QSM point, the
  discrepancies of th_p, th_q and rho, the iteration counts and the measured
  wall time of every run; with variants, also the variant error study of
  ``core.variant_study`` (one record per variant and step, fitted orders).
* ``sweep_study`` / ``error_study``: the same, written as Parquet + MCAP with a
  manifest (``core.output``), refusing to overwrite before any work is done.
* ``check_config``: the diagnostics of ``finger check`` (geometry, and the
  design diagnostics of ``core.diagnostics`` per mechanism).

Every KSM run carries its design diagnostics (``core.diagnostics.diagnose``):
in its Parquet schema metadata (``finger.diagnostics``), its MCAP metadata
and its manifest entries (``diagnostics``).

Model failures become one-line errors naming the config file and the
mechanism: a sweep leaving the four-bar workspace is invalid input
(``ConfigError`` on ``sweep.rho0_stop``), Newton failing is a ``StudyFailed``
(a ``ModelError``). Wall-clock times are measured with ``time.perf_counter``
after a warm-up call (so numba's compilation is not counted) and go only into
provenance and the manifest, never into data columns. Units: SI, radians.
"""
from __future__ import annotations

import datetime as _dt
import math
import os
import platform
import sys
import time
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Callable

import numpy as np
import yaml

from core.config import MAX_POINTS, ConfigError, StudyConfig, step_problem
from core.model.errors import ModelError, WorkspaceExit

#: Models a sweep can run (the CLI's ``--model`` choices).
MODELS = {
    "ksm": "kinemastatic model: exact equilibrium at every rho0 (Sect. 3.3.2)",
    "qsm": "quasi-static model: explicit steps along T, end-of-step contact test (Sect. 3.3.3)",
}
#: KSM contact switching modes (the CLI's ``--switching`` choices) -> ``exact`` flag.
SWITCHING = {"exact": True, "paper": False}
#: The paper's printed four-bar workspace [rad] (Sect. 3.2.1; reading R7, docs/reading.md).
PAPER_WORKSPACE = (0.9818, 1.8177)
#: Mechanism run by ``finger error-study`` when none is named (Fig. 6).
DEFAULT_ERROR_MECHANISM = "a"
#: The paper's QSM (Sect. 3.3.3): the default variant everywhere.
PAPER_VARIANT = "paper"
#: Timed runs per (variant, step) in the variant error study, the median kept: enough
#: that every variant steps about VARIANT_TIMED_STEPS times in all (a 100-step run lasts
#: ~0.1 ms, where one measurement is noise), at least VARIANT_TIMING_REPEATS.
VARIANT_TIMING_REPEATS = 3
VARIANT_TIMED_STEPS = 20_000


def variant_timing_repeats(steps: int) -> int:
    """Timed runs of a variant over ``steps`` QSM steps (the median of them is kept)."""
    return max(VARIANT_TIMING_REPEATS, math.ceil(VARIANT_TIMED_STEPS / max(1, steps)))

Progress = Callable[[str], None]  # called with a short label after each unit of work
#: What a compiled kernel raises for a singular design (every joint stiffness zero):
#: a numerical failure, reported as a StudyFailed naming the mechanism.
KERNEL_ARITHMETIC = (ZeroDivisionError, FloatingPointError, OverflowError)


class StudyInputError(ValueError):
    """A study request that cannot be run as given (a step, a mechanism name): exit 2."""


class StudyFailed(ModelError):
    """A run whose model failed numerically (Newton), named by config file and mechanism."""

    def __init__(self, file: str, mechanism: str, model: str, cause: ModelError):
        self.file, self.mechanism, self.model, self.cause = file, mechanism, model, cause
        super().__init__(f"{file}: mechanism {mechanism} ({model}): {cause}")


# --- paths and versions ------------------------------------------------------
def tool_version() -> str:
    from core import __version__
    return __version__


def default_config_path() -> Path:
    """The paper's config, ``configs/paper.yaml``.

    Looked up in the source tree next to the package (editable install, repo
    checkout), then as installed data (``<prefix>/share/finger/configs``).
    """
    here = Path(__file__).resolve().parent
    candidates = [here.parent / "configs" / "paper.yaml", here / "configs" / "paper.yaml",
                  Path(sys.prefix) / "share" / "finger" / "configs" / "paper.yaml"]
    for path in candidates:
        if path.is_file():
            return path
    raise StudyInputError("the paper's config (configs/paper.yaml) is not installed; "
                          "give a CONFIG file")


def machine_info() -> dict:
    """Where the timings were measured: CPU model, core count, Python and library versions."""
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            names = [line.split(":", 1)[1].strip() for line in f if line.startswith("model name")]
        cpu = names[0] if names else cpu
    except OSError:
        pass
    return {"cpu": cpu, "cores": os.cpu_count(), "platform": platform.platform(),
            "python": platform.python_version(), "numpy": np.__version__,
            "numba": _version_of("numba")}


def _version_of(package: str) -> str:
    """An installed package's version, without importing it (numba takes 0.3 s to import)."""
    module = sys.modules.get(package)
    if module is not None:
        return module.__version__
    from importlib.metadata import version
    return version(package)


def qsm_run_name(mechanism: str, step: float, variant: str = PAPER_VARIANT) -> str:
    """File stem of a QSM run: qsm_a_20um (the paper's QSM), qsm_a_0.2mm_event+corrector."""
    stem = f"qsm_{mechanism}_{step_label(step)}"
    return stem if variant == PAPER_VARIANT else f"{stem}_{variant}"


def canonical_variants(variants) -> list[str]:
    """QSM variant names as registry keys (``core.model.api_variants.VARIANTS``), in the
    order given, each once. StudyInputError for an unknown name."""
    from core.model.variant_names import canonical_variant

    names = []
    for v in variants:
        try:
            key = canonical_variant(v)
        except ValueError as exc:
            raise StudyInputError(str(exc)) from None
        if key not in names:
            names.append(key)
    if not names:
        raise StudyInputError("no QSM variant given")
    return names


def step_label(step: float) -> str:
    """A QSM step [m] as used in file names: 2e-4 -> '0.2mm', 2e-5 -> '20um', 2e-7 -> '0.2um'."""
    for unit, scale, lower in (("mm", 1e-3, 1e-4), ("um", 1e-6, 1e-7), ("nm", 1e-9, 0.0)):
        if step >= lower:
            return f"{float(f'{step / scale:.12g}'):g}{unit}"
    return f"{step:g}m"


# --- results -----------------------------------------------------------------
@dataclass
class RunResult:
    """One run along rho0 and how long it took.

    ``sweep`` is the model's ``core.model.api.Sweep``; for a QSM run
    ``reference`` is the exact KSM at the same rho0 points (one row per row of
    the run: the grid, and the contact events a variant with "event" locates).
    ``wall_time`` and ``reference_wall_time`` [s] are measured, warm.
    """

    kind: str  # "ksm" or "qsm"
    mechanism: str
    model: str  # "ksm-exact", "ksm-paper" or "qsm-<variant>" (qsm-paper: the paper's QSM)
    step: float | None  # QSM increment of rho0 [m]; None for the KSM
    sweep: object
    wall_time: float
    reference: object | None = None
    reference_wall_time: float | None = None
    variant: str = PAPER_VARIANT  # QSM variant (core.model.api_variants.VARIANTS)

    @property
    def name(self) -> str:
        """File stem of the run: ksm_a, ksm_a_paper, qsm_a_20um, qsm_a_20um_event+corrector."""
        if self.kind == "qsm":
            return qsm_run_name(self.mechanism, self.step, self.variant)
        return f"ksm_{self.mechanism}" + ("" if self.model == "ksm-exact" else "_paper")

    @property
    def rows(self) -> int:
        return len(self.sweep)

    @property
    def iterations(self) -> int:
        """QSM: explicit steps (grid points - 1). KSM: Newton iterations of the whole sweep."""
        if self.kind == "qsm":
            return int(np.count_nonzero(self.sweep["is_event"] == 0)) - 1
        return int(self.sweep["newton_iterations"].sum())

    @cached_property
    def diagnostics(self):
        """Design diagnostics of a KSM run (``core.diagnostics.Diagnostics``); None for the QSM."""
        if self.kind != "ksm":
            return None
        from core.diagnostics import diagnose
        return diagnose(self.sweep, self.sweep.design)

    @property
    def reference_iterations(self) -> int | None:
        """Newton iterations of the KSM reference, if any."""
        if self.reference is None:
            return None
        return int(self.reference["newton_iterations"].sum())

    @cached_property
    def columns(self) -> dict[str, np.ndarray]:
        """The run's table (``core.datasets.run_columns``)."""
        from core.datasets import run_columns
        return run_columns(self.sweep, self.reference)

    def discrepancy(self) -> dict[str, np.ndarray]:
        """QSM - KSM at every point: theta_p [rad], theta_q [rad], rho [m]."""
        if self.reference is None:
            raise ValueError(f"run {self.name} has no KSM reference")
        return {k: self.sweep[k] - self.reference[k] for k in ("theta_p", "theta_q", "rho")}

    def timings(self) -> dict:
        """Measured wall times [s] and iteration counts, for provenance and the manifest."""
        out = {"wall_s": self.wall_time, "iterations": self.iterations}
        if self.kind == "qsm" and self.variant != PAPER_VARIANT:
            out["newton_iterations"] = int(self.sweep["newton_iterations"].sum())
        if self.reference is not None:
            out.update(reference_wall_s=self.reference_wall_time,
                       reference_iterations=self.reference_iterations)
        return out


@dataclass
class ErrorStudy:
    """The QSM runs of an error study (one per step and variant), each with its KSM
    reference, and, when variants were asked for, the records of the variant error
    study (``core.variant_study.run_variant_error_study``)."""

    mechanism: str
    runs: list[RunResult]
    warmup_time: float = 0.0
    variants: list[str] = field(default_factory=lambda: [PAPER_VARIANT])
    variant_records: list[dict] | None = None
    variant_wall_time: float = 0.0  # [s] the whole variant error study, measured
    variant_repeats: dict = field(default_factory=dict)  # step [m] -> timed runs per variant

    @property
    def steps(self) -> list[float]:
        """The steps [m], in order, each once."""
        return list(dict.fromkeys(r.step for r in self.runs))

    @property
    def paper_runs(self) -> list[RunResult]:
        """The runs of the paper's QSM (the rows of ``error_<m>.parquet``)."""
        return [r for r in self.runs if r.variant == PAPER_VARIANT]

    def summary_columns(self) -> dict[str, np.ndarray]:
        """One row per step of the paper's QSM (``core.datasets.ERROR_COLUMNS``):
        counts and error measures."""
        rows = []
        for run in self.paper_runs:
            err = {k: np.abs(v) for k, v in run.discrepancy().items()}
            worst = int(np.argmax(err["theta_p"]))
            rows.append({
                "step": run.step, "points": run.rows, "qsm_iterations": run.iterations,
                "ksm_newton_iterations": run.reference_iterations,
                "max_abs_err_theta_p": err["theta_p"].max(),
                "final_abs_err_theta_p": err["theta_p"][-1],
                "max_abs_err_theta_q": err["theta_q"].max(),
                "final_abs_err_theta_q": err["theta_q"][-1],
                "max_abs_err_rho": err["rho"].max(), "final_abs_err_rho": err["rho"][-1],
                "rho0_at_max_err_theta_p": run.sweep["rho0"][worst],
            })
        return {k: np.array([r[k] for r in rows]) for k in rows[0]} if rows else {}

    def timings(self) -> list[dict]:
        """Per step of the paper's QSM: step [m], points, QSM and KSM iterations and wall times [s]."""
        return [{"step": r.step, "points": r.rows, **r.timings()} for r in self.paper_runs]

    def variant_columns(self) -> dict[str, np.ndarray]:
        """One row per (step, variant) (``core.datasets.VARIANT_COLUMNS``): the errors of
        the variant error study, without its wall times, and each variant's fitted order."""
        from core.datasets import VARIANT_COLUMNS
        from core.variant_study import fitted_orders

        records = self.variant_records or []
        orders = fitted_orders(records)
        cols = {}
        for name in VARIANT_COLUMNS:
            if name == "fitted_order_theta_p":
                values = [math.nan if orders[r["variant"]] is None else orders[r["variant"]]
                          for r in records]
            else:
                values = [r[name] for r in records]
            cols[name] = np.asarray(values)
        return cols

    def variant_timings(self) -> list[dict]:
        """Per (step, variant): the measured wall time of one run [s], per step [s] and its
        ratio to the paper's QSM at the same step (None without a paper run)."""
        records = self.variant_records or []
        paper = {r["step_m"]: r["time_per_step_s"] for r in records if r["variant"] == PAPER_VARIANT}
        return [{"variant": r["variant"], "step_m": r["step_m"], "wall_time_s": r["wall_time_s"],
                 "time_per_step_s": r["time_per_step_s"],
                 "repeats": self.variant_repeats.get(r["step_m"]),
                 "cost_ratio_to_paper": (r["time_per_step_s"] / paper[r["step_m"]]
                                         if paper.get(r["step_m"]) else None)}
                for r in records]


# --- validation --------------------------------------------------------------
def _raw(config: StudyConfig) -> dict:
    try:
        data = yaml.safe_load(config.text)
    except yaml.YAMLError:
        data = None
    return data if isinstance(data, dict) else {}


def _source(config: StudyConfig, mechanism: str, section: str, key: str) -> tuple[str, object]:
    """Dotted key and raw value of a finger quantity as the file states it:
    the mechanism's override if it has one, else the base finger's."""
    raw = _raw(config)
    over = ((raw.get("mechanisms") or {}).get(mechanism) or {}).get(section) or {}
    if isinstance(over, dict) and key in over:
        return f"mechanisms.{mechanism}.{section}.{key}", over[key]
    base = ((raw.get("finger") or {}).get(section) or {})
    return f"finger.{section}.{key}", base.get(key) if isinstance(base, dict) else None


def _sweep_key(config: StudyConfig, rho0: float) -> tuple[str, object]:
    """The sweep bound to blame for a failure at ``rho0`` [m], with its raw value."""
    sweep = _raw(config).get("sweep") or {}
    key = "rho0_start" if rho0 <= config.sweep.rho0_start else "rho0_stop"
    return f"sweep.{key}", sweep.get(key) if isinstance(sweep, dict) else None


def select_mechanisms(config: StudyConfig, names=None) -> list[str]:
    """The mechanisms named (all of the config's by default), checked to exist."""
    if not names:
        return list(config.mechanisms)
    for name in names:
        if name not in config.mechanisms:
            raise ConfigError(str(config.path), f"mechanisms.{name}",
                              f"no such mechanism; this config has: {', '.join(config.mechanisms)}")
    return list(dict.fromkeys(names))


def reach_problems(config: StudyConfig, mechanism: str) -> list[ConfigError]:
    """What the finger cannot reach, each a ConfigError naming the key (empty if none).

    * th_10 must lie inside the four-bar workspace (Eq. 12), where the finger starts;
    * p_c must lie on the first phalanx: l_p = |p_c| <= m = h + e (Eq. 16);
    * q_c: at the first contact (th_p = th_pc), the angle th_qc at which the
      second phalanx meets q_c (wrapped to (-pi, pi], as the contact rule uses
      it) must be within the range of th_q = th_2 + phi - pi over the
      workspace, or the second phalanx never meets q_c.
    """
    p = config.mechanisms[mechanism].design.as_vector()
    problems = []
    for check in (_rest_angle_problem, _first_contact_problem, _second_contact_problem):
        found = check(p)  # (section, key, message) or None
        if found:
            section, key, message = found
            dotted, value = _source(config, mechanism, section, key)
            problems.append(ConfigError(str(config.path), dotted,
                                        f"mechanism {mechanism}: {message}", value))
    return problems


def _rest_angle_problem(p):
    from core.model.design import I_TH10
    from core.model.qg2011 import four_bar_workspace

    lo, hi = four_bar_workspace(p)
    if not lo < p[I_TH10] < hi:
        return ("rest_angles", "th_10", f"th_10 = {p[I_TH10]:.4f} rad is outside the four-bar "
                                        f"workspace [{lo:.4f}, {hi:.4f}] rad")
    return None


def _first_contact_problem(p):
    from core.model.design import I_LP, I_M

    if p[I_LP] > p[I_M]:
        return ("object", "p_c", f"the first phalanx cannot reach p_c: |p_c| = "
                                 f"{p[I_LP] * 1e3:.4g} mm exceeds its length m = h + e = "
                                 f"{p[I_M] * 1e3:.4g} mm")
    return None


def _second_contact_problem(p):
    from core.model.design import I_PHI, I_THPC
    from core.model.qg2011 import four_bar, four_bar_workspace, second_contact_angle, wrap_angle

    lo, hi = four_bar_workspace(p)
    th_1 = np.linspace(lo, hi, 2001)[1:-1]
    th_q = np.array([four_bar(t, p)[0] for t in th_1]) + p[I_PHI] - math.pi
    th_q = th_q[np.isfinite(th_q)]
    if th_q.size == 0:
        return None  # the four-bar closes nowhere: _rest_angle_problem reports it
    q_lo, q_hi = float(th_q.min()), float(th_q.max())
    th_qc = wrap_angle(second_contact_angle(p[I_THPC], p))
    if not q_lo <= th_qc <= q_hi:
        return ("object", "q_c", f"the second phalanx cannot reach q_c: it needs th_q = "
                                 f"{th_qc:.4f} rad at the first contact, the four-bar allows "
                                 f"[{q_lo:.4f}, {q_hi:.4f}] rad")
    return None


def validate(config: StudyConfig, mechanisms) -> None:
    """Raise the first reach problem of any of ``mechanisms`` (ConfigError, exit 2)."""
    for name in mechanisms:
        problems = reach_problems(config, name)
        if problems:
            raise problems[0]


def qsm_points(config: StudyConfig, step: float) -> np.ndarray:
    """The QSM grid [m] of a step over the config's sweep; StudyInputError if unusable
    (from 2 to ``MAX_POINTS`` points)."""
    from core.model.grid import qsm_grid

    if not (step > 0 and math.isfinite(step)):
        raise StudyInputError(f"QSM step {step!r} m: must be a positive length")
    problem = step_problem(step, config.sweep)
    if problem:
        raise StudyInputError(f"QSM step {step_label(step)} {problem} of {config.path}")
    return qsm_grid(config.sweep.rho0_start, config.sweep.rho0_stop, step)


# --- running -----------------------------------------------------------------
def _timed(fn, *args, **kwargs):
    t0 = time.perf_counter()
    out = fn(*args, **kwargs)
    return out, time.perf_counter() - t0


def _model_call(config: StudyConfig, mechanism: str, model: str, fn, *args, **kwargs):
    """Call the model, turning its failures into errors naming file and mechanism."""
    try:
        return _timed(fn, *args, **kwargs)
    except WorkspaceExit as exc:
        key, value = _sweep_key(config, exc.rho0)
        raise ConfigError(str(config.path), key, f"mechanism {mechanism} ({model}): {exc}",
                          value) from exc
    except ModelError as exc:  # EquilibriumNotFound and any other numerical failure
        raise StudyFailed(str(config.path), mechanism, model, exc) from exc
    except KERNEL_ARITHMETIC as exc:
        cause = ModelError(f"numerical failure in the model ({exc}); the design is singular "
                           "or out of the model's range")
        raise StudyFailed(str(config.path), mechanism, model, cause) from exc


def warm_up(p: np.ndarray, variants=(), qsm: bool = True) -> float:
    """Compile (or load from numba's cache) every kernel a study uses, the QSM's only
    if ``qsm`` (a KSM sweep needs none of them), the kernels of the QSM ``variants``
    too; returns the time [s]."""
    from core.model.api import ksm_sweep, qsm_sweep
    from core.model.api_variants import qsm_variant_sweep
    from core.model.points import stiffness_terms_rows

    t0 = time.perf_counter()
    grid = np.array([0.015, 0.0151, 0.0152])
    try:
        ksm = ksm_sweep(p, grid, exact=True)
        ksm_sweep(p, grid, exact=False)
        stiffness_terms_rows(ksm.rows, p)
        if qsm:
            qsm_sweep(p, grid)
        for variant in variants:
            if variant != PAPER_VARIANT:
                qsm_variant_sweep(p, grid, variant)
    except (ModelError, *KERNEL_ARITHMETIC):
        pass  # a design that fails here fails again, and is reported, in the timed run
    return time.perf_counter() - t0


def compile_in_children(variants, groups=None, wait_for=None) -> None:
    """Compile the kernels of a study that numba's cache lacks (the QSM ``variants``'
    too) in child processes, two at once, and wait for those of the groups
    ``wait_for`` (``core.warmup.compile_groups``; ``groups``: default all, ``wait_for``:
    default ``groups``). This process then only loads them: numba keeps the LLVM
    modules of what a process compiles for as long as it runs, and a child gives them
    back when it exits. No child starts when all are cached."""
    from core import kernels
    from core.warmup import GROUPS, compile_groups

    if kernels.mode() != "compiled":
        return  # the kernels run uncompiled: nothing to compile
    compile_groups(list(variants), GROUPS if groups is None else tuple(groups), wait_for)


def run_ksm(config: StudyConfig, mechanism: str, *, exact: bool = True) -> RunResult:
    """The KSM along the config's rho0 grid for one mechanism."""
    from core.model.api import ksm_sweep

    p = config.mechanisms[mechanism].design.as_vector()
    model = "ksm-exact" if exact else "ksm-paper"
    sweep, wall = _model_call(config, mechanism, model, ksm_sweep, p,
                              config.sweep.rho0_grid(), exact=exact)
    return RunResult("ksm", mechanism, model, None, sweep, wall)


def run_qsm(config: StudyConfig, mechanism: str, step: float,
            variant: str = PAPER_VARIANT) -> RunResult:
    """The QSM ``variant`` (default: the paper's) at ``step`` [m] over the config's
    sweep, with the exact KSM at every QSM point (one warm-started sweep) as reference."""
    return run_qsm_variants(config, mechanism, step, [variant])[0]


def run_qsm_variants(config: StudyConfig, mechanism: str, step: float,
                     variants=(PAPER_VARIANT,)) -> list[RunResult]:
    """One QSM run per variant at ``step`` [m] over the config's sweep, each with the
    exact KSM at every one of its points as reference.

    The KSM along the grid runs once and is shared. "paper" runs the paper's
    algorithm (``core.model.api.qsm_sweep``); any other variant
    ``core.model.api_variants.qsm_variant_sweep``. Each run is timed on its own.
    """
    from core.datasets import lazy_sweep
    from core.model.api import ksm_rows, qsm_rows
    from core.model.api_variants import qsm_variant_sweep

    p = config.mechanisms[mechanism].design.as_vector()
    grid = qsm_points(config, step)
    ref, ref_wall = _model_call(config, mechanism, "ksm-exact reference", ksm_rows, p, grid,
                                exact=True)
    ref = lazy_sweep("ksm", p, _grid_rows(ref))
    runs = []
    for variant in variants:
        model = f"qsm-{variant}"
        if variant == PAPER_VARIANT:
            rows, wall = _model_call(config, mechanism, model, qsm_rows, p, grid)
            sweep = lazy_sweep("qsm", p, rows)
        else:
            sweep, wall = _model_call(config, mechanism, model, qsm_variant_sweep, p, grid, variant)
        reference = _reference_at_rows(config, mechanism, p, sweep, ref)
        runs.append(RunResult("qsm", mechanism, model, step, sweep, wall, reference, ref_wall,
                              variant=variant))
    return runs


def _grid_rows(rows: np.ndarray) -> np.ndarray:
    """Sweep rows (``ksm.C_*``) without the rows of located contact events."""
    from core.model import ksm
    return rows[rows[:, ksm.C_EVENT] == 0.0]


def _reference_at_rows(config: StudyConfig, mechanism: str, p: np.ndarray, sweep, grid_ref):
    """The exact KSM at every row of a QSM run: ``grid_ref`` (the KSM on the grid, grid
    rows only) at the grid rows, and at each event row (a variant with "event" writes
    the rho0 where it switched a contact) the exact KSM at that rho0, from the grid's
    first point. The grid rows are ``grid_ref``'s own, so they equal a paper run's.
    Its derived columns are computed on use, row by row (``core.datasets.lazy_sweep``)."""
    from core.datasets import lazy_sweep
    from core.model import ksm
    from core.model.api import ksm_rows

    events = sweep.rows[:, ksm.C_EVENT] == 1.0
    if not events.any():
        return grid_ref
    at = np.concatenate([grid_ref.rows[:1, ksm.C_RHO0], sweep.rows[events, ksm.C_RHO0]])
    extra, _ = _model_call(config, mechanism, "ksm-exact reference", ksm_rows, p, at, exact=True)
    extra = _grid_rows(extra)
    if len(extra) != at.size or not np.array_equal(extra[:, ksm.C_RHO0], at):
        raise StudyFailed(str(config.path), mechanism, "ksm-exact reference",
                          ModelError("the KSM reference missed a QSM event row"))
    rows = np.empty((len(sweep), grid_ref.rows.shape[1]))
    rows[~events], rows[events] = grid_ref.rows, extra[1:]
    return lazy_sweep("ksm", p, rows)


def run_sweep(config: StudyConfig, mechanisms=None, model: str = "ksm", steps=None,
              exact: bool = True, progress: Progress | None = None,
              variant: str | None = None) -> list[RunResult]:
    """The config's sweep for each mechanism (all by default).

    ``model`` "ksm" (``exact`` contact events, or the paper's end-of-step
    switching) or "qsm" at each of ``steps`` [m] (default: the config's
    ``qsm.steps``) with the QSM ``variant`` (default: the config's
    ``qsm.variant``, itself "paper" by default). Raises ConfigError /
    StudyInputError (invalid input) or StudyFailed (numerical failure).
    """
    return list(iter_sweep(config, mechanisms, model, steps, exact, progress, variant))


def iter_sweep(config: StudyConfig, mechanisms=None, model: str = "ksm", steps=None,
               exact: bool = True, progress: Progress | None = None, variant: str | None = None):
    """``run_sweep``'s runs one at a time (the input is checked before the first), so
    that a caller can write each and let it go: only one run is held at a time, not
    all of them (the paper's config has four 10^5-point QSM runs)."""
    names, steps = _plan_sweep(config, mechanisms, model, steps)
    variant = sweep_variant(config, model, variant)
    return _runs_of_sweep(config, names, model, steps, exact, progress, variant)


def _runs_of_sweep(config, names, model, steps, exact, progress, variant):
    for name in names:
        warm_up(config.mechanisms[name].design.as_vector(), [variant] if variant else [], qsm=model == "qsm")
        for step in ([None] if model == "ksm" else steps):
            run = run_ksm(config, name, exact=exact) if model == "ksm" else run_qsm(config, name, step, variant)
            _tick(progress, run.name)
            yield run
            del run  # before the next run is computed: this frame would hold it meanwhile


def sweep_variant(config: StudyConfig, model: str, variant: str | None) -> str | None:
    """The QSM variant of a sweep: ``variant``, else the config's ``qsm.variant``;
    None for the KSM (StudyInputError if one is given for it)."""
    if model != "qsm":
        if variant is not None:
            raise StudyInputError("a QSM variant applies to the QSM only (--model qsm)")
        return None
    return canonical_variants([variant if variant is not None else config.qsm_variant])[0]


def choose_kernels(config: StudyConfig, mechanisms=None, model: str = "ksm", steps=None,
                   variants: int = 1) -> str:
    """Fix the kernel mode (``core.kernels.choose``) for a run from its size
    (``run_work``), before any kernel is imported. Returns the mode."""
    from core import kernels

    return kernels.choose(run_work(config, mechanisms, model, steps, variants))


def run_work(config: StudyConfig, mechanisms=None, model: str = "ksm", steps=None,
             variants: int = 1) -> int:
    """The size of a run of ``model`` on ``mechanisms`` in ``core.kernels`` work units:
    the KSM's points, or each QSM step's points,
    each with its exact KSM reference, for each of ``variants``."""
    from core.model.grid import qsm_steps

    names = select_mechanisms(config, mechanisms)
    sw = config.sweep
    if model == "qsm":
        points = sum(abs(qsm_steps(sw.rho0_start, sw.rho0_stop, s)) + 1
                     for s in (steps or config.qsm_steps) if s > 0 and math.isfinite(s))
        work = 2 * points * variants
    else:
        work = sw.points
    return work * len(names)


def _plan_sweep(config, mechanisms, model, steps, check_reach=True):
    """Mechanism names and QSM steps of a sweep, checked (reach only if ``check_reach``)."""
    if model not in MODELS:
        raise StudyInputError(f"unknown model {model!r}; choose one of {', '.join(MODELS)}")
    names = select_mechanisms(config, mechanisms)
    if check_reach:
        validate(config, names)
    steps = list(config.qsm_steps if not steps else steps) if model == "qsm" else []
    for step in steps:
        qsm_points(config, step)
    return names, steps


def run_error_study(config: StudyConfig, mechanism: str | None = None, steps=None,
                    progress: Progress | None = None, variants=None,
                    variant_runs: bool = True) -> ErrorStudy:
    """Fig. 6: for each step [m] (default: the config's), the QSM and the exact KSM
    at every QSM point, with discrepancies, iterations and wall times.

    ``variants`` (names of ``core.model.api_variants.VARIANTS``): None runs the
    paper's QSM only, as the paper does. Given, each variant runs at every step
    and the variant error study (``core.variant_study``: errors against the
    exact KSM, wall time of the compiled stepping loop, median of
    ``variant_timing_repeats`` runs) is recorded too. ``variant_runs`` False keeps
    only the paper's QSM runs (the variants then appear in the summary only).
    """

    name, steps = _plan_error_study(config, mechanism, steps)
    names = canonical_variants(variants if variants is not None else [PAPER_VARIANT])
    p = config.mechanisms[name].design.as_vector()
    warm = warm_up(p, names)
    runs = []
    for step in steps:
        for run in run_qsm_variants(config, name, step, _run_variants(names, variant_runs)):
            runs.append(run)
            _tick(progress, run.name)
    study = ErrorStudy(name, runs, warm, names)
    if variants is not None:
        _variant_study(config, name, steps, study)
        _tick(progress, f"variants_{name}")
    return study


def _variant_study(config: StudyConfig, name: str, steps, study: ErrorStudy) -> None:
    """The variant error study of ``core.variant_study``, one step at a time (each with
    its own number of timed repeats), into ``study``; records in the order steps x variants."""
    from core.variant_study import run_variant_error_study

    p = config.mechanisms[name].design.as_vector()
    t0 = time.perf_counter()
    study.variant_records = []
    for step in steps:
        repeats = variant_timing_repeats(len(qsm_points(config, step)) - 1)
        records, _ = _model_call(config, name, "qsm variants", run_variant_error_study, p,
                                 config.sweep.rho0_start, config.sweep.rho0_stop, [step],
                                 study.variants, repeats=repeats)
        study.variant_records += records
        study.variant_repeats[step] = repeats
    study.variant_wall_time = time.perf_counter() - t0


def _plan_error_study(config, mechanism, steps, check_reach=True):
    """The mechanism name and QSM steps of an error study, checked."""
    if mechanism is None:
        mechanism = _default_error_mechanism(config)
    name = select_mechanisms(config, [mechanism])[0]
    if check_reach:
        validate(config, [name])
    steps = list(config.qsm_steps if not steps else steps)
    for step in steps:
        qsm_points(config, step)
    return name, steps


def _default_error_mechanism(config: StudyConfig) -> str:
    return (DEFAULT_ERROR_MECHANISM if DEFAULT_ERROR_MECHANISM in config.mechanisms
            else next(iter(config.mechanisms)))


def _tick(progress: Progress | None, label: str) -> None:
    if progress is not None:
        progress(label)


# --- writing -----------------------------------------------------------------
@dataclass
class StudyOutput:
    """What a study wrote: the manifest path and its new entries, and the runs."""

    manifest: Path
    entries: list[dict]
    runs: list[RunResult] = field(default_factory=list)
    error_study: ErrorStudy | None = None


def run_files(names) -> list[str]:
    """The files of runs with these stems: a Parquet table and an MCAP recording each."""
    return [f"{stem}.{ext}" for stem in names for ext in ("parquet", "mcap")]


def _distinct_runs(runs: list[tuple[str, float | None]]) -> list[str]:
    """The stems of runs given as (stem, step [m]); StudyInputError, before any work,
    when two runs would write the same files (steps that differ by less than their
    file names show: 0.2 mm and 0.20000001 mm are both qsm_a_0.2mm)."""
    seen: dict[str, float | None] = {}
    for stem, step in runs:
        if stem in seen:
            steps = f"steps {seen[stem]!r} m and {step!r} m" if step is not None else "two runs"
            raise StudyInputError(f"{steps} would both be written as {stem}.parquet; "
                                  "give steps whose names differ (or each step once)")
        seen[stem] = step
    return list(seen)


def planned_sweep_files(config, mechanisms=None, model="ksm", steps=None, exact=True,
                        variant=None) -> list[str]:
    """The file names ``sweep_study`` will write (nothing is computed)."""
    names, steps = _plan_sweep(config, mechanisms, model, steps, check_reach=False)
    variant = sweep_variant(config, model, variant)
    if model == "ksm":
        stems = [f"ksm_{n}" + ("" if exact else "_paper") for n in names]
    else:
        stems = _distinct_runs([(qsm_run_name(n, s, variant), s) for n in names for s in steps])
    return run_files(stems)


def _run_variants(names: list[str], variant_runs: bool) -> list[str]:
    """The variants whose runs an error study keeps (and writes): all, or the paper's only."""
    return names if variant_runs else [v for v in names if v == PAPER_VARIANT]


def planned_error_files(config, mechanism=None, steps=None, variants=None,
                        variant_runs: bool = True) -> list[str]:
    """The file names ``error_study`` will write (nothing is computed): each run's
    Parquet + MCAP, ``error_<m>.parquet`` when the paper's QSM runs, and
    ``variants_<m>.parquet`` when ``variants`` are given."""
    name, steps = _plan_error_study(config, mechanism, steps, check_reach=False)
    names = canonical_variants(variants if variants is not None else [PAPER_VARIANT])
    files = run_files(_distinct_runs([(qsm_run_name(name, s, v), s) for s in steps
                                      for v in _run_variants(names, variant_runs)]))
    if PAPER_VARIANT in names:
        files.append(f"error_{name}.parquet")
    if variants is not None:
        files.append(f"variants_{name}.parquet")
    return files


def error_study_ticks(config, mechanism=None, steps=None, variants=None,
                      variant_runs: bool = True) -> int:
    """How many times ``error_study`` calls ``progress``: twice per run (computed,
    written), once more for the variant error study."""
    files = planned_error_files(config, mechanism, steps, variants, variant_runs)
    runs = sum(f.endswith(".mcap") for f in files)
    return 2 * runs + (variants is not None)


def _now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")


def _provenance(config: StudyConfig, study: str, extra: dict) -> dict:
    from core import kernels

    return {"tool": "finger", "version": tool_version(), "study": study,
            "config": {"path": str(config.path), "sha256": config.sha256},
            "kernels": kernels.mode(), "created_utc": _now(), **extra}


def _entry(config: StudyConfig, study: str, fmt: str, run: RunResult | None, **extra) -> dict:
    base = {"format": fmt, "study": study, "config_sha256": config.sha256,
            "config_path": str(config.path), "tool_version": tool_version()}
    if run is not None:
        base.update(kind=run.kind, mechanism=run.mechanism, model=run.model, step=run.step,
                    step_label=step_label(run.step) if run.step else None, rows=run.rows,
                    timings=run.timings())
        if run.kind == "qsm":
            base["variant"] = run.variant
        if run.diagnostics is not None:
            base["diagnostics"] = run.diagnostics.as_dict()
    return {**base, **extra}


def write_run(session, config: StudyConfig, run: RunResult, study: str,
              machine: dict | None = None) -> None:
    """Stage the Parquet table and MCAP recording of one run in ``session``."""
    from core.datasets import mcap_frames, run_column_chunks, write_mcap, write_parquet_chunks

    config_yaml = yaml.safe_dump(config.resolved, sort_keys=False)
    mech = config.mechanisms[run.mechanism]
    run_info = {"kind": run.kind, "mechanism": run.mechanism, "model": run.model,
                "step_m": run.step, "rows": run.rows}
    if run.kind == "qsm":
        run_info["variant"] = run.variant
    prov = _provenance(config, study, {"run": run_info, "timings": run.timings(),
                                       "machine": machine or machine_info()})
    diagnostics = run.diagnostics.as_dict() if run.diagnostics is not None else None
    t0 = time.perf_counter()
    name = f"{run.name}.parquet"
    write_parquet_chunks(session.stage(name), run_column_chunks(run.sweep, run.reference),
                         config_yaml=config_yaml, provenance=prov, diagnostics=diagnostics)
    session.add(name, _entry(config, study, "parquet", run, write_s=time.perf_counter() - t0))
    t0 = time.perf_counter()
    name = f"{run.name}.mcap"
    info = write_mcap(session.stage(name), mcap_frames(run.sweep, run.reference), mech.design.as_vector(),
                      config_yaml=config_yaml, config_text=config.text,
                      config_name=config.path.name, provenance=prov,
                      distal_length=mech.drawing.n, tool=f"finger {tool_version()}",
                      diagnostics=diagnostics)
    session.add(name, _entry(config, study, "mcap", run, frames=info["frames"],
                             stride=info["stride"], log_period_ns=info["log_period_ns"],
                             write_s=time.perf_counter() - t0))


def sweep_study(config: StudyConfig, out: str | os.PathLike, *, mechanisms=None,
                model: str = "ksm", steps=None, exact: bool = True, overwrite: bool = False,
                progress: Progress | None = None, variant: str | None = None,
                keep_runs: bool = True) -> StudyOutput:
    """``run_sweep``, then every run's Parquet + MCAP and the manifest in ``out``.

    Refuses (OutputExistsError) before computing if a file exists and not
    ``overwrite``; writes nothing if a run fails or is interrupted.
    ``progress`` is called twice per run: once computed, once written.
    ``variant``: the QSM variant (default: the config's ``qsm.variant``).
    ``keep_runs`` False: each run is written as soon as it is computed and not
    kept (the output's ``runs`` is then empty), which bounds the memory to one run.
    """
    from core.output import OutputSession

    kernel_mode = choose_kernels(config, mechanisms, model, steps)
    files = planned_sweep_files(config, mechanisms, model, steps, exact, variant)
    t0 = time.perf_counter()
    machine = machine_info()
    study = {"study": "sweep", "model": model, "switching": "exact" if exact else "paper",
             "kernels": kernel_mode,
             "config_path": str(config.path), "config_sha256": config.sha256,
             "tool_version": tool_version(), "created_utc": _now(), "machine": machine}
    if model == "qsm":
        study["variant"] = sweep_variant(config, model, variant)
    with OutputSession(Path(out), overwrite, study) as session:
        session.claim(files)
        if model == "qsm":
            compile_in_children([study["variant"]])
        else:
            compile_in_children([], groups=("ksm",))
        runs = []
        for run in iter_sweep(config, mechanisms, model, steps, exact, progress, variant):
            write_run(session, config, run, "sweep", machine)
            _tick(progress, f"wrote {run.name}")
            if keep_runs:
                runs.append(run)
            del run  # written: with keep_runs False, nothing holds it now
        study["timings"] = {"total_s": time.perf_counter() - t0}
        manifest = session.commit()
        return StudyOutput(manifest, session.entries, runs)


def error_study(config: StudyConfig, out: str | os.PathLike, *, mechanism: str | None = None,
                steps=None, overwrite: bool = False, progress: Progress | None = None,
                variants=None, variant_runs: bool = True) -> StudyOutput:
    """``run_error_study`` written to ``out``: each run (one per step and variant;
    Parquet + MCAP, with the KSM reference and the discrepancies),
    ``error_<mechanism>.parquet`` (one row per step of the paper's QSM) and, with
    ``variants``, ``variants_<mechanism>.parquet`` (one row per step and variant),
    with wall times in the manifest and provenance. ``variant_runs`` False writes
    the runs of the paper's QSM only. ``progress`` is called ``error_study_ticks``
    times."""
    from core.output import OutputSession

    kernel_mode = choose_kernels(
        config, [mechanism or _default_error_mechanism(config)], "qsm", steps,
        len(variants or [PAPER_VARIANT]) * (1 + VARIANT_TIMING_REPEATS * (variants is not None)))
    files = planned_error_files(config, mechanism, steps, variants, variant_runs)
    t0 = time.perf_counter()
    machine = machine_info()
    study = {"study": "error-study", "kernels": kernel_mode, "config_path": str(config.path),
             "config_sha256": config.sha256, "tool_version": tool_version(),
             "created_utc": _now(), "machine": machine}
    with OutputSession(Path(out), overwrite, study) as session:
        session.claim(files)
        compile_in_children(canonical_variants(variants if variants is not None else [PAPER_VARIANT]))
        result = run_error_study(config, mechanism, steps, progress, variants, variant_runs)
        for run in result.runs:
            write_run(session, config, run, "error-study", machine)
            _tick(progress, f"wrote {run.name}")
        if result.paper_runs:
            _write_error_summary(session, config, result, machine)
        if result.variant_records is not None:
            study["variants"] = result.variants
            _write_variant_summary(session, config, result, machine)
        study["timings"] = {"warmup_s": result.warmup_time,
                            "total_s": time.perf_counter() - t0}
        manifest = session.commit()
        return StudyOutput(manifest, session.entries, result.runs, result)


def _write_error_summary(session, config: StudyConfig, result: ErrorStudy, machine: dict) -> None:
    """Stage ``error_<m>.parquet``: one row per step of the paper's QSM (Fig. 6)."""
    from core.datasets import write_parquet

    name = f"error_{result.mechanism}.parquet"
    timings = {"warmup_s": result.warmup_time, "runs": result.timings()}
    prov = _provenance(config, "error-study", {"mechanism": result.mechanism,
                                               "timings": timings, "machine": machine})
    write_parquet(session.stage(name), result.summary_columns(),
                  config_yaml=yaml.safe_dump(config.resolved, sort_keys=False), provenance=prov)
    paper = result.paper_runs
    session.add(name, _entry(config, "error-study", "parquet", None, kind="error",
                             mechanism=result.mechanism, step=None,
                             steps=[r.step for r in paper], rows=len(paper), timings=timings))


def _write_variant_summary(session, config: StudyConfig, result: ErrorStudy, machine: dict) -> None:
    """Stage ``variants_<m>.parquet``: one row per (step, variant) of the variant error
    study; its measured wall times go to the provenance and the manifest only."""
    from core.datasets import write_parquet
    from core.variant_study import fitted_orders

    name = f"variants_{result.mechanism}.parquet"
    timings = {"warmup_s": result.warmup_time, "study_s": result.variant_wall_time,
               "runs": result.variant_timings()}
    orders = fitted_orders(result.variant_records)
    prov = _provenance(config, "error-study", {"mechanism": result.mechanism,
                                               "variants": result.variants,
                                               "timings": timings, "machine": machine})
    write_parquet(session.stage(name), result.variant_columns(),
                  config_yaml=yaml.safe_dump(config.resolved, sort_keys=False), provenance=prov)
    session.add(name, _entry(config, "error-study", "parquet", None, kind="variants",
                             mechanism=result.mechanism, step=None, steps=result.steps,
                             variants=result.variants, rows=len(result.variant_records),
                             fitted_orders=orders, timings=timings))


# --- check -------------------------------------------------------------------
@dataclass
class MechanismCheck:
    """Diagnostics of one mechanism (``finger check``). Angles [rad], lengths [m]."""

    name: str
    workspace: tuple[float, float]
    rest_closure: tuple[float, float, float]  # th_2..th_4 closing the four-bar at th_10
    rest_angles: tuple[float, float, float]  # th_20..th_40 as configured
    th_pc: float
    th_qc: float
    l_p: float
    l_q: float
    m: float
    sweep_th_1: tuple[float, float] | None  # th_1 range visited by the KSM sweep
    events_rho0: list[float]  # rho0 of each located contact event [m]
    problems: list[Exception]
    diagnostics: object = None  # core.diagnostics.Diagnostics of the exact KSM sweep

    @property
    def closure_residual(self) -> tuple[float, float, float]:
        """Configured rest angle minus the closing one [rad] (reading R8, docs/reading.md)."""
        return tuple(r - c for r, c in zip(self.rest_angles, self.rest_closure))

    @property
    def ok(self) -> bool:
        return not self.problems


def check_mechanism(config: StudyConfig, name: str) -> MechanismCheck:
    """Geometry diagnostics, a trial KSM sweep and the design diagnostics
    (``core.diagnostics.diagnose_design``, which never raises) of one mechanism;
    problems are collected (ConfigError for invalid input, StudyFailed for Newton),
    not raised."""
    from core.diagnostics import diagnose_design
    from core.model.design import I_LP, I_M, I_TH10, I_TH20, I_TH30, I_TH40, I_THPC
    from core.model.qg2011 import (
        four_bar, four_bar_workspace, second_contact_angle, second_contact_distance,
    )

    p = config.mechanisms[name].design.as_vector()
    lo, hi = four_bar_workspace(p)
    problems: list[Exception] = list(reach_problems(config, name))
    th_pc = float(p[I_THPC])
    visited, events, run = None, [], None
    if not problems:
        try:
            run = run_ksm(config, name, exact=True)
            visited = (float(run.sweep["theta_1"].min()), float(run.sweep["theta_1"].max()))
            events = [float(r) for r in run.sweep.events[:, 0]]
        except (ConfigError, StudyFailed) as exc:
            problems.append(exc)
    return MechanismCheck(
        name=name, workspace=(float(lo), float(hi)),
        rest_closure=tuple(float(v) for v in four_bar(p[I_TH10], p)),
        rest_angles=(float(p[I_TH20]), float(p[I_TH30]), float(p[I_TH40])),
        th_pc=th_pc, th_qc=float(second_contact_angle(th_pc, p)), l_p=float(p[I_LP]),
        l_q=float(second_contact_distance(th_pc, p)), m=float(p[I_M]),
        sweep_th_1=visited, events_rho0=events, problems=problems,
        # The trial sweep's own diagnostics (the same sweep); diagnose_design says where
        # and why a sweep that could not run fails.
        diagnostics=run.diagnostics if run is not None else diagnose_design(p, config.sweep.rho0_grid()))


def check_config(config: StudyConfig, mechanisms=None) -> list[MechanismCheck]:
    """``check_mechanism`` for each mechanism (all by default)."""
    choose_kernels(config, mechanisms)
    return [check_mechanism(config, n) for n in select_mechanisms(config, mechanisms)]
