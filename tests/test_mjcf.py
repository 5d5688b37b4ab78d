"""The MJCF export (core/mjcf.py) against MuJoCo, an independent engine.

At random closed configurations near each mechanism's KSM sweep, MuJoCo's
potential energy (mj_energyPos) of the exported model, posed by the identity
mapping qpos = q, must be the tool's V (statics_at) with the same contact
states and material points, to 1e-12 relative; the spring tendons' lengths
must be the tool's, and the exported loops closed (equality violation ~0).
"""
from __future__ import annotations

import numpy as np
import pytest

mujoco = pytest.importorskip("mujoco", reason="mujoco not installed: pip install finger[mujoco]")

from core.linkage_config import load_linkage_config  # noqa: E402
from core.mjcf import MjcfExportError, export_mjcf, tree_joint_qposadr  # noqa: E402
from core.model.linkage import ksm  # noqa: E402
from core.model.linkage.api import ksm_rows, start_work, statics_at  # noqa: E402
from core.model.linkage.arrays import PRISMATIC  # noqa: E402
from core.model.linkage.kinematics import configure  # noqa: E402
from core.model.linkage.layout import closure_gaps, spring_ends  # noqa: E402

SAMPLES = 100
PSI_SPREAD = 0.03  # [rad] standard deviation of psi around a sweep row
ENERGY_RTOL = 1e-12
CASES = [("configs/paper-linkage.yaml", m) for m in "abcd"] + [
    ("configs/three-phalanx.yaml", "stick"), ("configs/three-phalanx.yaml", "frictionless")]

_CONFIGS: dict = {}


def _compiled(path, name):
    if path not in _CONFIGS:
        _CONFIGS[path] = load_linkage_config(path)
    cfg = _CONFIGS[path]
    return cfg, cfg.mechanisms[name]


def _model(xml: str):
    model = mujoco.MjModel.from_xml_string(xml)
    return model, mujoco.MjData(model)


def energy_samples(path, name, samples=SAMPLES, seed=13):
    """(tool V, MuJoCo energy, worst tendon-length error [m], worst loop gap [m]) per sample."""
    cfg, cl = _compiled(path, name)
    lk = cl.linkage
    m, C = lk.tj_parent.shape[0], lk.ct_body.shape[0]
    frictionless = bool(np.any(lk.ct_model == 1))
    rows = ksm_rows(lk, cl.q_closed, cl.mode_sign, cfg.sweep.grid())
    rng = np.random.default_rng(seed)
    models: dict = {}
    out = []
    for _ in range(20 * samples):  # a draw outside the workspace is drawn again
        if len(out) == samples:
            break
        k = int(rng.integers(rows.shape[0]))
        row = rows[k]
        u, q_row = float(row[ksm.R_U]), row[ksm.R_Q:ksm.R_Q + m]
        mask = 0 if frictionless else int(row[ksm.R_STATE])  # frictionless contacts: not exported
        state = np.array([(mask >> c) & 1 for c in range(C)], np.int64)
        pts = row[ksm.R_Q + m:].reshape(C, 2).copy()
        wk = start_work(lk, q_row, state)
        psi = q_row[lk.psi_idx] + rng.normal(0.0, PSI_SPREAD, lk.psi_idx.size)
        if not configure(lk, wk, psi, cl.mode_sign):
            continue
        q = wk.q.copy()
        V = statics_at(lk, q, state, pts, u, cl.mode_sign)[0]
        if k not in models:
            models[k] = _model(export_mjcf(cl, u, contact_state=state, contact_pt=pts))
        model, data = models[k]
        data.qpos[tree_joint_qposadr(model, cl)] = q
        mujoco.mj_forward(model, data)
        mujoco.mj_energyPos(model, data)
        lengths = np.hypot(*(spring_ends(lk, q)[:, 0] - spring_ends(lk, q)[:, 1]).T)
        ten = {model.tendon(t).name: data.ten_length[t] for t in range(model.ntendon)}
        errs = [abs(ten["actuator" if lk.act_kind[0] == PRISMATIC and s == lk.act_index[0]
                        else f"spring.{sn}"] - lengths[s]) for s, sn in enumerate(cl.names.springs)]
        eq = data.efc_type == mujoco.mjtConstraint.mjCNSTR_EQUALITY
        gap = max([0.0, *np.abs(data.efc_pos[eq]), *np.abs(closure_gaps(lk, q)).ravel()])
        out.append((V, float(data.energy[0]), max(errs, default=0.0), gap))
    assert len(out) == samples
    return np.array(out)


@pytest.mark.parametrize("path", ["configs/paper-linkage.yaml", "configs/three-phalanx.yaml"])
def test_exported_models_load(path, tmp_path):
    cfg = load_linkage_config(path)
    for name, cl in cfg.mechanisms.items():
        xml = tmp_path / f"{name}.xml"
        xml.write_text(export_mjcf(cl))
        model = mujoco.MjModel.from_xml_path(str(xml))
        assert model.nq == cl.linkage.tj_parent.shape[0]
        assert model.neq == cl.linkage.cut_a.shape[0]
        data = mujoco.MjData(model)
        assert np.allclose(data.qpos[tree_joint_qposadr(model, cl)], cl.q_closed, rtol=0, atol=0)


@pytest.mark.parametrize("path,name", CASES, ids=[f"{p.split('/')[-1]}-{n}" for p, n in CASES])
def test_energy_agrees_with_mujoco(path, name):
    s = energy_samples(path, name)
    V, E, len_err, gap = s.T
    assert np.all(V > 0)
    rel = np.abs(E - V) / np.abs(V)
    assert rel.max() < ENERGY_RTOL, f"max relative energy difference {rel.max():.3e}"
    assert len_err.max() < 1e-15, f"tendon length vs spring length: {len_err.max():.3e} m"
    assert gap.max() < 1e-12, f"loops not closed: {gap.max():.3e} m"


def test_established_contacts_exported_as_springs():
    _, cl = _compiled("configs/three-phalanx.yaml", "stick")
    C = cl.linkage.ct_body.shape[0]
    model, _ = _model(export_mjcf(cl, 1.0, contact_state=[1, 0, 1], contact_pt=np.zeros((C, 2))))
    names = {model.tendon(t).name for t in range(model.ntendon)}
    assert {"contact.c_1", "contact.c_3"} <= names and "contact.c_2" not in names


def test_frictionless_contact_refused():
    _, cl = _compiled("configs/three-phalanx.yaml", "frictionless")
    C = cl.linkage.ct_body.shape[0]
    with pytest.raises(MjcfExportError, match="frictionless"):
        export_mjcf(cl, contact_state=[1] + [0] * (C - 1), contact_pt=np.zeros((C, 2)))


@pytest.mark.parametrize("path", ["configs/paper-linkage.yaml", "configs/three-phalanx.yaml"])
def test_validate_mujoco_equilibria_are_the_ksm(path, tmp_path):
    """finger validate: MuJoCo's statics of the exported model reach the KSM's equilibria and K_M."""
    import pandas as pd
    from click.testing import CliRunner

    from cli.main import main

    result = CliRunner().invoke(main, ["validate", path, "--engine", "mujoco", "-o", str(tmp_path)],
                                catch_exceptions=False)
    assert result.exit_code == 0, result.output
    for name in load_linkage_config(path).mechanisms:
        df = pd.read_parquet(tmp_path / f"validate_{name}.parquet")
        assert len(df) == 11 or name == "frictionless"  # frictionless contacts: points left out
        assert len(df) >= 4
        assert df.same_assembly_mode.all()
        assert df.max_abs_dq_rad.max() < 1e-11
        assert df.loop_gap_m.max() < 1e-13
        assert df.max_rel_dK.max() < 1e-7  # K_M from a central difference of MuJoCo's forces


def test_torque_actuator_is_a_motor_on_the_joint_angle(tmp_path):
    """A torque actuator: mj_energyPos - u a = V (its -u a is not MuJoCo's), and the KSM's
    equilibria are MuJoCo's with the motor's ctrl = the torque."""
    import yaml

    from core.mjcf_validate import validate

    data = yaml.safe_load(open("configs/three-phalanx.yaml"))
    data["linkage"]["actuator"] = {"kind": "torque", "joint": "motor"}
    data["linkage"]["joints"]["motor"].update(stiffness="0.2 N*m/rad", rest="10 deg")
    data["sweep"] = {"start": "0 N*m", "stop": "0.3 N*m", "points": 7}
    data.pop("qsm")
    path = tmp_path / "torque.yaml"
    path.write_text(yaml.safe_dump(data))
    cfg = load_linkage_config(path)
    cl = cfg.mechanisms["stick"]
    lk, C = cl.linkage, cl.linkage.ct_body.shape[0]
    u = 0.013
    model, d = _model(export_mjcf(cl, u))
    assert model.nu == 1 and model.key("export").ctrl[0] == u
    rng = np.random.default_rng(1)
    checked = 0
    for _ in range(200):
        if checked == 20:
            break
        wk = start_work(lk, cl.q_closed, np.zeros(C, np.int64))
        if not configure(lk, wk, cl.psi_rest + rng.normal(0, 0.03, lk.psi_idx.size), cl.mode_sign):
            continue
        checked += 1
        d.qpos[tree_joint_qposadr(model, cl)] = wk.q
        mujoco.mj_forward(model, d)
        a = d.ten_length[model.tendon("actuator").id] + model.numeric("finger_actuator_w0").data[0]
        V = statics_at(lk, wk.q, np.zeros(C, np.int64), np.zeros((C, 2)), u, cl.mode_sign)[0]
        assert abs(d.energy[0] - u * a - V) <= 1e-12 * abs(V)
    assert checked == 20
    cols = validate(mujoco, cfg, "stick", points=7)
    assert max(cols["max_abs_dq_rad"]) < 1e-11 and all(cols["same_assembly_mode"])
    assert max(cols["contact_state"]) > 0  # the sweep reaches contacts
