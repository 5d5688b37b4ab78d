"""``finger report``: the paper's figures and tables as one offline HTML page."""
from __future__ import annotations

import click

from cli.options import config_argument, output_options, progress_bar, resolve_output, say


@click.command("report")
@config_argument(required=False)
@output_options
def command(config, out, overwrite):
    """Reproduce the paper: Figs. 4, 5 and 6, the finger drawn, and the tables
    (contact events, design diagnostics, ejection margins, timings, paper vs
    tool) in DIR/report/index.html, with every figure beside it as PNG and
    SVG, all of them in figures.pdf, an animated GIF of the grasp and
    facts.json (every number the page quotes).

    Beyond the paper: when CONFIG lists QSM variants (report.variants; the
    paper's config lists paper, event, corrector, heun, event+corrector), the
    error study runs them at every step too, and the page adds the error
    against step (fitted orders) and against wall time; when DIR holds a
    design map (finger design-map ... -o DIR), its heatmaps.

    With no CONFIG, the paper's (configs/paper.yaml). The studies it needs (the
    exact KSM sweep of every mechanism, the error study of Fig. 6) are reused
    from DIR when its manifest.json lists them with the same config SHA-256 and
    intact files; the missing ones are run and written to DIR first, as
    `finger sweep` and `finger error-study [--variants ...]` would. Files of an earlier run made
    from another config are not replaced unless --overwrite. DIR/report is
    replaced once the new report is complete.

    A linkage config (a linkage: section, docs/linkage.md) gets its generic
    counterpart: per mechanism the phalanx angles and the actuator against
    the command, the linkage drawn at rest and at the end, its closing
    sequence and a GIF; the paths in the plane of the first two phalanx
    angles by contact state; the QSM error of each phalanx angle at each
    qsm.steps (first mechanism); tables of events, grasp forces, QSM errors
    and the linkages (docs/report.md).

    \b
    Examples:
      finger report
      finger report configs/paper.yaml -o outputs/paper
      finger report configs/three-phalanx.yaml -o outputs/three
    """
    from core.config import is_linkage_file
    from core.study_plan import default_config_path

    folder, overwrite = resolve_output(out, overwrite)
    path = config if config is not None else default_config_path()
    if is_linkage_file(path):
        from core.linkage_config import load_linkage_config
        from core.linkage_study import choose_kernels
        from core.report.linkage_report import build_linkage_report as build, planned_steps
        choose_kernels(path, None, "report")  # compiled; what the cache lacks compiles in two children
        load, gifs = load_linkage_config, "a grasp GIF per mechanism"
    else:
        from core.config import load_config as load
        from core.report.build import build_report as build, planned_steps
        gifs = "grasp.gif"
    total = planned_steps(load(path), folder)
    with progress_bar(total, "report") as tick:
        page = build(path, folder, progress=tick, overwrite=overwrite)
    say(f"wrote {page} (figures, figures.pdf, {gifs} and facts.json beside it)")
