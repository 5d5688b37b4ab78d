"""``build_report``: the studies a report needs, its figures, tables and one HTML page.

Data flow: config -> studies (``core.studies``, written as Parquet + MCAP with
a manifest by the dataset layer) -> this module reads the Parquet files back
-> figures (``figures``) and tables (``tables``) -> ``DIR/report/index.html``.

``gather`` is the one place that obtains data. It reuses every run whose
manifest entry in ``DIR`` has the config's SHA-256 and whose file is intact
(same size and SHA-256), runs the missing studies (``sweep_study`` for the KSM
of every mechanism, ``error_study`` for Fig. 6, with the QSM variants of the
config's ``report.variants`` if it lists any), and then always reads the
Parquet files, so the page quotes exactly what the datasets hold. A design
map found in ``DIR/design_map/`` (``finger design-map``) adds its heatmaps.

The page, its figures (PNG + SVG), ``figures.pdf``, ``grasp.gif`` and
``facts.json`` (every number the text quotes, with its value and source) are
written into a temporary folder and swapped in for ``DIR/report`` at the end:
a failed build leaves the previous report intact.
"""
from __future__ import annotations

import html
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from core.config import StudyConfig, load_config
from core.output import OutputSession
from core.model.design import I_THPC
from core.report import validation

Progress = Callable[[str], None]
REPORT_DIR = "report"
FIGURE_DPI = 110
#: Figures of every page: stem -> title (in page order; each has a .png and a .svg).
FIGURES = {
    "fig4": "Fig. 4",
    "fig5": "Fig. 5",
    "fig6": "Fig. 6",
    "finger": "The finger drawn",
    "margins": "Ejection margins",
}
#: Figures of the QSM variants, when the config's ``report.variants`` lists any.
VARIANT_FIGURES = {
    "variants_step": "QSM variants: error against step",
    "variants_time": "QSM variants: error against wall time",
}
#: Figure of a design map, when ``DIR/design_map/`` holds one.
DESIGN_MAP_FIGURES = {"design_map": "Design map"}
#: What the paper says about each of its mechanisms of Fig. 5 (Sect. 3.3.2).
PAPER_SAYS = {
    "a": "closes one phalanx at a time; the configuration is set at (θpc, θqc)",
    "b": "follows (a), then enters the dark area by squeezing the compliant object",
    "c": "close to (a), but the first section is not exactly horizontal (slight coupling)",
    "d": "both phalanges close together: the second phalanx may touch first or poke the object",
}
#: Report stages after the data are gathered (for a progress bar's total), without the
#: optional figures (``report_stages`` adds them).
REPORT_STAGES = ("read datasets", "checks", *FIGURES, "grasp.gif", "figures.pdf", "index.html")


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


# --------------------------------------------------------------------------
# Gathering the data
# --------------------------------------------------------------------------
def figure_mechanism(config: StudyConfig) -> str:
    """The mechanism of Figs. 4 and 6: the error study's default (a, else the first)."""
    from core.studies import DEFAULT_ERROR_MECHANISM
    return DEFAULT_ERROR_MECHANISM if DEFAULT_ERROR_MECHANISM in config.mechanisms else next(iter(config.mechanisms))


def report_variants(config: StudyConfig) -> list[str] | None:
    """The QSM variants the report compares: the config's ``report.variants``, the
    paper's first (Fig. 6 needs it); None when the config lists none."""
    if not config.report_variants:
        return None
    from core.studies import PAPER_VARIANT
    return [PAPER_VARIANT, *(v for v in config.report_variants if v != PAPER_VARIANT)]


def needed_files(config: StudyConfig) -> tuple[list[str], list[str]]:
    """Parquet files the report needs: (KSM of every mechanism, error study of Fig. 6
    with the variants' runs and summary if the config asks for variants)."""
    from core.studies import planned_error_files, planned_sweep_files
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


def page_figures(config: StudyConfig, out_dir: Path) -> dict[str, str]:
    """Every figure the page of ``config`` built in ``out_dir`` has: stem -> title."""
    figures = dict(FIGURES)
    if config.report_variants:
        figures.update(VARIANT_FIGURES)
    if has_design_map(out_dir):
        figures.update(DESIGN_MAP_FIGURES)
    figures.update(validation.page_figure(out_dir, config.mechanisms, config.sha256))
    return figures


def report_stages(config: StudyConfig, out_dir: Path) -> tuple[str, ...]:
    """The progress labels after the data are gathered, optional figures included."""
    return ("read datasets", "checks", *page_figures(config, out_dir), "grasp.gif",
            "figures.pdf", "index.html")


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
    from core.studies import error_study_ticks

    ksm, err = needed_files(config)
    fresh = reusable_files(config, Path(out_dir))
    n = 2 * sum(f not in fresh for f in ksm)
    if any(f not in fresh for f in err):
        n += error_study_ticks(config, figure_mechanism(config), variants=report_variants(config),
                               variant_runs=False)
    return n + len(report_stages(config, Path(out_dir)))


def gather(config: StudyConfig, out_dir: Path, *, overwrite: bool = False,
           progress: Progress | None = None) -> ReportData:
    """The report's data: reuse the runs of ``out_dir`` made from this config, run
    the missing studies there, then read every needed Parquet file."""
    from core import kernels, studies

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
    studies.compile_in_children(report_variants(config) or [],
                                groups=("ksm", "qsm") if run_errors else ("ksm",), wait_for=("ksm",))
    if missing:
        studies.sweep_study(config, out_dir, mechanisms=missing, model="ksm", exact=True,
                            overwrite=overwrite, progress=progress)
    if run_errors:
        # The page needs the variants' summary only: their per-run datasets (as large as
        # the paper's, 10^5 rows at 0.2 um) are `finger error-study --variants`'s.
        studies.error_study(config, out_dir, mechanism=name, overwrite=overwrite,
                            progress=progress, variants=report_variants(config),
                            variant_runs=False)
    release_free_memory()  # the studies' arrays, before the datasets are read back
    data = read_data(config, out_dir, ksm_files, err_files, reused=set(fresh))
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
    from core.studies import PAPER_VARIANT

    entries = {e["file"]: e for e in read_manifest(out_dir)["files"]}
    for f in [*ksm_files, *err_files]:
        if entries.get(f, {}).get("config_sha256") != config.sha256:
            raise RuntimeError(f"{out_dir / f}: not made from {config.path} after the study ran")
    name = figure_mechanism(config)
    ksm = {m: pd.read_parquet(out_dir / f) for m, f in zip(config.mechanisms, ksm_files)}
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
        designs={m: mech.design.as_vector() for m, mech in config.mechanisms.items()},
        ksm=ksm, figure_mechanism=name, qsm=qsm,
        error_summary=pd.read_parquet(out_dir / summary_file), timings=timings,
        machine=provenance.get("machine", {}), files=used,
        distal_length=config.mechanisms[name].drawing.n,
        stored_diagnostics={m: d for m, d in stored.items() if d is not None},
        variant_records=records, variant_provenance=variant_prov,
        design_map=read_design_map(out_dir),
        validation=validation.read_validation(out_dir, config.mechanisms, config.sha256),
    )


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
    drawn = [layout.link_lengths(layout.joint_positions(a, b, p))["rho"]
             for a, b in zip(df["theta_p"], df["theta_1"])]
    data.layout_rho_deviation = float(np.max(np.abs(np.array(drawn) - np.asarray(df["rho"]))))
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


# --------------------------------------------------------------------------
# Figures
# --------------------------------------------------------------------------
def finger_poses(df) -> list[dict]:
    """Open configuration (first row), each contact event, end of sweep."""
    from core.report.tables import STATE_NAMES, event_rows

    rows = [0, *event_rows(df), len(df) - 1]
    poses = []
    for k, i in enumerate(rows):
        title = ("open" if k == 0 else "end of sweep" if i == len(df) - 1
                 else STATE_NAMES[int(df["contact_state"].iloc[i])] + " established")
        l_q = float(df["l_q"].iloc[i])
        poses.append({"th_p": float(df["theta_p"].iloc[i]), "th_1": float(df["theta_1"].iloc[i]),
                      "l_q": l_q if l_q > 0 else None,
                      "title": f"{title}\nρ0 = {df['rho0'].iloc[i] * 1e3:.3f} mm"})
    return poses


def make_figures(data: ReportData, folder: Path, progress: Progress | None = None) -> dict[str, list[str]]:
    """Write every figure into ``folder`` (PNG + SVG each, figures.pdf, grasp.gif).
    Returns stem -> file names written."""
    from matplotlib.backends.backend_pdf import PdfPages

    from core.report import figures as F
    from core.report.tables import EJECTION_TOL_N

    name = data.figure_mechanism
    df, p = data.ksm[name], data.designs[name]
    errors = {step: (q["rho0"].to_numpy(), q["err_theta_p"].to_numpy()) for step, q in data.qsm.items()}
    limits = F.finger_limits(df, p, data.distal_length)
    makers = {
        "fig4": lambda: F.plot_fig4(df, title=f"Fig. 4: mechanism ({name}), configuration and actuator length"),
        "fig5": lambda: F.plot_fig5(data.ksm, p),
        "fig6": lambda: F.plot_fig6(errors, stages=df),
        "finger": lambda: F.plot_finger_sequence(finger_poses(df), p, distal_length=data.distal_length,
                                                 limits=limits),
        "margins": lambda: F.plot_margins(data.ksm, tolerance=EJECTION_TOL_N),
    }
    if data.variant_records is not None:
        from core.report import variant_figures as V
        makers["variants_step"] = lambda: V.plot_error_vs_step(data.variant_records)
        makers["variants_time"] = lambda: V.plot_error_vs_wall_time(data.variant_records)
    if data.design_map is not None:
        from core.report import design_map_figures as D
        makers["design_map"] = lambda: D.plot_design_map(data.design_map)
    if data.validation:
        makers[validation.STEM] = validation.figure_maker(data.validation)
    written = {}
    pdf_tmp = folder / "figures.pdf"
    with PdfPages(pdf_tmp, metadata={"Title": "finger report figures", "CreationDate": None}) as pdf:
        for stem, make in makers.items():
            fig = make()
            fig.savefig(folder / f"{stem}.png", dpi=FIGURE_DPI)
            # The layout is settled by the first save; solving it again for the
            # SVG and PDF pages would only repeat the text measurements.
            fig.set_layout_engine("none")
            fig.savefig(folder / f"{stem}.svg", metadata={"Date": None})
            pdf.savefig(fig)
            F.close(fig)
            written[stem] = [f"{stem}.png", f"{stem}.svg"]
            _tick(progress, stem)
        F.animate_grasp(df, p, folder / "grasp.gif", distal_length=data.distal_length)
        written["grasp"] = ["grasp.gif"]
        _tick(progress, "grasp.gif")
    written["pdf"] = ["figures.pdf"]
    _tick(progress, "figures.pdf")
    return written


# --------------------------------------------------------------------------
# The page
# --------------------------------------------------------------------------
CSS = """
body { font-family: system-ui, -apple-system, 'Segoe UI', sans-serif; max-width: 1150px; margin: 2em auto;
       padding: 0 1em; color: #222; line-height: 1.45; }
h1 { font-size: 1.6em; } h2 { margin-top: 2em; border-bottom: 1px solid #ccc; }
figure { margin: 1em 0; } figure img { max-width: 100%; border: 1px solid #eee; }
figcaption { font-size: 0.92em; color: #333; }
table { border-collapse: collapse; font-size: 0.85em; margin: 0.6em 0; }
th, td { border: 1px solid #ccc; padding: 3px 6px; text-align: left; vertical-align: top; }
th { background: #f3f3f3; } tr.flag td { background: #fde2e2; }
.note { font-size: 0.85em; color: #555; } code { font-size: 0.9em; }
"""


def _e(text) -> str:
    return html.escape(str(text), quote=True)


def _figure(stem: str, caption: str, alt: str, files: dict) -> str:
    links = " ".join(f'<a href="{_e(f)}">{_e(f.rsplit(".", 1)[1].upper())}</a>' for f in files[stem])
    return (f'<figure id="{stem}"><img src="{_e(stem)}.png" alt="{_e(alt)}">'
            f"<figcaption>{caption} <span class=\"note\">[{links}]</span></figcaption></figure>")


def _table(t) -> str:
    head = "".join(f"<th>{_e(h)}</th>" for h in t.header)
    body = []
    for i, row in enumerate(t.rows):
        cls = ' class="flag"' if t.flags and t.flags[i] else ""
        body.append(f"<tr{cls}>" + "".join(f"<td>{_e(c)}</td>" for c in row) + "</tr>")
    note = f'<p class="note">{_e(t.note)}</p>' if t.note else ""
    return f"<h3>{_e(t.title)}</h3><table><tr>{head}</tr>{''.join(body)}</table>{note}"


def _has(facts, key) -> bool:
    return key in facts.items and facts.items[key].text != "n/a"


def fig4_text(facts, data) -> str:
    """What Fig. 4 shows, in computed numbers."""
    f, name = facts, data.figure_mechanism
    p = data.designs[name]
    parts = [f"Mechanism ({_e(name)}), ρ0 from {f['fig4.rho0_start']} to {f['fig4.rho0_stop']}, exact KSM. "]
    if _has(f, "fig4.free_max_rho_gap"):
        parts.append(
            f"<b>No contact</b> (white, until ρ0 = {f['fig4.first_contact_rho0']}): ρ = ρ0 within "
            f"{f['fig4.free_max_rho_gap']}; θp closes from {f['fig4.free_theta_p_from']} to "
            f"{f['fig4.free_theta_p_to']} while θq changes by {f['fig4.free_theta_q_change']}. "
            f"The curve is not a line: θp departs from its chord by up to {f['fig4.free_theta_p_off_chord']}. ")
    if _has(f, "fig4.first_theta_p_dev"):
        parts.append(
            f"<b>First contact</b> (pale grey, from ρ0 = {f['fig4.first_contact_rho0']}): θp stays within "
            f"{f['fig4.first_theta_p_dev']} of θpc = {p[I_THPC]:.4f} rad while θq closes from "
            f"{f['fig4.first_theta_q_from']} to {f['fig4.first_theta_q_to']}; |ρ - ρ0| stays below "
            f"{f['fig4.first_max_rho_gap']}. ")
    if _has(f, "fig4.both_theta_p_change"):
        parts.append(
            f"<b>Both contacts</b> (dark grey, from ρ0 = {f['fig4.second_contact_rho0']}): the configuration is "
            f"set (θp changes by {f['fig4.both_theta_p_change']}, θq by {f['fig4.both_theta_q_change']}, "
            f"ρ by {f['fig4.both_rho_change']}); at the end ρ0 - ρ = {f['fig4.end_rho_gap']} and the actuator "
            f"pushes with k_ρ (ρ0 - ρ) = {f['fig4.end_actuator_force']} (k_ρ = {f['fig4.k_rho']}). ")
    parts.append("The paper describes the same three stages (Sect. 3.3.2). Contact events (vertical lines) are "
                 "located exactly and inserted as rows. Angles in rad, lengths in mm.")
    return "".join(parts)


def fig5_text(facts, data) -> str:
    """What Fig. 5 shows: one sentence per mechanism, with what the paper says of it."""
    f = facts
    items = []
    for m, mech in data.config.mechanisms.items():
        k = f"fig5.{m}."
        said = f" <i>Paper: {_e(PAPER_SAYS[m])}.</i>" if m in PAPER_SAYS else ""
        items.append(
            f"<li><b>({_e(m)})</b> {_e(mech.description)}: before the first contact θq changes by "
            f"{f[k + 'free_theta_q_change']} while θp changes by {f[k + 'free_theta_p_change']} "
            f"(closing: {_e(f[k + 'closing'])}; second phalanx reaches the object first: {_e(f[k + 'second_first'])}, "
            f"smallest clearance θqc - θq before the first contact {f[k + 'clearance']}); "
            f"the second contact is established at ({f[k + 'second_contact_theta_p']}, {f[k + 'second_contact_theta_q']}); "
            f"the path ends at ({f[k + 'end_theta_p']}, {f[k + 'end_theta_q']}), reaching {f[k + 'beyond_theta_pc']} "
            f"beyond θpc, and passes within {f[k + 'distance_to_point']} of the point.{said}</li>")
    return (f"The areas are computed from the contact conditions of Sect. 3.3.1 on a grid (θp ≥ θpc; "
            f"θq ≥ θqc(θp), reading R4): white no contact, pale grey first contact, dark grey both. "
            f"The point (θpc, θqc) = ({f['fig5.theta_pc']}, {f['fig5.theta_qc']}). θq is relative to the first "
            f"phalanx. The inset zooms on the point.<ul>{''.join(items)}</ul>")


def fig6_text(facts, data) -> str:
    """What Fig. 6 shows: the QSM error per step, before and at the contacts."""
    f, name = facts, data.figure_mechanism
    from core.report.tables import step_key
    items = []
    for step in sorted(data.qsm, reverse=True):
        k = f"fig6.{step_key(step)}."
        switch = ""
        if _has(f, k + "first_switch_rho0"):
            switch = (f"; the QSM establishes the first contact at ρ0 = {f[k + 'first_switch_rho0']}, where the error "
                      f"goes from {f[k + 'first_switch_before']} to {f[k + 'first_switch_after']} and the finger enters "
                      f"the object by l_p (θp - θpc) = {f[k + 'first_penetration']}")
        if _has(f, k + "second_penetration"):
            switch += f"; at the second contact by l_q (θq - θqc) = {f[k + 'second_penetration']}"
        items.append(f"<li>Δρ0 = {_e(step_key(step))} ({f[k + 'steps']} steps): largest error before the first "
                     f"contact {f[k + 'before_contact']}{switch}; {f[k + 'final']} at the end "
                     f"(largest {f[k + 'max']}).</li>")
    ratio = ""
    if _has(f, "fig6.ratio_min"):
        ratio = (f" Dividing the step by {f['fig6.step_ratio']} divides the final error by {f['fig6.ratio_min']} "
                 f"to {f['fig6.ratio_max']}: the paper's QSM is first order in Δρ0.")
    return (f"|θp(QSM) - θp(KSM)| [rad] along ρ0 for mechanism ({_e(name)}), log scale; the KSM is solved exactly at "
            f"every QSM point. Exact zeros (the start point) are not drawn.<ul>{''.join(items)}</ul>"
            f"As the paper says, the error grows while θp moves (no contact) and hardly once it is set; the "
            f"end-of-step contact test lets the finger enter the object by up to about l_i Δθ_i in one step, "
            f"which also resets the error (θp is then held at θpc).{ratio}")


def finger_text(data) -> str:
    """Caption of the finger drawing."""
    return ("The finger drawn from the geometric construction of every joint (<code>core.model.layout</code>, "
            "reading R12, docs/reading.md): proximal phalanx (blue) with the pivot of link d at (e, g) in its frame, the four-bar "
            "a (grey), b (orange), c (green), d (red), the actuator ρ (thick blue) from its fixed end to its "
            "attachment on the line of d, the object points p_c, q_c (grey squares) and the finger's contact "
            f"points x_p, x_q (stars), at the open configuration, at each contact event and at the end of the sweep. "
            f"The second phalanx is drawn n = {data.distal_length * 1e3:g} mm long. Tested: constant link lengths, "
            "the actuator length equals Eq. (14) and the four-bar angles equal Eq. (12) to 1e-12. Axes in mm.")


def margins_text(data, facts) -> str:
    bad = [m for m, d in data.diagnostics.items() if d.ejected]
    state = ("no margin turns negative in any mechanism" if not bad
             else "negative margins (flagged in red) for mechanism(s) " + ", ".join(f"({m})" for m in bad))
    return (f"Ejection margins −f_n [N] (Eq. 22) of each contact along each KSM sweep, from the datasets' "
            f"margin_p and margin_q columns: {state}.")


def variants_text(facts, data) -> str:
    """What the variant study shows, in computed numbers (``tables.variant_facts``)."""
    from core.variant_study import fitted_orders

    f = facts
    orders = ", ".join(f"{_e(v)} {f[f'variants.{v}.order']}" for v in fitted_orders(data.variant_records))
    parts = [f"The {f['variants.count']} QSM variants of the config's <code>report.variants</code> run at every "
             f"step of <code>qsm.steps</code>, down to {f['variants.finest_step']} ({f['variants.finest_steps']} steps), "
             f"on mechanism ({_e(data.figure_mechanism)}), each against the exact KSM at its points "
             f"(<code>variants_{_e(data.figure_mechanism)}.parquet</code>); the whole variant study took "
             f"{f['variants.study_s']}, so no step is left out (the report keeps the summary; each variant's run, "
             f"point by point, is written by <code>finger error-study --variants</code>). Fitted orders of "
             f"the largest th_p error: {orders}. "]
    if _has(f, "variants.target.max_error"):
        parts.append(
            f"With <b>event + corrector</b> at Δρ0 = {f['variants.target.step']} ({f['variants.target.steps']} steps) "
            f"the th_p error stays below {f['variants.target.max_error']} over the whole sweep (the paper's QSM: "
            f"{f['variants.target.paper_max_error']}; at the end {f['variants.target.end_error']}), at "
            f"{f['variants.target.cost_ratio']} times the paper-QSM cost per step ({f['variants.target.wall']} "
            f"against {f['variants.target.paper_wall']} per run): the target of below 1e-6 rad at most 3 times "
            f"the cost is {f['variants.target.met']}. ")
    parts.append("event locates a contact inside the step and splits the step there, so no penetration enters; "
                 "corrector adds one Newton iteration on S = 0 per step (K_M at the prediction), so errors stop "
                 "accumulating; heun replaces the Euler predictor by a second-order one and keeps the paper's "
                 "end-of-step contact test.")
    return "".join(parts)


def variant_step_caption() -> str:
    return ("Largest |θp(QSM) − θp(KSM)| over the sweep [rad] against the step Δρ0 [mm], log-log, one line "
            "per variant with its fitted order in the legend. The dashed line is the exact KSM reference's own "
            "error on each grid (measured: 3 more Newton iterations at each row), the dotted line the 1e-8 rad "
            "floor below which errors are left out of the fits. Exact zeros are drawn at 1e-16 rad.")


def variant_time_caption() -> str:
    return ("The same errors against the measured wall time of one run [s] (the compiled stepping loop, "
            "median of at least 3 timed runs, warm): each point is one step size; a variant to the lower left of another "
            "buys its accuracy more cheaply.")


def design_map_text(facts, data) -> str:
    """What the design map shows (``tables.design_map_facts``)."""
    f, m = facts, data.design_map
    axes = " × ".join(f"{_e(a.name)} from {f[f'map.axis{k}.from']} to {f[f'map.axis{k}.to']} "
                      f"({f[f'map.axis{k}.n']} values{', log' if a.spacing == 'log' else ''})"
                      for k, a in enumerate(m.axes))
    shown = "" if len(m.axes) <= 2 else " The heatmaps show the first two quantities at the first value of the others."
    return (f"The design map in <code>{_e(data.out_dir)}/design_map/</code> (<code>finger design-map</code>): "
            f"{f['map.designs']} of {f['map.expected']} designs around mechanism ({_e(m.mechanism)}), {axes}; "
            f"each design runs the exact KSM over ρ0 up to {m.rho0_stop * 1e3:g} mm. Closing sequence: "
            f"{f['map.class.sequential']} sequential, {f['map.class.coupled']} coupled, "
            f"{f['map.class.simultaneous']} simultaneous, {f['map.failed']} failed; the second phalanx reaches "
            f"the object first in {f['map.second_first']} and {f['map.no_contact']} never touch it. The grasp force "
            f"−(f_np + f_nq) at the last ρ0 ranges from {f['map.grasp_min']} to {f['map.grasp_max']}, the first "
            f"contact from ρ0 = {f['map.first_min']} to {f['map.first_max']}. The star marks the base mechanism; "
            f"grey cells failed or never touch.{shown}")


def render_html(data: ReportData, facts, tables: dict, files: dict) -> str:
    """The single offline page: text, figures (PNG beside it), tables."""
    cfg = data.config
    used = "".join(
        f"<tr><td>{_e(e['file'])}</td><td>{_e(e.get('kind', ''))}</td><td>{_e(e.get('mechanism', ''))}</td>"
        f"<td>{_e(e.get('step_label') or '')}</td><td>{_e(e.get('rows', ''))}</td>"
        f"<td>{'reused' if e['reused'] else 'computed now'}</td><td><code>{_e(str(e.get('sha256', ''))[:16])}</code></td></tr>"
        for e in data.files)
    body = [
        "<h1>Quasi-static modelling of a 2-DOF underactuated finger: the paper's results reproduced</h1>",
        f"<p>Quennouelle &amp; Gosselin (2011), Mechanical Sciences 2, 73-81, doi:10.5194/ms-2-73-2011. "
        f"Config <code>{_e(cfg.path)}</code> (SHA-256 <code>{_e(cfg.sha256)}</code>), "
        f"{len(cfg.mechanisms)} mechanism(s), sweep ρ0 {cfg.sweep.rho0_start * 1e3:g}..{cfg.sweep.rho0_stop * 1e3:g} mm "
        f"({cfg.sweep.points} points). All figures: <a href=\"figures.pdf\">figures.pdf</a>; every number quoted: "
        f"<a href=\"facts.json\">facts.json</a>.</p>",
        "<h2>Fig. 4: the three stages of the grasp</h2>",
        _figure("fig4", fig4_text(facts, data), "theta_p, theta_q and rho against rho0", files),
        "<h2>Fig. 5: the mechanisms in the (θp, θq) plane</h2>",
        _figure("fig5", fig5_text(facts, data), "paths of the mechanisms in the theta_p, theta_q plane", files),
        "<h2>Fig. 6: QSM against KSM</h2>",
        _figure("fig6", fig6_text(facts, data), "QSM discrepancy in theta_p against rho0", files),
        "<h2>The finger</h2>",
        _figure("finger", finger_text(data), "the finger drawn at the open configuration, the contacts and the end", files),
        f'<figure id="grasp"><img src="grasp.gif" alt="animation of the grasp"><figcaption>The grasp of mechanism '
        f"({_e(data.figure_mechanism)}) along the sweep (animated GIF).</figcaption></figure>",
        *_variant_section(data, facts, tables, files),
        "<h2>Contact events</h2>", _table(tables["events"]),
        "<h2>Design diagnostics</h2>", _table(tables["diagnostics"]),
        "<h2>Ejection margins</h2>",
        _figure("margins", margins_text(data, facts), "ejection margins along rho0", files),
        _table(tables["margins"]),
        *_design_map_section(data, facts, files),
        *validation.validation_section(data.validation, tables, files, _e, _figure, _table),
        "<h2>Timings</h2>", _table(tables["timings"]),
        "<h2>Paper vs tool</h2>", _table(tables["paper"]),
        "<h2>Data</h2><p>Read from the Parquet files of <code>" + _e(data.out_dir) + "</code> "
        "(each listed in its <code>manifest.json</code> with the config's SHA-256; an MCAP recording of each run sits beside it).</p>"
        "<table><tr><th>file</th><th>kind</th><th>mechanism</th><th>step</th><th>rows</th><th>this build</th>"
        f"<th>SHA-256</th></tr>{used}</table>",
    ]
    from core import __version__
    return ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            "<title>finger report</title><style>" + CSS + "</style></head><body>\n"
            + "\n".join(body)
            + f"\n<p class=\"note\">Generated by finger {_e(__version__)}.</p></body></html>\n")


def _variant_section(data: ReportData, facts, tables: dict, files: dict) -> list[str]:
    """The QSM variants beyond the paper: two figures, the sentence, the table (none without variants)."""
    if data.variant_records is None:
        return []
    return ["<h2>Beyond the paper: QSM variants</h2>", f"<p>{variants_text(facts, data)}</p>",
            _figure("variants_step", variant_step_caption(), "QSM variant error against step", files),
            _figure("variants_time", variant_time_caption(), "QSM variant error against wall time", files),
            _table(tables["variants"])]


def _design_map_section(data: ReportData, facts, files: dict) -> list[str]:
    """The design map's heatmaps and what they show (none without a map in DIR)."""
    if data.design_map is None:
        return []
    return ["<h2>Design map</h2>",
            _figure("design_map", design_map_text(facts, data),
                    "closing class, th_q change, first-contact rho0 and grasp force over the map", files)]


def collect_facts(data: ReportData):
    """Every number the page's text quotes (``tables.Facts``)."""
    from core.report import tables as T

    facts = T.Facts()
    name = data.figure_mechanism
    T.fig4_facts(facts, data.ksm[name], data.designs[name], name)
    T.fig5_facts(facts, data.ksm, data.designs, data.diagnostics)
    T.fig6_facts(facts, data.qsm, name, data.designs[name])
    if data.variant_records is not None:
        T.variant_facts(facts, data.variant_records, name, data.variant_provenance)
    if data.design_map is not None:
        T.design_map_facts(facts, data.design_map)
    return facts


def make_tables(data: ReportData, facts) -> dict:
    from core.report import tables as T

    errata = T.read_errata(Path(__file__).resolve().parents[2] / "docs" / "errata.md")
    out = {"events": T.events_table(data), "margins": T.margins_table(data),
           "diagnostics": T.diagnostics_table(data),
           "timings": T.timing_table(data), "paper": T.paper_vs_tool_table(data, facts, errata)}
    if data.variant_records is not None:
        out["variants"] = T.variants_table(data)
    if data.validation:
        out["validation"] = T.validation_table(facts, data.validation, validation.COMMAND_DISPLAY)
    return out


# --------------------------------------------------------------------------
# Entry point
# --------------------------------------------------------------------------
def build_report(config_path, out_dir, progress: Progress | None = None, *,
                 overwrite: bool = False) -> Path:
    """Run or reuse the studies of ``config_path`` in ``out_dir`` and write
    ``out_dir/report/index.html`` with its figures. Returns the page's path.

    ``overwrite`` lets the studies replace files of an earlier run made from
    another config (refused otherwise, before any work); each study is committed
    as it completes (``core.output``), so a later failure keeps them for the next
    report. The report folder is built in the run's staging folder and replaces the
    previous one in one commit, only once it is complete.
    """
    config = load_config(config_path)
    out_dir = Path(out_dir)
    data = gather(config, out_dir, overwrite=overwrite, progress=progress)
    run_checks(data)
    _tick(progress, "checks")
    return write_report(out_dir, data, progress, figures=make_figures, facts=collect_facts,
                        tables=make_tables, html=render_html)


def write_report(out_dir: Path, data, progress: Progress | None, *, figures, facts, tables, html) -> Path:
    """Write ``out_dir/report`` from ``data``: ``figures(data, folder, progress)`` -> files
    written, ``facts(data)`` -> ``tables.Facts`` (facts.json), ``tables(data, facts)``,
    ``html(data, facts, tables, files)`` (index.html). Built in the run's staging folder
    and committed in one step (``core.output``) once complete: a failed build leaves the
    previous report intact. Returns the page's path (also the linkage report's,
    ``core.report.linkage_report``)."""
    with OutputSession(out_dir, overwrite=True, study=None) as session:
        tmp = session.stage_folder(REPORT_DIR)
        files = figures(data, tmp, progress)
        quoted = facts(data)
        made = tables(data, quoted)
        (tmp / "facts.json").write_text(json.dumps(quoted.as_dict(), indent=1, sort_keys=True) + "\n",
                                        encoding="utf-8")
        (tmp / "index.html").write_text(html(data, quoted, made, files), encoding="utf-8")
        _tick(progress, "index.html")
        session.commit()
    return out_dir / REPORT_DIR / "index.html"


def _tick(progress: Progress | None, label: str) -> None:
    if progress is not None:
        progress(label)


__all__ = ["build_report", "gather", "read_data", "planned_steps", "page_figures", "ReportData"]
