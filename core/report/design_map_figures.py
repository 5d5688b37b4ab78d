"""Heatmaps of a design map (core.design_map) over its first two varied quantities.

Each ``plot_*`` function draws into ``ax`` (a new figure when omitted) and
returns the figure. ``data`` is a ``MapData`` (``load``) or the output folder
that holds ``design_map/``. The map's values are SI; axes are labelled in
display units: lengths in mm, torsional stiffnesses in N*mm/rad, linear
stiffnesses in N/m, angles in rad, forces in N. A map of more than two
quantities is shown at the first value of the others (``fixed`` picks another
index), and the title says so.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only, no display: must precede pyplot

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
from matplotlib.colors import BoundaryNorm, ListedColormap, LogNorm  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402
from matplotlib.patches import Patch  # noqa: E402

from core.design_map import CLOSING_CLASSES, SEQUENTIAL_TOL, load_design_map  # noqa: E402
from core.model.design import PRIMARY_NAMES  # noqa: E402

#: SI unit -> (display unit, factor from SI).
DISPLAY = {"m": ("mm", 1e3), "N*m/rad": ("N*mm/rad", 1e3), "N/m": ("N/m", 1.0),
           "rad": ("rad", 1.0), "N": ("N", 1.0), "1": ("", 1.0)}
#: Fill of each closing class, then of a failed design.
CLASS_COLORS = {"sequential": "#4c72b0", "coupled": "#dd8452", "simultaneous": "#c44e52",
                "failed": "0.55"}
CLASS_NAMES = (*CLOSING_CLASSES, "failed")


@dataclass(frozen=True)
class AxisInfo:
    """One varied quantity of the map: name, SI unit, values [SI] and spacing."""

    name: str
    sets: tuple[str, ...]
    unit: str
    values: np.ndarray
    spacing: str
    base: float  # the base mechanism's own value [SI]

    def label(self) -> str:
        unit, _ = DISPLAY.get(self.unit, (self.unit, 1.0))
        return f"{self.name} [{unit}]" if unit else self.name

    def shown(self, x):
        return np.asarray(x, dtype=float) * DISPLAY.get(self.unit, (self.unit, 1.0))[1]


@dataclass(frozen=True)
class MapData:
    """A loaded design map: its rows (sorted by design), units and axes."""

    frame: pd.DataFrame
    units: dict
    axes: tuple[AxisInfo, ...]
    mechanism: str
    rho0_stop: float  # [m]

    @property
    def shape(self) -> tuple[int, ...]:
        return tuple(a.values.size for a in self.axes)


def load(out_dir: str | os.PathLike) -> MapData:
    """The design map written under ``out_dir/design_map``."""
    frame, units, meta = load_design_map(out_dir)
    spec = meta["spec"]
    base = dict(zip(PRIMARY_NAMES, spec["base"]))
    axes = []
    for name, sets, start, stop, n, spacing in spec["axes"]:
        values = np.unique(frame[name].to_numpy())
        if values.size != n:  # an incomplete map: rebuild the axis from the spec
            values = (np.geomspace if spacing == "log" else np.linspace)(start, stop, n)
        axes.append(AxisInfo(name, tuple(sets), units[name], values, spacing, base[sets[0]]))
    return MapData(frame, units, tuple(axes), spec["mechanism"], spec["rho0"][1])


def _data(data) -> MapData:
    return data if isinstance(data, MapData) else load(data)


def _axes(ax, figsize=(5.6, 4.4)):
    if ax is None:
        fig, ax = plt.subplots(figsize=figsize, layout="constrained")
    return ax.figure, ax


def grid(data: MapData, values: pd.Series, fixed: dict | None = None) -> np.ndarray:
    """``values`` (one per row) as an (n_y, n_x) array over the first two axes
    (missing designs NaN / None), at index ``fixed[name]`` (default 0) of the others."""
    shape = data.shape
    full = np.full(int(np.prod(shape)), np.nan, dtype=object)
    full[data.frame["design"].to_numpy()] = values.to_numpy(dtype=object)
    full = full.reshape(shape)
    index = tuple(slice(None) if i < 2 else (fixed or {}).get(a.name, 0)
                  for i, a in enumerate(data.axes))
    plane = full[index]
    return plane.reshape(1, -1) if plane.ndim == 1 else plane.T  # rows: y, columns: x


def _edges(axis: AxisInfo) -> np.ndarray:
    """Cell edges around ``axis.values`` (geometric midpoints on a log axis) [display units]."""
    v = axis.shown(axis.values)
    if v.size == 1:
        return np.array([v[0] * 0.9, v[0] * 1.1]) if v[0] else np.array([-0.5, 0.5])
    if axis.spacing == "log":
        mid = np.sqrt(v[1:] * v[:-1])
        return np.concatenate([[v[0] ** 2 / mid[0]], mid, [v[-1] ** 2 / mid[-1]]])
    mid = 0.5 * (v[1:] + v[:-1])
    return np.concatenate([[2 * v[0] - mid[0]], mid, [2 * v[-1] - mid[-1]]])


def _mesh(ax, data: MapData, plane: np.ndarray, **kw):
    """Draw ``plane`` over the first two axes, label them and mark the base design."""
    x = data.axes[0]
    mesh = ax.pcolormesh(_edges(x), _edges(data.axes[1]) if len(data.axes) > 1 else [0, 1],
                         np.asarray(plane, dtype=float), shading="flat", **kw)
    ax.set_xlabel(x.label())
    if x.spacing == "log":
        ax.set_xscale("log")
    if len(data.axes) > 1:
        y = data.axes[1]
        ax.set_ylabel(y.label())
        if y.spacing == "log":
            ax.set_yscale("log")
        ax.plot(x.shown(x.base), y.shown(y.base), marker="*", ms=12, mec="k", mfc="w",
                ls="none", label=f"mechanism {data.mechanism}")
    else:
        ax.set_yticks([])
    return mesh


def _title(ax, data: MapData, what: str, fixed) -> None:
    others = [f"{a.name} = {a.shown(a.values[(fixed or {}).get(a.name, 0)]):.4g} "
              f"{DISPLAY.get(a.unit, (a.unit,))[0]}" for a in data.axes[2:]]
    suffix = f" ({', '.join(others)})" if others else ""
    ax.set_title(f"{what}, mechanism {data.mechanism}{suffix}", fontsize=10)


def plot_closing_class(data, ax=None, fixed: dict | None = None):
    """Closing sequence of each design (sequential, coupled, simultaneous, failed)."""
    data = _data(data)
    fig, ax = _axes(ax)
    failed = data.frame["failure"].notna()
    classes = data.frame["closing_class"].where(~failed, "failed")
    codes = classes.map({c: i for i, c in enumerate(CLASS_NAMES)})
    cmap = ListedColormap([CLASS_COLORS[c] for c in CLASS_NAMES])
    norm = BoundaryNorm(np.arange(len(CLASS_NAMES) + 1) - 0.5, cmap.N)
    _mesh(ax, data, grid(data, codes, fixed), cmap=cmap, norm=norm)
    present = set(classes.dropna())
    handles = [Patch(color=CLASS_COLORS[c], label=c) for c in CLASS_NAMES if c in present]
    handles += ax.get_legend_handles_labels()[0]
    ax.legend(handles=handles, fontsize=8, loc="best", framealpha=0.85)
    _title(ax, data, "closing sequence before the first contact", fixed)
    return fig


def _scalar(data, column, ax, fixed, what, scale=1.0, cbar_label="", missing="failed", **kw):
    """A colour map of one numeric column; cells without a value show grey as ``missing``."""
    fig, ax = _axes(ax)
    values = pd.to_numeric(data.frame[column], errors="coerce").astype(float) * scale
    plane = grid(data, values, fixed).astype(float)
    mesh = _mesh(ax, data, plane, **kw)
    fig.colorbar(mesh, ax=ax, label=cbar_label)
    handles = ax.get_legend_handles_labels()[0]
    if np.isnan(plane).any():
        ax.set_facecolor(CLASS_COLORS["failed"])  # pcolormesh leaves NaN cells transparent
        handles.append(Patch(color=CLASS_COLORS["failed"], label=missing))
    if handles:
        ax.legend(handles=handles, fontsize=8, loc="best", framealpha=0.85)
    _title(ax, data, what, fixed)
    return fig


def plot_grasp_force(data, ax=None, fixed: dict | None = None):
    """Normal force squeezing the object at the last rho0, -(f_np + f_nq) [N]
    (Eq. 19; blank where the sweep failed before the end)."""
    data = _data(data)
    f = data.frame
    normal = -(f["grasp_f_np_N"].astype(float).fillna(0.0) + f["grasp_f_nq_N"].astype(float).fillna(0.0))
    total = normal.where(f["failure"].isna())
    frame = f.assign(_grasp=total)
    shown = MapData(frame, data.units, data.axes, data.mechanism, data.rho0_stop)
    return _scalar(shown, "_grasp", ax, fixed,
                   f"grasp force at rho0 = {data.rho0_stop * 1e3:.4g} mm",
                   cbar_label="normal force -(f_np + f_nq) [N]", cmap="viridis")


def plot_first_contact(data, ax=None, fixed: dict | None = None):
    """rho0 at which the first contact (p) is established [mm] (grey: never / failed)."""
    data = _data(data)
    return _scalar(data, "first_contact_rho0_m", ax, fixed, "first contact", scale=1e3,
                   cbar_label="rho0 at first contact [mm]", missing="no contact or failed",
                   cmap="cividis")


def plot_th_q_change(data, ax=None, fixed: dict | None = None):
    """|th_q change| before the first contact [rad], log scale: how far the second
    phalanx moves while the first closes (0 = one phalanx at a time)."""
    data = _data(data)
    fig, ax = _axes(ax)
    change = data.frame["theta_q_change_before_first_contact_rad"].astype(float)
    values = change.abs().where((change != 0) & data.frame["failure"].isna())
    frame = data.frame.assign(_dthq=values)
    shown = MapData(frame, data.units, data.axes, data.mechanism, data.rho0_stop)
    positive = values.dropna()
    norm = LogNorm(vmin=max(positive.min(), 1e-6), vmax=positive.max()) if len(positive) else None
    _scalar(shown, "_dthq", ax, fixed, "th_q change before the first contact",
            cbar_label="|th_q change| [rad]", cmap="magma", norm=norm)
    # The sequential / coupled border (SEQUENTIAL_TOL), drawn where the map crosses it.
    plane = np.ma.masked_invalid(grid(data, values, fixed).astype(float))
    if len(data.axes) > 1 and plane.min() < SEQUENTIAL_TOL < plane.max():
        xs, ys = data.axes[0].shown(data.axes[0].values), data.axes[1].shown(data.axes[1].values)
        ax.contour(xs, ys, plane, levels=[SEQUENTIAL_TOL], colors="w", linewidths=1.2)
        border = Line2D([], [], color="w", lw=1.2,
                        label=f"|th_q change| = {SEQUENTIAL_TOL:g} rad (sequential below)")
        ax.legend(handles=[*ax.get_legend().legend_handles, border], fontsize=8, loc="best",
                  framealpha=0.85, facecolor="0.7")
    return fig


def plot_design_map(data, fixed: dict | None = None):
    """The four panels of a design map in one figure: closing class, th_q change,
    first-contact rho0 and grasp force."""
    data = _data(data)
    fig, axes = plt.subplots(2, 2, figsize=(11.5, 8.8), layout="constrained")
    plot_closing_class(data, ax=axes[0, 0], fixed=fixed)
    plot_th_q_change(data, ax=axes[0, 1], fixed=fixed)
    plot_first_contact(data, ax=axes[1, 0], fixed=fixed)
    plot_grasp_force(data, ax=axes[1, 1], fixed=fixed)
    return fig


def save_design_map_figure(out_dir: str | os.PathLike, path: str | os.PathLike,
                           fixed: dict | None = None) -> Path:
    """Write ``plot_design_map`` of the map under ``out_dir`` to ``path`` (PNG)."""
    fig = plot_design_map(out_dir, fixed)
    fig.savefig(path, format="png", dpi=130, metadata={"Software": None})
    plt.close(fig)
    return Path(path)
