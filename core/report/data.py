"""The report's data: which datasets a page needs, the studies that make the missing
ones, the Parquet files read back, and the checks computed beside them.

``gather`` is the one place that obtains data. It reuses every run whose
manifest entry in ``DIR`` has the config's SHA-256 and whose file is intact
(same size and SHA-256), runs the missing studies (``sweep_study`` for the KSM
of every mechanism, ``error_study`` for Fig. 6, with the QSM variants of the
config's ``report.variants`` if it lists any), and then always reads the
Parquet files (``read_data``), so the page quotes exactly what the datasets
hold. A design map found in ``DIR/design_map/`` (``finger design-map``) adds
its heatmaps. ``run_checks`` adds the computed checks the page quotes.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from core.config import StudyConfig
from core.report import validation

Progress = Callable[[str], None]


@dataclass
class ReportData:
    """Everything the page shows, SI units. ``ksm``: mechanism -> dataset table
    (pandas, read from ``ksm_<m>.parquet``); ``qsm``: step [m] -> table of
    ``qsm_<m>_<step>.parquet`` (with the KSM reference and discrepancies)."""

    config: StudyConfig
    out_dir: Path
    designs: dict
    ksm: dict
    figure_mechanism: str
    qsm: dict
    error_summary: object
    timings: dict
    machine: dict
    files: list  # manifest entries of the files used, with "reused": bool
    distal_length: float
    diagnostics: dict = field(default_factory=dict)
    units_check: dict = field(default_factory=dict)
    layout_rho_deviation: float = math.nan
    stored_diagnostics: dict = field(default_factory=dict)  # mechanism -> finger.diagnostics of ksm_<m>
    variant_records: list | None = None  # core.datasets.variant_records of variants_<m>.parquet
    variant_provenance: dict = field(default_factory=dict)
    design_map: object = None  # core.report.design_map_figures.MapData, if DIR holds a map
    validation: dict = field(default_factory=dict)  # core.report.validation: validate_<m>.parquet


def figure_mechanism(config: StudyConfig) -> str:
    """The mechanism of Figs. 4 and 6: the error study's default (a, else the first)."""
    from core.study_plan import DEFAULT_ERROR_MECHANISM
    return DEFAULT_ERROR_MECHANISM if DEFAULT_ERROR_MECHANISM in config.mechanisms else next(iter(config.mechanisms))


def report_variants(config: StudyConfig) -> list[str] | None:
    """The QSM variants the report compares: the config's ``report.variants``, the
    paper's first (Fig. 6 needs it); None when the config lists none."""
    if not config.report_variants:
        return None
    from core.study_plan import PAPER_VARIANT
    return [PAPER_VARIANT, *(v for v in config.report_variants if v != PAPER_VARIANT)]


def needed_files(config: StudyConfig) -> tuple[list[str], list[str]]:
    """Parquet files the report needs: (KSM of every mechanism, error study of Fig. 6
    with the variants' runs and summary if the config asks for variants)."""
    from core.study_plan import planned_error_files, planned_sweep_files
    ksm = [f for f in planned_sweep_files(config) if f.endswith(".parquet")]
    err = [f for f in planned_error_files(config, figure_mechanism(config),
                                          variants=report_variants(config), variant_runs=False)
           if f.endswith(".parquet")]
    return ksm, err


def has_design_map(out_dir: Path) -> bool:
    """Whether ``out_dir`` holds a design map: parts under ``design_map/`` listed in
    its manifest with kind design_map (``finger design-map``)."""
    from core.design_map import PART_GLOB, SUBDIR
    from core.output import read_manifest

    out_dir = Path(out_dir)
    if not any((out_dir / SUBDIR).glob(PART_GLOB)) or not (out_dir / "manifest.json").is_file():
        return False
    return any(e.get("kind") == "design_map" for e in read_manifest(out_dir)["files"])


def reusable_files(config: StudyConfig, out_dir: Path) -> dict[str, dict]:
    """Manifest entries of ``out_dir`` made from this config whose file is intact."""
    from core.output import file_sha256, read_manifest

    if not (out_dir / "manifest.json").is_file():
        return {}
    found = {}
    for e in read_manifest(out_dir)["files"]:
        path = out_dir / str(e.get("file"))
        if (e.get("config_sha256") == config.sha256 and path.is_file()
                and path.stat().st_size == e.get("bytes") and file_sha256(path) == e.get("sha256")):
            found[e["file"]] = e
    return found


def planned_steps(config: StudyConfig, out_dir: Path) -> int:
    """How many times ``build_report`` will call ``progress`` (for a bar's total)."""
    from core.study_plan import error_study_ticks

    ksm, err = needed_files(config)
    fresh = reusable_files(config, Path(out_dir))
    n = 2 * sum(f not in fresh for f in ksm)
    if any(f not in fresh for f in err):
        n += error_study_ticks(config, figure_mechanism(config), variants=report_variants(config),
                               variant_runs=False)
    from core.report.page import report_stages
    return n + len(report_stages(config, Path(out_dir)))


def gather(config: StudyConfig, out_dir: Path, *, overwrite: bool = False,
           progress: Progress | None = None, ksm_written: Callable | None = None,
           data_read: Callable | None = None) -> ReportData:
    """The report's data: reuse the runs of ``out_dir`` made from this config, run
    the missing studies there, then read every needed Parquet file.
    ``ksm_written(ksm_files)``: called once the KSM datasets are in ``out_dir``,
    before the error study runs (when it has to); ``data_read(data)``: called with the
    data as soon as they are read."""
    from core import kernels
    from core.runs import compile_in_children
    from core.study_output import error_study, sweep_study

    kernels.compiled_run()  # the error study's 10^5-step runs need the compiled kernels
    out_dir = Path(out_dir)
    name = figure_mechanism(config)
    ksm_files, err_files = needed_files(config)
    fresh = reusable_files(config, out_dir)
    missing = [m for m, f in zip(config.mechanisms, ksm_files) if f not in fresh]
    run_errors = any(f not in fresh for f in err_files)
    # The kernels not yet cached compile in children, the KSM's and the QSM variants' at
    # once, so that this process only loads them and stays as small as when warm
    # (core.warmup). The checks after the studies call the KSM even when no study runs,
    # so its group is compiled whatever runs; the KSM studies run while the QSM's
    # kernels still compile, and the error study waits for them.
    compile_in_children(report_variants(config) or [],
                                groups=("ksm", "qsm") if run_errors else ("ksm",), wait_for=("ksm",))
    if missing:
        sweep_study(config, out_dir, mechanisms=missing, model="ksm", exact=True,
                            overwrite=overwrite, progress=progress)
    if ksm_written is not None:
        ksm_written(ksm_files)
    if run_errors:
        # The page needs the variants' summary only: their per-run datasets (as large as
        # the paper's, 10^5 rows at 0.2 um) are `finger error-study --variants`'s.
        error_study(config, out_dir, mechanism=name, overwrite=overwrite,
                            progress=progress, variants=report_variants(config),
                            variant_runs=False)
    release_free_memory()  # the studies' arrays, before the datasets are read back
    data = read_data(config, out_dir, ksm_files, err_files, reused=set(fresh))
    if data_read is not None:
        data_read(data)
    release_free_memory()  # reading Parquet leaves as much again in temporaries
    _tick(progress, "read datasets")
    return data


def release_free_memory() -> None:
    """Hand the heap's free memory back to the system (glibc's ``malloc_trim``; a no-op
    elsewhere). glibc keeps freed heap blocks resident (large temporary arrays too, once
    its mmap threshold has grown), so without the trim the figures are drawn on top of
    memory that nothing uses, and the report's peak varies from run to run."""
    import ctypes
    import gc

    gc.collect()
    try:
        ctypes.CDLL(None).malloc_trim(0)
    except (OSError, AttributeError):  # not glibc
        pass


# The columns of the QSM runs Fig. 6 and its facts use: the 10^5-row runs are read
# without the others.
QSM_COLUMNS_USED = ("rho0", "theta_p", "theta_q", "theta_qc", "l_q", "contact_state",
                    "ksm_contact_state", "err_theta_p")


def read_data(config: StudyConfig, out_dir: Path, ksm_files, err_files, reused=()) -> ReportData:
    """Read the Parquet files named (they exist, made from ``config``) into ``ReportData``."""
    import pandas as pd

    from core.datasets import parquet_diagnostics, parquet_metadata, variant_records
    from core.output import read_manifest
    from core.study_plan import PAPER_VARIANT

    entries = {e["file"]: e for e in read_manifest(out_dir)["files"]}
    for f in [*ksm_files, *err_files]:
        if entries.get(f, {}).get("config_sha256") != config.sha256:
            raise RuntimeError(f"{out_dir / f}: not made from {config.path} after the study ran")
    name = figure_mechanism(config)
    ksm, designs = read_ksm(config, out_dir, ksm_files)
    stored = {m: parquet_diagnostics(out_dir / f) for m, f in zip(config.mechanisms, ksm_files)}
    qsm, timings = {}, {"ksm": {}, "qsm": {}}
    for m, f in zip(config.mechanisms, ksm_files):
        t = entries[f]["timings"]
        timings["ksm"][m] = {"wall_s": t["wall_s"], "iterations": t["iterations"], "rows": entries[f]["rows"]}
    summary_file = next(f for f in err_files if f.startswith("error_"))
    variant_file = next((f for f in err_files if f.startswith("variants_")), None)
    for f in err_files:
        e = entries[f]
        if e.get("kind") != "qsm" or e.get("variant", PAPER_VARIANT) != PAPER_VARIANT:
            continue  # summaries, and the variants' runs (their summary is variant_file)
        qsm[e["step"]] = pd.read_parquet(out_dir / f, columns=list(QSM_COLUMNS_USED))
        timings["qsm"][e["step"]] = {"points": e["rows"], **e["timings"]}
    _, provenance = parquet_metadata(out_dir / summary_file)
    records, variant_prov = None, {}
    if variant_file is not None:
        records = variant_records(out_dir / variant_file)
        _, variant_prov = parquet_metadata(out_dir / variant_file)
    used = [{**entries[f], "reused": f in reused} for f in [*ksm_files, *err_files]]
    return ReportData(
        config=config, out_dir=out_dir,
        designs=designs, ksm=ksm, figure_mechanism=name, qsm=qsm,
        error_summary=pd.read_parquet(out_dir / summary_file), timings=timings,
        machine=provenance.get("machine", {}), files=used,
        distal_length=config.mechanisms[name].drawing.n,
        stored_diagnostics={m: d for m, d in stored.items() if d is not None},
        variant_records=records, variant_provenance=variant_prov,
        design_map=read_design_map(out_dir),
        validation=validation.read_validation(out_dir, config.mechanisms, config.sha256),
    )


def read_ksm(config: StudyConfig, out_dir: Path, ksm_files) -> tuple[dict, dict]:
    """(mechanism -> its KSM dataset table (pandas), mechanism -> its design vector)."""
    import pandas as pd

    ksm = {m: pd.read_parquet(out_dir / f) for m, f in zip(config.mechanisms, ksm_files)}
    return ksm, {m: mech.design.as_vector() for m, mech in config.mechanisms.items()}


def read_design_map(out_dir: Path):
    """The design map of ``out_dir`` (``design_map_figures.MapData``), or None if it has none."""
    if not has_design_map(out_dir):
        return None
    from core.report import design_map_figures
    try:
        return design_map_figures.load(out_dir)
    except (OSError, ValueError, KeyError) as exc:  # a broken map must not stop the paper's report
        import logging
        logging.getLogger(__name__).warning("design map in %s not shown: %s", out_dir, exc)
        return None


def as_sweep(df, p: np.ndarray):
    """A dataset table back as ``core.model.api.Sweep`` (for ``core.diagnostics``)."""
    from core.model import api

    rows = np.column_stack([np.asarray(df[c], dtype=float) for c in api.ROW_COLUMNS])
    return api.Sweep("ksm", p, np.ascontiguousarray(rows))


def run_checks(data: ReportData) -> None:
    """The computed checks the page quotes beside the datasets: design diagnostics per
    mechanism, the units reading (a KSM with torsional stiffnesses x 1000), the drawn
    actuator against Eq. (14), and one cold KSM solve timed."""
    from core.diagnostics import diagnose
    from core.model import api, layout
    from core.model.design import FingerDesign
    from core.model.errors import ModelError

    for m, df in data.ksm.items():
        data.diagnostics[m] = diagnose(as_sweep(df, data.designs[m]), data.designs[m])
    name, df = data.figure_mechanism, data.ksm[data.figure_mechanism]
    p = data.designs[name]
    before_grasp = np.asarray(df["contact_state"]) < 2
    data.units_check = {"nmm": float(np.max(np.abs(df["rho"] - df["rho0"])[before_grasp]))}
    d = FingerDesign.from_vector(p)
    nm = d.replace(**{k: getattr(d, k) * 1e3 for k in ("k_p", "k_1", "k_2", "k_3", "k_4")})
    try:
        s = api.ksm_sweep(nm, np.asarray(df["rho0"])[np.asarray(df["is_event"]) == 0])
        keep = s["contact_state"] < 2
        data.units_check["nm"] = float(np.max(np.abs(s["rho"] - s["rho0"])[keep]))
    except ModelError:
        data.units_check["nm"] = math.nan
    joints = layout.joint_paths(df["theta_p"].to_numpy(), df["theta_1"].to_numpy(), p)
    drawn = np.hypot(*(joints["attach"] - joints["ground"]).T)  # the bar "rho" of layout.LINKS
    data.layout_rho_deviation = float(np.max(np.abs(drawn - df["rho"].to_numpy())))
    data.timings["cold_solve"] = _time_cold_solve(p, float(df["rho0"].iloc[0]))


def _time_cold_solve(p: np.ndarray, rho0: float, repeats: int = 20) -> dict:
    """Median wall time [s] of the KSM for one configuration, rho0 [m], started from
    the rest configuration (no warm start from a neighbour; the kernel is compiled)."""
    from core.model import api

    grid = np.array([rho0])
    it = int(api.ksm_sweep(p, grid)["newton_iterations"][0])
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        api.ksm_sweep(p, grid)
        times.append(time.perf_counter() - t0)
    return {"rho0": rho0, "iterations": it, "wall_s": float(np.median(times))}


def _tick(progress: Progress | None, label: str) -> None:
    if progress is not None:
        progress(label)
