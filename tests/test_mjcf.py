"""The MJCF export (core/mjcf.py) against MuJoCo, an independent engine.

At random closed configurations near each mechanism's KSM sweep, MuJoCo's
potential energy (mj_energyPos) of the exported model, posed by the identity
mapping qpos = q (a frictionless contact's slider at the foot of its object
point, from MuJoCo's sites), must be the tool's V (statics_at) with the same
contact states and material points, to 1e-12 relative; the spring tendons'
lengths must be the tool's, and the exported loops closed. ``finger validate``:
MuJoCo's own sweep (its equilibria, its contact events) against the KSM's.
"""
from __future__ import annotations

import numpy as np
import pytest

mujoco = pytest.importorskip("mujoco", reason="mujoco not installed: pip install finger[mujoco]")

from core.linkage_config import load_linkage_config  # noqa: E402
from core.paper_linkage import load_any_linkage  # noqa: E402
from core.mjcf import export_mjcf, slider_qposadr, tree_joint_qposadr  # noqa: E402
from core.model.linkage import ksm  # noqa: E402
from core.model.linkage.api import ksm_rows, start_work, statics_at  # noqa: E402
from core.model.linkage.arrays import FRICTIONLESS, PRISMATIC  # noqa: E402
from core.model.linkage.kinematics import configure  # noqa: E402
from core.model.linkage.layout import closure_gaps, spring_ends  # noqa: E402

SAMPLES = 100
PSI_SPREAD = 0.03  # [rad] standard deviation of psi around a sweep row
ENERGY_RTOL = 1e-12
CASES = [("configs/paper.yaml", m) for m in "abcd"] + [
    ("configs/three-phalanx.yaml", "stick"), ("configs/three-phalanx.yaml", "frictionless")]

_CONFIGS: dict = {}


def _compiled(path, name):
    if path not in _CONFIGS:
        _CONFIGS[path] = load_any_linkage(path)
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
        mask = int(row[ksm.R_STATE])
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
        pose(model, data, cl, q)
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


def pose(model, data, cl, q):
    """qpos = q, and each frictionless contact's slider at the foot of its object point on
    the contact line (MuJoCo's sites): where its energy is least, the tool's frictionless one."""
    data.qpos[tree_joint_qposadr(model, cl)] = q
    mujoco.mj_kinematics(model, data)
    for c, adr in slider_qposadr(model, cl).items():
        n = cl.names.contacts[c]
        o, end, xc = (data.site_xpos[model.site(s).id][:2]
                      for s in (f"line.{n}.o", f"line.{n}.end", f"object.{n}"))
        data.qpos[adr] = (end - o) @ (xc - o) / np.hypot(*(end - o))
    mujoco.mj_forward(model, data)


@pytest.mark.parametrize("path", ["configs/paper-linkage.yaml", "configs/three-phalanx.yaml"])
def test_exported_models_load(path, tmp_path):
    cfg = load_linkage_config(path)
    for name, cl in cfg.mechanisms.items():
        xml = tmp_path / f"{name}.xml"
        xml.write_text(export_mjcf(cl))
        model = mujoco.MjModel.from_xml_path(str(xml))
        lk = cl.linkage
        assert model.nq == lk.tj_parent.shape[0] + int(np.sum(lk.ct_model == FRICTIONLESS))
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


def test_contact_springs_switched_by_stiffness():
    """Every contact is a tendon; an established one has stiffness k_c, the others 0."""
    _, cl = _compiled("configs/three-phalanx.yaml", "stick")
    C = cl.linkage.ct_body.shape[0]
    model, _ = _model(export_mjcf(cl, 1.0, contact_state=[1, 0, 1], contact_pt=np.zeros((C, 2))))
    k = {n: model.tendon_stiffness[model.tendon(f"contact.{n}").id] for n in cl.names.contacts}
    assert k == {"c_1": cl.linkage.ct_k[0], "c_2": 0.0, "c_3": cl.linkage.ct_k[2]}


def test_frictionless_slider_is_the_line_depth():
    """A frictionless contact's slider: the zero-length spring from it to the object point has
    energy 1/2 k_c (delta^2 + ds^2) for the slider ds off the foot (delta the tool's depth
    behind the line), so it is least at the foot, where the force is normal to the line."""
    cfg, cl = _compiled("configs/three-phalanx.yaml", "frictionless")
    lk = cl.linkage
    m, C = lk.tj_parent.shape[0], lk.ct_body.shape[0]
    row = ksm_rows(lk, cl.q_closed, cl.mode_sign, np.array([cfg.sweep.stop]))[-1]
    q, mask = row[ksm.R_Q:ksm.R_Q + m], int(row[ksm.R_STATE])
    state = [(mask >> c) & 1 for c in range(C)]
    assert sum(state) == 2  # c_1 and c_3 established, c_2 released at the end of the sweep
    model, d = _model(export_mjcf(cl, row[ksm.R_U], contact_state=state,
                                   contact_pt=row[ksm.R_Q + m:].reshape(C, 2)))
    pose(model, d, cl, q)
    from core.model.linkage import points
    depth = points.evaluate(lk, row[None], cl.mode_sign)[0]  # per contact (x, y, f_t, f_n, depth)
    blocks = list(points.layout(lk))
    at = sum(list(points.layout(lk).values())[:blocks.index("contact")])
    for c in np.flatnonzero(state):
        n, k_c = cl.names.contacts[c], lk.ct_k[c]
        t = model.tendon(f"contact.{n}").id
        delta = depth[at + 5 * c + 4]
        assert abs(d.ten_length[t] - abs(delta)) < 1e-15  # [m], lengths' rounding (~1e-17 m)
        adr = slider_qposadr(model, cl)[c]
        assert abs(d.qfrc_passive[adr]) < k_c * 1e-15  # no force along the line (to rounding)
        ds = 1e-4
        d.qpos[adr] += ds
        mujoco.mj_forward(model, d)
        assert d.ten_length[t] ** 2 == pytest.approx(delta ** 2 + ds ** 2, rel=1e-9)
        pose(model, d, cl, q)


@pytest.mark.parametrize("path", ["configs/paper.yaml", "configs/three-phalanx.yaml"])
def test_export_mjcf_cli_writes_a_model_mujoco_loads(path, tmp_path):
    """finger export mjcf on every mechanism of the config: the file written loads in MuJoCo,
    with one hinge per tree joint (plus a slider per frictionless contact), one equality per loop
    and the command given in its <custom>."""
    from click.testing import CliRunner

    from cli.main import main

    cfg = load_any_linkage(path)
    command = "25mm" if cfg.command == "rho0" else "60deg"
    for name, cl in cfg.mechanisms.items():
        xml = tmp_path / f"{name}.xml"
        result = CliRunner().invoke(main, ["export", "mjcf", path, "-m", name, "--command", command,
                                           "-o", str(xml), "--load"], catch_exceptions=False)
        assert result.exit_code == 0, result.output
        model = mujoco.MjModel.from_xml_path(str(xml))
        lk = cl.linkage
        assert model.nq == lk.tj_parent.shape[0] + int(np.sum(lk.ct_model == FRICTIONLESS))
        assert model.neq == lk.cut_a.shape[0]
        u = model.numeric("finger_command").data[0]
        assert u == pytest.approx(0.025 if cfg.command == "rho0" else np.radians(60), rel=1e-15)


def test_paper_config_is_the_paper_linkage():
    """configs/paper.yaml laid out as a linkage (core/paper_linkage.py) is the finger of
    configs/paper-linkage.yaml: the same rest closure and KSM rows (the same events) on the grid."""
    from core.model.linkage import ksm as lksm

    paper, linkage = load_any_linkage("configs/paper.yaml"), load_linkage_config("configs/paper-linkage.yaml")
    assert paper.command == linkage.command == "rho0"
    assert list(paper.mechanisms) == list(linkage.mechanisms) == list("abcd")
    grid = linkage.sweep.grid()
    np.testing.assert_array_equal(paper.sweep.grid(), grid)
    for name in "abcd":
        a, b = paper.mechanisms[name], linkage.mechanisms[name]
        np.testing.assert_allclose(a.q_closed, b.q_closed, rtol=0, atol=1e-14)
        ra = ksm_rows(a.linkage, a.q_closed, a.mode_sign, grid)
        rb = ksm_rows(b.linkage, b.q_closed, b.mode_sign, grid)
        assert ra.shape == rb.shape
        np.testing.assert_array_equal(ra[:, lksm.R_STATE], rb[:, lksm.R_STATE])
        keep = [k for k in range(ra.shape[1]) if k not in (lksm.R_ITER, lksm.R_RES)]
        np.testing.assert_allclose(ra[:, keep], rb[:, keep], rtol=0, atol=1e-10)


VALIDATE_CONFIGS = ["configs/paper.yaml", "configs/three-phalanx.yaml"]


@pytest.fixture(scope="module", params=VALIDATE_CONFIGS)
def validated(request, tmp_path_factory):
    """(config path, output folder) of one ``finger validate --engine mujoco`` run (11 points)."""
    from click.testing import CliRunner

    from cli.main import main

    out = tmp_path_factory.mktemp("validate")
    result = CliRunner().invoke(main, ["validate", request.param, "--engine", "mujoco", "-o", str(out)],
                                catch_exceptions=False)
    assert result.exit_code == 0, result.output
    return request.param, out


def _validation(path, out):
    """Per mechanism of the config: (the comparison table, its events) reread from the files."""
    import json

    import pandas as pd
    import pyarrow.parquet as pq

    tables = {}
    for name in load_any_linkage(path).mechanisms:
        file = out / f"validate_{name}.parquet"
        events = json.loads(pq.read_schema(file).metadata[b"finger.events"])
        tables[name] = (pd.read_parquet(file), events)
    return tables


def test_validate_mujoco_equilibria_are_the_ksm(validated):
    """finger validate: MuJoCo's own sweep reaches the KSM's equilibria (angles, contact forces,
    energy), closes the loops and has the same K_M at every grid point, in the same contact states."""
    for name, (df, _) in _validation(*validated).items():
        assert len(df) == 11
        assert (df.contact_state == df.mujoco_contact_state).all(), name
        assert df.contact_state.max() > 0  # the sweep reaches contacts
        assert df.same_assembly_mode.all()
        assert df.max_abs_dq_rad.max() < 1e-10  # [rad]; measured ~1e-14
        assert df.max_abs_df_N.max() < 1e-8  # [N]
        assert np.nanmax(df.rel_dV) < 1e-12
        assert df.loop_gap_m.max() < 1e-13
        assert df.max_rel_dK.max() < 1e-7  # K_M from a central difference of MuJoCo's forces


def test_validate_mujoco_finds_the_ksm_events(validated):
    """MuJoCo's own contact rule (depth behind the line from its sites, normal force from its
    tendons) finds every KSM event, at the same command far within the grid's resolution;
    on the frictionless finger that includes c_2's release near 100.10 deg."""
    path, out = validated
    cfg = load_any_linkage(path)
    spacing = (cfg.sweep.stop - cfg.sweep.start) / 10
    for name, (_, events) in _validation(path, out).items():
        assert len(events) >= 2, name
        for e in events:
            assert e["ksm"] is not None and e["mujoco"] is not None, (name, e)
            assert abs(e["mujoco"] - e["ksm"]) < 1e-9 * spacing, (name, e)
        if name == "frictionless":
            released = [e for e in events if e["change"] == "released"]
            assert [e["contact"] for e in released] == ["c_2"]
            assert np.degrees(released[0]["mujoco"]) == pytest.approx(100.10, abs=0.01)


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
    cols, events = validate(mujoco, cfg, "stick", points=7)
    assert max(cols["max_abs_dq_rad"]) < 1e-10 and all(cols["same_assembly_mode"])
    assert cols["contact_state"] == cols["mujoco_contact_state"]
    assert all(abs(e["mujoco"] - e["ksm"]) < 1e-9 for e in events)
    assert max(cols["contact_state"]) > 0  # the sweep reaches contacts


@pytest.mark.parametrize("path,name,u,tol", [("configs/paper.yaml", "a", 0.030, 1e-5),
                                             ("configs/three-phalanx.yaml", "frictionless", 1.7, 1e-3)])
def test_dynamic_relaxation_settles_at_the_ksm(path, name, u, tol):
    """mj_step with the exported masses, armatures and damping (core.mjcf.relaxation_dynamics)
    from the KSM's equilibrium offset by 0.01 rad per hinge settles near it within 0.2 s
    (2000 steps), stable with rigid contacts: the gap left is the loop constraints' softness."""
    cfg, cl = _compiled(path, name)
    lk = cl.linkage
    m, C = lk.tj_parent.shape[0], lk.ct_body.shape[0]
    row = ksm_rows(lk, cl.q_closed, cl.mode_sign, np.array([u]))[-1]
    q, mask = row[ksm.R_Q:ksm.R_Q + m], int(row[ksm.R_STATE])
    assert mask != 0  # in contact
    model, d = _model(export_mjcf(cl, u, q=q, contact_state=[(mask >> c) & 1 for c in range(C)],
                                  contact_pt=row[ksm.R_Q + m:].reshape(C, 2)))
    adr = tree_joint_qposadr(model, cl)
    d.qpos[adr] = q + 0.01
    while d.time < 0.2:
        mujoco.mj_step(model, d)
    eq = d.efc_type == mujoco.mjtConstraint.mjCNSTR_EQUALITY
    assert np.all(np.isfinite(d.qpos))
    assert np.max(np.abs(d.qpos[adr] - q)) < tol
    assert np.max(np.abs(d.efc_pos[eq])) < 1e-6  # [m]
    assert np.max(np.abs(d.qvel)) < 100 * tol  # [rad/s, m/s]: settling
