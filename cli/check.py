"""``finger check``: validate a config and print its geometry diagnostics."""
from __future__ import annotations

import click

from cli.options import config_argument, mechanism_option, say


@click.command("check")
@config_argument()
@mechanism_option()
def command(config, mechanisms):
    """Validate CONFIG and print, for each mechanism, the diagnostics that decide
    whether it can run: the four-bar workspace computed from the geometry (beside
    the paper's printed range), the closure residual of the rest angles, th_pc,
    th_qc, l_p, l_q, and whether the sweep stays inside the workspace (a trial
    KSM sweep, with the contact events it finds); then the design diagnostics
    of that sweep: the closing sequence (sequential, coupled or simultaneous,
    with the measured th_q change before the first contact), whether the
    second phalanx reaches the object first (and at which rho0), the smallest
    ejection margins of Eq. (22) and where, the grasp forces at the end of the
    sweep, and an exit from the four-bar workspace.

    Exit 0 when the config can run; otherwise the first problem is reported on
    stderr (exit 2 invalid input, 3 numerical failure).

    \b
    Example:
      finger check configs/paper.yaml
    """
    from core.config import is_linkage_file, load_config
    from core.checks import PAPER_WORKSPACE, check_config
    from core.study_plan import step_label

    if is_linkage_file(config):
        from cli import linkage
        return linkage.check(config, mechanisms)
    cfg = load_config(config)
    checks = check_config(cfg, mechanisms)
    sweep = cfg.sweep
    say(f"{cfg.path}: valid config, {len(cfg.mechanisms)} mechanism(s); sweep rho0 "
        f"{sweep.rho0_start * 1e3:g}..{sweep.rho0_stop * 1e3:g} mm ({sweep.points} points); "
        f"QSM steps {', '.join(step_label(s) for s in cfg.qsm_steps)}")
    for check in checks:
        say(_describe(cfg, check, PAPER_WORKSPACE))
    problems = [p for c in checks for p in c.problems]
    if problems:
        raise problems[0]
    say(f"ok: all {len(checks)} mechanism(s) can run")


def _describe(cfg, c, paper_workspace) -> str:
    """The diagnostics of one mechanism, a few aligned lines."""
    lo, hi = c.workspace
    res = ", ".join(f"{r:+.4f}" for r in c.closure_residual)
    lines = [
        f"mechanism {c.name}: {cfg.mechanisms[c.name].description}",
        f"  four-bar workspace  th_1 in [{lo:.4f}, {hi:.4f}] rad from the geometry "
        f"(the paper prints [{paper_workspace[0]}, {paper_workspace[1]}]; reading R7, docs/reading.md)",
        f"  rest angles         th_20..th_40 = " + ", ".join(f"{v:.4f}" for v in c.rest_angles)
        + " rad; closure at th_10 gives " + ", ".join(f"{v:.4f}" for v in c.rest_closure)
        + f"; residual {res} rad (reading R8, docs/reading.md)",
        f"  first contact       th_pc = {c.th_pc:.4f} rad, l_p = {c.l_p * 1e3:.3f} mm "
        f"(first phalanx m = {c.m * 1e3:.3f} mm)",
        f"  second contact      th_qc = {c.th_qc:.4f} rad, l_q = {c.l_q * 1e3:.3f} mm at th_p = th_pc",
    ]
    if c.sweep_th_1 is not None:
        events = ", ".join(f"{r * 1e3:.3f}" for r in c.events_rho0) or "none"
        lines.append(f"  sweep               th_1 stays in [{c.sweep_th_1[0]:.4f}, "
                     f"{c.sweep_th_1[1]:.4f}] rad, inside the workspace; contact events at "
                     f"rho0 = {events} mm")
    if c.diagnostics is not None:
        for k, line in enumerate(c.diagnostics.summary()):
            lines.append(f"  {'design' if k == 0 else '':<19} {line}")
    for problem in c.problems:
        lines.append(f"  PROBLEM             {problem}")
    return "\n".join(lines)
