"""Drawings of any planar linkage-driven finger (a config with ``linkage:``, docs/linkage.md).

``plot_linkage`` draws a compiled mechanism at a configuration: every moving
body as a filled polygon (the convex hull of its points; a bar for a body of
two points), the phalanges in the colours of the paper finger's drawing
(``core.report.figures``) and labelled, every joint (tree and cut) as a circle,
the ground's attachments as triangles, return springs as zigzags, the
prismatic actuator as a thick blue bar (the paper drawing's rho) or the rotary
(torque) actuator as a blue ring on its joint, object points as crosses and
the established contacts (bits of the KSM contact-state mask) highlighted:
red cross, the contact segment in purple and a star where the contact acts.
Coordinates in mm, base frame, equal aspect.

``animate_linkage`` writes a GIF of a KSM sweep (at most ``frames`` frames,
every contact event among them; ``figures.write_gif``), and ``plot_closing_sequence``
the phalanx angles against the command with the contact events marked.
Positions come from ``core.model.linkage.layout``; the body points from
``core.linkage_points``.

Command line (the drawings of docs/linkage.md)::

    python -m core.report.linkage_figures CONFIG OUT.png [--mechanism NAME]
        [--closing CLOSING.png] [--gif OUT.gif]

draws the mechanism at its rest pose and at the end of its sweep, side by side.
"""
from __future__ import annotations

import argparse
import itertools
import math
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from core.report.figures import _BODY_FILL, MM, _axes, plt, write_gif  # Agg backend, set by figures

from core.linkage_config import CompiledLinkage, load_linkage_config
from core.linkage_points import body_points
from core.model.linkage import api as lapi
from core.model.linkage import layout
from core.model.linkage.arrays import PRISMATIC

#: Phalanx fills, from the base out: the paper drawing's two, then more.
PHALANX_FILLS = (_BODY_FILL["proximal phalanx"], _BODY_FILL["second phalanx"], "#dcefd9", "#efd9ec", "#efeed9")
#: Edge (and bar) colours of the other bodies, in order.
LINK_COLORS = ("tab:red", "tab:green", "tab:orange", "tab:brown", "tab:pink", "tab:olive", "tab:cyan")
ACTUATOR_COLOR = "tab:blue"
CONTACT_COLOR = "tab:purple"
#: How each actuator kind's command is shown: (axis label, symbol, unit, factor from SI).
COMMAND_DISPLAY = {
    "prismatic": ("commanded actuator length", "ρ0", "mm", MM),
    "rotary": ("commanded motor angle", "angle0", "deg", 180.0 / math.pi),
    "torque": ("motor torque", "τ", "N·mm", MM),
}


def command_text(compiled: CompiledLinkage, u: float) -> str:
    """'ρ0 = 21.64 mm' for the command u (SI) of ``compiled``'s actuator."""
    _, sym, unit, f = COMMAND_DISPLAY[compiled.names.actuator]
    return f"{sym} = {u * f:.4g} {unit}"


def command_label(compiled: CompiledLinkage) -> str:
    """Axis label of the command, with its unit."""
    text, sym, unit, _ = COMMAND_DISPLAY[compiled.names.actuator]
    return f"{text} {sym} [{unit}]"


def zigzag(p0, p1, coils: int = 5, width: float = 2e-3, lead: float = 0.15) -> np.ndarray:
    """[N, 2]: a spring drawn from p0 to p1 (same unit as ``width``): straight leads of
    ``lead`` of the length at each end, ``coils`` zigzags of ``width`` between."""
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    d = p1 - p0
    length = float(np.hypot(*d))
    if not length > 0:
        return np.array([p0, p1])
    t, n = d / length, np.array([-d[1], d[0]]) / length
    s = np.concatenate([[0.0, lead], lead + (1 - 2 * lead) * (np.arange(2 * coils) + 0.5) / (2 * coils),
                        [1 - lead, 1.0]])
    off = np.concatenate([[0.0, 0.0], 0.5 * width * (-1.0) ** np.arange(2 * coils), [0.0, 0.0]])
    return p0 + np.outer(s * length, t) + np.outer(off, n)


def contacts_text(compiled: CompiledLinkage, mask: int) -> str:
    """'contacts: p, q' (the established ones of the state mask) or 'no contact'."""
    on = [c for i, c in enumerate(compiled.names.contacts) if (int(mask) >> i) & 1]
    return f"contacts: {', '.join(on)}" if on else "no contact"


@dataclass(frozen=True)
class LinkageDrawing:
    """A compiled mechanism with what drawing it needs: its body points [m] and each
    body's outline (point names in convex-hull order, found once in the body's frame)."""

    compiled: CompiledLinkage
    body_points: dict
    outlines: dict

    @classmethod
    def of(cls, compiled: CompiledLinkage) -> "LinkageDrawing":
        pts = body_points(compiled)
        outlines = {}
        for b, named in pts.items():
            names = list(named)
            order = layout.hull_order(np.array([named[n] for n in names]))
            outlines[b] = tuple(names[i] for i in order)
        return cls(compiled, pts, outlines)

    @property
    def lk(self):
        return self.compiled.linkage

    def frame(self, q=None, state_mask: int = 0, contact_pt=None) -> layout.Frame:
        """The ``layout.Frame`` at q [rad] (default: the closed rest configuration)."""
        q = self.compiled.q_closed if q is None else q
        return layout.frame(self.lk, q, self.body_points, state_mask, contact_pt)

    def row_frames(self, rows, which=None) -> list[layout.Frame]:
        """Frames of the KSM rows ``rows`` (all, or the indices ``which``)."""
        r = layout.split_rows(self.lk, rows)
        ks = range(len(r.u)) if which is None else which
        return [layout.row_frame(self.lk, r, int(k), self.body_points) for k in ks]

    def limits(self, frames, margin: float = 0.006):
        """(x0, x1, y0, y1) [mm] enclosing ``frames``."""
        return tuple(v * MM for v in layout.bounding_box(frames, margin))


class LinkageArtists:
    """The artists of one drawn linkage on ``ax``, created once and moved by ``update``
    (an animation redraws without rebuilding the axes). Coordinates in mm."""

    def __init__(self, ax, drawing: LinkageDrawing, f: layout.Frame, labels: bool = True):
        self.ax, self.d = ax, drawing
        lk, names = drawing.lk, drawing.compiled.names
        self.phalanges = [int(b) for b in lk.phalanx]
        others = itertools.cycle(LINK_COLORS)
        self.bodies, self.labels = {}, {}
        for b in range(1, len(names.bodies)):
            if b in self.phalanges:
                i = self.phalanges.index(b)
                style = dict(fc=PHALANX_FILLS[i % len(PHALANX_FILLS)], ec="0.35", lw=0.9, zorder=1)
                bar = dict(color="0.45", lw=4.0, solid_capstyle="round", zorder=1)
            else:
                color = next(others)
                style = dict(fc=color, alpha=0.35, ec=color, lw=1.2, zorder=2)
                bar = dict(color=color, lw=2.2, solid_capstyle="round", zorder=2)
            xy = self._outline(f, b)
            if len(xy) >= 3:
                self.bodies[b] = ax.fill(*xy.T, **style)[0]
            elif len(xy) == 2:
                self.bodies[b] = ax.plot(*xy.T, **bar)[0]
            if labels and b in self.phalanges:
                self.labels[b] = ax.text(*xy.mean(axis=0), names.bodies[b].replace("_", " "), fontsize=7,
                                         ha="center", va="center", zorder=6,
                                         bbox=dict(fc="white", ec="none", alpha=0.6, pad=0.5))
        spring_idx = list(range(lk.sp_body.shape[0]))
        self.actuator_spring = int(lk.act_index[0]) if int(lk.act_kind[0]) == PRISMATIC else None
        if self.actuator_spring is not None:
            spring_idx.remove(self.actuator_spring)
        self.spring_idx = spring_idx
        self.width = 0.025 * float(lk.scale[0]) * MM
        self.springs = [ax.plot(*self._spring(f, s).T, color="0.2", lw=0.9, zorder=3)[0] for s in spring_idx]
        self.actuator = None
        if self.actuator_spring is not None:
            self.actuator = ax.plot(*(f.springs[self.actuator_spring] * MM).T, color=ACTUATOR_COLOR, lw=3.5,
                                    solid_capstyle="butt", zorder=3, label="actuator")[0]
            self.motor = None
        else:
            j = int(lk.act_index[0])
            self.motor = ax.plot(*(f.joints[j] * MM), "o", ms=13, mfc="none", mec=ACTUATOR_COLOR, mew=2.2,
                                 zorder=5, label=f"{names.actuator} actuator ({names.joints[j]})")[0]
        ground = [f.joints[j] for j in range(lk.tj_parent.shape[0]) if lk.tj_parent[j] == 0]
        ground += [f.joints[lk.tj_parent.shape[0] + c] for c in range(lk.cut_a.shape[0])
                   if 0 in (lk.cut_a[c], lk.cut_b[c])]
        ground += [f.springs[s, e] for s in range(lk.sp_body.shape[0]) for e in (0, 1) if lk.sp_body[s, e] == 0]
        if ground:  # the ground does not move: drawn once
            ax.plot(*(np.array(ground) * MM).T, ls="none", marker=(3, 0, 0), color="k", ms=10, zorder=3,
                    label="ground")
        self.joints = ax.plot(*(f.joints * MM).T, "o", ls="none", mfc="white", mec="k", ms=4.5, zorder=4,
                              label="joints")[0]
        self.segments = [ax.plot([], [], color=CONTACT_COLOR, lw=2.4, alpha=0.7, zorder=4)[0]
                         for _ in range(lk.ct_body.shape[0])]
        self.free = ax.plot([], [], "x", ls="none", color="0.3", ms=7, mew=1.6, zorder=7, label="object points")[0]
        self.held = ax.plot([], [], "x", ls="none", color="tab:red", ms=9, mew=2.2, zorder=7,
                            label="established contact")[0]
        self.acting = ax.plot([], [], "*", ls="none", color=CONTACT_COLOR, ms=8, zorder=8)[0]
        self.update(f)
        ax.set_aspect("equal")
        ax.set_xlabel("x [mm]")
        ax.set_ylabel("y [mm]")
        ax.grid(True, lw=0.3, color="0.85")

    def _outline(self, f, b) -> np.ndarray:
        return np.array([f.points[(b, n)] for n in self.d.outlines.get(b, ())]).reshape(-1, 2) * MM

    def _spring(self, f, s) -> np.ndarray:
        return zigzag(f.springs[s, 0] * MM, f.springs[s, 1] * MM, width=self.width)

    def update(self, f: layout.Frame) -> None:
        """Move every artist to the frame ``f`` (``LinkageDrawing.frame``)."""
        for b, art in self.bodies.items():
            xy = self._outline(f, b)
            if hasattr(art, "set_xy"):
                art.set_xy(xy)
            else:
                art.set_data(*xy.T)
            if b in self.labels:
                self.labels[b].set_position(xy.mean(axis=0))
        for art, s in zip(self.springs, self.spring_idx):
            art.set_data(*self._spring(f, s).T)
        if self.actuator is not None:
            self.actuator.set_data(*(f.springs[self.actuator_spring] * MM).T)
        if self.motor is not None:
            self.motor.set_data(*(f.joints[int(self.d.lk.act_index[0])] * MM)[:, None])
        self.joints.set_data(*(f.joints * MM).T)
        est = f.established
        for c, art in enumerate(self.segments):
            art.set_data(*(f.segments[c] * MM).T if est[c] else ([], []))
        self.free.set_data(*(f.anchors[~est] * MM).reshape(-1, 2).T)
        self.held.set_data(*(f.anchors[est] * MM).reshape(-1, 2).T)
        self.acting.set_data(*(f.contact[est] * MM).reshape(-1, 2).T)

    @property
    def moving(self) -> list:
        """The artists ``update`` moves (an animation redraws these alone)."""
        return [*self.bodies.values(), *self.labels.values(), *self.springs,
                *(a for a in (self.actuator, self.motor) if a is not None),
                self.joints, *self.segments, self.free, self.held, self.acting]


def plot_linkage(compiled: CompiledLinkage, q=None, *, state_mask: int = 0, contact_pt=None, ax=None,
                 title=None, limits=None, labels=True, legend=True, drawing: LinkageDrawing | None = None):
    """``compiled`` at the tree-joint angles q [rad] (default: its closed rest
    configuration) with the contacts of ``state_mask`` established (their frozen
    material points ``contact_pt`` [C, 2], body frames, as the KSM rows hold them).
    ``limits`` (x0, x1, y0, y1) [mm]. Returns the figure."""
    fig, ax = _axes(ax, figsize=(5.0, 5.0))
    d = drawing or LinkageDrawing.of(compiled)
    f = d.frame(q, state_mask, contact_pt)
    LinkageArtists(ax, d, f, labels)
    lim = limits or d.limits([f])
    ax.set_xlim(lim[0], lim[1])
    ax.set_ylim(lim[2], lim[3])
    if legend:
        ax.legend(fontsize=6, loc="best", framealpha=0.85)
    if title:
        ax.set_title(title, fontsize=9)
    return fig


def plot_linkage_poses(compiled: CompiledLinkage, poses, *, limits=None):
    """``compiled`` at several poses, one panel each, same limits [mm]. ``poses``: dicts
    with q [rad] (None: the rest configuration), state_mask, contact_pt and title."""
    d = LinkageDrawing.of(compiled)
    frames = [d.frame(p.get("q"), p.get("state_mask", 0), p.get("contact_pt")) for p in poses]
    lim = limits or d.limits(frames)
    fig, axes = plt.subplots(1, len(poses), figsize=(4.4 * len(poses), 4.8), layout="constrained",
                             squeeze=False)
    for i, (ax, p) in enumerate(zip(axes[0], poses)):
        plot_linkage(compiled, p.get("q"), state_mask=p.get("state_mask", 0), contact_pt=p.get("contact_pt"),
                     ax=ax, title=p.get("title"), limits=lim, legend=i == 0, drawing=d)
    return fig


def row_pose(rows: layout.Rows, k: int, title: str) -> dict:
    """The pose of row k of ``rows`` (``layout.split_rows``) for ``plot_linkage_poses``."""
    return dict(q=rows.q[k], state_mask=int(rows.state[k]), contact_pt=rows.contact_pt[k], title=title)


def frame_rows(event, frames: int) -> np.ndarray:
    """At most ``frames`` row indices, evenly spaced from the first row to the last, every
    event row (``event`` [N] bool) among them."""
    event = np.asarray(event, bool)
    n, ev = event.size, np.flatnonzero(event)
    ev = ev[:max(frames - 2, 0)]
    even = np.linspace(0, n - 1, max(min(frames - ev.size, n), 2)).round().astype(int)
    rows = np.unique(np.concatenate([even, ev]))
    while rows.size > frames:  # an event fell between even rows: drop the even row nearest one
        spare = np.setdiff1d(rows, np.concatenate([ev, [0, n - 1]]))
        near = spare[np.argmin([np.min(np.abs(ev - s)) if ev.size else 0 for s in spare])]
        rows = rows[rows != near]
    return rows


def animate_linkage(compiled: CompiledLinkage, rows, path: Path, *, frames=60, fps=10, dpi=64) -> Path:
    """Write an animated GIF of ``compiled`` along the KSM rows ``rows``
    (``linkage_animation``) with ``figures.write_gif``. Returns ``path``."""
    fig, moving, each_frame = linkage_animation(compiled, rows, frames=frames)
    write_gif(fig, path, moving, each_frame, fps=fps, dpi=dpi)
    plt.close(fig)
    return Path(path)


def linkage_animation(compiled: CompiledLinkage, rows, *, frames=60):
    """(figure, the artists that move, an iterator moving them to each frame in turn) of
    ``compiled`` along the KSM rows ``rows``: at most ``frames`` frames, every contact
    event kept."""
    d = LinkageDrawing.of(compiled)
    r = layout.split_rows(d.lk, rows)
    ks = frame_rows(r.event, frames)
    all_frames = d.row_frames(rows, ks)
    lim = d.limits(all_frames)
    fig = plt.figure(figsize=(4.4, 4.6))
    ax = fig.add_axes((0.15, 0.1, 0.8, 0.78))
    art = LinkageArtists(ax, d, all_frames[0])
    ax.set_xlim(lim[0], lim[1])
    ax.set_ylim(lim[2], lim[3])
    title = ax.set_title("", fontsize=9)

    def each_frame():
        for k, f in zip(ks, all_frames):
            art.update(f)
            title.set_text(f"{command_text(compiled, r.u[k])}\n{contacts_text(compiled, r.state[k])}")
            yield

    return fig, [*art.moving, title], each_frame()


def shade_contact_count(ax, u, state, n_contacts: int) -> None:
    """Shade the command axis of ``ax`` (values ``u``, display unit) by the number of
    contacts established in each row's state mask: white for none, greyer for more."""
    count = np.array([bin(int(s)).count("1") for s in state])
    C = max(n_contacts, 1)
    start = 0
    for i in range(1, u.size + 1):
        if i == u.size or count[i] != count[start]:
            hi = u[i] if i < u.size else u[-1]
            ax.axvspan(u[start], hi, color=str(1.0 - 0.3 * count[start] / C), lw=0, zorder=0)
            start = i


def event_changes(names, state, k: int) -> list[tuple[str, str]]:
    """(contact, "established" or "released") of each contact the event row k changes."""
    before = int(state[k - 1]) if k > 0 else 0
    return [(c, "established" if (int(state[k]) >> i) & 1 else "released")
            for i, c in enumerate(names.contacts) if ((before ^ int(state[k])) >> i) & 1]


def mark_events(ax, names, u, state, event, unit: str, curves=()) -> None:
    """A dash-dotted line at every contact event (rows with ``event``) of the command
    axis ``u`` [display unit], named with what it changes and its command value; each
    of ``curves`` (y arrays on ``ax``) gets a dot there."""
    for n_ev, k in enumerate(np.flatnonzero(event)):
        ax.axvline(u[k], color="0.3", lw=0.8, ls="-.")
        for y in curves:
            ax.plot(u[k], y[k], "ko", ms=3.5)
        text = "\n".join(f"{c} {what}" for c, what in event_changes(names, state, k))
        right = u[k] > u[0] + 0.8 * (u[-1] - u[0])  # near the right edge: text to the left
        ax.annotate(f"{text}\n{u[k]:.4g} {unit}", (u[k], 1.0 - 0.1 * (n_ev % 3)), xycoords=("data", "axes fraction"),
                    xytext=(-3 if right else 3, -3), textcoords="offset points", va="top", fontsize=6.5,
                    ha="right" if right else "left",
                    bbox=dict(fc="white", ec="none", alpha=0.7, pad=0.5))


def plot_closing_sequence(compiled: CompiledLinkage, rows, *, ax=None, title=None):
    """Each phalanx's angle relative to the previous one [rad] (``layout.phalanx_angles``)
    against the command along the KSM rows ``rows``; the command axis shaded by the
    number of established contacts and every contact event marked and named."""
    fig, ax = _axes(ax, figsize=(6.4, 4.2))
    lk, names = compiled.linkage, compiled.names
    r = layout.split_rows(lk, rows)
    _, _, unit, f = COMMAND_DISPLAY[names.actuator]
    u = r.u * f
    angles = np.unwrap(np.array([layout.phalanx_angles(lk, q) for q in r.q]), axis=0)
    shade_contact_count(ax, u, r.state, len(names.contacts))
    styles = itertools.cycle(["-", "--", "-.", ":"])
    for i, b in enumerate(lk.phalanx):
        ax.plot(u, angles[:, i], color="k", ls=next(styles), lw=1.5, label=names.bodies[b].replace("_", " "))
    mark_events(ax, names, u, r.state, r.event, unit, curves=angles.T)
    ax.set_xlim(u[0], u[-1])
    ax.set_xlabel(command_label(compiled))
    ax.set_ylabel("phalanx angle, relative to the previous [rad]")
    ax.legend(fontsize=8, loc="lower right", framealpha=0.9)
    ax.set_title(title or f"Closing sequence: {compiled.name}", fontsize=9)
    return fig


# --- the report's figures (core.report.linkage_report), from dataset tables ---------------
#: The actuator's own quantity in a dataset (core.linkage_study): column, axis label, unit,
#: factor from SI, and the command it follows when nothing resists (None: a torque command).
ACTUATOR_DISPLAY = {
    "prismatic": ("rho", "actual actuator length ρ", "mm", MM, "ρ = ρ0"),
    "rotary": ("motor_angle", "motor joint angle", "deg", 180.0 / math.pi, "angle = angle0"),
    "torque": ("motor_angle", "motor joint angle", "deg", 180.0 / math.pi, None),
}
DEG = 180.0 / math.pi
#: Colours of the contact states (bitmasks) of Fig. 5, by state value.
STATE_CMAP = "tab10"


def phalanx_degrees(values) -> np.ndarray:
    """A dataset's phalanx angle [rad] along a sweep in deg, wrapped to [-180, 180) at the
    first row and continuous after (a body's rotation is known modulo a turn)."""
    wrapped = (np.asarray(values, float) + np.pi) % (2.0 * np.pi) - np.pi
    return np.unwrap(wrapped) * DEG


def _u(compiled, run, command) -> np.ndarray:
    return np.asarray(run[command], float) * COMMAND_DISPLAY[compiled.names.actuator][3]


def plot_linkage_fig4(compiled: CompiledLinkage, run, command: str, *, title=None):
    """Fig. 4 for any linkage: each phalanx's angle relative to the previous one [deg]
    (left axis) and the actuator's own quantity (rho [mm] or the motor angle [deg],
    right axis) against the command, from a KSM dataset table ``run`` (its columns);
    the command axis shaded by the number of established contacts, events marked."""
    fig, ax = _axes(None, figsize=(6.8, 4.4))
    names = compiled.names
    _, _, unit, _ = COMMAND_DISPLAY[names.actuator]
    u = _u(compiled, run, command)
    state, event = np.asarray(run["contact_state"]), np.asarray(run["is_event"], bool)
    shade_contact_count(ax, u, state, len(names.contacts))
    styles = itertools.cycle(["-", "--", "-.", ":"])
    curves, handles = [], []
    for b in names.phalanges:
        y = phalanx_degrees(run[f"phalanx_{b}"])
        curves.append(y)
        handles += ax.plot(u, y, color="k", ls=next(styles), lw=1.5, label=b.replace("_", " "))
    column, label, a_unit, a_f, free = ACTUATOR_DISPLAY[names.actuator]
    right = ax.twinx()
    handles += right.plot(u, np.asarray(run[column], float) * a_f, color=ACTUATOR_COLOR, lw=1.6,
                          label=label.split(" ", 1)[1] if names.actuator == "prismatic" else label)
    if free is not None:
        handles += right.plot(u, u, color=ACTUATOR_COLOR, lw=0.8, ls=":", label=free)
    right.set_ylabel(f"{label} [{a_unit}]", color=ACTUATOR_COLOR)
    right.tick_params(axis="y", colors=ACTUATOR_COLOR)
    mark_events(ax, names, u, state, event, unit, curves=curves)
    ax.set_xlim(u[0], u[-1])
    ax.set_xlabel(command_label(compiled))
    ax.set_ylabel("phalanx angle, relative to the previous [deg]")
    ax.legend(handles=handles, fontsize=8, loc="lower right", framealpha=0.9)
    ax.set_title(title or f"Configuration and actuator along the sweep: {compiled.name}", fontsize=9)
    return fig


def plot_linkage_fig5(compiled: dict, runs: dict, *, title=None):
    """Fig. 5 for any linkage: the path of every mechanism (``compiled``, ``runs``: name ->
    CompiledLinkage, KSM dataset table) in the plane of the first two phalanx angles [deg]
    (the second relative to the first), each point coloured by its contact state
    (bitmask), the contact events circled and named."""
    fig, ax = _axes(None, figsize=(6.4, 5.0))
    cmap = plt.get_cmap(STATE_CMAP)
    styles = itertools.cycle(["-", "--", "-.", ":"])
    seen = {}
    for i_m, (m, run) in enumerate(runs.items()):
        cl = compiled[m]
        b1, b2 = cl.names.phalanges[:2]
        x, y = phalanx_degrees(run[f"phalanx_{b1}"]), phalanx_degrees(run[f"phalanx_{b2}"])
        state, event = np.asarray(run["contact_state"], int), np.asarray(run["is_event"], bool)
        ax.plot(x, y, color="0.3", ls=next(styles), lw=1.0, label=f"{m}", zorder=2)
        for s in np.unique(state):
            on = state == s
            label = None if int(s) in seen else f"state {int(s):b}: {contacts_text(cl, int(s))}"
            seen[int(s)] = True
            ax.plot(x[on], y[on], "o", ls="none", ms=3.2, color=cmap(int(s) % 10), label=label, zorder=3)
        ax.plot(x[event], y[event], "o", ls="none", ms=8, mfc="none", mec="k", mew=1.2, zorder=4)
        for k in np.flatnonzero(event):
            text = ", ".join(f"{c} {what[:3]}." for c, what in event_changes(cl.names, state, k))
            ax.annotate(f"{m}: {text}", (x[k], y[k]), xytext=(6, -9 - 8 * i_m), textcoords="offset points",
                        fontsize=6.5)  # one line per mechanism: events at the same point stay legible
        ax.set_xlabel(f"{b1.replace('_', ' ')} angle [deg]")
        ax.set_ylabel(f"{b2.replace('_', ' ')} angle, relative to {b1.replace('_', ' ')} [deg]")
    ax.grid(True, lw=0.3, color="0.85")
    ax.legend(fontsize=7, loc="best", framealpha=0.9)
    ax.set_title(title or "The mechanisms in the plane of the first two phalanx angles", fontsize=9)
    return fig


def plot_linkage_fig6(compiled: CompiledLinkage, errors: dict, command: str, *, stages=None, title=None):
    """Fig. 6 for any linkage: |QSM - KSM| [rad] of each phalanx angle (one panel each)
    against the command, one line per QSM step, log scale. ``errors``: step (SI) ->
    QSM dataset table (its ``err_phalanx_*`` columns); ``stages``, a KSM table, shades
    the contact states. Exact zeros (the start point) are left out."""
    from core.report.figures import envelope

    names = compiled.names
    _, sym, unit, f = COMMAND_DISPLAY[names.actuator]
    F = len(names.phalanges)
    fig, axes = plt.subplots(F, 1, figsize=(6.4, 1.9 + 1.5 * F), sharex=True, layout="constrained",
                             squeeze=False)
    for ax, b in zip(axes[:, 0], names.phalanges):
        if stages is not None:
            shade_contact_count(ax, _u(compiled, stages, command), np.asarray(stages["contact_state"]),
                                len(names.contacts))
        for (step, run), ls in zip(sorted(errors.items(), reverse=True), itertools.cycle(["-", "--", "-.", ":"])):
            u, err = _u(compiled, run, command), np.abs(np.asarray(run[f"err_phalanx_{b}"], float))
            keep = err > 0
            xs, ys = envelope(u[keep], err[keep])
            ax.plot(xs, ys, ls=ls, color="k", lw=1.1, label=f"Δ{sym} = {step * f:g} {unit} ({u.size - 1} steps)")
        ax.set_yscale("log")
        ax.set_ylabel(f"{b.replace('_', ' ')}\n|QSM − KSM| [rad]", fontsize=8)
    axes[0, 0].legend(fontsize=7, loc="lower right", framealpha=0.9)
    axes[-1, 0].set_xlabel(command_label(compiled))
    axes[0, 0].set_title(title or f"QSM against KSM: {compiled.name}", fontsize=9)
    if stages is not None:
        u = _u(compiled, stages, command)
        axes[-1, 0].set_xlim(u[0], u[-1])
    return fig


def sweep_rows(config, compiled: CompiledLinkage) -> np.ndarray:
    """The exact KSM rows of ``compiled`` on the config's sweep grid."""
    return lapi.ksm_rows(compiled.linkage, compiled.q_closed, compiled.mode_sign, config.sweep.grid())


def main(argv=None) -> int:
    """``python -m core.report.linkage_figures CONFIG OUT.png``: rest pose and end of sweep."""
    ap = argparse.ArgumentParser(prog="python -m core.report.linkage_figures", description=main.__doc__)
    ap.add_argument("config", type=Path)
    ap.add_argument("out", type=Path, help="PNG: the mechanism at rest and at the end of its sweep")
    ap.add_argument("--mechanism", help="mechanism name (default: the first)")
    ap.add_argument("--closing", type=Path, help="also write the closing sequence here (PNG)")
    ap.add_argument("--gif", type=Path, help="also write an animation of the sweep here")
    ap.add_argument("--dpi", type=int, default=110)
    args = ap.parse_args(argv)
    config = load_linkage_config(args.config)
    name = args.mechanism or next(iter(config.mechanisms))
    cl = config.mechanisms[name]
    rows = sweep_rows(config, cl)
    r = layout.split_rows(cl.linkage, rows)
    d = LinkageDrawing.of(cl)
    rest = dict(title=f"{args.config.name} ({name}): rest pose\n{contacts_text(cl, 0)}")
    end = row_pose(r, len(rows) - 1, f"end of the sweep\n{command_text(cl, r.u[-1])}, "
                                     f"{contacts_text(cl, r.state[-1])}")
    fig = plot_linkage_poses(cl, [rest, end], limits=d.limits(d.row_frames(rows) + [d.frame()]))
    fig.savefig(args.out, dpi=args.dpi)
    plt.close(fig)
    if args.closing:
        fig = plot_closing_sequence(cl, rows, title=f"{args.config.name} ({name}): closing sequence")
        fig.savefig(args.closing, dpi=args.dpi)
        plt.close(fig)
    if args.gif:
        animate_linkage(cl, rows, args.gif)
    return 0


__all__ = ["LinkageDrawing", "LinkageArtists", "plot_linkage", "plot_linkage_poses", "row_pose", "animate_linkage",
           "linkage_animation", "plot_closing_sequence", "plot_linkage_fig4", "plot_linkage_fig5", "plot_linkage_fig6",
           "phalanx_degrees", "shade_contact_count", "mark_events", "event_changes", "frame_rows", "zigzag", "sweep_rows", "main"]

if __name__ == "__main__":
    sys.exit(main())
