"""The commands on a linkage config (``core.linkage_config``): sweep, check, error-study.

``finger sweep``, ``finger check`` and ``finger error-study`` hand a config
with a ``linkage:`` section to these functions (QSM variants included).
"""
from __future__ import annotations

import math

import numpy as np

from cli.options import format_files, linkage_steps, progress_bar, resolve_output, say


def sweep(config, mechanisms, model, steps, variant, switching, out, overwrite):
    from core.linkage_config import load_linkage_config
    from core.linkage_study import PAPER_VARIANT, choose_kernels, planned_runs, sweep_study

    folder, overwrite = resolve_output(out, overwrite)
    choose_kernels(config, mechanisms, model, [float(s) for s in steps or ()])
    cfg = load_linkage_config(config)
    steps = linkage_steps(steps, cfg)
    exact = switching != "paper"
    total = 2 * len(planned_runs(cfg, mechanisms, model, steps, exact, [variant or PAPER_VARIANT]))
    with progress_bar(total, "sweep") as tick:
        entries = sweep_study(cfg, folder, mechanisms=mechanisms, model=model, steps=steps,
                              exact=exact, overwrite=overwrite, progress=tick, variant=variant)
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


def error_study(config, mechanism, steps, variants, variant_runs, out, overwrite):
    from core.linkage_config import load_linkage_config
    from core.linkage_study import choose_kernels, error_study as run, format_command

    folder, overwrite = resolve_output(out, overwrite)
    choose_kernels(config, [mechanism] if mechanism else None, "qsm", [float(s) for s in steps or ()],
                   len(variants or ["paper"]))
    cfg = load_linkage_config(config)
    steps = linkage_steps(steps, cfg)
    count = len(steps or cfg.qsm_steps) * len(variants or ["paper"])
    with progress_bar(count, "error-study") as tick:
        entries, cols, vcols = run(cfg, folder, mechanism=mechanism, steps=steps, overwrite=overwrite,
                                   progress=tick, variants=variants, variant_runs=variant_runs)
    if cols is not None:
        for i, s in enumerate(cols["step"][0]):
            errs = {k: v[0][i] for k, v in cols.items() if k.startswith("max_abs_err_phalanx_")}
            worst = ", ".join(f"{k[len('max_abs_err_phalanx_'):]} {v:.3e}" for k, v in errs.items())
            say(f"  step {format_command(cfg, s).split(' = ')[1]}: max |QSM - KSM| of the phalanx "
                f"angles [rad]: {worst}")
    if vcols is not None:
        say(_variant_table(cfg, vcols))
    say(format_files(entries, folder))


def _variant_table(cfg, cols) -> str:
    """One line per (variant, step): the largest phalanx error against the exact KSM, the
    events located and corrector iterations, and each variant's fitted order."""
    from core.linkage_study import ERROR_FLOOR_RAD, format_command

    lines = ["QSM variants against the exact KSM (largest |QSM - KSM| of the phalanx angles):",
             f"  {'variant':<22} {'order':>6} {'step':>16} {'max error':>13} {'events':>7} {'Newton it.':>10}"]
    variant, step = cols["variant"][0], cols["step"][0]
    for name in dict.fromkeys(variant):
        for k, i in enumerate(sorted(np.flatnonzero(variant == name), key=lambda i: -step[i])):
            order = cols["fitted_order"][0][i]
            shown = ("n/a" if math.isnan(order) else f"{order:.2f}") if k == 0 else ""
            lines.append(f"  {name if k == 0 else '':<22} {shown:>6} "
                         f"{format_command(cfg, step[i]).split(' = ')[1]:>16} "
                         f"{cols['max_abs_err_phalanx'][0][i]:>9.3e} rad {cols['events'][0][i]:>7} "
                         f"{cols['newton_iterations'][0][i]:>10}")
    lines.append(f"  order: slope of log(max error) against log(step), errors above {ERROR_FLOOR_RAD:g} rad "
                 "(the exact KSM's accuracy) only; n/a when fewer than two remain")
    return "\n".join(lines)
