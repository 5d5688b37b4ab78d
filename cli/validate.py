"""``finger validate``: a linkage config's KSM equilibria against an independent engine (MuJoCo).

``core.mjcf_validate``: at a coarse grid of the command, MuJoCo's static
equilibrium of the exported model (``core.mjcf``) against the KSM's, and its
stiffness K_M; one ``validate_<mechanism>.parquet`` per mechanism.
"""
from __future__ import annotations

import click

from cli.export import require_mujoco
from cli.options import config_argument, mechanism_option, output_options, resolve_output, say


@click.command("validate")
@config_argument()
@mechanism_option()
@click.option("--engine", type=click.Choice(["mujoco"]), default="mujoco", show_default=True,
              help="The engine to compare with (needs finger[mujoco]).")
@click.option("--points", type=click.IntRange(2, 1001), default=11, show_default=True,
              help="Commands of the grid, from the config's sweep start to its stop.")
@output_options
def command(config, mechanisms, engine, points, out, overwrite):
    """Compare the KSM of a linkage CONFIG (or of the paper's) with MuJoCo's statics of the exported
    model at a coarse grid of the command, MuJoCo following the sweep on its own
    (its contact events from its own geometry and forces): angles, contact forces,
    energy, loop gap, K_M, events (docs/mujoco.md). Writes validate_<mechanism>.parquet.

    \b
    Example:
      finger validate configs/paper.yaml --engine mujoco -m a -o out
    """
    mujoco = require_mujoco(f"finger validate --engine {engine}")
    import hashlib
    import io
    import json
    from pathlib import Path

    import pyarrow as pa
    import pyarrow.parquet as pq

    from core.paper_linkage import load_any_linkage
    from core.mjcf_validate import COMMAND_UNIT, EngineNotConverged, summary, validate
    from core.output import atomic_write_bytes
    from core.study_plan import StudyInputError

    folder, overwrite = resolve_output(out, overwrite)
    cfg = load_any_linkage(config)
    names = list(mechanisms) or list(cfg.mechanisms)
    for name in names:
        if name not in cfg.mechanisms:
            raise StudyInputError(f"--mechanism {name!r}: not in {config}; its mechanisms: "
                                  f"{', '.join(cfg.mechanisms)}")
        if (folder / f"validate_{name}.parquet").exists() and not overwrite:
            raise StudyInputError(f"{folder / f'validate_{name}.parquet'} exists "
                                  "(use --overwrite to replace it)")
    source_sha256 = hashlib.sha256(Path(config).read_bytes()).hexdigest()  # the report matches it
    folder.mkdir(parents=True, exist_ok=True)
    for name in names:
        try:
            cols, events = validate(mujoco, cfg, name, points)
        except EngineNotConverged as exc:
            raise click.ClickException(f"{config}: mechanism {name!r}: {exc}") from exc
        table = pa.table(cols).replace_schema_metadata({
            "finger.config": cfg.text, "finger.config_sha256": cfg.sha256, "finger.mechanism": name,
            "finger.source_sha256": source_sha256, "finger.engine": f"mujoco {mujoco.__version__}",
            "finger.command": cfg.command,
            "finger.command_unit": COMMAND_UNIT[cfg.command], "finger.events": json.dumps(events)})
        buf = io.BytesIO()
        pq.write_table(table, buf)
        path = folder / f"validate_{name}.parquet"
        atomic_write_bytes(path, buf.getvalue())
        say(f"  {name}: {summary(cols, events)} -> {path}")
