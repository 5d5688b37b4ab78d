"""core.design_map / finger design-map: grid specs, one row per design, the same
rows serially and on a real Dask LocalCluster, resume, failures as rows."""
from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner

from cli.main import main
from core import design_map as dm
from core.config import load_config
from core.diagnostics import diagnose_design
from core.model import api, ksm
from core.model.design import paper_design

PAPER = Path(__file__).resolve().parents[1] / "configs" / "paper.yaml"
NMM = 1e-3  # 1 N*mm/rad in N*m/rad
# 4 x 3 grid around mechanism (c) (k_p = 1, k_1 = 2 N*mm/rad is design 1*3 + 1 = 4).
VARY = ("k_p=0.5 N*mm/rad:2 N*mm/rad:4", "k_1=1:3 N*mm/rad:3")


@pytest.fixture(scope="module")
def paper():
    return load_config(PAPER)


@pytest.fixture(scope="module")
def spec(paper):
    return dm.grid_spec(paper, "c", VARY)


@pytest.fixture(scope="module")
def serial_map(spec, tmp_path_factory):
    out = tmp_path_factory.mktemp("serial")
    run = dm.run_design_map(spec, out, serial=True)
    return out, run, dm.load_design_map(out)[0]


def parts(out: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted((out / dm.SUBDIR).glob("part-*.parquet"))}


# --- grid specs ----------------------------------------------------------------
def test_parse_vary_units_spacing_and_default_unit():
    axis = dm.parse_vary("k_p=0.5 N*mm/rad:2 N*mm/rad:4")
    assert axis.name == "k_p" and axis.quantity.fields == ("k_p",)
    np.testing.assert_allclose(axis.values(), [0.5e-3, 1e-3, 1.5e-3, 2e-3], rtol=1e-15)
    # A bare START takes STOP's unit; lengths in mm become metres.
    assert dm.parse_vary("k_1=0:4 N*mm/rad:3").values()[1] == pytest.approx(2e-3, rel=1e-15)
    np.testing.assert_allclose(dm.parse_vary("c=50 mm:0.06 m:3").values(), [0.05, 0.055, 0.06])
    log = dm.parse_vary("k_rho=100 N/m:1e4 N/m:3:log")
    np.testing.assert_allclose(log.values(), [100.0, 1e3, 1e4], rtol=1e-12)
    assert dm.parse_vary("phi=120 deg:130 deg:2").start == pytest.approx(math.radians(120))


def test_parse_vary_accepts_config_paths():
    assert dm.parse_vary("stiffness.k_p=1:2 N*mm/rad:2").quantity is dm.QUANTITIES["k_p"]
    assert dm.parse_vary("finger.geometry.c=50:60 mm:2").quantity.fields == ("c",)
    assert dm.parse_vary("object.k_c=500:1e6 N/m:2").quantity.fields == ("k_c_p", "k_c_q")
    assert dm.parse_vary("object.p_c[0]=10:20 mm:2").quantity.fields == ("x_pc",)
    assert dm.parse_vary("object.q_c.y=60:70 mm:2").quantity.fields == ("y_qc",)


@pytest.mark.parametrize("text, words", [
    ("k_x=1:2 N*mm/rad:3", ["'k_x'", "unknown quantity"]),
    ("k_p=1 mm:2 mm:3", ["STOP '2 mm'", "torsional stiffness"]),
    ("k_p=1:2:3", ["has no unit", "torsional stiffness"]),
    ("e=1 N:2 mm:3", ["START '1 N'", "length"]),
    ("k_p=1:2 N*mm/rad", ["NAME=START:STOP:N"]),
    ("k_p=1:2 N*mm/rad:three", ["N 'three'", "whole number"]),
    ("k_p=1:2 N*mm/rad:0", ["at least 1"]),
    ("k_p=-1:2 N*mm/rad:3", ["START '-1'", "positive or zero"]),
    ("c=0:60 mm:3", ["c must be positive"]),
    ("k_p=0:2 N*mm/rad:3:log", ["log-spaced", "> 0"]),
    ("n=20:30 mm:3", ["drawing dimension"]),
    ("k_p 1:2 N*mm/rad:3", ["expected NAME=START:STOP:N"]),
])
def test_bad_vary_is_one_error_naming_spec(text, words):
    with pytest.raises(dm.GridSpecError) as err:
        dm.parse_vary(text)
    message = str(err.value)
    assert message.startswith(f"--vary {text!r}") and "\n" not in message
    for word in words:
        assert word in message


def test_grid_refuses_an_axis_set_twice(paper):
    with pytest.raises(dm.GridSpecError, match="k_c and --vary k_c_q both set k_c_q"):
        dm.grid_spec(paper, "c", ["k_c_q=1:2 N/m:2", "k_c=1:2 N/m:2"])
    with pytest.raises(dm.GridSpecError, match="no mechanism 'z'"):
        dm.grid_spec(paper, "z", VARY)


def test_designs_in_c_order_from_the_base_mechanism(spec, paper):
    assert spec.shape == (4, 3) and spec.n_designs == 12
    assert spec.rho0s().size == 201 and spec.rho0s()[-1] == pytest.approx(0.035)
    varied = spec.varied(range(12))
    assert varied["k_p"][3] == pytest.approx(1e-3) and varied["k_1"][3] == pytest.approx(1e-3)
    assert varied["k_1"][4] == pytest.approx(2e-3)
    # Design 4 is mechanism (c) itself; design 0 differs only in k_p and k_1.
    np.testing.assert_allclose(spec.design_vectors([4])[0], paper_design("c").as_vector(),
                               rtol=1e-14, atol=0)
    expected = paper.mechanisms["c"].design.replace(k_p=0.5e-3, k_1=1e-3).as_vector()
    np.testing.assert_array_equal(spec.design_vectors([0])[0], expected)
    # k_c sets both contact stiffnesses.
    both = dm.grid_spec(paper, "a", ["k_c=500:1000 N/m:2"]).design(1)
    assert both.k_c_p == both.k_c_q == 1000.0


def test_spec_hash_changes_with_what_changes_rows(paper, spec):
    assert spec.spec_hash() == dm.grid_spec(paper, "c", VARY).spec_hash()
    assert spec.spec_hash() != dm.grid_spec(paper, "a", VARY).spec_hash()
    other = dm.grid_spec(paper, "c", (VARY[0], "k_1=1:3 N*mm/rad:4"))
    assert spec.spec_hash() != other.spec_hash()
    assert spec.spec_hash() != dm.grid_spec(paper, "c", VARY, chunk_size=5).spec_hash()


# --- one row per design ----------------------------------------------------------
def test_rows_are_the_diagnostics_of_each_design(serial_map, spec):
    out, run, frame = serial_map
    assert run.complete and len(frame) == 12 and list(frame["design"]) == list(range(12))
    assert frame["failure"].isna().all() and not frame["ejected"].any()
    # Mechanism (c) (design 4): events of the exact KSM, coupled closing (Fig. 5c).
    c = frame.iloc[4]
    assert c["first_contact_rho0_m"] == pytest.approx(22.3129e-3, abs=1e-7)
    assert c["second_contact_rho0_m"] == pytest.approx(26.2346e-3, abs=1e-7)
    assert c["closing_class"] == "coupled" and c["grasp_contact_state"] == 2
    assert 0.02 < c["theta_q_change_before_first_contact_rad"] < 0.04
    assert c["min_margin_p_N"] > 0 and c["min_margin_q_N"] > 0
    # Each row is diagnose_design of its design, and its events those of the KSM.
    for i, row in frame.iterrows():
        p = spec.design(i).as_vector()
        expected = diagnose_design(p, spec.rho0s()).as_dict()
        got = {k: (None if pd.isna(v) else v) for k, v in row.items() if k in expected}
        assert got == expected, i
        events = api.ksm_sweep(p, spec.rho0s()).events
        assert row["first_contact_rho0_m"] == events[events[:, ksm.C_STATE] == 1, ksm.C_RHO0][0]
    # A stiffer first joint closes the second phalanx more before the first contact.
    for k1 in spec.axes[1].values():
        dthq = frame[frame["k_1"] == k1]["theta_q_change_before_first_contact_rad"].to_numpy()
        assert np.all(np.diff(dthq) > 0)


def test_parts_state_units_and_spec(serial_map, spec):
    out, run, frame = serial_map
    files = sorted((out / dm.SUBDIR).glob("part-*.parquet"))
    assert [f.name for f in files] == [f"part-{i:05d}.parquet" for i in range(spec.n_chunks)]
    schema = pq.read_schema(files[0])
    units = {f.name: f.metadata[b"unit"].decode() for f in schema}
    assert units["k_p"] == "N*m/rad" and units["first_contact_rho0_m"] == "m"
    assert units["grasp_f_np_N"] == "N" and units["closing_tolerance_rad"] == "rad"
    assert units["closing_class"] == "1"
    meta = json.loads(schema.metadata[dm.META_KEY])
    assert meta["spec_hash"] == spec.spec_hash() and meta["designs"] == [0, spec.chunk_size]
    assert meta["spec"]["axes"][0][:2] == ["k_p", ["k_p"]]


def test_failed_design_is_a_row_with_its_reason(paper, tmp_path):
    # c = 50 mm: the four-bar cannot close at the open configuration.
    spec = dm.grid_spec(paper, "c", ["c=50 mm:54 mm:2"])
    dm.run_design_map(spec, tmp_path, serial=True)
    frame = dm.load_design_map(tmp_path)[0]
    bad, good = frame.iloc[0], frame.iloc[1]
    assert bad["c"] == pytest.approx(0.050)
    assert bad["failure"].startswith("WorkspaceExit: th_1 leaves the four-bar workspace")
    assert bad["workspace_exit"] and pd.isna(bad["closing_class"])
    assert math.isnan(bad["first_contact_rho0_m"]) and math.isnan(bad["grasp_f_np_N"])
    expected = diagnose_design(spec.design(0).as_vector(), spec.rho0s()).as_dict()
    assert {k: (None if pd.isna(v) else v) for k, v in bad.items() if k in expected} == expected
    assert pd.isna(good["failure"]) and not good["workspace_exit"]
    assert good["first_contact_rho0_m"] == pytest.approx(22.3129e-3, abs=1e-7)


def test_interrupted_map_keeps_its_chunks_and_resumes(spec, serial_map, tmp_path):
    def interrupt_after_3(done, total):
        if done == 3:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        dm.run_design_map(spec, tmp_path, serial=True, progress=interrupt_after_3)
    # nothing is committed: the three parts wait in the pending folder
    assert not (tmp_path / dm.SUBDIR).exists() and not (tmp_path / "manifest.json").exists()
    pending = tmp_path / dm.PENDING
    assert len(list(pending.glob("part-*"))) == 3 and not list(pending.glob(".part-*"))
    stamps = {p.name: p.stat().st_mtime_ns for p in pending.glob("part-*")}
    run = dm.run_design_map(spec, tmp_path, serial=True)
    assert run.reused == [0, 1, 2] and run.computed == list(range(3, spec.n_chunks))
    for name, stamp in stamps.items():
        assert (tmp_path / dm.SUBDIR / name).stat().st_mtime_ns == stamp
    assert parts(tmp_path) == parts(serial_map[0])  # as if never interrupted
    again = dm.run_design_map(spec, tmp_path, serial=True)
    assert again.computed == [] and len(again.reused) == spec.n_chunks


def test_another_grid_in_the_folder_needs_overwrite(paper, spec, serial_map, tmp_path):
    dm.run_design_map(spec, tmp_path, serial=True)
    other = dm.grid_spec(paper, "c", ["k_p=1:2 N*mm/rad:2"])
    with pytest.raises(dm.MapExistsError, match="another grid"):
        dm.run_design_map(other, tmp_path, serial=True)
    assert parts(tmp_path) == parts(serial_map[0])  # untouched
    dm.run_design_map(other, tmp_path, serial=True, overwrite=True)
    assert len(parts(tmp_path)) == other.n_chunks and len(dm.load_design_map(tmp_path)[0]) == 2


# --- Dask ----------------------------------------------------------------------------
def test_local_cluster_of_two_workers_gives_the_serial_rows(spec, serial_map, tmp_path):
    from distributed import Client

    cluster = dm.local_cluster(2)
    try:
        run = dm.run_design_map(spec, tmp_path, scheduler=cluster.scheduler_address)
        assert run.complete and run.workers == 2 and len(run.warmup_seconds) == 2
        pd.testing.assert_frame_equal(dm.load_design_map(tmp_path)[0], serial_map[2],
                                      check_exact=True)
        assert parts(tmp_path) == parts(serial_map[0])  # byte for byte
        with Client(cluster) as client:
            # Workers read this process' numba cache: loaded, never compiled.
            env = client.run(lambda: os.environ.get("NUMBA_CACHE_DIR"))
            assert set(env.values()) == {os.environ["NUMBA_CACHE_DIR"]}
            stats = client.run(lambda: (len(ksm.sweep.signatures),
                                        sum(ksm.sweep.stats.cache_misses.values())))
            assert set(stats.values()) == {(1, 0)}
    finally:
        cluster.close()


# --- the command -------------------------------------------------------------------
def invoke(*args):
    return CliRunner().invoke(main, ["design-map", *(str(a) for a in args)],
                              catch_exceptions=False)


def test_cli_default_cluster_and_serial_write_the_same_map(serial_map, tmp_path):
    args = [PAPER, "-m", "c", "--vary", VARY[0], "--vary", VARY[1], "--no-figure"]
    dask_run = invoke(*args, "--workers", 2, "-o", tmp_path / "dask")
    assert dask_run.exit_code == 0, dask_run.output
    assert "12 designs, 0 failed" in dask_run.output and "LocalCluster (2 workers)" in dask_run.output
    serial_run = invoke(*args, "--serial", "-o", tmp_path / "serial")
    assert serial_run.exit_code == 0, serial_run.output
    assert parts(tmp_path / "dask") == parts(tmp_path / "serial") == parts(serial_map[0])
    manifest = json.loads((tmp_path / "serial" / "manifest.json").read_text())
    entries = [e for e in manifest["files"] if e["kind"] == "design_map"]
    assert [e["file"] for e in entries] == [f"design_map/part-{i:05d}.parquet" for i in range(12)]
    assert sum(e["rows"] for e in entries) == 12
    study = manifest["last_run"]
    assert study["study"] == "design-map" and study["complete"] and study["failed_designs"] == 0
    assert study["axes"][0]["name"] == "k_p" and study["axes"][0]["unit"] == "N*m/rad"
    assert study["columns"]["first_contact_rho0_m"] == "m"


def test_cli_bad_input_exits_2_with_one_line(tmp_path):
    result = invoke(PAPER, "--vary", "k_q=1:2 N*mm/rad:3", "--serial", "-o", tmp_path)
    assert result.exit_code == 2 and "unknown quantity 'k_q'" in result.output
    result = invoke(PAPER, "--vary", "k_p=1 m:2 m:3", "--serial", "-o", tmp_path)
    assert result.exit_code == 2 and "torsional stiffness" in result.output
    result = invoke(tmp_path / "missing.yaml", "--vary", VARY[0], "--serial", "-o", tmp_path)
    assert result.exit_code == 2 and "missing.yaml: no such file" in result.output
    result = invoke(PAPER, "-m", "x", "--vary", VARY[0], "--serial", "-o", tmp_path)
    assert result.exit_code == 2 and "no mechanism 'x'" in result.output
    assert not (tmp_path / dm.SUBDIR).exists()


# --- figures ----------------------------------------------------------------------
@pytest.mark.image
def test_heatmaps_over_the_first_two_quantities(serial_map):
    from core.report import design_map_figures as figs

    data = figs.load(serial_map[0])
    plane = figs.grid(data, data.frame["first_contact_rho0_m"])
    assert plane.shape == (3, 4)  # rows: k_1, columns: k_p
    assert plane[1, 1] == data.frame["first_contact_rho0_m"][4]
    fig = figs.plot_closing_class(data)
    ax = fig.axes[0]
    assert ax.get_xlabel() == "k_p [N*mm/rad]" and ax.get_ylabel() == "k_1 [N*mm/rad]"
    assert [t.get_text() for t in ax.get_legend().get_texts()] == ["coupled", "mechanism c"]
    fig = figs.plot_first_contact(data)
    assert fig.axes[1].get_ylabel() == "rho0 at first contact [mm]"
    fig = figs.plot_grasp_force(data)
    assert fig.axes[1].get_ylabel() == "normal force -(f_np + f_nq) [N]"
    assert len(figs.plot_design_map(data).axes) == 7  # four maps, three colour bars
