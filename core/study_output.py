"""Writing studies: the runs of ``core.runs`` as Parquet + MCAP with a manifest
(``core.output``), refusing to overwrite before any work is done.

* ``sweep_study`` / ``error_study``: run and write; every run's files carry
  the provenance (tool and config, the kernel mode, the machine, measured wall
  times) and, for a KSM run, its design diagnostics: in its Parquet schema
  metadata (``finger.diagnostics``), its MCAP metadata and its manifest entries
  (``diagnostics``).
"""
from __future__ import annotations

import datetime as _dt
import os
import platform
import sys
import time
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path

import numpy as np
import yaml

from core.config import StudyConfig
from core.runs import (
    ErrorMeasures, ErrorStudy, RunResult, compile_in_children, iter_sweep, run_error_study,
)
from core.study_plan import (
    PAPER_VARIANT, VARIANT_TIMING_REPEATS, Progress, canonical_variants, choose_kernels,
    default_error_mechanism, planned_error_files, planned_sweep_files, step_label, sweep_variant,
    tick,
)

def tool_version() -> str:
    from core import __version__
    return __version__


def machine_info() -> dict:
    """Where the timings were measured: CPU model, core count, Python and library versions."""
    return {"cpu": _cpu_name(), "cores": os.cpu_count(), "platform": platform.platform(),
            "python": platform.python_version(), "numpy": np.__version__,
            "numba": _version_of("numba")}


def _cpu_name() -> str:
    """The CPU model from /proc/cpuinfo, else what ``platform`` says (on Linux
    ``platform.processor`` runs ``uname -p``, a process of its own)."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            names = [line.split(":", 1)[1].strip() for line in f if line.startswith("model name")]
        if names:
            return names[0]
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _version_of(package: str) -> str:
    """An installed package's version, without importing it (numba takes 0.3 s to import)."""
    module = sys.modules.get(package)
    if module is not None:
        return module.__version__
    from core import installed_version
    return installed_version(package)


@dataclass
class StudyOutput:
    """What a study wrote: the manifest path and its new entries, and the runs."""

    manifest: Path
    entries: list[dict]
    runs: list[RunResult] = field(default_factory=list)
    error_study: ErrorStudy | None = None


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


def resolved_yaml(config) -> str:
    """The resolved config (a ``StudyConfig`` or a ``LinkageStudyConfig``) as the YAML
    text every file of a study carries."""
    return yaml.safe_dump(config.resolved, sort_keys=False)


def write_run(session, config: StudyConfig, run, study: str, machine: dict | None = None,
              config_yaml: str | None = None) -> None:
    """Stage the Parquet table and MCAP recording of one run (a ``RunResult`` or a
    ``core.runs.StreamedQSM``) in ``session``. The table is written first, part by
    part; the provenance, with the run's measured times, is made once it is written.
    ``config_yaml``: ``resolved_yaml(config)``, dumped once by a study of several runs."""
    if config_yaml is None:
        config_yaml = resolved_yaml(config)
    provenance = {}

    def run_provenance() -> dict:
        provenance.update(_run_provenance(config, study, run, machine))
        return provenance

    session.add(*write_table(session, config, run, study, config_yaml, run_provenance))
    name = f"{run.name}.mcap"
    info = write_recording(session.stage(name), config, run, config_yaml, provenance)
    session.add(name, _recording_entry(config, study, run, info))


def _run_provenance(config: StudyConfig, study: str, run, machine: dict | None) -> dict:
    """The provenance of one run's files: the study's, the run and its measured times."""
    run_info = {"kind": run.kind, "mechanism": run.mechanism, "model": run.model,
                "step_m": run.step, "rows": run.rows}
    if run.kind == "qsm":
        run_info["variant"] = run.variant
    return _provenance(config, study, {"run": run_info, "timings": run.timings(),
                                       "machine": machine or machine_info()})


def write_table(session, config: StudyConfig, run, study: str, config_yaml: str,
                provenance) -> tuple[str, dict]:
    """Stage the Parquet table of one run; returns its name and manifest entry.
    ``provenance``: a function returning it, called once the table is written."""
    from core.datasets import write_parquet_chunks

    diagnostics = run.diagnostics.as_dict() if run.diagnostics is not None else None
    t0 = time.perf_counter()
    name = f"{run.name}.parquet"
    measures = ErrorMeasures() if getattr(run, "reference", None) is not None else None
    chunks = run.column_chunks()
    write_parquet_chunks(session.stage(name), chunks if measures is None else _measured(chunks, measures),
                         config_yaml=config_yaml, provenance=provenance, diagnostics=diagnostics)
    if measures is not None:
        run.errors = measures  # gathered from the parts as they were written
    return name, _entry(config, study, "parquet", run, write_s=time.perf_counter() - t0)


def write_recording(path: Path, config: StudyConfig, run, config_yaml: str, provenance: dict,
                    workers: int | None = None) -> dict:
    """Write the MCAP recording of one run at ``path``: what ``datasets.write_mcap``
    returns, with the measured ``write_s`` [s]. ``workers``: ``write_mcap``'s."""
    from core.datasets import write_mcap

    t0 = time.perf_counter()
    mech = config.mechanisms[run.mechanism]
    diagnostics = run.diagnostics.as_dict() if run.diagnostics is not None else None
    info = write_mcap(path, run.frames(), mech.design.as_vector(),
                      config_yaml=config_yaml, config_text=config.text,
                      config_name=config.path.name, provenance=provenance,
                      distal_length=mech.drawing.n, tool=f"finger {tool_version()}",
                      diagnostics=diagnostics, workers=workers)
    return {**info, "write_s": time.perf_counter() - t0}


def _recording_entry(config: StudyConfig, study: str, run, info: dict) -> dict:
    return _entry(config, study, "mcap", run, frames=info["frames"], stride=info["stride"],
                  log_period_ns=info["log_period_ns"], write_s=info["write_s"])


class ForkedRecordings:
    """The MCAP recordings of a study's long runs, each written to its staged path by a
    forked child (``core.processes.ForkedCall``) as soon as the run is computed, while
    this process computes the next runs and writes the tables: a recording is most of
    the cost of writing a run, and it needs nothing but the computed run.

    ``start`` forks only with two CPUs or more, for a run of at least
    ``datasets.PARALLEL_FRAMES`` rows, and while no other thread of this process runs
    (the tables' writing threads have ended: a lock held by one would stay held in the
    child); at most ``fork_workers()`` children at once. A child writes the recording
    alone (``write_mcap`` with one worker): the same file as written here. Use as a
    context manager: leaving it ends the children still running, and their files go
    with the session's staging folder. ``entry`` waits for a run's child and raises if
    it failed.
    """

    def __init__(self, session, config: StudyConfig, study: str, machine: dict, config_yaml: str):
        self.session, self.config, self.study = session, config, study
        self.machine, self.config_yaml = machine, config_yaml
        self._children = {}  # run name -> ForkedCall
        self._provenance = {}  # run name -> the provenance its recording carries
        self._info = {}  # run name -> what its finished child returned

    def __enter__(self) -> "ForkedRecordings":
        return self

    def __exit__(self, *exc) -> None:
        for child in self._children.values():
            child.stop()

    def order(self, steps) -> list[float]:
        """The QSM steps [m] in the order to compute their runs: those whose recordings
        a child writes first, the shortest of them first, then the others. A recording
        has at most about ``datasets.MAX_FRAMES`` frames whatever the run's length,
        while a run's computing time grows with its rows: the child of a shorter long
        run then writes while a longer one computes."""
        from core.datasets import PARALLEL_FRAMES
        from core.model.grid import qsm_run_points

        sweep = self.config.sweep
        rows = {step: qsm_run_points(sweep.rho0_start, sweep.rho0_stop, [step]) for step in steps}
        return sorted(steps, key=lambda step: (rows[step] < PARALLEL_FRAMES, rows[step]))

    def start(self, run) -> None:
        """Write ``run``'s recording in a forked child, if it is worth one and one may fork."""
        import threading

        from core.datasets import PARALLEL_FRAMES
        from core.processes import ForkedCall, fork_workers

        workers = fork_workers()
        if workers < 2 or run.rows < PARALLEL_FRAMES or threading.active_count() > 1:
            return
        running = [n for n in self._children if n not in self._info]
        if len(running) >= workers:
            self._finish(running[0])
        provenance = self.provenance(run)
        name = f"{run.name}.mcap"
        self._children[run.name] = ForkedCall(
            write_recording, (self.session.stage(name), self.config, run, self.config_yaml,
                              provenance, 1),
            failure=f"writing {name} failed in its process")

    def provenance(self, run) -> dict:
        """The provenance of ``run``'s files (its table's and its recording's)."""
        if run.name not in self._provenance:
            self._provenance[run.name] = _run_provenance(self.config, self.study, run, self.machine)
        return self._provenance[run.name]

    def _finish(self, name: str) -> None:
        self._info[name] = self._children[name].result()

    def entry(self, run) -> tuple[str, dict]:
        """The name and manifest entry of ``run``'s recording: written by its child
        (waited for), else written here now."""
        name = f"{run.name}.mcap"
        if run.name in self._children:
            if run.name not in self._info:
                self._finish(run.name)
            info = self._info[run.name]
        else:
            info = write_recording(self.session.stage(name), self.config, run, self.config_yaml,
                                   self.provenance(run))
        return name, _recording_entry(self.config, self.study, run, info)


def _measured(chunks, measures: ErrorMeasures):
    """``chunks`` (a run's table part by part), each added to ``measures`` as it passes."""
    for cols in chunks:
        measures.add(cols)
        yield cols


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
    kept (the output's ``runs`` is then empty), which bounds the memory to one run;
    a run of the paper's QSM is then computed part by part as it is written
    (``core.runs.StreamedQSM``), which bounds it to one part of a run.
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
        config_yaml = resolved_yaml(config)
        for run in iter_sweep(config, mechanisms, model, steps, exact, progress, variant,
                              stream=not keep_runs):
            write_run(session, config, run, "sweep", machine, config_yaml)
            tick(progress, f"wrote {run.name}")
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
        config, [mechanism or default_error_mechanism(config)], "qsm", steps,
        len(variants or [PAPER_VARIANT]) * (1 + VARIANT_TIMING_REPEATS * (variants is not None)))
    files = planned_error_files(config, mechanism, steps, variants, variant_runs)
    t0 = time.perf_counter()
    machine = machine_info()
    study = {"study": "error-study", "kernels": kernel_mode, "config_path": str(config.path),
             "config_sha256": config.sha256, "tool_version": tool_version(),
             "created_utc": _now(), "machine": machine}
    config_yaml = resolved_yaml(config)
    with OutputSession(Path(out), overwrite, study) as session, \
            ForkedRecordings(session, config, "error-study", machine, config_yaml) as recordings:
        session.claim(files)
        compile_in_children(canonical_variants(variants if variants is not None else [PAPER_VARIANT]))
        result = run_error_study(config, mechanism, steps, progress, variants, variant_runs,
                                 computed=recordings.start, order=recordings.order)
        tables = [write_table(session, config, run, "error-study", config_yaml,
                              partial(recordings.provenance, run)) for run in result.runs]
        # The recordings of the short runs are written here, the long ones' children waited for.
        for run, table in zip(result.runs, tables):
            session.add(*table)
            session.add(*recordings.entry(run))
            tick(progress, f"wrote {run.name}")
        if result.paper_runs:
            _write_error_summary(session, config, result, machine, config_yaml)
        if result.variant_records is not None:
            study["variants"] = result.variants
            _write_variant_summary(session, config, result, machine, config_yaml)
        study["timings"] = {"warmup_s": result.warmup_time,
                            "total_s": time.perf_counter() - t0}
        manifest = session.commit()
        return StudyOutput(manifest, session.entries, result.runs, result)


def _write_error_summary(session, config: StudyConfig, result: ErrorStudy, machine: dict,
                         config_yaml: str) -> None:
    """Stage ``error_<m>.parquet``: one row per step of the paper's QSM (Fig. 6)."""
    from core.datasets import write_parquet

    name = f"error_{result.mechanism}.parquet"
    timings = {"warmup_s": result.warmup_time, "runs": result.timings()}
    prov = _provenance(config, "error-study", {"mechanism": result.mechanism,
                                               "timings": timings, "machine": machine})
    write_parquet(session.stage(name), result.summary_columns(),
                  config_yaml=config_yaml, provenance=prov)
    paper = result.paper_runs
    session.add(name, _entry(config, "error-study", "parquet", None, kind="error",
                             mechanism=result.mechanism, step=None,
                             steps=[r.step for r in paper], rows=len(paper), timings=timings))


def _write_variant_summary(session, config: StudyConfig, result: ErrorStudy, machine: dict,
                           config_yaml: str) -> None:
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
                  config_yaml=config_yaml, provenance=prov)
    session.add(name, _entry(config, "error-study", "parquet", None, kind="variants",
                             mechanism=result.mechanism, step=None, steps=result.steps,
                             variants=result.variants, rows=len(result.variant_records),
                             fitted_orders=orders, timings=timings))
