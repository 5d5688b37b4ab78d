"""``finger error-study``: the paper's QSM against the exact KSM for several steps (Fig. 6)."""
from __future__ import annotations

import click

from cli.options import (
    LENGTHS, config_argument, format_files, mechanism_option, output_options, progress_bar,
    resolve_output, say,
)


@click.command("error-study")
@config_argument(required=False)
@mechanism_option(multiple=False, help_text="Mechanism of the config (default: a, else the first).")
@click.option("--steps", type=LENGTHS, default=None, metavar="LENGTH[,...]",
              help="QSM increments of rho0, comma-separated, with units "
                   "(default: the config's qsm.steps; the paper's are 0.2mm,20um,2um,0.2um). "
                   "A bare number is in mm.")
@output_options
def command(config, mechanism, steps, out, overwrite):
    """Run the paper's QSM at each step and the exact KSM at every QSM point.

    With no CONFIG, the paper's (configs/paper.yaml) and its mechanism (a).
    For each step it records th_p, th_q and rho of both models and their
    discrepancy (qsm_<m>_<step>.parquet / .mcap), and one row per step in
    error_<m>.parquet: iterations and max/final errors. The measured wall
    time of each QSM and KSM run is in manifest.json and the Parquet metadata.

    \b
    Examples:
      finger error-study
      finger error-study configs/paper.yaml -m c --steps 0.2mm,20um -o outputs/c
    """
    from core.config import load_config
    from core.studies import default_config_path, error_study, planned_error_files

    folder, overwrite = resolve_output(out, overwrite)
    cfg = load_config(config if config is not None else default_config_path())
    total = len(planned_error_files(cfg, mechanism, steps)) - 1  # runs x (compute, write)
    with progress_bar(total, "error study") as tick:
        result = error_study(cfg, folder, mechanism=mechanism, steps=steps, overwrite=overwrite,
                             progress=tick)
    say(format_files(result.entries, folder))
    study = result.error_study
    say(f"mechanism {study.mechanism}: max |th_p(QSM) - th_p(KSM)| per step "
        f"(QSM wall time, KSM wall time):")
    summary = study.summary_columns()
    for i, run in enumerate(study.runs):
        say(f"  {run.name.rsplit('_', 1)[-1]:>7}  {summary['max_abs_err_theta_p'][i]:.3e} rad  "
            f"({run.iterations} it. {run.wall_time * 1e3:.1f} ms, "
            f"KSM {run.reference_iterations} it. {run.reference_wall_time * 1e3:.1f} ms)")
