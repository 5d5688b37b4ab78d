"""``finger sweep``: the rho0 sweep of a config, written as Parquet + MCAP."""
from __future__ import annotations

import click

from cli.options import (
    paper_steps,
    STEPS, config_argument, format_files, mechanism_option, output_options, progress_bar,
    resolve_output, say,
)

MODEL_CHOICES = ("ksm", "qsm")  # = core.study_plan.MODELS (not imported here: keeps --help fast)
SWITCHING_CHOICES = ("exact", "paper")  # = core.study_plan.SWITCHING


class VariantChoice(click.Choice):
    """A QSM variant, one of ``core.model.api_variants.VARIANTS``.

    The registry is read on first use (a variant given, or the help shown),
    not when the command is imported, so ``finger --help`` loads no model. The
    parts of a combination may come in any order: "corrector+event" is
    "event+corrector".
    """

    def __init__(self):
        super().__init__((), case_sensitive=False)

    @property
    def choices(self):
        from core.model.variant_names import VARIANTS
        return VARIANTS

    @choices.setter
    def choices(self, _value):  # click.Choice.__init__ assigns it; the registry wins
        pass

    def convert(self, value, param, ctx):
        from core.model.variant_names import canonical_variant
        try:
            value = canonical_variant(value)
        except ValueError:
            pass  # click.Choice reports it, listing the choices
        return super().convert(value, param, ctx)


@click.command("sweep")
@config_argument()
@mechanism_option()
@click.option("--model", type=click.Choice(MODEL_CHOICES), default="ksm", show_default=True,
              help="ksm: exact equilibrium at each rho0 of the config's sweep (Sect. 3.3.2). "
                   "qsm: the paper's quasi-static steps (Sect. 3.3.3), each run with the exact "
                   "KSM at its points as reference.")
@click.option("--step", "steps", type=STEPS, multiple=True, metavar="STEP[,...]",
              help="QSM increment of rho0, with units (20um, 0.02 mm; bare number = mm); of a "
                   "linkage config, of its command (1deg for a rotary motor, 0.01 N*m for a "
                   "torque). Repeat or separate by commas for several runs. Default: the config's "
                   "qsm.steps. Only with --model qsm.")
@click.option("--variant", type=VariantChoice(), default=None,
              help="QSM algorithm (default: the config's qsm.variant, itself paper): paper = "
                   "the paper's (Sect. 3.3.3); event = a contact event located inside the step, "
                   "which is split there; corrector = one Newton iteration per step; heun = "
                   "second-order predictor; combinations joined by '+'. A run of another "
                   "variant than paper is named qsm_<m>_<step>_<variant>. Only with --model qsm.")
@click.option("--switching", type=click.Choice(SWITCHING_CHOICES), default=None,
              help="KSM contact switching: exact (default) = contact events located by root "
                   "finding and written as rows of their own; paper = the rule tested on the "
                   "previous step's solution, as the paper does. Only with --model ksm.")
@output_options
def command(config, mechanisms, model, steps, variant, switching, out, overwrite):
    """Run the rho0 sweep of CONFIG for each mechanism (all by default).

    Writes, per run, a Parquet table and an MCAP recording into the output
    folder with a manifest.json, e.g. ksm_a.parquet, ksm_a.mcap (KSM) or
    qsm_a_20um.parquet (QSM; qsm_a_20um_event+corrector.parquet for another
    variant than the paper's). Refuses to replace earlier files unless
    --overwrite.

    \b
    Examples:
      finger sweep configs/paper.yaml
      finger sweep configs/paper.yaml -m a -m d --switching paper -o outputs/paper-switching
      finger sweep configs/paper.yaml -m a --model qsm --step 0.2mm,20um
      finger sweep configs/paper.yaml -m a --model qsm --step 0.2mm --variant event+corrector
    """
    from core.config import is_linkage_file, load_config
    from core.study_output import sweep_study
    from core.study_plan import planned_sweep_files

    steps = [s for group in steps for s in group]
    if steps and model != "qsm":
        raise click.UsageError("--step applies to --model qsm only")
    if variant is not None and model != "qsm":
        raise click.UsageError("--variant applies to --model qsm only")
    if switching is not None and model != "ksm":
        raise click.UsageError("--switching applies to --model ksm only (the QSM tests contacts "
                               "at the end of each step; its reference is the exact KSM)")
    if is_linkage_file(config):
        from cli import linkage
        return linkage.sweep(config, mechanisms, model, steps, variant, switching, out, overwrite)
    paper_steps(steps)
    folder, overwrite = resolve_output(out, overwrite)
    cfg = load_config(config)
    exact = switching != "paper"
    total = len(planned_sweep_files(cfg, mechanisms, model, steps, exact, variant))  # 2 per run
    with progress_bar(total, "sweep") as tick:
        result = sweep_study(cfg, folder, mechanisms=mechanisms, model=model, steps=steps,
                             exact=exact, overwrite=overwrite, progress=tick, variant=variant,
                             keep_runs=False)
    say(format_files(result.entries, folder))
