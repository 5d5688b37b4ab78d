"""``build_report``: the studies a report needs, its figures, tables and one HTML page.

Data flow: config -> studies (``core.runs``, ``core.study_output``, written as Parquet + MCAP with
a manifest by the dataset layer) -> ``core.report.data`` reads the Parquet files
back -> figures (``figures``) and tables (``tables``) -> the page
(``core.report.page``) -> ``DIR/report/index.html``.

The page, its figures (PNG + SVG), ``figures.pdf``, ``grasp.gif`` and
``facts.json`` (every number the text quotes, with its value and source) are
written into a temporary folder and swapped in for ``DIR/report`` at the end:
a failed build leaves the previous report intact.
"""
from __future__ import annotations

import json
from pathlib import Path

from core.config import load_config
from core.output import OutputSession
from core.report import validation
from core.report.data import (  # noqa: F401  (the report's API, also the linkage report's)
    Progress, ReportData, _tick, as_sweep, figure_mechanism, gather, needed_files, planned_steps,
    read_data, release_free_memory, report_variants, reusable_files, run_checks,
)
from core.report.page import (  # noqa: F401
    CSS, DESIGN_MAP_FIGURES, FIGURES, REPORT_STAGES, VARIANT_FIGURES, _e, _figure, _table,
    page_figures, render_html, report_stages,
)

REPORT_DIR = "report"
FIGURE_DPI = 110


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


#: The figures drawn from the KSM datasets alone (``ksm_figure_makers``).
KSM_FIGURES = ("fig4", "fig5", "finger", "margins")
#: The figures ``FigureChild`` draws: the KSM ones and, once handed the data, Fig. 6.
CHILD_FIGURES = (*KSM_FIGURES, "fig6")


def ksm_figure_makers(ksm: dict, designs: dict, name: str, distal_length: float) -> dict:
    """The figures of the KSM sweeps (``KSM_FIGURES``): stem -> a function drawing it.
    ``ksm``: mechanism -> dataset table; ``name``: the mechanism of Fig. 4 and the finger;
    ``distal_length``: its drawn second phalanx [m]."""
    from core.report import figures as F
    from core.report.tables import EJECTION_TOL_N

    df, p = ksm[name], designs[name]
    limits = F.finger_limits(df, p, distal_length)
    return {
        "fig4": lambda: F.plot_fig4(df, title=f"Fig. 4: mechanism ({name}), configuration and actuator length"),
        "fig5": lambda: F.plot_fig5(ksm, p),
        "finger": lambda: F.plot_finger_sequence(finger_poses(df), p, distal_length=distal_length,
                                                 limits=limits),
        "margins": lambda: F.plot_margins(ksm, tolerance=EJECTION_TOL_N),
    }


def figure_makers(data: ReportData) -> dict:
    """The page's figures: stem -> a function drawing it (a new matplotlib figure)."""
    from core.report import figures as F

    name = data.figure_mechanism
    df = data.ksm[name]
    errors = {step: (q["rho0"].to_numpy(), q["err_theta_p"].to_numpy()) for step, q in data.qsm.items()}
    ksm = ksm_figure_makers(data.ksm, data.designs, name, data.distal_length)
    makers = {"fig4": ksm["fig4"], "fig5": ksm["fig5"], "fig6": lambda: F.plot_fig6(errors, stages=df),
              "finger": ksm["finger"], "margins": ksm["margins"]}
    if data.variant_records is not None:
        from core.report import variant_figures as V
        makers["variants_step"] = lambda: V.plot_error_vs_step(data.variant_records)
        makers["variants_time"] = lambda: V.plot_error_vs_wall_time(data.variant_records)
    if data.design_map is not None:
        from core.report import design_map_figures as D
        makers["design_map"] = lambda: D.plot_design_map(data.design_map)
    if data.validation:
        makers[validation.STEM] = validation.figure_maker(data.validation)
    return makers


PDF_NAME = "figures.pdf"


def save_images(stem: str, fig, folder: Path) -> None:
    """``fig`` as ``folder/<stem>.png`` (``FIGURE_DPI``) and ``<stem>.svg``; its layout is
    settled (no layout engine) from then on."""
    fig.savefig(folder / f"{stem}.png", dpi=FIGURE_DPI)
    # The layout is settled by the first save; solving it again for the SVG and the
    # PDF page would only repeat the text measurements.
    fig.set_layout_engine("none")
    fig.savefig(folder / f"{stem}.svg", metadata={"Date": None})


class PagedFigures:
    """Figures saved as ``<stem>.png`` and ``<stem>.svg`` in ``folder`` (``save_images``) and
    as the pages of the PDF ``folder/PDF_NAME`` in the order ``pages`` (stems), each page
    from the figure its PNG was drawn from, in the layout that save settled. A figure
    written before its page's turn stays open until the pages ahead of it are written;
    ``expect`` lengthens ``pages`` once more figures are known. Closing (``with``) ends
    the PDF: every page in ``pages`` must have been written."""

    def __init__(self, folder: Path, pages, title: str = "finger report figures"):
        from matplotlib.backends.backend_pdf import PdfPages

        self.folder, self.pages, self.held, self.paged = Path(folder), list(pages), {}, 0
        self.pdf = PdfPages(self.folder / PDF_NAME, metadata={"Title": title, "CreationDate": None})

    @property
    def written(self) -> set:
        """The stems written: their page, or the figure held for it."""
        return set(self.pages[:self.paged]) | set(self.held)

    def expect(self, pages) -> None:
        """Page order ``pages``: the current one followed by more stems."""
        pages = list(pages)
        if pages[:len(self.pages)] != self.pages:
            raise ValueError(f"page order {pages} does not continue {self.pages}")
        self.pages = pages

    def write(self, stem: str, fig, images: bool = True) -> None:
        """``fig`` as ``stem``'s PNG and SVG (``save_images``; without ``images``, they are
        saved already), and its page once its turn comes."""
        from core.report.figures import close

        if images:
            save_images(stem, fig, self.folder)
        self.held[stem] = fig
        while self.paged < len(self.pages) and self.pages[self.paged] in self.held:
            page = self.held.pop(self.pages[self.paged])
            self.pdf.savefig(page)
            close(page)
            self.paged += 1

    def __enter__(self):
        return self

    def __exit__(self, kind, *_):
        from core.report.figures import close

        for fig in self.held.values():
            close(fig)
        self.pdf.close()
        if kind is None and self.paged < len(self.pages):
            raise RuntimeError(f"{self.folder / PDF_NAME}: no figure for pages {self.pages[self.paged:]}")


def write_figures(makers: dict, paged: PagedFigures, progress: Progress | None = None) -> None:
    """Draw each figure of ``makers`` (stem -> a function drawing it, in page order) not
    yet in ``paged`` and write it there."""
    paged.expect([*paged.pages, *(stem for stem in makers if stem not in paged.pages)])
    for stem, make in makers.items():
        if stem not in paged.written:
            paged.write(stem, make())
        _tick(progress, stem)


def write_grasp_gif(ksm: dict, designs: dict, name: str, distal_length: float, folder: Path) -> None:
    """``grasp.gif`` of mechanism ``name`` in ``folder`` (arguments as ``ksm_figure_makers``)."""
    from core.report import figures as F

    F.animate_grasp(ksm[name], designs[name], folder / "grasp.gif", distal_length=distal_length)


class FigureChild:
    """``figures.pdf`` and the figures of ``CHILD_FIGURES`` (PNG + SVG), drawn by a forked
    child: the KSM figures while this process runs the error study, Fig. 6 once it is
    handed the data (``send_data``), and the pages of the figures this process draws
    meanwhile and sends (``send_figure``, ``make_figures``, which then draws ``grasp.gif``
    here).

    ``start(ksm_files)`` (``gather``'s ``ksm_written``) forks the child, which reads the
    KSM datasets as ``read_data`` does and draws into a folder of its own in ``out_dir``;
    ``collect`` waits for it and moves the files into the report's folder; ``close``
    ends a child still running and removes its folder."""

    FAILED = "drawing the figures failed in their process"

    def __init__(self, config, out_dir: Path):
        self.config, self.out_dir = config, Path(out_dir)
        self.child, self.folder, self.figures_pipe = None, None, None

    def start(self, ksm_files) -> None:
        import os
        import tempfile

        from core.output import STAGE_PREFIX
        from core.processes import fork_context, fork_workers

        if fork_workers() < 2:
            return
        # Imported once for both processes: this one draws figures afterwards too.
        import core.report.figures  # noqa: F401

        # Named as a staging folder: left by a process that died, the next run removes it.
        self.folder = Path(tempfile.mkdtemp(prefix=f"{STAGE_PREFIX}{os.getpid()}-", dir=self.out_dir))
        receiver, self.figures_pipe = fork_context().Pipe(duplex=False)
        self.child = fork_context().Process(target=self._draw, args=(list(ksm_files), receiver),
                                            name="finger-report-figures")
        self.child.start()
        receiver.close()

    def _draw(self, ksm_files, receiver) -> None:
        from core.processes import quiet_child
        from core.report.data import read_ksm

        quiet_child()
        self.figures_pipe.close()
        config = self.config
        name = figure_mechanism(config)
        ksm, designs = read_ksm(config, self.out_dir, ksm_files)
        distal_length = config.mechanisms[name].drawing.n
        with PagedFigures(self.folder, FIGURES) as paged:
            for stem, make in ksm_figure_makers(ksm, designs, name, distal_length).items():
                paged.write(stem, make())
            makers = figure_makers(self._unpickled(receiver.recv()))
            write_figures({stem: make for stem, make in makers.items() if stem in CHILD_FIGURES}, paged)
            paged.expect(makers)
            for stem in iter(receiver.recv, None):
                paged.write(stem, self._unpickled(stem), images=False)

    @property
    def started(self) -> bool:
        return self.child is not None

    def send_data(self, data: ReportData) -> None:
        """The report's data (``read_data``), sent first: the child draws Fig. 6 from them."""
        if self.started:
            self._send(self._pickle("data", data))

    def send_figure(self, stem: str, fig) -> None:
        """``fig`` of ``stem``, its PNG and SVG saved (``save_images``), for its page (the
        same page as drawn here)."""
        self._send(self._pickle(stem, fig))

    def send_end(self) -> None:
        """No more figures: the child closes figures.pdf."""
        self._send(None)

    def _send(self, message) -> None:
        from core.processes import joined

        try:
            self.figures_pipe.send(message)
        except BrokenPipeError:  # the child ended: say why
            joined(self.child, self.FAILED)
            raise

    def _pickle(self, name: str, obj) -> str:
        """``obj`` pickled into a file of the child's folder (so that this process goes on
        whether or not the child is ready to read it); returns ``name``, the message."""
        import pickle

        with open(self._pickled(name), "wb") as f:
            pickle.dump(obj, f, protocol=pickle.HIGHEST_PROTOCOL)
        return name

    def _pickled(self, name: str) -> Path:
        return self.folder / f".{name}.pickle"

    def _unpickled(self, name: str):
        import pickle

        path = self._pickled(name)
        with open(path, "rb") as f:
            obj = pickle.load(f)
        path.unlink()
        return obj

    def collect(self, folder: Path) -> None:
        """Wait for the child, then move its files into ``folder``."""
        from core.processes import joined

        joined(self.child, self.FAILED)
        for path in sorted(self.folder.iterdir()):
            path.replace(folder / path.name)

    def close(self) -> None:
        import shutil

        from core.processes import stopped

        stopped(self.child)
        if self.figures_pipe is not None:
            self.figures_pipe.close()
        if self.folder is not None:
            shutil.rmtree(self.folder, ignore_errors=True)


def make_figures(data: ReportData, folder: Path, progress: Progress | None = None,
                 figure_child: FigureChild | None = None) -> dict[str, list[str]]:
    """Write every figure into ``folder`` (PNG + SVG each, figures.pdf, grasp.gif).
    Returns stem -> file names written.

    ``figure_child``, if started and sent the data, draws ``CHILD_FIGURES`` and
    figures.pdf: the others are drawn here and sent to it for their pages, then the GIF
    is drawn here while the child ends, and its files are moved in. Otherwise all are
    drawn here."""
    from core.report.figures import close

    makers = figure_makers(data)
    if figure_child is not None and figure_child.started:
        for stem, make in makers.items():
            if stem not in CHILD_FIGURES:
                fig = make()
                save_images(stem, fig, folder)
                figure_child.send_figure(stem, fig)
                close(fig)
            _tick(progress, stem)
        figure_child.send_end()
        # The GIF here while the child writes its last pages: this process is done
        # with its figures by then, the child still has Fig. 6 and every page to write.
        write_grasp_gif(data.ksm, data.designs, data.figure_mechanism, data.distal_length, folder)
        figure_child.collect(folder)
    else:
        with PagedFigures(folder, makers) as paged:
            write_figures(makers, paged, progress)
        write_grasp_gif(data.ksm, data.designs, data.figure_mechanism, data.distal_length, folder)
    _tick(progress, "grasp.gif")
    _tick(progress, PDF_NAME)
    written = {stem: [f"{stem}.png", f"{stem}.svg"] for stem in makers}
    written["grasp"] = ["grasp.gif"]
    written["pdf"] = [PDF_NAME]
    return written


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
    from functools import partial

    config = load_config(config_path)
    out_dir = Path(out_dir)
    figure_child = FigureChild(config, out_dir)
    try:
        data = gather(config, out_dir, overwrite=overwrite, progress=progress,
                      ksm_written=figure_child.start, data_read=figure_child.send_data)
        run_checks(data)
        _tick(progress, "checks")
        return write_report(out_dir, data, progress, figures=partial(make_figures, figure_child=figure_child),
                            facts=collect_facts, tables=make_tables, html=render_html)
    finally:
        figure_child.close()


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


__all__ = ["build_report", "gather", "read_data", "planned_steps", "page_figures", "ReportData"]
