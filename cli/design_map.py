"""``finger design-map``: the KSM over a grid of designs, on Dask (core.design_map)."""
from __future__ import annotations

import click

import logging

from cli.options import (
    config_argument, output_options, progress_bar, resolve_output, say, settings,
)
from cli.signals import interrupt_exit_code, interruption

VARY_HELP = (
    "Quantity to vary and its grid, e.g. 'k_p=0.1 N*mm/rad:10 N*mm/rad:100'. NAME is a design "
    "field (k_p, k_1..k_4, k_rho, k_c (both contacts), k_c_p, k_c_q, e, h, g, b, c, l_x, l_y, "
    "d_1, d_2, phi, th_p0..th_40, x_pc, y_pc, x_qc, y_qc) or its config path (stiffness.k_p, "
    "object.k_c, object.p_c[0]). START and STOP carry units (a bare START takes STOP's unit); "
    "append ':log' for geometric spacing. Repeat for more axes: the first varies slowest and "
    "the first two are the heatmaps' x and y. On a linkage config NAME is the YAML path of a "
    "number of the mechanism's description, e.g. 'linkage.springs.return_2.stiffness=50:800 N/m:20:log'.")


class _Interrupted(click.ClickException):
    def __init__(self, message: str, exit_code: int):
        super().__init__(message)
        self.exit_code = exit_code


class _ChunksLost(click.ClickException):
    exit_code = 3


@click.command("design-map")
@config_argument()
@click.option("--vary", "varies", multiple=True, required=True, metavar="NAME=START:STOP:N",
              help=VARY_HELP)
@click.option("-m", "--mechanism", "base", metavar="BASE", default=None,
              help="Mechanism of CONFIG whose design is varied (default: the first one).")
@click.option("--scheduler", metavar="ADDRESS", default=None,
              help="Submit to an existing Dask cluster (tcp://HOST:PORT) instead of starting a "
                   "LocalCluster; its workers need finger installed.")
@click.option("--serial", is_flag=True, help="Run in this process, without Dask.")
@click.option("--workers", type=click.IntRange(min=1), default=None,
              help="Worker processes of the LocalCluster (default: one per core).")
@click.option("--chunk-size", type=click.IntRange(min=1), default=None,
              help="Designs per task and per Parquet part (default: about 64 parts of at "
                   "most 250 designs).")
@click.option("--figure/--no-figure", default=True, show_default=True,
              help="Also draw the heatmaps into design_map.png in the output folder.")
@output_options
def command(config, varies, base, scheduler, serial, workers, chunk_size, figure, out, overwrite):
    """Map the grasp over a grid of designs around a mechanism of CONFIG.

    Every design runs the exact KSM along CONFIG's rho0 sweep and gives one
    row: the rho0 of each contact, the closing sequence and the th_q change
    before the first contact, the minimum ejection margins, the grasp forces
    at the last rho0, a workspace exit, or why it could not be solved. Rows
    go to design_map/part-XXXXX.parquet in the output folder (SI units), one
    file per chunk, listed in manifest.json. A map run again resumes from the
    chunks already written.

    \b
    Examples:
      finger design-map configs/paper.yaml -m c \\
          --vary 'k_p=0.01:10 N*mm/rad:100:log' --vary 'k_1=0.1:10 N*mm/rad:100:log'
      finger design-map configs/paper.yaml -m a --vary 'object.k_c=100:1e6 N/m:40:log' --serial
      finger design-map configs/paper.yaml --vary 'c=52:60 mm:9' --scheduler tcp://10.0.0.5:8786
      finger design-map configs/three-phalanx.yaml -m stick \\
          --vary 'linkage.springs.return_2.stiffness=50:800 N/m:20:log' \\
          --vary 'linkage.actuator.stiffness=0.05:1 N*m/rad:20:log'

    On a linkage config (docs/linkage.md) NAME is the YAML path of any number
    of the mechanism's description ('linkage.' optional): linkage.joints.J.stiffness
    or .rest, linkage.springs.S.stiffness or .free_length, linkage.actuator.stiffness,
    linkage.contacts.C.stiffness or .object_point[0|1], linkage.bodies.B.points.P[0|1];
    each row holds the linkage diagnostics (docs/design_map.md).
    """

    from core import __version__
    from core import design_map as dm
    from core.config import load_config
    from core.config import is_linkage_file
    from core.linkage_config import load_linkage_config

    if serial and scheduler:
        raise click.UsageError("--serial and --scheduler exclude each other")
    folder, overwrite = resolve_output(out, overwrite)
    if is_linkage_file(config):  # NAME is a path of the description (core.linkage_design_map)
        from core import linkage_design_map as grid
        cfg = load_linkage_config(config)
    else:
        grid, cfg = dm, load_config(config)
    try:
        spec = grid.grid_spec(cfg, base, varies, chunk_size or 0)
    except dm.GridSpecError as exc:
        raise click.UsageError(str(exc)) from None
    todo = spec.n_chunks - len(dm.resumable_chunks(folder, spec))
    # Dask logs every cluster event at INFO; show them only with -v. Importing
    # distributed configures its loggers, so it must come first.
    if not serial:
        import distributed  # noqa: F401
    logging.getLogger("distributed").setLevel(
        logging.INFO if settings().verbosity >= 1 else logging.WARNING)
    provenance = {"config": str(config), "config_sha256": cfg.sha256, "vary": list(varies),
                  "version": __version__}
    try:
        with progress_bar(todo, "design map") as tick:
            run = dm.run_design_map(spec, folder, serial=serial, scheduler=scheduler,
                                    n_workers=workers, overwrite=overwrite,
                                    progress=lambda done, total: tick(f"{done}/{total} chunks"),
                                    provenance=provenance)
    except KeyboardInterrupt as exc:
        computed = len(dm.resumable_chunks(folder, spec))
        raise _Interrupted(f"{interruption(exc)}: {computed} of {spec.n_chunks} chunks are "
                           f"computed, the folder's map and manifest are unchanged; run the same "
                           f"command to resume", interrupt_exit_code(exc)) from None
    study = run.study
    if figure and run.complete:
        _write_figure(folder, study)
    say(_summary(run, study))
    if run.failed_chunks:
        first = min(run.failed_chunks)
        raise _ChunksLost(f"{len(run.failed_chunks)} chunks did not finish (chunk {first}: "
                          f"{run.failed_chunks[first]}); run the same command to resume")


def _write_figure(folder, study: dict) -> None:
    """The heatmaps as design_map.png in ``folder``, recorded in its manifest."""
    from core.output import OutputSession
    from core.report import design_map_figures as figs

    if study.get("linkage"):
        from core.report import linkage_design_map_figures as figs
    name = "design_map.png"
    with OutputSession(folder, overwrite=True, study=study) as session:
        session.claim([name])
        tmp = session.stage(name)
        figs.save_design_map_figure(folder, tmp)
        session.add(name, {"kind": "design_map_figure", "mechanism": study["mechanism"],
                           "spec_hash": study["spec_hash"]})
        session.commit()


def _summary(run, study: dict) -> str:
    t = study["timings_s"]
    warm = max(run.warmup_seconds.values(), default=0.0)
    head = (f"design map: {run.n_designs} designs, {study['failed_designs']} failed; "
            f"{run.n_chunks} chunks ({len(run.computed)} computed, {len(run.reused)} reused)")
    if run.computed:
        where = "this process" if run.engine == "serial" else f"{run.engine} ({run.workers} workers)"
        head += (f" on {where}: startup {t['startup']:.1f} s, warm-up {warm:.1f} s, "
                 f"compute {t['compute_wall']:.1f} s")
    return f"{head}\nwrote {run.directory}/part-*.parquet (manifest.json)"
