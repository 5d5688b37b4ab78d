"""``finger report CONFIG`` for a linkage config (docs/linkage.md): the paper report's
counterpart for any planar linkage-driven finger.

Data flow as in ``core.report.build``: the studies (``core.linkage_study``: the
exact KSM of every mechanism, the QSM error study of the first at the config's
``qsm.steps``) are reused from ``DIR`` when its manifest lists them with the
config's SHA-256 and intact files (``build.reusable_files``), the missing ones
run and are written there as ``finger sweep`` and ``finger error-study`` would;
then every figure, table and quoted number is made from the Parquet files read
back (the KSM rows the drawings need are rebuilt from the dataset columns by
``rows_from_table``).

The page ``DIR/report/index.html`` shows, per mechanism, the phalanx angles and
the actuator against the command (Fig. 4 style), the linkage at rest and at the
end of the sweep, its closing sequence and an animated GIF of the grasp; for all
mechanisms the path in the plane of the first two phalanx angles by contact state
(Fig. 5 style); the QSM error of every phalanx angle for each step (Fig. 6 style);
tables of the contact events, the grasp forces, the QSM errors and the linkages.
Figures are written as PNG and SVG, all of them in ``figures.pdf``, every number
the page quotes in ``facts.json``; the folder is built under a temporary name
and swapped in when complete (``build.write_report``). Display units: commands and
angles in mm / deg as a designer reads them, QSM errors in rad, forces in N.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from core.report import validation
from core.report.build import (
    CSS, Progress, _e, _figure, _table, _tick, release_free_memory, reusable_files, write_report,
)

DEG = 180.0 / np.pi


# --------------------------------------------------------------------------
# What the page needs
# --------------------------------------------------------------------------
def figure_mechanism(cfg) -> str:
    """The mechanism of the error study (Fig. 6): the config's first."""
    return next(iter(cfg.mechanisms))


def needed_files(cfg) -> tuple[list[str], list[str]]:
    """Parquet files the page reads: (KSM of every mechanism, QSM runs and summary of the
    error study of the first mechanism)."""
    from core.linkage_study import planned_runs

    m = figure_mechanism(cfg)
    ksm = [f"{s}.parquet" for s in planned_runs(cfg, None, "ksm", None, True)]
    err = [f"{s}.parquet" for s in planned_runs(cfg, [m], "qsm", None, True)] + [f"error_{m}.parquet"]
    return ksm, err


def page_figures(cfg, out_dir=None) -> dict[str, str]:
    """Every figure of the page (stem -> title), in page order; each has .png and .svg
    (with ``out_dir``, the MuJoCo comparison's when DIR has one)."""
    ms = list(cfg.mechanisms)
    figs = {f"fig4_{m}": f"Configuration and actuator: {m}" for m in ms}
    figs["fig5"] = "Paths in the plane of the first two phalanx angles"
    figs["fig6"] = f"QSM against KSM: {figure_mechanism(cfg)}"
    figs.update({f"poses_{m}": f"The linkage drawn: {m}" for m in ms})
    figs.update({f"closing_{m}": f"Closing sequence: {m}" for m in ms})
    figs.update(validation.page_figure(out_dir, ms, cfg.sha256))
    return figs


def gif_name(m: str) -> str:
    return f"grasp_{m}.gif"


def report_stages(cfg, out_dir=None) -> tuple[str, ...]:
    return ("read datasets", *page_figures(cfg, out_dir), *(gif_name(m) for m in cfg.mechanisms),
            "figures.pdf", "index.html")


def planned_steps(cfg, out_dir) -> int:
    """How many times ``build_linkage_report`` calls ``progress`` (a bar's total)."""
    ksm, err = needed_files(cfg)
    fresh = reusable_files(cfg, Path(out_dir))
    n = 2 * sum(f not in fresh for f in ksm)
    if any(f not in fresh for f in err):
        n += len(cfg.qsm_steps)
    return n + len(report_stages(cfg, out_dir))


# --------------------------------------------------------------------------
# Gathering the data
# --------------------------------------------------------------------------
@dataclass
class LinkageReportData:
    """Everything the page shows (SI units). ``ksm``: mechanism -> ``LinkageRun`` rebuilt
    from ``ksm_<m>.parquet`` (rows, named columns, diagnostics); ``tables``: the same as
    pandas tables; ``qsm``: step -> table of ``qsm_<m>_<step>.parquet``."""

    config: object
    out_dir: Path
    ksm: dict
    tables: dict
    qsm: dict
    error_summary: object
    figure_mechanism: str
    files: list  # manifest entries of the files used, with "reused": bool
    validation: dict = field(default_factory=dict)  # core.report.validation: validate_<m>.parquet


def read_columns(path) -> dict:
    """A linkage dataset's columns: name -> (values, unit, description) (``LinkageRun.columns``)."""
    import pyarrow.parquet as pq

    table = pq.read_table(str(path))
    out = {}
    for f, col in zip(table.schema, table.columns):
        meta = f.metadata or {}
        out[f.name] = (col.to_numpy(), meta.get(b"unit", b"").decode(), meta.get(b"description", b"").decode())
    return out


def rows_from_table(cfg, cl, columns: dict) -> np.ndarray:
    """The KSM rows (``core.model.linkage.ksm.R_*``) of a run from its dataset columns: the
    command, event flag, iterations, residual, state, every tree joint's angle, and the
    frozen material point of each established stick contact (its base-frame position
    taken back into its phalanx's frame; the others are not used by a drawing: zero)."""
    from core.model.linkage import ksm, layout
    from core.model.linkage.arrays import STICK

    lk, names = cl.linkage, cl.names
    c = {k: v[0] for k, v in columns.items()}
    m = lk.tj_parent.shape[0]
    rows = np.zeros((len(c["contact_state"]), ksm.row_width(lk)))
    rows[:, ksm.R_U] = c[cfg.command]
    rows[:, ksm.R_EVENT] = c["is_event"]
    rows[:, ksm.R_ITER] = c["newton_iterations"]
    rows[:, ksm.R_RES] = c["residual_norm"]
    rows[:, ksm.R_STATE] = c["contact_state"]
    for k, j in enumerate(names.tree_joints):
        rows[:, ksm.R_Q + k] = c[f"angle_{j}"]
    state = c["contact_state"].astype(np.int64)
    for i, name in enumerate(names.contacts):
        if lk.ct_model[i] != STICK:
            continue
        b = int(lk.ct_body[i])
        for r in np.flatnonzero(state >> i & 1):
            f = layout.frame(lk, rows[r, ksm.R_Q:ksm.R_Q + m], {})
            ct, st = np.cos(f.theta[b]), np.sin(f.theta[b])
            d = np.array([c[f"x_{name}"][r], c[f"y_{name}"][r]]) - f.origin[b]
            rows[r, ksm.R_Q + m + 2 * i:ksm.R_Q + m + 2 * i + 2] = (ct * d[0] + st * d[1], -st * d[0] + ct * d[1])
    return rows


def gather(cfg, out_dir: Path, *, overwrite: bool = False, progress: Progress | None = None) -> LinkageReportData:
    """Reuse the runs of ``out_dir`` made from this config, run the missing studies there
    (as ``finger sweep`` and ``finger error-study``), then read every needed Parquet file."""
    from core import linkage_study as S

    out_dir = Path(out_dir)
    name = figure_mechanism(cfg)
    ksm_files, err_files = needed_files(cfg)
    fresh = reusable_files(cfg, out_dir)
    missing = [m for m, f in zip(cfg.mechanisms, ksm_files) if f not in fresh]
    if missing:
        S.sweep_study(cfg, out_dir, mechanisms=missing, model="ksm", overwrite=overwrite, progress=progress)
    if any(f not in fresh for f in err_files):
        S.error_study(cfg, out_dir, mechanism=name, overwrite=overwrite, progress=progress)
    release_free_memory()
    data = read_data(cfg, out_dir, ksm_files, err_files, reused=set(fresh))
    _tick(progress, "read datasets")
    return data


def read_data(cfg, out_dir: Path, ksm_files, err_files, reused=()) -> LinkageReportData:
    import pandas as pd

    from core.linkage_study import LinkageRun, diagnose
    from core.output import read_manifest

    entries = {e["file"]: e for e in read_manifest(out_dir)["files"]}
    for f in [*ksm_files, *err_files]:
        if entries.get(f, {}).get("config_sha256") != cfg.sha256:
            raise RuntimeError(f"{out_dir / f}: not made from {cfg.path} after the study ran")
    runs, tables = {}, {}
    for m, f in zip(cfg.mechanisms, ksm_files):
        cl = cfg.mechanisms[m]
        cols = read_columns(out_dir / f)
        run = LinkageRun("ksm", m, f"ksm_{m}", rows_from_table(cfg, cl, cols), cols)
        run.diagnostics = diagnose(cfg, cl, run)
        runs[m] = run
        tables[m] = pd.DataFrame({k: v[0] for k, v in cols.items()})
    qsm = {}
    for f in err_files:
        if entries[f].get("kind") == "qsm":
            qsm[entries[f]["step"]] = pd.read_parquet(out_dir / f)
    summary = pd.read_parquet(out_dir / err_files[-1])
    used = [{**entries[f], "reused": f in reused} for f in [*ksm_files, *err_files]]
    return LinkageReportData(cfg, out_dir, runs, tables, qsm, summary, figure_mechanism(cfg), used,
                             validation.read_validation(out_dir, cfg.mechanisms, cfg.sha256))


# --------------------------------------------------------------------------
# Numbers and tables
# --------------------------------------------------------------------------
def _command(cfg):
    """(symbol, unit, factor from SI) of the config's command, as the figures show it."""
    from core.report.linkage_figures import COMMAND_DISPLAY

    _, sym, unit, f = COMMAND_DISPLAY[next(iter(cfg.mechanisms.values())).names.actuator]
    return sym, unit, f


def collect_facts(data: LinkageReportData):
    """Every number the page quotes (``tables.Facts``; SI values, display texts)."""
    from core.linkage_study import _step_label
    from core.report.linkage_figures import ACTUATOR_DISPLAY, phalanx_degrees
    from core.report.tables import Facts

    cfg, facts = data.config, Facts()
    sym, unit, f = _command(cfg)
    cmd = lambda key, v, src="": facts.add(key, v, ".4g", unit, scale=f, source=src)  # noqa: E731
    cmd("sweep.start", cfg.sweep.start, str(cfg.path))
    cmd("sweep.stop", cfg.sweep.stop, str(cfg.path))
    facts.add("sweep.points", cfg.sweep.points, ".0f", source=str(cfg.path))
    for m, run in data.ksm.items():
        cl, d, src = cfg.mechanisms[m], run.diagnostics, f"ksm_{m}.parquet"
        n = cl.names
        facts.add(f"{m}.linkage.moving_bodies", len(n.bodies) - 1, ".0f", source=str(cfg.path))
        facts.add(f"{m}.linkage.joints", len(n.joints), ".0f", source=str(cfg.path))
        facts.add(f"{m}.linkage.loops", len(n.cut_joints), ".0f", source=str(cfg.path))
        facts.add(f"{m}.linkage.coordinates", len(n.coordinates), ".0f", source=str(cfg.path))
        facts.add(f"{m}.linkage.rest_gap", cl.rest_gap, ".3g", "mm", scale=1e3, source=str(cfg.path))
        facts.add(f"{m}.rows", len(run), ".0f", source=src)
        facts.add(f"{m}.events.count", len(d["events"]), ".0f", source=src)
        for k, e in enumerate(d["events"]):
            cmd(f"{m}.event.{k}.command", e[cfg.command], f"{src}: {e['contact']} {e['event']}")
        for c, v in d["grasp_f_n_N"].items():
            facts.add(f"{m}.grasp_f_n.{c}", v, ".4g", "N", source=src)
        for c, v in d["min_compressive_force_N"].items():
            facts.add(f"{m}.min_compressive.{c}", v, ".4g", "N", source=src)
        for b in n.phalanges:
            end = phalanx_degrees(run.values(f"phalanx_{b}"))[-1] / DEG  # [rad], as drawn
            facts.add(f"{m}.end.{b}", end, ".2f", "deg", scale=DEG, source=src)
        column, _, a_unit, a_f, _ = ACTUATOR_DISPLAY[n.actuator]
        facts.add(f"{m}.end.{column}", run.values(column)[-1], ".4g", a_unit, scale=a_f, source=src)
    m, s = data.figure_mechanism, data.error_summary
    for i, step in enumerate(s["step"]):
        key = f"qsm.{_step_label(cfg, float(step))}"
        src = f"error_{m}.parquet"
        cmd(f"{key}.step", float(step), src)
        facts.add(f"{key}.points", int(s["points"].iloc[i]), ".0f", source=src)
        facts.add(f"{key}.compute_s", float(s["compute_s"].iloc[i]), ".3g", "s", source=src)
        for b in cfg.mechanisms[m].names.phalanges:
            facts.add(f"{key}.max_err.{b}", float(s[f"max_abs_err_phalanx_{b}"].iloc[i]), ".2e", "rad", source=src)
    facts.add("data.reused", sum(e["reused"] for e in data.files), ".0f", source="manifest.json")
    facts.add("data.computed", sum(not e["reused"] for e in data.files), ".0f", source="manifest.json")
    return facts


def make_tables(data: LinkageReportData, facts) -> dict:
    """The page's tables (``tables.Table``), every number taken from ``facts``."""
    from core.linkage_study import _step_label
    from core.report.tables import Table

    cfg = data.config
    sym, unit, _ = _command(cfg)
    out = {}
    for m, run in data.ksm.items():
        rows = [[str(k + 1), e["contact"], e["event"], facts[f"{m}.event.{k}.command"]]
                for k, e in enumerate(run.diagnostics["events"])]
        out[f"events_{m}"] = Table(f"Contact events: {m}", ["#", "contact", "event", f"{sym}"], rows,
                                   note="located exactly by root finding and inserted as rows of the KSM sweep")
    grasp = []
    for m, run in data.ksm.items():
        d = run.diagnostics
        for c in cfg.mechanisms[m].names.contacts:
            grasp.append([m, c, str(d["closing_order"].index(c) + 1) if c in d["closing_order"] else "-",
                          "yes" if c in d["released"] else "no", facts[f"{m}.min_compressive.{c}"],
                          facts[f"{m}.grasp_f_n.{c}"]])
    out["grasp"] = Table("Closing order and grasp forces",
                         ["mechanism", "contact", "closing order", "released", "min compressive force -f_n",
                          "normal force f_n at the end"], grasp,
                         note="f_n < 0 is compressive (Eq. 19); the smallest -f_n while established; "
                              "n/a: never established")
    m = data.figure_mechanism
    phal = cfg.mechanisms[m].names.phalanges
    err = []
    for step in data.error_summary["step"]:
        key = f"qsm.{_step_label(cfg, float(step))}"
        err.append([facts[f"{key}.step"], facts[f"{key}.points"], *(facts[f"{key}.max_err.{b}"] for b in phal),
                    facts[f"{key}.compute_s"]])
    out["errors"] = Table(f"QSM error study: {m}", [f"step Δ{sym}", "QSM points",
                                                    *(f"max |QSM - KSM| {b}" for b in phal), "QSM wall time"],
                          err, note=f"from error_{m}.parquet; the exact KSM is solved at every QSM point")
    summary = []
    for m, cl in cfg.mechanisms.items():
        n = cl.names
        contacts = ", ".join(f"{c} ({'frictionless' if cl.linkage.ct_model[i] else 'stick'})"
                             for i, c in enumerate(n.contacts))
        summary.append([m, cl.description, facts[f"{m}.linkage.moving_bodies"], facts[f"{m}.linkage.joints"],
                        f"{facts[f'{m}.linkage.loops']} ({', '.join(n.cut_joints) or '-'})",
                        ", ".join(n.coordinates), n.actuator, contacts, facts[f"{m}.linkage.rest_gap"]])
    out["linkage"] = Table("The linkages", ["mechanism", "description", "moving bodies", "joints",
                                            "loops (closing joints)", "coordinates ψ", "actuator", "contacts",
                                            "rest gap"], summary,
                           note="rest gap: loop-closure gap of the stated rest angles")
    out["data"] = Table("Data", ["file", "kind", "mechanism", "step", "rows", "this build", "SHA-256"],
                        [[e["file"], str(e.get("kind", "")), str(e.get("mechanism", "")),
                          str(e.get("step_label") or ""), str(e.get("rows", "")),
                          "reused" if e["reused"] else "computed now", str(e.get("sha256", ""))[:16]]
                         for e in data.files],
                        note=f"read from the Parquet files of {data.out_dir} (each listed in its manifest.json "
                             "with the config's SHA-256; an MCAP recording of each run sits beside it)")
    if data.validation:
        from core.report.tables import validation_table
        out["validation"] = validation_table(facts, data.validation, validation.COMMAND_DISPLAY)
    return out


# --------------------------------------------------------------------------
# Figures
# --------------------------------------------------------------------------
def make_figures(data: LinkageReportData, folder: Path, progress: Progress | None = None) -> dict:
    """Write every figure into ``folder`` (PNG + SVG, figures.pdf, a GIF per mechanism).
    Returns stem -> file names written."""
    from core.model.linkage import layout
    from core.processes import fork_context, fork_workers, joined, quiet_child, stopped
    from core.report import linkage_figures as L
    from core.report.build import PagedFigures, write_figures

    cfg = data.config
    cmd = cfg.command
    m0 = data.figure_mechanism
    makers = {f"fig4_{m}": (lambda m=m: L.plot_linkage_fig4(cfg.mechanisms[m], data.tables[m], cmd))
              for m in cfg.mechanisms}
    makers["fig5"] = lambda: L.plot_linkage_fig5(cfg.mechanisms, data.tables)
    makers["fig6"] = lambda: L.plot_linkage_fig6(cfg.mechanisms[m0], data.qsm, cmd, stages=data.tables[m0])

    def poses(m):
        cl, rows = cfg.mechanisms[m], data.ksm[m].rows
        r = layout.split_rows(cl.linkage, rows)
        d = L.LinkageDrawing.of(cl)
        rest = dict(title=f"{m}: rest pose\n{L.contacts_text(cl, 0)}")
        end = L.row_pose(r, len(rows) - 1, f"end of the sweep\n{L.command_text(cl, r.u[-1])}, "
                                           f"{L.contacts_text(cl, r.state[-1])}")
        return L.plot_linkage_poses(cl, [rest, end], limits=d.limits(d.row_frames(rows) + [d.frame()]))

    for m in cfg.mechanisms:
        makers[f"poses_{m}"] = lambda m=m: poses(m)
    for m in cfg.mechanisms:
        makers[f"closing_{m}"] = lambda m=m: L.plot_closing_sequence(cfg.mechanisms[m], data.ksm[m].rows,
                                                                     title=f"Closing sequence: {m}")
    if data.validation:
        makers[validation.STEM] = validation.figure_maker(data.validation)

    def write_gifs(child=False):
        if child:
            quiet_child()
        for m in cfg.mechanisms:
            L.animate_linkage(cfg.mechanisms[m], data.ksm[m].rows, folder / gif_name(m))

    # With two CPUs a forked child draws the GIFs while this process draws the figures.
    child = None
    if fork_workers() > 1:
        child = fork_context().Process(target=write_gifs, args=(True,), name="finger-linkage-report-gifs")
        child.start()
    try:
        with PagedFigures(folder, makers, title="finger linkage report figures") as paged:
            write_figures(makers, paged, progress)
        if child is None:
            write_gifs()
        else:
            joined(child, "drawing the GIFs failed in their process")
    finally:
        stopped(child)
    written = {stem: [f"{stem}.png", f"{stem}.svg"] for stem in makers}
    for m in cfg.mechanisms:
        written[gif_name(m)] = [gif_name(m)]
        _tick(progress, gif_name(m))
    written["pdf"] = ["figures.pdf"]
    _tick(progress, "figures.pdf")
    return written


# --------------------------------------------------------------------------
# The page
# --------------------------------------------------------------------------
def _events_text(cfg, m, run, facts) -> str:
    d = run.diagnostics
    if not d["events"]:
        return "No contact is made over the sweep."
    seq = "; ".join(f"{_e(e['contact'])} {e['event']} at {facts[f'{m}.event.{k}.command']}"
                    for k, e in enumerate(d["events"]))
    order = " → ".join(d["closing_order"]) or "none"
    released = (f" Released by a tensile normal force (ejected): {_e(', '.join(d['released']))}."
                if d["released"] else " No contact is released.")
    return f"Contact events: {seq}. Closing order: {_e(order)}.{released}"


def render_html(data: LinkageReportData, facts, tables: dict, files: dict) -> str:
    from core import __version__
    from core.report.linkage_figures import ACTUATOR_DISPLAY, COMMAND_DISPLAY

    cfg = data.config
    sym, unit, _ = _command(cfg)
    m0 = data.figure_mechanism
    kind = next(iter(cfg.mechanisms.values())).names.actuator
    column, a_label, _, _, _ = ACTUATOR_DISPLAY[kind]
    body = [
        f"<h1>Linkage-driven finger: {_e(cfg.path.name)}</h1>",
        f"<p>Config <code>{_e(cfg.path)}</code> (SHA-256 <code>{_e(cfg.sha256)}</code>), "
        f"{len(cfg.mechanisms)} mechanism(s): {_e(', '.join(cfg.mechanisms))}; {kind} actuator, "
        f"command {COMMAND_DISPLAY[kind][0]} {sym} from {facts['sweep.start']} to {facts['sweep.stop']} "
        f"({facts['sweep.points']} points), exact KSM of the generic model (docs/linkage.md) with every contact "
        f"event located. All figures: <a href=\"figures.pdf\">figures.pdf</a>; every number quoted: "
        f"<a href=\"facts.json\">facts.json</a>.</p>",
        "<h2>The linkages</h2>", _table(tables["linkage"]),
    ]
    for m, run in data.ksm.items():
        cl = cfg.mechanisms[m]
        ends = ", ".join(f"{_e(b)} {facts[f'{m}.end.{b}']}" for b in cl.names.phalanges)
        body += [
            f"<h2>Mechanism {_e(m)}</h2>",
            f"<p>{_e(cl.description)}. {_events_text(cfg, m, run, facts)} At the end of the sweep the phalanx "
            f"angles are {ends} and the {a_label} is {facts[f'{m}.end.{column}']}.</p>",
            _figure(f"fig4_{m}", f"Each phalanx's angle relative to the previous one [deg] (black) and the "
                    f"{a_label} (blue, right axis) against the command {sym} [{unit}], exact KSM of "
                    f"<code>ksm_{_e(m)}.parquet</code>. The command axis is shaded by the number of established "
                    f"contacts; contact events are the dash-dotted lines, named.",
                    "phalanx angles and actuator against the command", files),
            _table(tables[f"events_{m}"]),
            _figure(f"poses_{m}", "The linkage at its rest pose and at the end of the sweep: phalanges filled, "
                    "links as bars, joints as circles, the ground's attachments as triangles, return springs as "
                    "zigzags, the actuator in blue, object points as crosses (red once their contact is "
                    "established, with the contact segment in purple and a star where it acts). Axes in mm.",
                    "the linkage at rest and at the end of the sweep", files),
            _figure(f"closing_{m}", "The closing sequence: phalanx angles [rad] along the command, contact events "
                    "marked (core.report.linkage_figures.plot_closing_sequence).",
                    "closing sequence", files),
            f'<figure id="grasp_{_e(m)}"><img src="{_e(gif_name(m))}" alt="animation of the grasp of {_e(m)}">'
            f"<figcaption>The grasp of mechanism {_e(m)} along the sweep (animated GIF, every contact event among "
            f"its frames).</figcaption></figure>",
        ]
    first_two = cfg.mechanisms[m0].names.phalanges[:2]
    body += [
        "<h2>The mechanisms in the phalanx-angle plane</h2>",
        _figure("fig5", f"The path of every mechanism in the plane of the {_e(first_two[0])} angle and the "
                f"{_e(first_two[1])} angle relative to it [deg] (the counterpart of the paper's Fig. 5), each "
                "KSM point coloured by its contact state (bitmask: bit i is the config's contact i); the contact "
                "events are circled and named (est. established, rel. released).",
                "paths in the plane of the first two phalanx angles", files),
        "<h2>Grasp</h2>", _table(tables["grasp"]),
        "<h2>QSM against KSM</h2>",
        _figure("fig6", f"|QSM − KSM| [rad] of each phalanx angle along the command {sym} [{unit}] for mechanism "
                f"{_e(m0)}, one line per step of <code>qsm.steps</code>, log scale (the counterpart of the "
                "paper's Fig. 6); the paper's QSM, with the exact KSM solved at every QSM point. Exact zeros "
                "(the start point) are not drawn.", "QSM error of each phalanx angle against the command", files),
        _table(tables["errors"]),
        *validation.validation_section(data.validation, tables, files, _e, _figure, _table),
        "<h2>Data</h2>",
        f"<p>{facts['data.reused']} file(s) reused, {facts['data.computed']} computed by this build.</p>",
        _table(tables["data"]),
    ]
    return ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            "<title>finger linkage report</title><style>" + CSS + "</style></head><body>\n"
            + "\n".join(body)
            + f"\n<p class=\"note\">Generated by finger {_e(__version__)}.</p></body></html>\n")


# --------------------------------------------------------------------------
# Entry point
# --------------------------------------------------------------------------
def build_linkage_report(config_path, out_dir, progress: Progress | None = None, *,
                         overwrite: bool = False) -> Path:
    """Run or reuse the studies of the linkage config ``config_path`` in ``out_dir`` and
    write ``out_dir/report/index.html`` with its figures. Returns the page's path."""
    from core.linkage_config import load_linkage_config

    cfg = load_linkage_config(config_path)
    out_dir = Path(out_dir)
    data = gather(cfg, out_dir, overwrite=overwrite, progress=progress)
    return write_report(out_dir, data, progress, figures=make_figures, facts=collect_facts,
                        tables=make_tables, html=render_html)


__all__ = ["build_linkage_report", "gather", "read_data", "rows_from_table", "planned_steps", "page_figures",
           "LinkageReportData"]
