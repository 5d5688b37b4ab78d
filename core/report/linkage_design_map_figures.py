"""Heatmaps of a linkage design map (core.linkage_design_map) over its first two axes.

``plot_linkage_design_map(out_dir)`` draws two panels: the closing order of
each design (one colour per order, grey where the design failed) and the
compressive normal force on the object at the end of the sweep, summed over
the contacts, -sum f_n [N]. Axes are the varied quantities in SI units (log
scale for a ':log' axis). A map of more than two axes is shown at the first
value of the others; a map of one axis is a strip.
"""
from __future__ import annotations

import os
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only, no display: must precede pyplot

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.colors import BoundaryNorm, ListedColormap  # noqa: E402
from matplotlib.patches import Patch  # noqa: E402

from core.linkage_design_map import load_design_map  # noqa: E402

FAILED = "failed"


def _grid(frame, meta):
    """(slow axis, fast axis, rows of the plane) of the first two axes, others at their
    first value; a map of one axis is a strip (its slow axis a single dummy value)."""
    axes = meta["spec"]["axes"]  # [name, fields, start, stop, n, spacing]
    if len(axes) == 1:
        plane = frame.sort_values("design").assign(_strip=0.0)
        return ["_strip", [], 0.0, 0.0, 1, "lin"], axes[0], plane
    shape = [a[4] for a in axes]
    index = np.unravel_index(frame["design"].to_numpy(), shape)
    keep = np.all([i == 0 for i in index[2:]], axis=0) if len(axes) > 2 else np.ones(len(frame), bool)
    plane = frame[keep].sort_values("design")
    return axes[0], axes[1], plane


def _edges(values, spacing):
    v = np.asarray(values, float)
    if v.size == 1:
        return np.array([v[0] * 0.9, v[0] * 1.1]) if spacing == "log" else np.array([v[0] - 0.5, v[0] + 0.5])
    w = np.log(v) if spacing == "log" else v
    mid = 0.5 * (w[1:] + w[:-1])
    e = np.concatenate([[w[0] - (mid[0] - w[0])], mid, [w[-1] + (w[-1] - mid[-1])]])
    return np.exp(e) if spacing == "log" else e


def plot_linkage_design_map(out_dir: str | os.PathLike):
    """The two heatmaps of the map under ``out_dir``. Returns the figure."""
    frame, units, meta = load_design_map(out_dir)
    ax_x, ax_y, plane = _grid(frame, meta)
    # C order: the first axis varies slowest -> rows of the first axis; plotted as y.
    ny, nx = ax_x[4], ax_y[4]
    ys = plane[ax_x[0]].to_numpy().reshape(ny, nx)[:, 0]
    xs = plane[ax_y[0]].to_numpy().reshape(ny, nx)[0]
    ex, ey = _edges(xs, ax_y[5]), _edges(ys, ax_x[5])
    order = plane["closing_order"].where(plane["failure"].isna(), FAILED).fillna(FAILED)
    order = order.replace("", "no contact")
    names = sorted(set(order) - {FAILED}, key=lambda s: (-s.count("->"), s)) + \
        ([FAILED] if FAILED in set(order) else [])
    code = np.array([names.index(o) for o in order]).reshape(ny, nx)
    colours = [plt.cm.tab10(i % 10) for i in range(len(names))]
    if FAILED in names:
        colours[-1] = (0.55, 0.55, 0.55, 1.0)
    force_cols = [c for c in plane.columns if c.startswith("grasp_f_n_")]
    force = -plane[force_cols].sum(axis=1, min_count=1).to_numpy().reshape(ny, nx)

    fig, (a0, a1) = plt.subplots(1, 2, figsize=(11, 4.4), constrained_layout=True)
    a0.pcolormesh(ex, ey, code, cmap=ListedColormap(colours),
                  norm=BoundaryNorm(np.arange(len(names) + 1) - 0.5, len(names)))
    a0.legend(handles=[Patch(color=c, label=n) for c, n in zip(colours, names)], fontsize=7,
              loc="upper left", bbox_to_anchor=(1.0, 1.0), title="closing order", title_fontsize=8)
    a0.set_title("closing order")
    mesh = a1.pcolormesh(ex, ey, np.ma.masked_invalid(force), cmap="viridis")
    fig.colorbar(mesh, ax=a1, label="-sum f_n at the sweep's end [N]")
    a1.set_title("grasp: compressive normal force on the object")
    for a in (a0, a1):
        a.set_xlabel(f"{ax_y[0]} [{units.get(ax_y[0], '')}]", fontsize=8)
        if ax_x[0] == "_strip":
            a.set_yticks([])
        else:
            a.set_ylabel(f"{ax_x[0]} [{units.get(ax_x[0], '')}]", fontsize=8)
        if ax_y[5] == "log":
            a.set_xscale("log")
        if ax_x[5] == "log":
            a.set_yscale("log")
    mech = meta["spec"]["mechanism"]
    fig.suptitle(f"linkage design map, mechanism {mech}: {len(frame)} designs", fontsize=10)
    return fig


def save_design_map_figure(out_dir: str | os.PathLike, path: str | os.PathLike) -> Path:
    """Write ``plot_linkage_design_map`` of the map under ``out_dir`` to ``path`` (PNG)."""
    fig = plot_linkage_design_map(out_dir)
    fig.savefig(path, format="png", dpi=110, metadata={"Software": None})
    plt.close(fig)
    return Path(path)
