"""``finger sweep``: the rho0 sweep of a config, written as Parquet + MCAP."""
from __future__ import annotations

import click

from cli.options import (
    LENGTHS, config_argument, format_files, mechanism_option, output_options, progress_bar,
    resolve_output, say,
)

MODEL_CHOICES = ("ksm", "qsm")  # = core.studies.MODELS (not imported here: keeps --help fast)
SWITCHING_CHOICES = ("exact", "paper")  # = core.studies.SWITCHING


@click.command("sweep")
@config_argument()
@mechanism_option()
@click.option("--model", type=click.Choice(MODEL_CHOICES), default="ksm", show_default=True,
              help="ksm: exact equilibrium at each rho0 of the config's sweep (Sect. 3.3.2). "
                   "qsm: the paper's quasi-static steps (Sect. 3.3.3), each run with the exact "
                   "KSM at its points as reference.")
@click.option("--step", "steps", type=LENGTHS, multiple=True, metavar="LENGTH[,...]",
              help="QSM increment of rho0, with units (20um, 0.02 mm; bare number = mm). "
                   "Repeat or separate by commas for several runs. Default: the config's "
                   "qsm.steps. Only with --model qsm.")
@click.option("--switching", type=click.Choice(SWITCHING_CHOICES), default=None,
              help="KSM contact switching: exact (default) = contact events located by root "
                   "finding and written as rows of their own; paper = the rule tested on the "
                   "previous step's solution, as the paper does. Only with --model ksm.")
@output_options
def command(config, mechanisms, model, steps, switching, out, overwrite):
    """Run the rho0 sweep of CONFIG for each mechanism (all by default).

    Writes, per run, a Parquet table and an MCAP recording into the output
    folder with a manifest.json, e.g. ksm_a.parquet, ksm_a.mcap (KSM) or
    qsm_a_20um.parquet (QSM). Refuses to replace earlier files unless
    --overwrite.

    \b
    Examples:
      finger sweep configs/paper.yaml
      finger sweep configs/paper.yaml -m a -m d --switching paper -o outputs/paper-switching
      finger sweep configs/paper.yaml -m a --model qsm --step 0.2mm,20um
    """
    from core.config import load_config
    from core.studies import planned_sweep_files, sweep_study

    steps = [s for group in steps for s in group]
    if steps and model != "qsm":
        raise click.UsageError("--step applies to --model qsm only")
    if switching is not None and model != "ksm":
        raise click.UsageError("--switching applies to --model ksm only (the QSM tests contacts "
                               "at the end of each step; its reference is the exact KSM)")
    folder, overwrite = resolve_output(out, overwrite)
    cfg = load_config(config)
    exact = switching != "paper"
    total = len(planned_sweep_files(cfg, mechanisms, model, steps, exact))  # 2 files per run
    with progress_bar(total, "sweep") as tick:
        result = sweep_study(cfg, folder, mechanisms=mechanisms, model=model, steps=steps,
                             exact=exact, overwrite=overwrite, progress=tick)
    say(format_files(result.entries, folder))
