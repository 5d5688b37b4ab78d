"""core.linkage_design_map / finger design-map on a linkage config: YAML-path axes,
one row per design with the linkage diagnostics, the fast path (patched arrays)
equal to recompiling every design, resume, failures as rows, exit 2 on a bad path."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner

from cli.main import main
from core import design_map as dm
from core import linkage_design_map as ldm
from core import linkage_study as ls
from core.linkage_config import load_linkage_config

THREE = Path(__file__).resolve().parents[1] / "configs" / "three-phalanx.yaml"
# 3 x 3 around mechanism stick; the base (200 N/m, 0.2 N*m/rad) is design 1*3 + 1 = 4.
VARY = ("linkage.springs.return_2.stiffness=100:300 N/m:3",
        "actuator.stiffness=0.1 N*m/rad:0.3 N*m/rad:3")
BASE_DESIGN = 4


@pytest.fixture(scope="module")
def cfg():
    return load_linkage_config(THREE)


@pytest.fixture(scope="module")
def spec(cfg):
    return ldm.grid_spec(cfg, "stick", VARY)


@pytest.fixture(scope="module")
def serial_map(spec, tmp_path_factory):
    out = tmp_path_factory.mktemp("linkage-map")
    run = ldm.run_design_map(spec, out, serial=True)
    return out, run, ldm.load_design_map(out)


def test_paths_resolve_with_dimension_and_fast_path(cfg, spec):
    assert [a.name for a in spec.axes] == ["linkage.springs.return_2.stiffness",
                                           "linkage.actuator.stiffness"]
    assert [a.quantity.dimension.si for a in spec.axes] == ["N/m", "N*m/rad"]
    assert spec.base_values == (200.0, 0.2) and spec.fast
    point = ldm.grid_spec(cfg, "stick", ["linkage.contacts.c_2.object_point[1]=40:50 mm:2"])
    np.testing.assert_allclose(point.axes[0].values(), [0.04, 0.05])
    assert point.fast
    log = ldm.grid_spec(cfg, "stick", ["springs.return_2.stiffness=50:800 N/m:3:log"]).axes[0]
    np.testing.assert_allclose(log.values(), [50.0, 200.0, 800.0], rtol=1e-12)
    # Body geometry changes the compiled topology data: every design is recompiled.
    assert not ldm.grid_spec(cfg, "stick", ["bodies.coupler_1.points.B_1[0]=53:55 mm:2"]).fast
    # Mechanism overrides resolve against the merged description.
    assert ldm.grid_spec(cfg, "frictionless", ["mechanisms.frictionless.contacts.c_1.stiffness"
                                               "=1e4:1e5 N/m:2"]).values["contacts"]["c_1"]["model"] \
        == "frictionless"


def test_rows_reopen_with_units_and_the_grid(spec, serial_map):
    out, run, (frame, units, meta) = serial_map
    assert run.complete and len(run.computed) == spec.n_chunks and meta["spec_hash"] == spec.spec_hash()
    assert list(frame["design"]) == list(range(9))
    k2, ka = (a.values() for a in spec.axes)
    np.testing.assert_array_equal(frame[spec.axes[0].name], np.repeat(k2, 3))
    np.testing.assert_array_equal(frame[spec.axes[1].name], np.tile(ka, 3))
    assert units[spec.axes[0].name] == "N/m" and units[spec.axes[1].name] == "N*m/rad"
    assert units["angle0_established_c_1"] == "rad" and units["grasp_f_n_c_3_N"] == "N"
    field = pq.read_schema(next((out / dm.SUBDIR).glob("part-*.parquet"))).field("closing_order")
    assert field.metadata[b"unit"] == b"1" and b"order" in field.metadata[b"description"]
    assert frame["failure"].isna().all()


def test_heatmaps_of_two_axes(serial_map, tmp_path):
    from core.report import linkage_design_map_figures as figs

    path = figs.save_design_map_figure(serial_map[0], tmp_path / "map.png")
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_base_design_reproduces_run_ksm_diagnostics(cfg, serial_map):
    frame = serial_map[2][0]
    row = frame.iloc[BASE_DESIGN]
    assert (row["linkage.springs.return_2.stiffness"], row["linkage.actuator.stiffness"]) == (200.0, 0.2)
    d = ls.run_ksm(cfg, "stick").diagnostics
    assert row["closing_order"] == " -> ".join(d["closing_order"]) == "c_1 -> c_2 -> c_3"
    assert row["released"] == ", ".join(d["released"])
    for e in d["events"]:
        if e["event"] == "established":
            assert row[f"angle0_established_{e['contact']}"] == e["angle0"]
    for c, v in d["min_compressive_force_N"].items():
        assert row[f"min_compressive_force_{c}_N"] == v
    for c, v in d["grasp_f_n_N"].items():
        assert row[f"grasp_f_n_{c}_N"] == v


def test_fast_path_equals_recompiling(cfg, spec):
    axes = ("joints.theta_2.rest=-0.2:0.2 rad:3", "contacts.c_2.object_point[1]=40:55 mm:2",
            "springs.return_3.free_length=14:18 mm:2", "joints.B_1.rest=-0.1:0.1 rad:2")
    mixed = ldm.grid_spec(cfg, "stick", axes)
    # Without a rest angle the base's rest pose is kept; free length 10 mm fails the check
    # that every DOF is held (a failure row from both paths).
    static = ldm.grid_spec(cfg, "stick", ("springs.return_3.free_length=10:18 mm:3",
                                          "contacts.c_2.object_point[1]=40:55 mm:2",
                                          "joints.theta_3.stiffness=0:0.05 N*m/rad:2"))
    assert mixed.fast and static.fast
    for s in (spec, mixed, static):
        for k in range(s.n_designs):
            design = {name: float(v[0]) for name, v in s.varied([k]).items()}
            assert ldm.design_row(s, design, fast=True) == ldm.design_row(s, design, fast=False)


def test_failed_design_is_a_row(cfg):
    s = ldm.grid_spec(cfg, "stick", ["springs.return_3.free_length=10:10 mm:1"])
    row = ldm.design_row(s, {s.axes[0].name: 0.01})
    assert row["failure"].startswith("ConfigError") and row["closing_order"] is None


def test_resume_computes_nothing(spec, serial_map):
    out = serial_map[0]
    before = {p.name: p.read_bytes() for p in (out / dm.SUBDIR).glob("part-*.parquet")}
    again = ldm.run_design_map(spec, out, serial=True)
    assert again.computed == [] and len(again.reused) == spec.n_chunks
    assert {p.name: p.read_bytes() for p in (out / dm.SUBDIR).glob("part-*.parquet")} == before


def invoke(*args):
    return CliRunner().invoke(main, ["design-map", *(str(a) for a in args)], catch_exceptions=False)


def test_cli_map_and_bad_path_exit_2(tmp_path):
    result = invoke(THREE, "-m", "stick", "--vary", "linkage.contacts.c_1.stiffness=1e4:1e5 N/m:2",
                    "--serial", "-o", tmp_path / "ok")
    assert result.exit_code == 0, result.output
    frame = ldm.load_design_map(tmp_path / "ok")[0]
    assert len(frame) == 2 and "linkage.contacts.c_1.stiffness" in frame
    assert (tmp_path / "ok" / "design_map.png").stat().st_size > 0  # the strip of one axis
    result = invoke(THREE, "--vary", "linkage.springs.return_9.stiffness=50:800 N/m:3",
                    "--serial", "-o", tmp_path / "bad")
    assert result.exit_code == 2
    assert "linkage.springs.return_9.stiffness" in result.output
    assert "linkage.springs.return_2.stiffness" in result.output  # a similar valid path
    result = invoke(THREE, "--vary", "linkage.actuator.stiffness=1:2 N/m:3", "--serial",
                    "-o", tmp_path / "bad")
    assert result.exit_code == 2 and "torsional stiffness" in result.output
    result = invoke(THREE, "--vary", "linkage.contacts.c_1.model=1:2 N/m:3", "--serial",
                    "-o", tmp_path / "bad")
    assert result.exit_code == 2 and "contacts.c_1.model" in result.output
