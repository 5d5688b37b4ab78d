"""``finger`` on linkage configs, run for real: files reopened, numbers asserted, bad descriptions refused."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml
from click.testing import CliRunner

from cli.main import main
from core.datasets import CONFIG_KEY, DIAGNOSTICS_KEY
from core.linkage_datasets import body_positions
from tests.conftest import deleting, setting

CONFIGS = Path(__file__).resolve().parents[1] / "configs"
PAPER_LINKAGE = CONFIGS / "paper-linkage.yaml"
THREE = CONFIGS / "three-phalanx.yaml"


def run(*args):
    return CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=False)


def variant(tmp_path, source, *mutations, points=None) -> Path:
    data = yaml.safe_load(source.read_text())
    for mutate in mutations:
        mutate(data)
    if points is not None:
        data["sweep"]["points"] = points
    path = tmp_path / "variant.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


@pytest.fixture(scope="module")
def three_sweep(tmp_path_factory):
    out = tmp_path_factory.mktemp("three")
    result = run("-q", "sweep", THREE, "-o", out)
    assert result.exit_code == 0, result.output
    return out


def test_three_phalanx_sweep_files_reopen(three_sweep):
    """Both mechanisms' Parquet tables open in pandas with units, the manifest lists the
    four files, and the closing sequence is c_1, c_2, c_3; with frictionless contacts
    the middle phalanx is then ejected (c_2 released by a tensile normal force)."""
    manifest = json.loads((three_sweep / "manifest.json").read_text())
    assert sorted(e["file"] for e in manifest["files"]) == [
        "ksm_frictionless.mcap", "ksm_frictionless.parquet", "ksm_stick.mcap", "ksm_stick.parquet"]
    import pyarrow.parquet as pq
    for mech in ("stick", "frictionless"):
        path = three_sweep / f"ksm_{mech}.parquet"
        df = pd.read_parquet(path)
        schema = pq.read_schema(path)
        units = {f.name: f.metadata[b"unit"].decode() for f in schema}
        assert units["angle0"] == "rad" and units["f_n_c_1"] == "N" and units["K_M_motor_motor"] == "N*m/rad"
        released = ["c_2"] if mech == "frictionless" else []
        assert df["is_event"].sum() == 3 + len(released)
        diag = json.loads(schema.metadata[DIAGNOSTICS_KEY])
        assert diag["closing_order"] == ["c_1", "c_2", "c_3"] and diag["released"] == released
        # c_1 is reached where phalanx 1 points at its object point (25, 20) mm.
        first = df[df["is_event"]].iloc[0]
        assert first["phalanx_phalanx_1"] == pytest.approx(np.arctan2(20, 25), abs=1e-9)
        # Equilibrium at every row: |S| below 1e-10 of the torque scale (0.2 N*m/rad * 1 rad).
        assert df["residual_norm"].max() < 2e-11
        # Forces are compressive wherever a contact is established, except at the release.
        on = df["contact_c_1"]
        assert (df.loc[on, "f_n_c_1"] <= 1e-9).all()
        assert yaml.safe_load(schema.metadata[CONFIG_KEY])["linkage"]["actuator"]["kind"] == "rotary"


def test_three_phalanx_mcap_reopens(three_sweep):
    from core.datasets import read_mcap

    rec = read_mcap(three_sweep / "ksm_stick.mcap")
    states = rec["messages"]["/finger/state"]
    assert len(states) == 114 and rec["messages"]["/finger/scene"]
    assert set(states[0][1]) >= {"angle0", "phalanx_phalanx_3", "f_n_c_3"}
    assert "three-phalanx.yaml" in rec["attachments"]


def test_scene_bodies_are_rigid():
    """Body points keep their distances along the sweep (the MCAP scene's geometry)."""
    from core.linkage_config import load_linkage_config
    from core.model.linkage import api

    cfg = load_linkage_config(THREE)
    cl = cfg.mechanisms["stick"]
    rows = api.ksm_rows(cl.linkage, cl.q_closed, cl.mode_sign, cfg.sweep.grid()[::20])
    m = cl.linkage.tj_parent.shape[0]
    first = body_positions(cl, rows[0, 5:5 + m])
    for r in rows[1:]:
        pos = body_positions(cl, r[5:5 + m])
        for body, pts in pos.items():
            names = list(pts)
            for a, b in zip(names, names[1:]):
                d0 = np.hypot(*(first[body][a] - first[body][b]))
                assert np.hypot(*(pts[a] - pts[b])) == pytest.approx(d0, abs=1e-12)
        # the loop-closing joints stay closed
        assert np.hypot(*(pos["coupler_1"]["B_1"] - pos["link_2"]["B_1"])) < 1e-12


def test_paper_linkage_error_study_matches_fig6(tmp_path):
    """The QSM of the paper's finger through the generic model has the closed form's Fig. 6
    errors: th_p 4.138e-3 rad at 0.2 mm, 7.170e-4 rad at 20 um."""
    result = run("-q", "error-study", PAPER_LINKAGE, "-m", "a", "--steps", "0.2mm,20um", "-o", tmp_path)
    assert result.exit_code == 0, result.output
    err = pd.read_parquet(tmp_path / "error_a.parquet")
    np.testing.assert_allclose(err["max_abs_err_phalanx_phalanx_1"], [4.138e-3, 7.170e-4], rtol=1e-3)
    qsm = pd.read_parquet(tmp_path / "qsm_a_20um.parquet")
    assert len(qsm) == 1001 and {"ksm_angle_th_p", "err_angle_th_1"} <= set(qsm.columns)


def test_check_linkage_prints_events():
    result = run("check", PAPER_LINKAGE, "-m", "a")
    assert result.exit_code == 0, result.output
    assert "coordinates psi     th_p, th_1" in result.output
    assert "p established at rho0 = 21.6374 mm; q established at rho0 = 25.6632 mm" in result.output


@pytest.mark.parametrize("mutation, key, words", [
    (setting("linkage.joints.th_1.connects", ["phalanx_1.pivot_d", "hand.pivot"]),
     "linkage.joints.th_1.connects[1]", "unknown body 'hand'"),
    (setting("linkage.joints.th_1.connects", ["phalanx_1.pivot_d", "crank.nowhere"]),
     "linkage.joints.th_1.connects[1]", "has no point 'nowhere'"),
    (setting("linkage.joints.th_1.connects", ["crank.pivot", "crank.c_d"]),
     "linkage.joints.th_1.connects", "two different bodies"),
    (setting("linkage.contacts.p.phalanx", "crank"), "linkage.contacts.p.phalanx", "not a phalanx"),
    (setting("linkage.actuator.stiffness", "1 N*mm/rad"), "linkage.actuator.stiffness", "linear stiffness"),
    (lambda d: (deleting("linkage.joints.th_p")(d), deleting("linkage.coordinates")(d)),
     "linkage.bodies.phalanx_1", "connects this body to the ground"),
    (setting("linkage.joints.th_1.stiffness", "0 N*mm/rad"), "linkage.joints",
     "leave a degree of freedom undetermined"),
    (setting("linkage.coordinates", ["th_p"]), "linkage.coordinates", "2 degrees of freedom"),
])
def test_bad_descriptions_name_the_key(tmp_path, mutation, key, words):
    """Each mistake in a description: exit 2, one line naming the file and the key."""
    path = variant(tmp_path, PAPER_LINKAGE, mutation, points=5)
    result = CliRunner().invoke(main, ["check", str(path), "-m", "a"])
    assert result.exit_code == 2, result.output
    line = result.output.strip()
    assert "\n" not in line and "Traceback" not in line
    assert f"{path}: {key}" in line and words in line, line


def test_override_mistake_names_the_mechanism(tmp_path):
    path = variant(tmp_path, PAPER_LINKAGE,
                   setting("mechanisms.c.joints.th_2.stiffness", "-1 N*mm/rad"), points=5)
    result = CliRunner().invoke(main, ["check", str(path)])
    assert result.exit_code == 2
    assert f"{path}: mechanisms.c.joints.th_2.stiffness = '-1 N*mm/rad': must be positive or zero" \
        in result.output


def test_sweep_leaving_the_workspace_is_exit_3(tmp_path):
    """A command the linkage cannot reach (the four-bar would have to fold): exit 3 naming it."""
    path = variant(tmp_path, PAPER_LINKAGE, setting("sweep.stop", "60 mm"),
                   deleting("linkage.contacts"), setting("mechanisms", {"a": {}}), points=41)
    result = CliRunner().invoke(main, ["sweep", str(path), "-m", "a", "-o", str(tmp_path / "o")])
    assert result.exit_code == 3, result.output
    assert "mechanism a" in result.output and "rho0 = " in result.output
    assert not (tmp_path / "o").exists()


def test_qsm_steps_take_the_command_dimension(tmp_path):
    """A rotary-motor linkage takes its QSM steps as angles; a length is refused (exit 2), and
    an angle step is refused for the paper's finger."""
    path = variant(tmp_path, THREE, points=11)
    ok = run("-q", "sweep", path, "-m", "stick", "--model", "qsm", "--step", "2deg", "-o", tmp_path / "o")
    assert ok.exit_code == 0, ok.output
    df = pd.read_parquet(tmp_path / "o" / "qsm_stick_2deg.parquet")
    np.testing.assert_allclose(np.diff(df["angle0"]), np.radians(2.0), rtol=1e-12)
    assert {"ksm_phalanx_phalanx_1", "err_phalanx_phalanx_1"} <= set(df.columns)
    bad = CliRunner().invoke(main, ["sweep", str(path), "--model", "qsm", "--step", "2mm",
                                    "-o", str(tmp_path / "p")])
    assert bad.exit_code == 2 and "is an angle (angle0 in rad), not a length" in bad.output
    paper = CliRunner().invoke(main, ["sweep", str(CONFIGS / "paper.yaml"), "--model", "qsm",
                                      "--step", "2deg", "-o", str(tmp_path / "q")])
    assert paper.exit_code == 2 and "is a length (e.g. 20um), not an angle" in paper.output


# --- finger export mjcf (writing needs no MuJoCo) ------------------------------
def test_export_mjcf_writes_the_command(tmp_path):
    out = tmp_path / "a.xml"
    result = run("export", "mjcf", PAPER_LINKAGE, "-m", "b", "--command", "25 mm", "-o", out)
    assert result.exit_code == 0, result.output
    text = out.read_text()
    assert 'model="finger_b"' in text and 'name="finger_command" data="0.025"' in text
    assert '<spatial name="actuator"' in text and 'springlength="0.025"' in text
    assert run("export", "mjcf", PAPER_LINKAGE, "-o", out).exit_code == 2  # exists
    assert run("export", "mjcf", PAPER_LINKAGE, "-o", out, "--overwrite").exit_code == 0
    assert 'model="finger_a"' in out.read_text()  # default: the first mechanism


def test_export_mjcf_bad_input_is_exit_2(tmp_path):
    out = tmp_path / "x.xml"
    assert run("export", "mjcf", PAPER_LINKAGE, "-m", "zz", "-o", out).exit_code == 2
    result = CliRunner().invoke(main, ["export", "mjcf", str(THREE), "--command", "3 mm", "-o", str(out)])
    assert result.exit_code == 2 and "--command" in result.output
    assert not out.exists()


def test_export_mjcf_load_without_mujoco_is_exit_2(tmp_path, monkeypatch):
    import sys
    monkeypatch.setitem(sys.modules, "mujoco", None)  # import mujoco -> ImportError
    out = tmp_path / "x.xml"
    result = CliRunner().invoke(main, ["export", "mjcf", str(THREE), "--load", "-o", str(out)])
    assert result.exit_code == 2 and "pip install finger[mujoco]" in result.output
    assert not out.exists()
    assert run("export", "mjcf", THREE, "-o", out).exit_code == 0  # writing needs no MuJoCo


def test_validate_without_mujoco_is_exit_2(tmp_path, monkeypatch):
    import sys
    monkeypatch.setitem(sys.modules, "mujoco", None)
    result = CliRunner().invoke(main, ["validate", str(PAPER_LINKAGE), "-o", str(tmp_path / "v")])
    assert result.exit_code == 2 and "pip install finger[mujoco]" in result.output
    assert not (tmp_path / "v").exists()
