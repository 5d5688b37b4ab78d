"""``finger validate --engine mujoco`` into a report's output folder (for the reports' MuJoCo
section), and the check that the section quotes those files."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
from click.testing import CliRunner

POINTS = 5


def has_mujoco() -> bool:
    try:
        import mujoco  # noqa: F401
    except ImportError:
        return False
    return True


def validate_into(config: Path, out: Path) -> bool:
    """Run ``finger validate CONFIG --engine mujoco --points 5 -o OUT``; False without MuJoCo."""
    if not has_mujoco():
        return False
    from cli.main import main

    result = CliRunner().invoke(main, ["-q", "-o", str(out), "validate", str(config), "--engine", "mujoco",
                                       "--points", str(POINTS)], catch_exceptions=False)
    assert result.exit_code == 0, result.output
    return True


def check_section(out: Path, mechanisms, html: str, facts: dict) -> None:
    """The page has the MuJoCo section, its figure, and a table whose numbers are the
    maxima of each validate_<m>.parquet (recomputed here from the files)."""
    assert "<h2>Against an independent engine: MuJoCo</h2>" in html
    assert '<img src="validation.png"' in html and (out / "report" / "validation.svg").is_file()
    for m in mechanisms:
        path = out / f"validate_{m}.parquet"
        df = pd.read_parquet(path)
        assert len(df) == POINTS
        assert facts[f"validate.{m}.dq"]["value"] == df["max_abs_dq_rad"].max()
        assert facts[f"validate.{m}.df"]["value"] == df["max_abs_df_N"].max()
        assert facts[f"validate.{m}.gap"]["value"] == df["loop_gap_m"].max()
        events = json.loads(pq.read_schema(path).metadata[b"finger.events"])
        du = max(abs(e["mujoco"] - e["ksm"]) for e in events)
        assert facts[f"validate.{m}.du"]["value"] == du
        assert np.isclose(facts[f"validate.{m}.dV"]["value"], np.nanmax(df["rel_dV"]), rtol=0, atol=0)
        assert facts[f"validate.{m}.dq"]["text"] in html
