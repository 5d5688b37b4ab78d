"""The report's section on the MuJoCo comparison, when ``finger validate`` wrote into the folder.

``read_validation`` reads every ``validate_<m>.parquet`` of the report's
mechanisms made from the same config file (its ``finger.source_sha256``);
``core.report.tables.validation_table`` and ``core.report.figures.plot_validation``
make the table (largest differences per mechanism) and the figure (the
differences along the command); ``validation_section`` is the page's HTML.
Both reports (``build``, ``linkage_report``) add the section when there is one.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

#: Display of each command column: (symbol, unit, factor from SI).
COMMAND_DISPLAY = {"rho0": ("ρ0", "mm", 1e3), "angle0": ("angle0", "deg", 57.29577951308232),
                   "torque": ("τ", "N·mm", 1e3)}
STEM = "validation"


@dataclass
class Validation:
    """One ``validate_<m>.parquet``: its table (pandas), the paired events (contact, change,
    ksm, mujoco [command, SI]), the command's column name and MuJoCo's version."""

    file: str
    table: object
    events: list
    command: str
    engine: str


def validation_files(out_dir: Path, mechanisms, source_sha256: str) -> dict[str, tuple[Path, dict]]:
    """mechanism -> (path, metadata) of the ``validate_<m>.parquet`` of DIR made from the config
    file whose SHA-256 is ``source_sha256`` (others, from another config, are left out)."""
    import pyarrow.parquet as pq

    out = {}
    for m in mechanisms:
        path = Path(out_dir) / f"validate_{m}.parquet"
        if not path.is_file():
            continue
        meta = pq.read_schema(path).metadata or {}
        if meta.get(b"finger.source_sha256", b"").decode() == source_sha256:
            out[m] = (path, meta)
    return out


def read_validation(out_dir: Path, mechanisms, source_sha256: str) -> dict[str, Validation]:
    """mechanism -> ``Validation`` of each of ``validation_files``."""
    import pandas as pd

    return {m: Validation(path.name, pd.read_parquet(path), json.loads(meta[b"finger.events"]),
                          meta[b"finger.command"].decode(), meta[b"finger.engine"].decode())
            for m, (path, meta) in validation_files(out_dir, mechanisms, source_sha256).items()}


def page_figure(out_dir, mechanisms, source_sha256: str) -> dict[str, str]:
    """The section's figure (stem -> title) when DIR has a comparison, for a page's figure list."""
    if out_dir is None or not validation_files(out_dir, mechanisms, source_sha256):
        return {}
    return {STEM: "MuJoCo against the KSM along the command"}


def figure_maker(validation: dict):
    """The figure's maker for ``make_figures`` (None without a comparison)."""
    if not validation:
        return None
    from core.report.figures import plot_validation

    return lambda: plot_validation(validation, COMMAND_DISPLAY)


def validation_section(validation: dict, tables: dict, files: dict, escape, figure, table) -> list[str]:
    """The section's HTML (none without a comparison); ``escape``, ``figure``, ``table`` are
    the page's helpers (``build._e``, ``_figure``, ``_table``)."""
    if not validation:
        return []
    v0 = next(iter(validation.values()))
    sym, unit, _ = COMMAND_DISPLAY[v0.command]
    names = ", ".join(f"<code>{escape(v.file)}</code>" for v in validation.values())
    return [
        "<h2>Against an independent engine: MuJoCo</h2>",
        f"<p>From {names} (<code>finger validate CONFIG --engine mujoco</code>, {escape(v0.engine)}, "
        "docs/mujoco.md): the exported model's own static equilibria along a coarse grid of the command, "
        "each warm-started from the previous one, its contact events found from its own geometry and "
        "tendon forces, against the KSM's.</p>",
        figure(STEM, f"MuJoCo − KSM along the command {sym} [{unit}]: the largest |Δq| over the tree "
               "joints [rad] (left) and |Δf| over the contact forces [N] (right), one line per mechanism, "
               "log scale; exact zeros are not drawn.", "MuJoCo minus KSM differences along the command", files),
        table(tables["validation"]),
    ]
