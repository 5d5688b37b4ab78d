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
    from core.datasets import write_mcap, write_parquet_chunks

    if config_yaml is None:
        config_yaml = resolved_yaml(config)
    mech = config.mechanisms[run.mechanism]
    provenance = {}

    def run_provenance() -> dict:
        run_info = {"kind": run.kind, "mechanism": run.mechanism, "model": run.model,
                    "step_m": run.step, "rows": run.rows}
        if run.kind == "qsm":
            run_info["variant"] = run.variant
        provenance.update(_provenance(config, study, {"run": run_info, "timings": run.timings(),
                                                      "machine": machine or machine_info()}))
        return provenance

    diagnostics = run.diagnostics.as_dict() if run.diagnostics is not None else None
    t0 = time.perf_counter()
    name = f"{run.name}.parquet"
    measures = ErrorMeasures() if getattr(run, "reference", None) is not None else None
    chunks = run.column_chunks()
    write_parquet_chunks(session.stage(name), chunks if measures is None else _measured(chunks, measures),
                         config_yaml=config_yaml, provenance=run_provenance, diagnostics=diagnostics)
    if measures is not None:
        run.errors = measures  # gathered from the parts as they were written
    session.add(name, _entry(config, study, "parquet", run, write_s=time.perf_counter() - t0))
    t0 = time.perf_counter()
    name = f"{run.name}.mcap"
    info = write_mcap(session.stage(name), run.frames(), mech.design.as_vector(),
                      config_yaml=config_yaml, config_text=config.text,
                      config_name=config.path.name, provenance=provenance,
                      distal_length=mech.drawing.n, tool=f"finger {tool_version()}",
                      diagnostics=diagnostics)
    session.add(name, _entry(config, study, "mcap", run, frames=info["frames"],
                             stride=info["stride"], log_period_ns=info["log_period_ns"],
                             write_s=time.perf_counter() - t0))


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
    with OutputSession(Path(out), overwrite, study) as session:
        session.claim(files)
        compile_in_children(canonical_variants(variants if variants is not None else [PAPER_VARIANT]))
        result = run_error_study(config, mechanism, steps, progress, variants, variant_runs)
        config_yaml = resolved_yaml(config)
        for run in result.runs:
            write_run(session, config, run, "error-study", machine, config_yaml)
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
