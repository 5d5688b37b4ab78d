"""``finger error-study``: the QSM against the exact KSM for several steps (Fig. 6), and
the QSM variants beyond the paper side by side."""
from __future__ import annotations

import click

from cli.options import (
    paper_steps,
    STEPS, config_argument, format_files, mechanism_option, output_options, progress_bar,
    resolve_output, say,
)
from cli.sweep import VariantChoice


class VariantList(click.ParamType):
    """Comma-separated QSM variants (``paper,event,event+corrector``), each checked
    against ``core.model.api_variants.VARIANTS`` and given as its registry key."""

    name = "variants"

    def get_metavar(self, param, ctx=None) -> str:
        return "VARIANT[,...]"

    def convert(self, value, param, ctx):
        if isinstance(value, (list, tuple)):
            return list(value)
        items = [item.strip() for item in str(value).split(",") if item.strip()]
        if not items:
            self.fail(f"{value!r}: expected one or more comma-separated QSM variants", param, ctx)
        one = VariantChoice()
        names = [one.convert(item, param, ctx) for item in items]
        return list(dict.fromkeys(names))


@click.command("error-study")
@config_argument(required=False)
@mechanism_option(multiple=False, help_text="Mechanism of the config (default: a, else the first).")
@click.option("--steps", type=STEPS, default=None, metavar="STEP[,...]",
              help="QSM increments of rho0 (of a linkage config: of its command, e.g. 1deg), "
                   "comma-separated, with units "
                   "(default: the config's qsm.steps; the paper's are 0.2mm,20um,2um,0.2um). "
                   "A bare number is in mm.")
@click.option("--variants", type=VariantList(), default=None,
              help="QSM variants to run at every step, comma-separated, e.g. "
                   "paper,event,corrector,heun,event+corrector (names as for `finger sweep "
                   "--variant`). Default: the paper's QSM only, without the variant summary.")
@click.option("--variant-runs/--no-variant-runs", default=True, show_default=True,
              help="With --variants: also write each variant's run (Parquet + MCAP, as for the "
                   "paper's QSM), or only the summary variants_<m>.parquet.")
@output_options
def command(config, mechanism, steps, variants, variant_runs, out, overwrite):
    """Run the QSM at each step and the exact KSM at every QSM point.

    With no CONFIG, the paper's (configs/paper.yaml) and its mechanism (a).
    For each step it records th_p, th_q and rho of both models and their
    discrepancy (qsm_<m>_<step>.parquet / .mcap), and one row per step in
    error_<m>.parquet: iterations and max/final errors. The measured wall
    time of each QSM and KSM run is in manifest.json and the Parquet metadata.

    With --variants, each variant runs at every step (qsm_<m>_<step>_<variant>.*
    for all but paper) and variants_<m>.parquet gets one row per (variant,
    step): max and final th_p and th_q errors against the exact KSM, corrector
    iterations and the fitted order of each variant; the wall time per run
    (compiled stepping loop, median of at least 3 runs) and the cost per step, also relative
    to the paper's QSM, are in its provenance and in manifest.json. A table of
    the variants with their fitted orders is printed.

    \b
    Examples:
      finger error-study
      finger error-study configs/paper.yaml -m c --steps 0.2mm,20um -o outputs/c
      finger error-study --steps 0.2mm,20um,2um --variants paper,event,corrector,heun,event+corrector
    """
    from core.config import is_linkage_file, load_config
    from core.study_output import error_study
    from core.study_plan import default_config_path, error_study_ticks

    if config is not None and is_linkage_file(config):
        from cli import linkage
        return linkage.error_study(config, mechanism, steps, variants, variant_runs, out, overwrite)
    paper_steps(steps)
    folder, overwrite = resolve_output(out, overwrite)
    cfg = load_config(config if config is not None else default_config_path())
    total = error_study_ticks(cfg, mechanism, steps, variants, variant_runs)
    with progress_bar(total, "error study") as tick:
        result = error_study(cfg, folder, mechanism=mechanism, steps=steps, overwrite=overwrite,
                             progress=tick, variants=variants, variant_runs=variant_runs)
    say(format_files(result.entries, folder))
    study = result.error_study
    if study.paper_runs:
        say(_paper_table(study))
    if study.variant_records is not None:
        say(_variant_table(study))


def _paper_table(study) -> str:
    """Max th_p error of the paper's QSM per step, with both models' wall times."""
    lines = [f"mechanism {study.mechanism}: max |th_p(QSM) - th_p(KSM)| per step "
             f"(QSM wall time, KSM wall time):"]
    summary = study.summary_columns()
    for i, run in enumerate(study.paper_runs):
        lines.append(
            f"  {run.name.rsplit('_', 1)[-1]:>7}  {summary['max_abs_err_theta_p'][i]:.3e} rad  "
            f"({run.iterations} it. {run.wall_time * 1e3:.1f} ms, "
            f"KSM {run.reference_iterations} it. {run.reference_wall_time * 1e3:.1f} ms)")
    return "\n".join(lines)


def _variant_table(study) -> str:
    """One line per (variant, step): errors, wall time, cost per step against the paper's,
    and the fitted order of each variant."""
    from core.study_plan import step_label
    from core.variant_study import by_variant, fitted_orders

    records = study.variant_records
    orders = fitted_orders(records)
    timing = {(t["variant"], t["step_m"]): t for t in study.variant_timings()}
    lines = [f"mechanism {study.mechanism}: QSM variants against the exact KSM "
             f"(wall time of the stepping loop, median of the timed runs):",
             f"  {'variant':<22} {'order':>6} {'step':>7} {'max th_p err':>13} "
             f"{'end th_p err':>13} {'wall time':>11} {'runs':>5} {'per step':>10} {'x paper':>8}"]
    for name, rows in by_variant(records).items():
        order = orders[name]
        for k, r in enumerate(rows):
            t = timing[(name, r["step_m"])]
            ratio = "-" if t["cost_ratio_to_paper"] is None else f"{t['cost_ratio_to_paper']:.2f}"
            shown = (f"{order:.2f}" if order is not None else "n/a") if k == 0 else ""
            lines.append(
                f"  {name if k == 0 else '':<22} {shown:>6} {step_label(r['step_m']):>7} "
                f"{r['max_error_theta_p_rad']:>9.3e} rad {r['end_error_theta_p_rad']:>9.3e} rad "
                f"{r['wall_time_s'] * 1e3:>8.3f} ms {t['repeats']:>5} "
                f"{r['time_per_step_s'] * 1e6:>7.3f} us {ratio:>8}")
    lines.append("  order: slope of log(max th_p error) against log(step), errors above "
                 "1e-8 rad (the KSM reference's accuracy) only; n/a when fewer than two remain")
    return "\n".join(lines)
