"""Figures of the QSM variant error study, from the records of
``core.variant_study.run_variant_error_study``.

Each ``plot_*`` function draws into ``ax`` (a new figure when omitted) and
returns the figure. Step sizes are shown in mm, errors in rad, wall times in s.
"""
from __future__ import annotations

import matplotlib

matplotlib.use("Agg")  # files only, no display: must precede pyplot

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from core.variant_study import ERROR_FLOOR_RAD, by_variant, fit_order  # noqa: E402

MM = 1e3  # m -> mm for display
#: One style per variant; the paper's algorithm in black, as in Fig. 6.
VARIANT_STYLES = {
    "paper": dict(color="k", marker="o", ls="-"),
    "event": dict(color="tab:blue", marker="s", ls="--"),
    "corrector": dict(color="tab:orange", marker="^", ls="--"),
    "heun": dict(color="tab:green", marker="v", ls="--"),
    "event+corrector": dict(color="tab:red", marker="D", ls="-"),
    "event+heun": dict(color="tab:purple", marker="P", ls="-"),
    "heun+corrector": dict(color="tab:brown", marker="X", ls="-."),
    "event+heun+corrector": dict(color="tab:pink", marker="*", ls="-"),
}
_ERROR_LABELS = {
    "max_error_theta_p_rad": r"max over the sweep of $|\theta_p^{QSM} - \theta_p^{KSM}|$ [rad]",
    "end_error_theta_p_rad": r"$|\theta_p^{QSM} - \theta_p^{KSM}|$ at the end of the sweep [rad]",
    "max_error_theta_q_rad": r"max over the sweep of $|\theta_q^{QSM} - \theta_q^{KSM}|$ [rad]",
}


def _axes(ax, figsize=(8.4, 4.4)):
    if ax is None:
        fig, ax = plt.subplots(figsize=figsize, layout="constrained")
    return ax.figure, ax


DISPLAY_FLOOR_RAD = 1e-16  # an error of exactly 0 is drawn here (log axes cannot show 0)


def _reference_error(records) -> dict:
    """step [m] -> the KSM reference's own th_p error on that grid (``reference_error_theta_p_rad``)."""
    return {r["step_m"]: r["reference_error_theta_p_rad"] for r in records
            if "reference_error_theta_p_rad" in r}


def _shown(errors):
    return np.maximum(np.asarray(errors, dtype=float), DISPLAY_FLOOR_RAD)


def plot_error_vs_step(records, *, ax=None, key="max_error_theta_p_rad", floor=ERROR_FLOOR_RAD):
    """Error against the QSM step (log-log), one line per variant, its fitted order in the legend.

    The order is the least-squares slope over the points above ``floor`` [rad]
    (the dotted line, about the KSM reference's accuracy); "n/a" when fewer
    than two points are above it. The dashed line is the reference's own
    error on each grid, measured by the study: errors near or below it are the
    reference's, not the variant's.
    """
    fig, ax = _axes(ax)
    for name, rows in by_variant(records).items():
        steps = np.array([r["step_m"] for r in rows])
        errors = np.array([r[key] for r in rows])
        order = fit_order(steps, errors, floor)
        label = f"{name} (order {order:.2f})" if order is not None else f"{name} (order n/a)"
        ax.loglog(steps * MM, _shown(errors), label=label, **VARIANT_STYLES.get(name, {}))
    ref = _reference_error(records)
    if ref:
        steps = np.array(sorted(ref))
        ax.loglog(steps * MM, _shown([ref[h] for h in steps]), color="0.3", ls="--", lw=0.9,
                  label="exact KSM's own error")
    ax.axhline(floor, color="0.5", ls=":", lw=1, label=f"fit floor {floor:.0e} rad")
    ax.set_xlabel(r"QSM step $\Delta\rho_0$ [mm]")
    ax.set_ylabel(_ERROR_LABELS.get(key, f"{key} [rad]"))
    ax.set_title("QSM variants against the exact KSM")
    ax.legend(fontsize="small", loc="upper left", bbox_to_anchor=(1.02, 1.0))
    ax.grid(True, which="both", alpha=0.3)
    return fig


def plot_error_vs_wall_time(records, *, ax=None, key="max_error_theta_p_rad"):
    """Error against the measured wall time of one run (log-log), one line per variant.

    Each point is one step size; a variant to the lower left of another buys
    its accuracy more cheaply.
    """
    fig, ax = _axes(ax)
    for name, rows in by_variant(records).items():
        wall = np.array([r["wall_time_s"] for r in rows])
        errors = np.array([r[key] for r in rows])
        ax.loglog(wall, _shown(errors), label=name, **VARIANT_STYLES.get(name, {}))
    ref = _reference_error(records)
    if ref:
        ax.axhline(max(ref.values()), color="0.3", ls="--", lw=0.9, label="exact KSM's own error (largest)")
    ax.set_xlabel("wall time per run [s]")
    ax.set_ylabel(_ERROR_LABELS.get(key, f"{key} [rad]"))
    ax.set_title("Accuracy against cost")
    ax.legend(fontsize="small", loc="upper left", bbox_to_anchor=(1.02, 1.0))
    ax.grid(True, which="both", alpha=0.3)
    return fig
