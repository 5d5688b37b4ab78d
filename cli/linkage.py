"""The commands on a linkage config (``core.linkage_config``): sweep, check, error-study.

``finger sweep``, ``finger check`` and ``finger error-study`` hand a config
with a ``linkage:`` section to these functions; options the closed-form
finger alone has (QSM variants) are refused here with a usage error.
"""
from __future__ import annotations

import click

from cli.options import format_files, linkage_steps, progress_bar, resolve_output, say


def sweep(config, mechanisms, model, steps, variant, switching, out, overwrite):
    from core.linkage_config import load_linkage_config
    from core.linkage_study import choose_kernels, planned_runs, sweep_study

    if variant not in (None, "paper"):
        raise click.UsageError("--variant: a linkage config runs the paper's QSM only")
    folder, overwrite = resolve_output(out, overwrite)
    choose_kernels(config, mechanisms, model)
    cfg = load_linkage_config(config)
    steps = linkage_steps(steps, cfg)
    exact = switching != "paper"
    total = 2 * len(planned_runs(cfg, mechanisms, model, steps, exact))
    with progress_bar(total, "sweep") as tick:
        entries = sweep_study(cfg, folder, mechanisms=mechanisms, model=model, steps=steps,
                              exact=exact, overwrite=overwrite, progress=tick)
    say(format_files(entries, folder))


def check(config, mechanisms):
    from core.linkage_config import load_linkage_config
    from core.linkage_study import check_lines, choose_kernels, format_command

    choose_kernels(config, mechanisms)
    cfg = load_linkage_config(config)
    sw = cfg.sweep
    say(f"{cfg.path}: valid linkage config, {len(cfg.mechanisms)} mechanism(s); sweep "
        f"{format_command(cfg, sw.start)} .. {format_command(cfg, sw.stop).split(' = ')[1]} "
        f"({sw.points} points)")
    for line in check_lines(cfg, mechanisms):
        say(line)
    say(f"ok: all {len(mechanisms or cfg.mechanisms)} mechanism(s) can run")


def error_study(config, mechanism, steps, out, overwrite):
    from core.linkage_config import load_linkage_config
    from core.linkage_study import choose_kernels
    from core.linkage_study import error_study as run

    folder, overwrite = resolve_output(out, overwrite)
    choose_kernels(config, [mechanism] if mechanism else None, "qsm")
    cfg = load_linkage_config(config)
    steps = linkage_steps(steps, cfg)
    with progress_bar(len(steps or cfg.qsm_steps), "error-study") as tick:
        entries, cols = run(cfg, folder, mechanism=mechanism, steps=steps, overwrite=overwrite,
                            progress=tick)
    for i, s in enumerate(cols["step"][0]):
        errs = {k: v[0][i] for k, v in cols.items() if k.startswith("max_abs_err_phalanx_")}
        worst = ", ".join(f"{k[len('max_abs_err_phalanx_'):]} {v:.3e}" for k, v in errs.items())
        say(f"  step {s:.6g} {cols['step'][1]}: max |QSM - KSM| of the phalanx angles [rad]: {worst}")
    say(format_files(entries, folder))
