"""The fast entry points (batch, stepper) and the allocation-free kernels give the
reference results: each batch point equals its single-point API call, the stepper
equals ``qsm.sweep`` step by step, and the scratch-buffer kernels return fresh
arrays where their signatures promise them."""
import numpy as np
import pytest

from core.model import api, batch, ksm, points, stiffness
from core.model.design import I_K1, I_KRHO, paper_design
from core.model.errors import EquilibriumNotFound, WorkspaceExit
from core.model.qg2011 import four_bar_workspace
from core.model.stepper import QSMStepper
from tests.conftest import MECHANISMS

GRID = np.linspace(0.015, 0.035, 201)  # Sect. 3.3.2
TOL = 1e-12  # issue 5: the fast path equals the reference path to 1e-12


@pytest.fixture(scope="module")
def reference():
    """The exact KSM sweep of each paper mechanism (api.ksm_sweep, the reference path)."""
    return {m: api.ksm_sweep(paper_design(m), GRID) for m in MECHANISMS}


def test_ksm_sweeps_equal_api_sweep_per_design(reference):
    P = np.array([reference[m].design for m in MECHANISMS])
    for exact in (True, False):
        out = batch.ksm_sweeps(P, GRID, exact=exact)
        assert list(out.status) == [ksm.OK] * len(MECHANISMS)
        for i, m in enumerate(MECHANISMS):
            ref = reference[m].rows if exact else api.ksm_sweep(P[i], GRID, exact=False).rows
            assert out.counts[i] == ref.shape[0], m
            np.testing.assert_allclose(out.rows[i, :out.counts[i]], ref, rtol=TOL, atol=TOL)
    one = out.sweep(2)  # derived columns as api.Sweep computes them
    np.testing.assert_allclose(one["K_M_11"], api.ksm_sweep(P[2], GRID, exact=False)["K_M_11"], rtol=TOL)


def test_solve_equals_solve_equilibrium_from_the_same_guesses(reference):
    """Independent equilibria of perturbed designs, Newton from the nominal solution."""
    rng = np.random.default_rng(3)
    P, rho0, guess, state, l_q = [], [], [], [], []
    for m in MECHANISMS:
        rows = reference[m].grid_only().rows[1::20]
        for r in rows:
            p = reference[m].design.copy()
            p[I_K1] *= 1 + 0.02 * rng.uniform(-1, 1)
            p[I_KRHO] *= 1 + 0.02 * rng.uniform(-1, 1)
            P.append(p)
            rho0.append(r[ksm.C_RHO0])
            guess.append(r[[ksm.C_THP, ksm.C_TH1]])
            state.append(int(r[ksm.C_STATE]))
            l_q.append(r[ksm.C_LQ])
    out = batch.solve(np.array(P), rho0, np.array(guess), state, l_q)
    assert set(out.state) == {0, 1, 2}
    for i in range(len(P)):
        psi, it, res = api.solve_equilibrium(P[i], rho0[i], guess[i], state[i], l_q[i])
        np.testing.assert_allclose(out.psi[i], psi, rtol=TOL, atol=TOL)
        assert out.iterations[i] == it
        assert out.residual[i] == pytest.approx(res, rel=TOL, abs=1e-15)


def test_solve_reports_a_failure_per_point_or_raises():
    p = paper_design("a").as_vector()
    guess = np.array([[p[18], p[19]], [p[18], 2.5]])  # th_1 = 2.5 rad is outside the four-bar
    out = batch.solve(p, [0.02, 0.02], guess, check=False)
    assert list(out.status) == [ksm.OK, ksm.OUT_OF_WORKSPACE]
    with pytest.raises(WorkspaceExit):
        batch.solve(p, [0.02, 0.02], guess)


def test_ksm_points_equal_the_api_sweep_along_their_approach():
    p = paper_design("c").as_vector()
    rho0 = np.array([0.016, 0.0235, 0.031])  # one per contact stage
    out = batch.ksm_points(p, rho0)
    assert list(out.state) == [0, 1, 2]
    for i, r in enumerate(rho0):
        grid = batch.approach_grid(p, r)
        assert grid[-1] == r and np.all(np.abs(np.diff(grid)) <= batch.MAX_STEP * (1 + 1e-12))
        ref = api.ksm_sweep(p, grid).rows[-1]
        np.testing.assert_allclose(out.psi[i], ref[[ksm.C_THP, ksm.C_TH1]], rtol=TOL, atol=TOL)
        assert out.l_q[i] == ref[ksm.C_LQ]


@pytest.mark.parametrize("mechanism", MECHANISMS)
def test_stepper_equals_qsm_sweep_step_by_step(mechanism):
    p = paper_design(mechanism).as_vector()
    grid = api.qsm_grid(0.015, 0.035, 20e-6)
    ref = api.qsm_sweep(p, grid).rows
    exact_to, by_increment = QSMStepper(p, grid[0]), QSMStepper(p, grid[0])
    np.testing.assert_array_equal(exact_to.row(), ref[0])
    cols = [ksm.C_RHO0, ksm.C_THP, ksm.C_TH1, ksm.C_STATE, ksm.C_LQ]
    for k in range(1, grid.size):
        exact_to.step_to(grid[k])
        th = by_increment.step(grid[k] - grid[k - 1])
        np.testing.assert_allclose(exact_to.row()[cols], ref[k, cols], rtol=TOL, atol=TOL)
        np.testing.assert_allclose(by_increment.row()[cols], ref[k, cols], rtol=TOL, atol=TOL)
        assert th == (by_increment.psi[0], by_increment.psi[1])
    assert exact_to.state == 2 and exact_to.l_q > 0.0


def test_stepper_raises_when_the_finger_leaves_the_workspace_and_keeps_its_state():
    s = QSMStepper(paper_design("a"), 0.022)  # first contact: th_1 closes with rho0
    assert s.state == 1
    th_p, th_1 = s.step(0.02)  # one explicit Euler step far past the four-bar's range
    assert th_1 < four_bar_workspace(s._p)[0]
    before = s.row()
    with pytest.raises(WorkspaceExit):
        s.step(1e-6)
    np.testing.assert_array_equal(s.row(), before)


def test_scratch_kernels_return_fresh_arrays(designs):
    """stiffness_* and stiffness_terms_rows give arrays that later calls do not overwrite."""
    p = designs["c"]
    K1 = stiffness.generalized_stiffness(0.9, 1.3, 0.02, p, 2, 0.03)
    T1 = stiffness.stiffness_terms(0.9, 1.3, 0.02, p, 2, 0.03)
    K1c, T1c = K1.copy(), [t.copy() for t in T1]
    stiffness.generalized_stiffness(1.0, 1.5, 0.03, p, 1, 0.02)
    stiffness.stiffness_terms(1.0, 1.5, 0.03, p, 1, 0.02)
    np.testing.assert_array_equal(K1, K1c)
    for t, c in zip(T1, T1c):
        np.testing.assert_array_equal(t, c)
    np.testing.assert_allclose(sum(T1), K1, rtol=1e-13, atol=1e-18)
    rows = api.ksm_sweep(p, GRID).rows
    terms = points.stiffness_terms_rows(rows, p)
    derived = points.evaluate(rows, p)
    names = list(points.DERIVED_COLUMNS)
    K = terms.sum(axis=1)
    np.testing.assert_allclose(K[:, 0, 0], derived[:, names.index("K_M_pp")], rtol=1e-12)
    np.testing.assert_allclose(K[:, 1, 1], derived[:, names.index("K_M_11")], rtol=1e-12)


def test_batch_rejects_mismatched_shapes_and_reports_non_convergence():
    p = paper_design("a").as_vector()
    with pytest.raises(ValueError, match="designs"):
        batch.solve(np.zeros((3, p.size)), [0.02, 0.02], [[0.8, 1.5]] * 2)
    # Without the actuator spring, mechanism (a) (k_p = 0) has no stiffness in th_p.
    bad = p.copy()
    bad[I_KRHO] = 0.0
    out = batch.solve(np.array([p, bad]), [0.02, 0.02], [[0.8, 1.5]] * 2, check=False)
    assert list(out.status) == [ksm.OK, ksm.NOT_CONVERGED]
    with pytest.raises(EquilibriumNotFound):
        batch.solve(bad, [0.02], [[0.8, 1.5]])
