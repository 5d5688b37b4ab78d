"""The report's figures (matplotlib, Agg backend).

Each ``plot_*`` function draws into ``ax`` (a new figure when omitted) and
returns the figure. A *run* is any mapping of dataset columns to arrays (a
pandas DataFrame, a ``core.model.api.Sweep``): SI units as in
``core.model.api.COLUMN_UNITS``. Axes are labelled in display units: lengths in
mm, angles in rad (as the paper prints them), forces in N.
"""
from __future__ import annotations

import itertools
import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only, no display: must precede pyplot
matplotlib.rcParams["svg.hashsalt"] = "finger"  # stable SVG ids: same data, same file
# Titles at the top of their axes (matplotlib's place when nothing overlaps there, as in
# every figure here), not placed anew at each draw: placing one measures every tick
# label of its axes.
matplotlib.rcParams["axes.titley"] = 1.0

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from core.model import layout  # noqa: E402
from core.model.design import I_M, I_THPC, I_XQC, I_YQC  # noqa: E402
from core.model.qg2011 import (  # noqa: E402
    BOTH_CONTACTS, FIRST_CONTACT, NO_CONTACT, second_contact_angle,
)

MM = 1e3  # m -> mm for display
#: Fill of each contact state (Fig. 5's white / pale grey / dark grey).
STATE_COLORS = ("white", "0.88", "0.62")
STATE_NAMES = ("no contact", "first contact", "both contacts")
#: Line styles of Fig. 5: the paper draws (c) dashed and (d) with crosses.
MECHANISM_STYLES = {
    "a": dict(ls="-", color="k", lw=1.6),
    "b": dict(ls="-.", color="tab:blue", lw=1.6),
    "c": dict(ls="--", color="tab:red", lw=1.6),
    "d": dict(ls=":", color="tab:green", lw=1.2, marker="x", markevery=6, ms=5),
}
_EXTRA_STYLES = itertools.cycle([dict(ls=s, lw=1.4) for s in ("-", "--", "-.", ":")])


def _axes(ax, figsize=(6.4, 4.2)):
    if ax is None:
        fig, ax = plt.subplots(figsize=figsize, layout="constrained")
    return ax.figure, ax


def _col(run, name) -> np.ndarray:
    return np.asarray(run[name], dtype=float)


def style_of(name: str) -> dict:
    """Line style of mechanism ``name`` (the paper's a-d, then a cycle)."""
    return dict(MECHANISM_STYLES[name]) if name in MECHANISM_STYLES else dict(next(_EXTRA_STYLES))


def stage_spans(run) -> list[tuple[int, float, float]]:
    """(contact state, rho0 from, rho0 to) [m] of each stage of a sweep, in order."""
    rho0, state = _col(run, "rho0"), _col(run, "contact_state").astype(int)
    spans, start = [], 0
    for i in range(1, rho0.size + 1):
        if i == rho0.size or state[i] != state[start]:
            end = rho0[i] if i < rho0.size else rho0[-1]
            spans.append((int(state[start]), rho0[start], end))
            start = i
    return spans


def shade_stages(ax, run) -> None:
    """Shade the rho0 axis of ``ax`` by contact state (white, pale grey, dark grey)."""
    for state, lo, hi in stage_spans(run):
        ax.axvspan(lo * MM, hi * MM, color=STATE_COLORS[state], zorder=0, lw=0)


# --------------------------------------------------------------------------
# Fig. 4: th_p, th_q and rho along rho0
# --------------------------------------------------------------------------
def plot_fig4(run, *, ax=None, title=None):
    """Fig. 4: th_p, th_q [rad] (left axis) and rho [mm] (right axis) against rho0 [mm].

    Stages shaded by contact state; the located contact events (rows with
    is_event = 1) marked by vertical lines.
    """
    fig, ax = _axes(ax)
    rho0 = _col(run, "rho0") * MM
    shade_stages(ax, run)
    l_p, = ax.plot(rho0, _col(run, "theta_p"), "k-", lw=1.6, label=r"$\theta_p$")
    l_q, = ax.plot(rho0, _col(run, "theta_q"), "k--", lw=1.6, label=r"$\theta_q$")
    ax.set_xlabel(r"commanded actuator length $\rho_0$ [mm]")
    ax.set_ylabel(r"$\theta_p$, $\theta_q$ [rad]")
    right = ax.twinx()
    l_r, = right.plot(rho0, _col(run, "rho") * MM, color="tab:blue", lw=1.6, label=r"$\rho$")
    l_0, = right.plot(rho0, rho0, color="tab:blue", lw=0.8, ls=":", label=r"$\rho = \rho_0$")
    right.set_ylabel(r"actual actuator length $\rho$ [mm]", color="tab:blue")
    right.tick_params(axis="y", colors="tab:blue")
    events = _col(run, "is_event") == 1
    for x, state in zip(rho0[events], _col(run, "contact_state")[events]):
        ax.axvline(x, color="0.3", lw=0.8, ls="-.")
        ax.annotate(f"{STATE_NAMES[int(state)]}\n{x:.3f} mm", (x, 1.0), xycoords=("data", "axes fraction"),
                    xytext=(3, -3), textcoords="offset points", va="top", fontsize=7)
    ax.plot(rho0[events], _col(run, "theta_p")[events], "ko", ms=4)
    ax.plot(rho0[events], _col(run, "theta_q")[events], "ks", ms=4, mfc="white")
    ax.set_xlim(rho0[0], rho0[-1])
    ax.legend(handles=[l_p, l_q, l_r, l_0], loc="lower right", fontsize=8, framealpha=0.9)
    ax.set_title(title or "Fig. 4: configuration and actuator length along the sweep")
    return fig


# --------------------------------------------------------------------------
# Fig. 5: the (th_p, th_q) plane
# --------------------------------------------------------------------------
def contact_state_map(th_p: np.ndarray, th_q: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Contact state (0, 1, 2) at each (th_p, th_q) [rad]: the model's own rule of
    Sect. 3.3.1 (first contact where th_p >= th_pc, both where also th_q >= th_qc(th_p),
    reading R4), ``core.model.qg2011.state_of_angles``'s arithmetic on whole arrays."""
    th_p, th_q = np.broadcast_arrays(np.asarray(th_p, dtype=float), np.asarray(th_q, dtype=float))
    a, q = th_p.ravel(), th_q.ravel()
    m = p[I_M]
    th_qc = layout.libm(math.atan2, p[I_YQC] - m * layout.libm(math.sin, a),
                        p[I_XQC] - m * layout.libm(math.cos, a)) - a  # qg2011.second_contact_angle
    x = q - th_qc
    e_q = layout.libm(math.atan2, layout.libm(math.sin, x), layout.libm(math.cos, x))  # wrap_angle
    state = np.where((e_q < 0.0) | (e_q > 0.5 * math.pi), FIRST_CONTACT, BOTH_CONTACTS)
    state[a - p[I_THPC] < 0.0] = NO_CONTACT
    return state.reshape(th_p.shape)


def _contact_plane(ax, runs: dict, p: np.ndarray, xlim, ylim, resolution: int) -> None:
    """Shade the contact states over xlim x ylim [rad], draw each run's path and the point."""
    x = np.linspace(xlim[0], xlim[1], resolution)
    y = np.linspace(ylim[0], ylim[1], resolution)
    X, Y = np.meshgrid(x, y)
    Z = contact_state_map(X, Y, p)
    ax.contourf(X, Y, Z, levels=[-0.5, 0.5, 1.5, 2.5], colors=STATE_COLORS, zorder=0)
    ax.contour(X, Y, Z, levels=[0.5, 1.5], colors="0.4", linewidths=0.6, zorder=1)
    for name, run in runs.items():
        ax.plot(_col(run, "theta_p"), _col(run, "theta_q"), label=f"({name})", zorder=3, **style_of(name))
    th_pc, th_qc = phase_point(p)
    ax.plot([th_pc], [th_qc], "o", mfc="white", mec="k", ms=7, zorder=4,
            label=rf"$(\theta_{{pc}}, \theta_{{qc}})$ = ({th_pc:.4f}, {th_qc:.4f}) rad")
    ax.set_xlim(*xlim)
    ax.set_ylim(*ylim)


def plot_fig5(runs: dict, p: np.ndarray, *, ax=None, resolution=400, inset=True):
    """Fig. 5: the path of each mechanism in the (th_p, th_q) plane [rad].

    The areas no contact / first contact / both contacts (white / pale grey /
    dark grey) are evaluated from the contact conditions on a grid by
    ``contact_state_map`` with the geometry and object of ``p``; the point
    (th_pc, th_qc(th_pc)) is marked. ``inset`` adds a zoom on that point.
    """
    fig, ax = _axes(ax, figsize=(7.6, 5.0))
    th_pc, th_qc = phase_point(p)
    xs = np.concatenate([_col(r, "theta_p") for r in runs.values()] + [[th_pc]])
    ys = np.concatenate([_col(r, "theta_q") for r in runs.values()] + [[th_qc]])
    pad_x, pad_y = 0.06 * np.ptp(xs), 0.06 * np.ptp(ys)
    _contact_plane(ax, runs, p, (xs.min() - pad_x, xs.max() + pad_x), (ys.min() - pad_y, ys.max() + pad_y),
                   resolution)
    ax.set_xlabel(r"first phalanx $\theta_p$ [rad]")
    ax.set_ylabel(r"second phalanx $\theta_q$ (relative to the first) [rad]")
    ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=8, borderaxespad=0)
    for state, (tx, ty, ha, va) in enumerate(((0.02, 0.02, "left", "bottom"), (0.98, 0.02, "right", "bottom"),
                                              (0.98, 0.98, "right", "top"))):
        ax.text(tx, ty, STATE_NAMES[state], transform=ax.transAxes, fontsize=8, color="0.15", ha=ha, va=va,
                bbox=dict(fc="white", ec="none", alpha=0.7, pad=1))
    if inset:
        # the part of the paths within a few hundredths of a radian of the point
        near = (np.abs(xs - th_pc) < 0.1) & (np.abs(ys - th_qc) < 0.03)
        zx = (min(xs[near].min(), th_pc - 0.004) - 0.003, max(xs[near].max(), th_pc + 0.004) + 0.003)
        zy = (min(ys[near].min(), th_qc - 0.01) - 0.004, max(ys[near].max(), th_qc + 0.01) + 0.004)
        sub = ax.inset_axes((0.06, 0.55, 0.42, 0.40))
        _contact_plane(sub, runs, p, zx, zy, resolution // 2)
        sub.tick_params(labelsize=6)
        sub.set_title(r"zoom on $(\theta_{pc}, \theta_{qc})$ [rad]", fontsize=7)
        ax.indicate_inset_zoom(sub, edgecolor="0.3")
    ax.set_title("Fig. 5: configurations of the mechanisms in the $(\\theta_p, \\theta_q)$ plane")
    return fig


# --------------------------------------------------------------------------
# Fig. 6: QSM discrepancy
# --------------------------------------------------------------------------
def envelope(x: np.ndarray, y: np.ndarray, max_points: int = 4000):
    """Thin (x, y) to at most ``max_points`` keeping each bin's min and max of y,
    so a log plot of 10^5 points shows the same envelope in a small file."""
    if x.size <= max_points:
        return x, y
    bins = max_points // 2
    edges = np.linspace(0, x.size, bins + 1).astype(int)
    xs, ys = [], []
    for lo, hi in zip(edges[:-1], edges[1:]):
        seg = y[lo:hi]
        i, j = lo + int(np.nanargmin(seg)), lo + int(np.nanargmax(seg))
        for k in sorted((i, j)):
            xs.append(x[k])
            ys.append(y[k])
    return np.array(xs), np.array(ys)


def step_label(step: float) -> str:
    """'0.2 mm', '20 um', ... for a QSM step [m]."""
    if step >= 1e-4:
        return f"{step * MM:g} mm"
    return f"{step * 1e6:g} µm"


def plot_fig6(errors: dict, *, ax=None, stages=None):
    """Fig. 6: |th_p(QSM) - th_p(KSM)| [rad] against rho0 [mm], one line per QSM step,
    log scale. ``errors`` maps step [m] -> (rho0 [m], discrepancy [rad]).

    Exact zeros (the start point) cannot be drawn on a log axis and are left out.
    ``stages``, a KSM run, shades the contact stages.
    """
    fig, ax = _axes(ax)
    if stages is not None:
        shade_stages(ax, stages)
    for (step, (rho0, err)), ls in zip(sorted(errors.items(), reverse=True), itertools.cycle(["-", "--", "-.", ":"])):
        rho0, err = np.asarray(rho0, float), np.abs(np.asarray(err, float))
        keep = err > 0
        xs, ys = envelope(rho0[keep] * MM, err[keep])
        n = rho0.size - 1
        ax.plot(xs, ys, ls=ls, color="k", lw=1.2, label=rf"$\Delta\rho_0$ = {step_label(step)} ({n} steps)")
    ax.set_yscale("log")
    ax.set_xlabel(r"commanded actuator length $\rho_0$ [mm]")
    ax.set_ylabel(r"$|\theta_p^{QSM} - \theta_p^{KSM}|$ [rad]")
    ax.legend(fontsize=8, loc="lower right", framealpha=0.9)
    ax.set_title(r"Fig. 6: discrepancy in $\theta_p$ between QSM and KSM")
    return fig


# --------------------------------------------------------------------------
# Ejection margins (Eq. 22)
# --------------------------------------------------------------------------
def plot_margins(runs: dict, *, ax=None, tolerance=0.0):
    """Ejection margins margin_p, margin_q = -f_n [N] (Eq. 22) against rho0 [mm] for
    each mechanism; points below -``tolerance`` [N] are marked with red crosses."""
    fig, ax = _axes(ax)
    for name, run in runs.items():
        rho0 = _col(run, "rho0") * MM
        st = style_of(name)
        st.pop("marker", None), st.pop("markevery", None), st.pop("ms", None)
        for col, lw in (("margin_p", 1.6), ("margin_q", 0.9)):
            m = _col(run, col)
            st["lw"] = lw
            ax.plot(rho0, m, label=f"({name}) {col}", **st)
            bad = m < -tolerance
            if bad.any():
                ax.plot(rho0[bad], m[bad], "x", color="red", ms=6, zorder=5)
    ax.axhline(0.0, color="0.4", lw=0.8)
    ax.set_xlabel(r"commanded actuator length $\rho_0$ [mm]")
    ax.set_ylabel(r"ejection margin $-f_{n}$ [N] (Eq. 22)")
    ax.legend(fontsize=7, ncol=2, loc="upper left", framealpha=0.9)
    ax.set_title("Ejection margins, Eq. (22): negative = the contact is lost")
    return fig


# --------------------------------------------------------------------------
# The finger itself
# --------------------------------------------------------------------------
_LINK_STYLE = {
    "rho": dict(color="tab:blue", lw=3.0, solid_capstyle="butt"),
    "d": dict(color="tab:red", lw=2.0), "d_1": dict(color="tab:red", lw=2.0),
    "c": dict(color="tab:green", lw=1.6), "b": dict(color="tab:orange", lw=2.0),
    "a": dict(color="0.35", lw=1.2), "n": dict(color="0.35", lw=1.2),
    "m": dict(color="0.35", lw=1.2, ls=":"), "e-g": dict(color="0.35", lw=1.2),
}
_BODY_FILL = {"proximal phalanx": "#d9e3ef", "second phalanx": "#f3dfc6"}
_JOINT_DOTS = ("O", "pivot_d", "distal", "b_c", "c_d", "attach")
_JOINT_LABELS = (("O", r"$\theta_p$"), ("distal", r"$\theta_q$"), ("pivot_d", r"$\theta_1$"),
                 ("ground", "fixed end"), ("p_c", "$p_c$"), ("q_c", "$q_c$"))


class FingerArtists:
    """The artists of one drawn finger on ``ax``, created once and moved by ``update``
    (so an animation redraws without rebuilding the axes). Coordinates in mm."""

    def __init__(self, ax, joints: dict, labels: bool = True):
        self.ax = ax
        j = {k: v * MM for k, v in joints.items()}
        self.bodies = {}
        for name, outline in layout.BODIES:
            if name in _BODY_FILL:
                self.bodies[name] = ax.fill(*np.array([j[k] for k in outline]).T, color=_BODY_FILL[name],
                                            ec="0.5", lw=0.6, zorder=1)[0]
        self.links = {name: ax.plot(*np.array([j[a], j[b]]).T, zorder=2, **_LINK_STYLE.get(name, {}))[0]
                      for name, a, b in layout.LINKS}
        self.dots = ax.plot(*np.array([j[k] for k in _JOINT_DOTS]).T, "o", mfc="white", mec="k", ms=4, zorder=3)[0]
        for k in ("ground", "O"):
            ax.plot(*j[k], marker=(3, 0, 0), color="k", ms=9, zorder=3)
        obj = np.array([j["p_c"], j["q_c"]]).T
        ax.plot(*obj, color="0.55", lw=6, alpha=0.35, solid_capstyle="round", zorder=0)
        ax.plot(*obj, "s", color="0.3", ms=5, zorder=4, label="object points $p_c$, $q_c$")
        self.contacts = ax.plot(*np.array([j["x_p"], j["x_q"]]).T, "*", color="tab:purple", ls="none",
                                ms=8, zorder=5, label="finger points $x_p$, $x_q$")[0]
        self.labels = []
        if labels:
            for name in ("a", "b", "c", "d", "rho"):
                _, a, b = next(link for link in layout.LINKS if link[0] == name)
                self.labels.append(ax.annotate(r"$\rho$" if name == "rho" else name, 0.5 * (j[a] + j[b]),
                                               xytext=(3, 3), textcoords="offset points", fontsize=7,
                                               color=_LINK_STYLE[name]["color"]))
            for k, txt in _JOINT_LABELS:
                ax.annotate(txt, j[k], xytext=(-4, 4), textcoords="offset points", fontsize=7, ha="right")
        ax.set_aspect("equal")
        ax.set_xlabel("x [mm]")
        ax.set_ylabel("y [mm]")
        ax.grid(True, lw=0.3, color="0.85")

    def update(self, joints: dict) -> None:
        """Move every artist to ``joints`` [m] (``layout.joint_positions``)."""
        j = {k: v * MM for k, v in joints.items()}
        for name, outline in layout.BODIES:
            if name in self.bodies:
                self.bodies[name].set_xy(np.array([j[k] for k in outline]))
        for name, a, b in layout.LINKS:
            self.links[name].set_data(*np.array([j[a], j[b]]).T)
        self.dots.set_data(*np.array([j[k] for k in _JOINT_DOTS]).T)
        self.contacts.set_data(*np.array([j["x_p"], j["x_q"]]).T)

    @property
    def moving(self) -> list:
        """The artists ``update`` moves (an animation redraws these alone)."""
        return [*self.bodies.values(), *self.links.values(), self.dots, self.contacts]


def plot_finger(th_p: float, th_1: float, p: np.ndarray, *, ax=None, l_q=None,
                distal_length=None, title=None, limits=None, labels=True):
    """The finger at psi = (th_p, th_1) [rad] from ``core.model.layout``: phalanges
    filled, links a-d, the actuator rho, the joints, the contact points x_p, x_q
    and the object points p_c, q_c. Coordinates in mm, base frame, equal aspect.
    ``l_q`` [m] places x_q (default: layout's); ``limits`` (x0, x1, y0, y1) [mm]."""
    fig, ax = _axes(ax, figsize=(4.2, 4.6))
    FingerArtists(ax, layout.joint_positions(th_p, th_1, p, distal_length=distal_length, l_q=l_q), labels)
    if limits is not None:
        ax.set_xlim(limits[0], limits[1])
        ax.set_ylim(limits[2], limits[3])
    if title:
        ax.set_title(title, fontsize=9)
    return fig


def finger_limits(run, p: np.ndarray, distal_length=None, margin=0.004):
    """Axis limits (x0, x1, y0, y1) [mm] enclosing the finger at every row of ``run``."""
    paths = layout.joint_paths(_col(run, "theta_p"), _col(run, "theta_1"), p,
                               distal_length=distal_length)
    return tuple(v * MM for v in layout.bounding_box([paths], margin))


def plot_finger_sequence(poses: list[dict], p: np.ndarray, *, ax=None, distal_length=None, limits=None):
    """The finger at several poses side by side. ``poses``: dicts with th_p, th_1 [rad],
    l_q [m] (or None), title. ``ax``: as many axes (a new row of panels when omitted)."""
    if ax is None:
        fig, ax = plt.subplots(1, len(poses), figsize=(3.2 * len(poses), 4.0), layout="constrained",
                               sharex=True, sharey=True, squeeze=False)
        ax = ax[0]
    for a, pose in zip(ax, poses):
        plot_finger(pose["th_p"], pose["th_1"], p, ax=a, l_q=pose.get("l_q"), title=pose["title"],
                    distal_length=distal_length, limits=limits, labels=a is ax[0])
    ax[0].legend(fontsize=6, loc="lower left")
    return ax[0].figure


def animation_rows(run, frames: int) -> np.ndarray:
    """About ``frames`` evenly spaced row indices of ``run``, every event row included."""
    n = len(_col(run, "rho0"))
    even = np.linspace(0, n - 1, min(frames, n)).round().astype(int)
    return np.unique(np.concatenate([even, np.flatnonzero(_col(run, "is_event") == 1)]))


def animate_grasp(run, p: np.ndarray, path: Path, *, distal_length=None, frames=60, fps=10, dpi=64):
    """Write an animated GIF of the finger along ``run`` (``grasp_animation``) with
    ``write_gif``. Returns ``path``."""
    fig, moving, each_frame = grasp_animation(run, p, distal_length=distal_length, frames=frames)
    write_gif(fig, path, moving, each_frame, fps=fps, dpi=dpi)
    plt.close(fig)
    return path


def grasp_animation(run, p: np.ndarray, *, distal_length=None, frames=60):
    """(figure, the artists that move, an iterator moving them to each frame in turn) of
    the finger along ``run``: about ``frames`` rows, every event row kept.

    x_q is drawn at the row's frozen l_q once the second contact is established,
    before that at layout's default."""
    rows = animation_rows(run, frames)
    th_p, th_1 = _col(run, "theta_p"), _col(run, "theta_1")
    rho0, rho, l_q = _col(run, "rho0"), _col(run, "rho"), _col(run, "l_q")
    state = _col(run, "contact_state").astype(int)

    paths = layout.joint_paths(th_p[rows], th_1[rows], p, distal_length=distal_length, l_q=l_q[rows])

    def joints(frame):
        return {name: xy[frame] for name, xy in paths.items()}

    limits = finger_limits(run, p, distal_length)
    fig = plt.figure(figsize=(4.0, 4.4))
    ax = fig.add_axes((0.15, 0.1, 0.8, 0.78))
    art = FingerArtists(ax, joints(0), labels=False)
    ax.set_xlim(limits[0], limits[1])
    ax.set_ylim(limits[2], limits[3])
    # Plain-text title: mathtext re-parsed on each frame is the slowest part of a frame.
    title = ax.set_title("", fontsize=9)

    def each_frame():
        for frame, k in enumerate(rows):
            art.update(joints(frame))
            title.set_text(f"ρ0 = {rho0[k] * MM:.2f} mm, ρ = {rho[k] * MM:.2f} mm\n{STATE_NAMES[state[k]]}")
            yield

    return fig, [*art.moving, title], each_frame()


def redrawn_layer(moving: list) -> list:
    """The artists an animation draws on each frame, in drawing order: ``moving`` and,
    in the same axes, every line, patch and text with a zorder at least the lowest
    of theirs (so what lay above a moving artist in a full draw still does). The
    axes' grid, ticks and spines are left in the still image."""
    from matplotlib.axis import Axis
    from matplotlib.spines import Spine

    ids = {id(a) for a in moving}
    layer = list(moving)
    for ax in {a.axes for a in moving if a.axes is not None}:
        lowest = min(a.get_zorder() for a in moving if a.axes is ax)
        layer += [a for a in ax.get_children()
                  if id(a) not in ids and a is not ax.patch and not isinstance(a, (Axis, Spine))
                  and a.get_zorder() >= lowest]
    return sorted(layer, key=lambda a: a.get_zorder())


def write_gif(fig, path: Path, moving: list, frames, *, fps: float, dpi: float) -> None:
    """Write ``path``, an animated GIF of ``fig`` at ``dpi``: one frame for each item of
    the iterable ``frames`` (taking one moves the artists ``moving`` to that frame),
    each shown 1/``fps`` s, looped (the frames, timing and loop of matplotlib's PillowWriter).

    The figure is drawn in full once, without ``redrawn_layer(moving)``; each frame puts
    that still image back and draws the layer on top of it (blitting in the Agg
    canvas). Only the layer's artists differ from a full draw of the frame: they lie
    above the axes' grid lines and spines, which a full draw puts above artists of
    zorder below 1.5 and 2.5. The frames are opaque (RGB: the figures' background is)."""
    from PIL import Image

    layer = redrawn_layer(moving)
    for a in layer:
        a.set_animated(True)
    fig.set_dpi(dpi)
    canvas = fig.canvas
    still, images = None, []
    for _ in frames:
        if still is None:
            canvas.draw()  # all but the layer, laid out at this frame
            still = canvas.copy_from_bbox(fig.bbox)
        else:
            canvas.restore_region(still)
        for a in layer:
            fig.draw_artist(a)
        rgb = Image.frombuffer("RGBA", canvas.get_width_height(), canvas.buffer_rgba(), "raw", "RGBA", 0, 1)
        # A palette of its own per frame, by Pillow's octree: a tenth of the time of the
        # median cut that saving RGB frames runs, within a few levels of each colour.
        images.append(rgb.convert("RGB").quantize(256, method=Image.Quantize.FASTOCTREE))
    images[0].save(path, save_all=True, append_images=images[1:], duration=int(1000 / fps), loop=0)


def close(fig) -> None:
    """Release a figure (the report makes many)."""
    plt.close(fig)


def phase_point(p: np.ndarray) -> tuple[float, float]:
    """(th_pc, th_qc(th_pc)) [rad]: the point Fig. 5 marks."""
    return p[I_THPC], second_contact_angle(p[I_THPC], p)


__all__ = [
    "plot_fig4", "plot_fig5", "plot_fig6", "plot_margins", "plot_finger", "plot_finger_sequence",
    "animate_grasp", "grasp_animation", "write_gif", "contact_state_map", "stage_spans", "envelope", "finger_limits", "phase_point",
    "step_label", "close",
]


# --------------------------------------------------------------------------
# Against MuJoCo (``core.report.validation``)
# --------------------------------------------------------------------------
def plot_validation(validation: dict, display: dict):
    """MuJoCo - KSM along the command, per mechanism: max |dq| [rad] and max |df| [N], log
    scale (exact zeros left out). ``validation``: mechanism -> ``core.report.validation.Validation``;
    ``display``: command column -> (symbol, unit, factor from SI)."""
    fig, axes = plt.subplots(1, 2, figsize=(9.6, 3.8), layout="constrained")
    v0 = next(iter(validation.values()))
    sym, unit, f = display[v0.command]
    for m, v in validation.items():
        u = np.asarray(v.table[v.command], float) * f
        style = style_of(m)
        for ax, col in zip(axes, ("max_abs_dq_rad", "max_abs_df_N")):
            y = np.asarray(v.table[col], float)
            keep = y > 0
            ax.plot(u[keep], y[keep], marker="o", ms=3, label=m, color=style.get("color"),
                    ls=style.get("ls", "-"), lw=style.get("lw", 1.4))
    for ax, label in zip(axes, (r"max $|q_{MuJoCo} - q_{KSM}|$ [rad]", r"max $|f_{MuJoCo} - f_{KSM}|$ [N]")):
        ax.set_yscale("log")
        ax.set_xlabel(f"command {sym} [{unit}]")
        ax.set_ylabel(label)
        ax.grid(True, which="major", alpha=0.3)
    axes[0].legend(fontsize=8, framealpha=0.9)
    fig.suptitle("MuJoCo against the KSM along the command")
    return fig
