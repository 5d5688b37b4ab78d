"""The QSM variants, the stepper and the batch KSM on the generic linkage model.

On configs/paper-linkage.yaml every variant must give the closed-form finger's
rows (``core.model.api_variants``, an independent implementation); on
configs/three-phalanx.yaml its errors against the exact KSM must shrink with the
step at the variant's order, events must lie on the object, the corrector and
Heun steps must be what they claim; the stepper and the batch must reproduce the
single-run entry points row for row.
"""
from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner

from cli.main import main
from core.linkage_config import load_linkage_config
from core.model import api, jit, ksm
from core.model.api_variants import qsm_variant_rows as closed_form_rows
from core.model.design import paper_design
from core.model.linkage import api as lapi
from core.model.linkage import batch, points
from core.model.linkage import ksm as lksm
from core.model.linkage.stepper import LinkageQSMStepper
from core.model.stepper import QSMStepper
from core.model.variant_names import VARIANTS
from core.variant_study import fit_order

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "configs"
MASK = np.array([0, 1, 3])  # the closed form's contact state 0/1/2 as the generic bitmask
FLOOR = 1e-11  # [rad] the generic KSM reference's own accuracy (polished to round-off)


@pytest.fixture(scope="module")
def paper():
    return load_linkage_config(CONFIGS / "paper-linkage.yaml")


@pytest.fixture(scope="module")
def three():
    return load_linkage_config(CONFIGS / "three-phalanx.yaml")


def degree_grid(cfg, step_deg: float) -> np.ndarray:
    sw = cfg.sweep
    n = int(round(abs(sw.stop - sw.start) / math.radians(step_deg)))
    return np.linspace(sw.start, sw.stop, n + 1)


def grid_rows(rows):
    return rows[rows[:, lksm.R_EVENT] == 0.0]


# --- the paper's finger: the same rows as the closed form -----------------------
@pytest.fixture(scope="module")
def paper_runs(paper):
    """(generic rows, closed-form rows) of every variant and mechanism at 0.2 mm."""
    out = {}
    for m in "abcd":
        cl = paper.mechanisms[m]
        grid = api.qsm_grid(paper.sweep.start, paper.sweep.stop, 0.2e-3)
        start = grid_rows(lapi.ksm_rows(cl.linkage, cl.q_closed, cl.mode_sign, grid[:1]))[-1]
        p = paper_design(m).as_vector()
        for v in VARIANTS:
            out[m, v] = (lapi.qsm_variant_rows(cl.linkage, start, cl.mode_sign, grid, v),
                         closed_form_rows(p, grid, v))
    return out


@pytest.mark.parametrize("variant", VARIANTS)
def test_every_variant_equals_the_closed_form(paper_runs, variant):
    """Every row of every mechanism: the same command (grid points exactly, located events
    to 1e-12 m: both bracket them to 1e-13 m), the same contact state and event flag, and
    psi = (th_p, th_1) to 1e-10 rad; the corrector's iterations agree on the grid rows (at
    an event row they count the regula falsi's, on another event function)."""
    for m in "abcd":
        rows, ref = paper_runs[m, variant]
        assert rows.shape[0] == ref.shape[0]
        np.testing.assert_array_equal(rows[:, lksm.R_EVENT], ref[:, ksm.C_EVENT])
        np.testing.assert_array_equal(rows[:, lksm.R_STATE], MASK[ref[:, ksm.C_STATE].astype(int)])
        np.testing.assert_allclose(rows[:, lksm.R_U], ref[:, ksm.C_RHO0], rtol=0, atol=1e-12)
        np.testing.assert_allclose(rows[:, lksm.R_Q:lksm.R_Q + 2], ref[:, [ksm.C_THP, ksm.C_TH1]],
                                   rtol=0, atol=1e-10)
        grid = rows[:, lksm.R_EVENT] == 0
        np.testing.assert_array_equal(rows[grid, lksm.R_ITER], ref[grid, ksm.C_ITER])
        assert np.array_equal(rows[~grid, lksm.R_ITER] > 0, ref[~grid, ksm.C_ITER] > 0)
    events = paper_runs["a", variant][0][:, lksm.R_EVENT].sum()
    assert events == (2 if variant.startswith("event") else 0)


# --- the three-phalanx finger: against its own exact KSM --------------------------
STEPS_DEG = (2.0, 1.0, 0.5)


@pytest.fixture(scope="module")
def three_errors(three):
    """mechanism -> variant -> [max |q(QSM) - q(KSM)| over the grid rows, per step] and the
    KSM's event rows, for the variants with located events."""
    out = {}
    for name, cl in three.mechanisms.items():
        out[name] = {}
        m = cl.linkage.tj_parent.shape[0]
        for step in STEPS_DEG:
            grid = degree_grid(three, step)
            exact = lapi.ksm_rows(cl.linkage, cl.q_closed, cl.mode_sign, grid)
            ref = grid_rows(exact)
            for v in ("paper", "event", "event+heun", "event+corrector", "event+heun+corrector"):
                rows = lapi.qsm_variant_rows(cl.linkage, ref[0], cl.mode_sign, grid, v)
                err = np.abs(grid_rows(rows)[:, lksm.R_Q:lksm.R_Q + m] - ref[:, lksm.R_Q:lksm.R_Q + m]).max()
                out[name].setdefault(v, []).append((err, rows, exact))
    return out


@pytest.mark.parametrize("mechanism", ["stick", "frictionless"])
def test_errors_shrink_with_the_step_at_the_variants_order(three_errors, mechanism):
    """Events located: Euler is first order, Heun second; the corrector squares the local
    error of its predictor (Euler's h^2, Heun's h^3) without accumulation: orders 4 and 6.
    The paper's QSM (contacts tested at the end of the step) is far less accurate."""
    runs = three_errors[mechanism]
    order = {v: fit_order(STEPS_DEG, [e for e, _, _ in r], FLOOR) for v, r in runs.items()}
    assert 0.85 < order["event"] < 1.2
    assert 1.85 < order["event+heun"] < 2.2
    assert order["event+corrector"] > 3.5
    assert order["event+heun+corrector"] > 5.5
    finest = {v: r[-1][0] for v, r in runs.items()}
    assert finest["event+heun+corrector"] < 1e-9 < finest["event+corrector"] < 1e-6
    assert finest["paper"] > 1e3 * finest["event+corrector"]


@pytest.mark.parametrize("mechanism", ["stick", "frictionless"])
def test_located_events_follow_the_ksm_and_lie_on_the_object(three, three_errors, mechanism):
    """An event variant switches the same contacts in the same order as the exact KSM (the
    frictionless finger also ejects c_2 by a tensile normal force), at commands that
    converge to the KSM's; a contact established at an event row has the object point on
    its phalanx's contact line (depth 0), and its normal force starts at 0."""
    cl = three.mechanisms[mechanism]
    C = cl.linkage.ct_body.shape[0]
    for v, runs in three_errors[mechanism].items():
        if v == "paper":
            continue
        gaps = []
        for _, rows, exact in runs:
            ev, ev_ref = rows[rows[:, lksm.R_EVENT] == 1], exact[exact[:, lksm.R_EVENT] == 1]
            np.testing.assert_array_equal(ev[:, lksm.R_STATE], ev_ref[:, lksm.R_STATE])
            gaps.append(np.abs(ev[:, lksm.R_U] - ev_ref[:, lksm.R_U]).max())
            derived = points.evaluate(cl.linkage, ev, cl.mode_sign)
            start = dict(zip(points.layout(cl.linkage), np.cumsum([0, *points.layout(cl.linkage).values()])))
            before = np.concatenate([[0], rows[:, lksm.R_STATE]])[np.flatnonzero(rows[:, lksm.R_EVENT] == 1)]
            made = ev[:, lksm.R_STATE].astype(int) & ~before.astype(int)
            for k in range(ev.shape[0]):
                for c in range(C):
                    if made[k] >> c & 1:
                        depth = derived[k, start["contact"] + 5 * c + 4]
                        assert abs(depth) < 1e-12  # [m]
        assert gaps[-1] < gaps[0] or gaps[-1] < 1e-9
    if mechanism == "frictionless":
        assert len(runs[0][2][runs[0][2][:, lksm.R_EVENT] == 1]) == 4  # c_1, c_2, c_3 made, c_2 released


def _one_step(three, variant):
    """(start row, the variant's row after one 1-degree step, the linkage), from 50 deg:
    phalanx 1 holds the object (c_1), the others still close."""
    cl = three.mechanisms["stick"]
    grid = np.radians([50.0, 51.0])
    start = lapi.ksm_rows(cl.linkage, cl.q_closed, cl.mode_sign, grid[:1])[-1]
    return start, lapi.qsm_variant_rows(cl.linkage, start, cl.mode_sign, grid, variant)[-1], cl


def _statics(cl, row, psi, u):
    """(S, K_M, T) at psi with the row's lambda as the closure guess and its contacts."""
    m, C = cl.linkage.tj_parent.shape[0], cl.linkage.ct_body.shape[0]
    q = row[lksm.R_Q:lksm.R_Q + m].copy()
    q[cl.linkage.psi_idx] = psi
    states = [(int(row[lksm.R_STATE]) >> c) & 1 for c in range(C)]
    _, S, K, T = lapi.statics_at(cl.linkage, q, states, row[lksm.R_Q + m:].reshape(C, 2), u, cl.mode_sign)
    return S, K, T


def test_corrector_is_one_newton_iteration_from_the_euler_prediction(three):
    start, row, cl = _one_step(three, "corrector")
    psi_idx = lksm.R_Q + cl.linkage.psi_idx
    u, h = math.radians(50.0), math.radians(1.0)
    assert start[lksm.R_STATE] == 1
    _, _, T0 = _statics(cl, start, start[psi_idx], u)
    predicted = start[psi_idx] + h * T0
    S, K, _ = _statics(cl, start, predicted, u + h)
    np.testing.assert_allclose(row[psi_idx], predicted - np.linalg.solve(K, S), rtol=0, atol=1e-13)
    assert row[lksm.R_ITER] == 1
    S_after, _, _ = _statics(cl, start, row[psi_idx], u + h)
    assert np.abs(S_after).max() < 1e-3 * np.abs(S).max()  # Newton: quadratic decrease


def test_heun_is_the_trapezoidal_predictor(three):
    start, row, cl = _one_step(three, "heun")
    psi_idx = lksm.R_Q + cl.linkage.psi_idx
    u, h = math.radians(50.0), math.radians(1.0)
    _, _, T0 = _statics(cl, start, start[psi_idx], u)
    _, _, T1 = _statics(cl, start, start[psi_idx] + h * T0, u + h)
    np.testing.assert_allclose(row[psi_idx], start[psi_idx] + 0.5 * h * (T0 + T1), rtol=0, atol=1e-14)


def test_unknown_variant_is_refused(three):
    cl = three.mechanisms["stick"]
    with pytest.raises(ValueError, match="unknown QSM variant 'rk4'"):
        lapi.qsm_variant_rows(cl.linkage, np.zeros(lksm.row_width(cl.linkage)), cl.mode_sign, [0.0, 0.1], "rk4")


# --- the stepper -----------------------------------------------------------------
def test_stepper_reproduces_the_qsm_row_for_row(three):
    """Driven along the grid, the stepper gives ``qsm_rows`` bit for bit (step_to) or to
    round-off (step, whose commands are sums of increments), contact switches included."""
    cl = three.mechanisms["frictionless"]
    grid = degree_grid(three, 1.0)
    start = lapi.ksm_rows(cl.linkage, cl.q_closed, cl.mode_sign, grid[:1])[-1]
    ref = lapi.qsm_rows(cl.linkage, start, cl.mode_sign, grid)
    exact_to = LinkageQSMStepper(cl.linkage, cl.mode_sign, start)
    by_increment = LinkageQSMStepper.at_equilibrium(cl.linkage, cl.q_closed, cl.mode_sign, grid[0])
    np.testing.assert_array_equal(exact_to.row(), ref[0])
    for k in range(1, grid.size):
        exact_to.step_to(grid[k])
        psi = by_increment.step(grid[k] - grid[k - 1])
        np.testing.assert_array_equal(exact_to.row(), ref[k])
        np.testing.assert_allclose(by_increment.row(), ref[k], rtol=0, atol=1e-12)
        np.testing.assert_array_equal(psi, by_increment.psi)
    assert exact_to.contact_state == int(ref[-1, lksm.R_STATE]) and exact_to.contact_state != 0
    np.testing.assert_array_equal(exact_to.q, ref[-1, lksm.R_Q:lksm.R_Q + cl.linkage.tj_parent.shape[0]])


def test_stepper_equals_the_closed_form_stepper(paper):
    cl = paper.mechanisms["c"]
    generic = LinkageQSMStepper.at_equilibrium(cl.linkage, cl.q_closed, cl.mode_sign, 0.015)
    closed = QSMStepper(paper_design("c"), 0.015)
    for _ in range(1000):  # 20 mm in 20 um steps: both contacts made
        psi = generic.step(20e-6)
        th_p, th_1 = closed.step(20e-6)
        np.testing.assert_allclose(psi[:2], [th_p, th_1], rtol=0, atol=1e-10)
    assert generic.contact_state == MASK[closed.state] == 3


def test_stepper_keeps_its_state_when_the_step_leaves_the_workspace(paper):
    cl = paper.mechanisms["a"]
    s = LinkageQSMStepper.at_equilibrium(cl.linkage, cl.q_closed, cl.mode_sign, 0.022)
    before = s.row()
    with pytest.raises(lapi.LinkageWorkspaceExit):
        s.step(0.5)  # one explicit Euler step of 0.5 m: the four-bar cannot close
    np.testing.assert_array_equal(s.row(), before)
    s.step(1e-6)  # and it goes on from where it was
    assert s.command == pytest.approx(0.022 + 1e-6, abs=1e-15)


# --- the batch KSM -----------------------------------------------------------------
def check_batch_sweeps(three=None):
    """Designs of one topology (actuator and contact stiffness patched) solved in one
    parallel call: each design's rows are ``ksm_rows``' bit for bit, one design alone too."""
    three = three or load_linkage_config(CONFIGS / "three-phalanx.yaml")
    cl = three.mechanisms["stick"]
    lk = cl.linkage
    designs = [lk._replace(act_k=np.array([k]), scale=np.array([lk.scale[0], k]), ct_k=lk.ct_k * f)
               for k, f in ((0.15, 1.0), (0.2, 0.3), (0.3, 3.0))]
    grid = three.sweep.grid()
    out = batch.ksm_sweeps(designs, [cl.q_closed] * 3, cl.mode_sign, grid)
    assert len(out) == 3 and np.all(out.status == lksm.OK)
    for i, d in enumerate(designs):
        np.testing.assert_array_equal(out.sweep(i), lapi.ksm_rows(d, cl.q_closed, cl.mode_sign, grid))
    assert not np.array_equal(out.sweep(0)[-1], out.sweep(1)[-1])
    one = batch.ksm_sweeps(designs[1:2], [cl.q_closed], cl.mode_sign, grid)
    np.testing.assert_array_equal(one.sweep(0), out.sweep(1))


def test_batch_sweeps_equal_the_single_sweeps_uncompiled():
    """``check_batch_sweeps`` in a process running the kernels uncompiled (the compiled
    parallel kernel takes about two minutes to compile cold: ``-m slow`` below)."""
    code = "from tests.test_linkage_variants import check_batch_sweeps; check_batch_sweeps()"
    env = {**os.environ, jit.ENV: jit.PYTHON}
    proc = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr


@pytest.mark.slow
def test_batch_sweeps_equal_the_single_sweeps_compiled(three):
    check_batch_sweeps(three)


def test_batch_refuses_linkages_of_different_topologies(paper, three):
    with pytest.raises(ValueError, match="different topologies"):
        batch.stack([paper.mechanisms["a"].linkage, three.mechanisms["stick"].linkage])


# --- the commands ----------------------------------------------------------------------
def test_error_study_of_the_variants_on_a_linkage(tmp_path):
    """``finger error-study --variants`` on the three-phalanx finger: variants_<m>.parquet
    reopens with units, one row per (step, variant), the fitted orders of the table; the
    runs of each variant are written beside the paper's."""
    out = tmp_path / "es"
    result = CliRunner().invoke(main, ["error-study", str(CONFIGS / "three-phalanx.yaml"), "-m", "stick",
                                       "--steps", "2deg,1deg", "--variants", "paper,heun+event", "-o", str(out)])
    assert result.exit_code == 0, result.output
    line = next(ln.split() for ln in result.output.splitlines() if ln.strip().startswith("event+heun"))
    assert 1.8 < float(line[1]) < 2.2  # the fitted order, printed beside the variant
    df = pd.read_parquet(out / "variants_stick.parquet")
    assert list(df["variant"]) == ["paper", "event+heun"] * 2
    np.testing.assert_allclose(df["step"], np.radians([2, 2, 1, 1]), rtol=1e-12)
    units = {f.name: f.metadata[b"unit"].decode() for f in pq.read_schema(out / "variants_stick.parquet")}
    assert units["step"] == "rad" and units["max_abs_err_phalanx_phalanx_3"] == "rad" and units["events"] == "1"
    heun = df[df["variant"] == "event+heun"]
    assert list(heun["events"]) == [3, 3] and 1.8 < heun["fitted_order"].iloc[0] < 2.2
    run = pd.read_parquet(out / "qsm_stick_1deg_event+heun.parquet")
    assert run["is_event"].sum() == 3
    on_grid = run[~run["is_event"]]
    assert np.abs(on_grid["err_phalanx_phalanx_3"]).max() == heun["max_abs_err_phalanx_phalanx_3"].iloc[1]
    manifest = json.loads((out / "manifest.json").read_text())
    entry = next(e for e in manifest["files"] if e["file"] == "variants_stick.parquet")
    assert {t["variant"] for t in entry["timings"]} == {"paper", "event+heun"}


def test_sweep_runs_a_variant_on_a_linkage(tmp_path):
    result = CliRunner().invoke(main, ["-q", "sweep", str(CONFIGS / "three-phalanx.yaml"), "-m", "frictionless",
                                       "--model", "qsm", "--step", "1deg", "--variant", "corrector+event",
                                       "-o", str(tmp_path)])
    assert result.exit_code == 0, result.output
    df = pd.read_parquet(tmp_path / "qsm_frictionless_1deg_event+corrector.parquet")
    assert df["is_event"].sum() == 4 and len(df) == 111 + 4
    assert np.abs(df["err_phalanx_phalanx_2"]).max() < 1e-5
    assert df["newton_iterations"].sum() >= 110
    manifest = json.loads((tmp_path / "manifest.json").read_text())
    assert {e["variant"] for e in manifest["files"]} == {"event+corrector"}
