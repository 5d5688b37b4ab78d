"""Running studies: the runs a researcher asks for, computed and timed.

* ``run_sweep`` / ``iter_sweep``: the rho0 sweep of a config for some
  mechanisms, with the KSM (exact contact events by default, or the paper's
  end-of-step switching) or the paper's QSM at given steps; every QSM run
  carries the exact KSM at each of its points as reference.
* ``run_error_study``: the paper's Fig. 6 study, one QSM run per step (and
  per QSM variant asked for), each with the exact KSM at every QSM point, the
  discrepancies of th_p, th_q and rho, the iteration counts and the measured
  wall time of every run; with variants, also the variant error study of
  ``core.variant_study`` (one record per variant and step, fitted orders).

Every KSM run carries its design diagnostics (``core.diagnostics.diagnose``).
Model failures become one-line errors naming the config file and the
mechanism: a sweep leaving the four-bar workspace is invalid input
(``ConfigError`` on ``sweep.rho0_stop``), Newton failing is a ``StudyFailed``
(a ``ModelError``). Wall-clock times are measured with ``time.perf_counter``
after a warm-up call (so numba's compilation is not counted) and go only into
provenance and the manifest, never into data columns. Units: SI, radians.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from functools import cached_property, partial

import numpy as np

from core.config import ConfigError, StudyConfig
from core.model.errors import ModelError, WorkspaceExit
from core.study_plan import (
    PAPER_VARIANT, Progress, canonical_variants, check_qsm_step, kept_variants,
    plan_error_study, plan_sweep, qsm_points, qsm_run_name, sweep_key, sweep_variant, tick,
    variant_timing_repeats,
)

#: What a compiled kernel raises for a singular design (every joint stiffness zero):
#: a numerical failure, reported as a StudyFailed naming the mechanism.
KERNEL_ARITHMETIC = (ZeroDivisionError, FloatingPointError, OverflowError)


class StudyFailed(ModelError):
    """A run whose model failed numerically (Newton), named by config file and mechanism."""

    def __init__(self, file: str, mechanism: str, model: str, cause: ModelError):
        self.file, self.mechanism, self.model, self.cause = file, mechanism, model, cause
        super().__init__(f"{file}: mechanism {mechanism} ({model}): {cause}")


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

    def column_chunks(self):
        """The run's table in consecutive parts (``core.datasets.run_column_chunks``)."""
        from core.datasets import run_column_chunks
        return run_column_chunks(self.sweep, self.reference)

    def frames(self):
        """The rows its MCAP recording shows (``core.datasets.mcap_frames``)."""
        from core.datasets import mcap_frames
        return mcap_frames(self.sweep, self.reference)

    def discrepancy(self) -> dict[str, np.ndarray]:
        """QSM - KSM at every point: theta_p [rad], theta_q [rad], rho [m]."""
        if self.reference is None:
            raise ValueError(f"run {self.name} has no KSM reference")
        return {k: self.sweep[k] - self.reference[k] for k in ("theta_p", "theta_q", "rho")}

    @cached_property
    def errors(self) -> "ErrorMeasures":
        """The largest and the final |QSM - KSM| of the run (``ErrorMeasures``), from its
        table part by part; writing the table (``study_output.write_run``) sets it on the way."""
        from core.datasets import run_column_chunks

        measures = ErrorMeasures()
        for cols in run_column_chunks(self.sweep, self.reference):
            measures.add(cols)
        return measures

    def timings(self) -> dict:
        """Measured wall times [s] and iteration counts, for provenance and the manifest."""
        out = {"wall_s": self.wall_time, "iterations": self.iterations}
        if self.kind == "qsm" and self.variant != PAPER_VARIANT:
            out["newton_iterations"] = int(self.sweep["newton_iterations"].sum())
        if self.reference is not None:
            out.update(reference_wall_s=self.reference_wall_time,
                       reference_iterations=self.reference_iterations)
        return out


class ErrorMeasures:
    """|QSM - KSM| of theta_p [rad], theta_q [rad] and rho [m] over a run: the largest,
    the final one, and the row of theta_p's largest (the first, as ``np.argmax``),
    gathered from the run's table (``core.datasets.run_columns``) part by part, in order."""

    QUANTITIES = ("theta_p", "theta_q", "rho")

    def __init__(self):
        self.largest = {k: -math.inf for k in self.QUANTITIES}
        self.final = {k: math.nan for k in self.QUANTITIES}
        self.row_of_largest_theta_p = 0
        self._rows = 0

    def add(self, cols: dict) -> None:
        """The next part of the table: its ``err_*`` columns."""
        for k in self.QUANTITIES:
            e = np.abs(cols[f"err_{k}"])
            if e.size == 0:
                continue
            i = int(np.argmax(e))  # a NaN is the largest, as for np.max and np.argmax
            if not math.isnan(self.largest[k]) and (math.isnan(e[i]) or e[i] > self.largest[k]):
                self.largest[k] = e[i]
                if k == "theta_p":
                    self.row_of_largest_theta_p = self._rows + i
            self.final[k] = e[-1]
        self._rows += len(cols["err_theta_p"])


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
            err = run.errors
            rows.append({
                "step": run.step, "points": run.rows, "qsm_iterations": run.iterations,
                "ksm_newton_iterations": run.reference_iterations,
                "max_abs_err_theta_p": err.largest["theta_p"],
                "final_abs_err_theta_p": err.final["theta_p"],
                "max_abs_err_theta_q": err.largest["theta_q"],
                "final_abs_err_theta_q": err.final["theta_q"],
                "max_abs_err_rho": err.largest["rho"], "final_abs_err_rho": err.final["rho"],
                "rho0_at_max_err_theta_p": run.sweep["rho0"][err.row_of_largest_theta_p],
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


def _timed(fn, *args, **kwargs):
    t0 = time.perf_counter()
    out = fn(*args, **kwargs)
    return out, time.perf_counter() - t0


def _model_call(config: StudyConfig, mechanism: str, model: str, fn, *args, **kwargs):
    """Call the model, turning its failures into errors naming file and mechanism."""
    try:
        return _timed(fn, *args, **kwargs)
    except WorkspaceExit as exc:
        key, value = sweep_key(config, exc.rho0)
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
    too; returns the time [s]. Uncompiled kernels have nothing to compile or load: 0."""
    from core import kernels

    if kernels.mode() != "compiled":
        return 0.0
    from core.model.api import ksm_sweep, qsm_sweep
    from core.model.api_variants import qsm_variant_sweep
    from core.model.float_text import json_literals
    from core.model.points import actuator_and_distal, stiffness_terms_rows

    t0 = time.perf_counter()
    grid = np.array([0.015, 0.0151, 0.0152])
    json_literals(grid)  # the recordings' numbers (in forked children too: loaded once here)
    try:
        ksm = ksm_sweep(p, grid, exact=True)
        ksm_sweep(p, grid, exact=False)
        stiffness_terms_rows(ksm.rows, p)
        if qsm:
            qsm_sweep(p, grid)
            actuator_and_distal(ksm.rows, p)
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


class StreamedQSM:
    """A run of the paper's QSM at ``step`` [m] with its exact-KSM reference, computed
    part by part while its table is written (``column_chunks``): only one part of the
    rows is held, whatever the run's length. Its files are those of ``run_qsm``'s run
    to the bit but for the row groups; its wall times and iteration counts
    (``timings``) are known once the table has been written, then ``frames`` too.
    """

    kind, model, variant, diagnostics = "qsm", f"qsm-{PAPER_VARIANT}", PAPER_VARIANT, None

    def __init__(self, config: StudyConfig, mechanism: str, step: float, chunk_rows: int | None = None):
        from core.datasets import CHUNK_ROWS, frame_rows_without_events
        from core.model.grid import QSMGrid

        self.config, self.mechanism, self.step = config, mechanism, step
        self.chunk_rows = chunk_rows or CHUNK_ROWS
        check_qsm_step(config, step)
        self.grid = QSMGrid(config.sweep.rho0_start, config.sweep.rho0_stop, step)
        self.p = config.mechanisms[mechanism].design.as_vector()
        # The paper's QSM writes no event rows: the recorded rows follow from the length.
        self._frame_index, self._stride = frame_rows_without_events(self.grid.size)
        self._frame_parts: list[tuple[np.ndarray, np.ndarray]] = []
        self.wall_time = self.reference_wall_time = 0.0
        self.reference_iterations = 0
        self._done = False

    name = property(lambda self: qsm_run_name(self.mechanism, self.step, self.variant))
    rows = property(lambda self: self.grid.size)
    iterations = property(lambda self: self.grid.size - 1)  # one explicit step per grid point

    def column_chunks(self):
        """``run_columns`` of consecutive parts of the run (``chunk_rows`` rows each),
        computed as they are asked for; keeps the rows of the recorded frames."""
        from core.datasets import lazy_sweep, reference_sweep, run_columns
        from core.model import ksm
        from core.model.chunks import qsm_row_chunks

        # The reference first, as ``run_qsm`` computes it: a failure of both is reported alike.
        reference = self._reference_parts()
        model = self._timed_parts(self.model, qsm_row_chunks(self.p, self.grid, self.chunk_rows))
        start = 0
        for ((ref, derived), ref_wall), (rows, wall) in zip(reference, model):
            self.wall_time += wall
            self.reference_wall_time += ref_wall
            self.reference_iterations += int(ref[:, ksm.C_ITER].sum())
            stop = start + len(rows)
            kept = self._frame_index[(self._frame_index >= start) & (self._frame_index < stop)] - start
            self._frame_parts.append((rows[kept], ref[kept], derived[kept]))
            cols = run_columns(lazy_sweep("qsm", self.p, rows), reference_sweep(self.p, ref, derived))
            cols["step_index"] += start
            yield cols
            start = stop
        self._done = True

    def _reference_parts(self):
        """((grid rows, their rho and th_q), wall time [s]) of the exact-KSM reference's
        parts (``_reference_part``), computed in a forked child while this process
        computes the QSM's, when the machine gives the command two CPUs
        (``core.processes.fork_workers``). The child runs the same compiled kernels on
        the same inputs: the same rows. From a part the child could not compute on, the
        reference is computed here, from the start (the parts already received
        skipped), so that its failure is raised as here. The wall time is the KSM's."""
        from core.model.chunks import ksm_row_chunks
        from core.processes import fork_context, fork_workers, stopped

        def parts():
            return ksm_row_chunks(self.p, self.grid, self.chunk_rows)

        def here():
            for part, wall in self._timed_parts("ksm-exact reference", parts()):
                yield _reference_part(self.p, part), wall

        if fork_workers() < 2:
            yield from here()
            return
        receive, send = fork_context().Pipe(duplex=False)
        child = fork_context().Process(target=_send_timed_parts, daemon=True,
                                       args=(parts, send, partial(_reference_part, self.p)))
        child.start()
        send.close()
        received = 0
        try:
            while (message := _received(receive)) is not None:
                if message == "failed":
                    # The same computation here raises the child's error, named as ``_model_call`` names it.
                    computed = here()
                    for _ in range(received):
                        next(computed)
                    yield from computed
                    return
                received += 1
                yield message
            child.join()
        finally:
            receive.close()
            stopped(child)  # if this process failed or was interrupted: the child goes too
            child.join()

    def _timed_parts(self, model: str, parts):
        """(part, wall time [s]) of each part of ``parts``, failures as ``_model_call``'s."""
        while True:
            try:
                yield _model_call(self.config, self.mechanism, model, next, parts)
            except StopIteration:
                return

    def frames(self):
        """The ``core.datasets.Frames`` of the run, once ``column_chunks`` has run."""
        from core.datasets import Frames, lazy_sweep, reference_sweep, run_columns

        if not self._done:
            raise RuntimeError(f"run {self.name}: its frames are known once its table is written")
        rows, ref, derived = (np.concatenate(parts) for parts in zip(*self._frame_parts))
        columns = run_columns(lazy_sweep("qsm", self.p, rows), reference_sweep(self.p, ref, derived))
        columns["step_index"] = self._frame_index.astype(np.int64)
        return Frames(columns, np.ascontiguousarray(rows), self._stride, self.rows)

    def timings(self) -> dict:
        """``RunResult.timings``: measured wall times [s] and iteration counts."""
        return {"wall_s": self.wall_time, "iterations": self.iterations,
                "reference_wall_s": self.reference_wall_time,
                "reference_iterations": self.reference_iterations}


def _received(connection):
    """The next message of a child's ``_send_timed_parts``; "failed" if the child ended
    without a word (killed)."""
    try:
        return connection.recv()
    except EOFError:
        return "failed"


def _reference_part(p: np.ndarray, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A part of a streamed run's exact-KSM reference as its table uses it: its grid rows
    and their rho and th_q (``core.model.points.actuator_and_distal``)."""
    from core.model.points import actuator_and_distal

    rows = np.ascontiguousarray(_grid_rows(rows))
    return rows, actuator_and_distal(rows, p)


def _send_timed_parts(parts, connection, finish) -> None:
    """In a forked child: send (``finish(part)``, wall time [s] of the part) for each of
    ``parts()``, then None, or "failed" at the first part that raises (the parent
    computes it again)."""
    from core.processes import quiet_child

    quiet_child()
    computed = parts()
    try:
        while True:
            t0 = time.perf_counter()
            try:
                part = next(computed)
            except StopIteration:
                break
            wall = time.perf_counter() - t0
            connection.send((finish(part), wall))
        connection.send(None)
    except Exception:  # noqa: BLE001 - any failure is raised again by the parent
        connection.send("failed")
    finally:
        connection.close()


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
               exact: bool = True, progress: Progress | None = None, variant: str | None = None,
               stream: bool = False):
    """``run_sweep``'s runs one at a time (the input is checked before the first), so
    that a caller can write each and let it go: only one run is held at a time, not
    all of them (the paper's config has four 10^5-point QSM runs). ``stream``: a run
    of the paper's QSM is a ``StreamedQSM``, computed as it is written."""
    names, steps = plan_sweep(config, mechanisms, model, steps)
    variant = sweep_variant(config, model, variant)
    return _runs_of_sweep(config, names, model, steps, exact, progress, variant, stream)


def _runs_of_sweep(config, names, model, steps, exact, progress, variant, stream):
    for name in names:
        warm_up(config.mechanisms[name].design.as_vector(), [variant] if variant else [], qsm=model == "qsm")
        for step in ([None] if model == "ksm" else steps):
            if model == "ksm":
                run = run_ksm(config, name, exact=exact)
            elif stream and variant == PAPER_VARIANT:
                run = StreamedQSM(config, name, step)
            else:
                run = run_qsm(config, name, step, variant)
            tick(progress, run.name)
            yield run
            del run  # before the next run is computed: this frame would hold it meanwhile


def run_error_study(config: StudyConfig, mechanism: str | None = None, steps=None,
                    progress: Progress | None = None, variants=None,
                    variant_runs: bool = True, computed=None, order=None) -> ErrorStudy:
    """Fig. 6: for each step [m] (default: the config's), the QSM and the exact KSM
    at every QSM point, with discrepancies, iterations and wall times.

    ``variants`` (names of ``core.model.api_variants.VARIANTS``): None runs the
    paper's QSM only, as the paper does. Given, each variant runs at every step
    and the variant error study (``core.variant_study``: errors against the
    exact KSM, wall time of the compiled stepping loop, median of
    ``variant_timing_repeats`` runs) is recorded too. ``variant_runs`` False keeps
    only the paper's QSM runs (the variants then appear in the summary only).

    The runs are listed in the order of ``steps``, computed in the order of the
    function ``order`` of the steps (default: as listed); ``computed`` (optional) is
    called with each run as soon as it is computed, so that a caller can write it
    while the others compute.
    """

    name, steps = plan_error_study(config, mechanism, steps)
    names = canonical_variants(variants if variants is not None else [PAPER_VARIANT])
    p = config.mechanisms[name].design.as_vector()
    warm = warm_up(p, names)
    runs_of_step = {}
    for step in (steps if order is None else order(steps)):
        runs_of_step[step] = run_qsm_variants(config, name, step, kept_variants(names, variant_runs))
        for run in runs_of_step[step]:
            tick(progress, run.name)
            if computed is not None:
                computed(run)
    study = ErrorStudy(name, [run for step in steps for run in runs_of_step[step]], warm, names)
    if variants is not None:
        _variant_study(config, name, steps, study)
        tick(progress, f"variants_{name}")
    return study


def _variant_study(config: StudyConfig, name: str, steps, study: ErrorStudy) -> None:
    """The variant error study of ``core.variant_study``, one step at a time (each with
    its own number of timed repeats), into ``study``; records in the order steps x variants."""
    from core.model import ksm
    from core.model.grid import qsm_steps
    from core.variant_study import run_variant_error_study

    p = config.mechanisms[name].design.as_vector()
    # Each QSM run's reference holds the exact KSM on its step's grid at its grid rows.
    references = {r.step: r.reference.rows[r.sweep.rows[:, ksm.C_EVENT] == 0.0] for r in study.runs}
    t0 = time.perf_counter()
    study.variant_records = []
    for step in steps:
        repeats = variant_timing_repeats(qsm_steps(config.sweep.rho0_start, config.sweep.rho0_stop, step))
        records, _ = _model_call(config, name, "qsm variants", run_variant_error_study, p,
                                 config.sweep.rho0_start, config.sweep.rho0_stop, [step],
                                 study.variants, repeats=repeats, references=references)
        study.variant_records += records
        study.variant_repeats[step] = repeats
    study.variant_wall_time = time.perf_counter() - t0
