"""The fast entry points (batch, stepper) and the allocation-free kernels give the
reference results: each batch point equals its single-point API call, the stepper
equals ``qsm.sweep`` step by step, and the scratch-buffer kernels return fresh
arrays where their signatures promise them."""
import numpy as np
import pytest

from core.model import api, batch, ksm, points, stiffness
from core.model.design import I_K1, I_KRHO, I_L, paper_design
from core.model.errors import EquilibriumNotFound, WorkspaceExit
from core.model.qg2011 import four_bar_workspace
from core.model.stepper import QSMStepper
from tests.conftest import MECHANISMS

GRID = np.linspace(0.015, 0.035, 201)  # Sect. 3.3.2
TOL = 1e-12  # the fast path equals the reference path to 1e-12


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


# --------------------------------------------------------------------------
# The shortcuts the kernels take for speed give the direct evaluation's numbers
# --------------------------------------------------------------------------
def test_workspace_test_on_the_diagonal_equals_the_angle_bounds(designs):
    """``in_four_bar_workspace`` (r_min < r < r_max, 0 < th_1 < pi) is lo < th_1 < hi."""
    from core.model.qg2011 import diagonal_length, in_four_bar_workspace

    for p in designs.values():
        lo, hi = four_bar_workspace(p)
        th = np.concatenate([np.linspace(-4.0, 7.0, 2001), [lo - 1e-9, lo + 1e-9, hi - 1e-9, hi + 1e-9]])
        got = [in_four_bar_workspace(t, diagonal_length(t, p), p) for t in th]
        assert got == [bool(lo < t < hi) for t in th]
        assert sum(got) > 100


def test_rotated_sines_and_stored_frame_cosines_equal_direct_evaluation(designs):
    """Eq. (14)'s angles from the stored cos/sin of gamma - alpha and beta, the frame
    cos/sin kept by ``fill_kinematics`` and its chain-rule G equal the direct forms."""
    from core.model.design import I_ALPHA, I_BETA, I_GAMMA
    from core.model.qg2011 import _actuator_angles, four_bar, four_bar_jacobian
    from core.model.statics import prepared_workspace

    for p in designs.values():
        lo, hi = four_bar_workspace(p)
        for th_p in np.linspace(0.3, 1.6, 7):
            for th_1 in np.linspace(lo + 1e-3, hi - 1e-3, 7):
                tp, t1 = th_p - p[I_ALPHA] + p[I_GAMMA], th_1 - p[I_BETA]
                direct = (np.cos(tp), np.sin(tp), np.cos(t1), np.sin(t1), np.cos(tp - t1), np.sin(tp - t1))
                np.testing.assert_allclose(_actuator_angles(th_p, th_1, p), direct, rtol=0, atol=1e-15)
                ws = prepared_workspace(th_p, th_1, p, 2, 0.03)
                frame, frame_cs = ws[9], ws[21]
                np.testing.assert_allclose(frame_cs, np.c_[np.cos(frame), np.sin(frame)], rtol=0, atol=1e-15)
                th_2, th_3, _ = four_bar(th_1, p)
                # 1e-10: 1e-3 rad from the workspace ends G is ~40 and both forms lose digits.
                np.testing.assert_allclose(ws[1][:, 1], four_bar_jacobian(th_1, th_2, th_3, p), rtol=1e-10)


@pytest.mark.parametrize("mechanism", MECHANISMS)
def test_predictor_with_newtons_last_stiffness_is_as_good_as_the_exact_tangent(mechanism, reference):
    """The sweep's predictor reuses the K_M of Newton's last iterate. Along each
    mechanism's sweep, done as the sweep does it (exact predictor to point k,
    Newton, then predict point k+1), the reused-K guess is within twice the exact
    tangent's distance to the next equilibrium, and Newton needs as many iterations
    from it; the sweep's equilibria meet the tolerance."""
    from core.model.mechanism import fill_kinematics, fill_springs, new_workspace

    p = reference[mechanism].design
    rows = reference[mechanism].grid_only().rows
    compared, iterations = 0, {"reused": 0, "exact": 0}
    for r0, r1, r2 in zip(rows[:-2], rows[1:-1], rows[2:]):
        state, l_q = int(r0[ksm.C_STATE]), r0[ksm.C_LQ]
        if not int(r1[ksm.C_STATE]) == int(r2[ksm.C_STATE]) == state or r2[ksm.C_LQ] != l_q:
            continue
        ws, S, psi = new_workspace(), np.zeros(2), np.zeros(2)
        fill_springs(p, state, ws)
        assert fill_kinematics(r0[ksm.C_THP], r0[ksm.C_TH1], p, l_q, ws)
        ksm._predict(r0[[ksm.C_THP, ksm.C_TH1]], r0[ksm.C_RHO0], r1[ksm.C_RHO0], p, l_q, ws, psi, ksm.KINEMATICS)
        status, it, _ = ksm.newton(psi, r1[ksm.C_RHO0], p, l_q, ws, S)
        assert status == ksm.OK
        if it == 0:
            continue  # no K_M left to reuse: the sweep computes it afresh
        guesses = {"reused": np.zeros(2), "exact": np.zeros(2)}
        ksm._predict(psi, r1[ksm.C_RHO0], r2[ksm.C_RHO0], p, l_q, ws, guesses["reused"], ksm.KINEMATICS_AND_K)
        ksm._predict(psi, r1[ksm.C_RHO0], r2[ksm.C_RHO0], p, l_q, ws, guesses["exact"], ksm.KINEMATICS)
        target = r2[[ksm.C_THP, ksm.C_TH1]]
        err = {k: np.max(np.abs(g - target)) for k, g in guesses.items()}
        assert err["reused"] <= 2.0 * err["exact"] + 1e-12, (r1[ksm.C_RHO0], err)
        for kind, guess in guesses.items():
            status, it, _ = ksm.newton(guess, r2[ksm.C_RHO0], p, l_q, ws, S)
            assert status == ksm.OK
            iterations[kind] += it
        compared += 1
    assert compared > 50
    assert iterations["reused"] == iterations["exact"]
    tol = ksm.RESIDUAL_TOL * p[I_KRHO] * rows[:, ksm.C_RHO0] * p[I_L]
    assert np.all(rows[:, ksm.C_RES] <= tol)


def test_ksm_rows_are_the_sweeps_rows(reference):
    """``api.ksm_rows`` (no derived columns, for memory) gives ``ksm_sweep``'s rows."""
    for m in MECHANISMS:
        for exact in (True, False):
            expected = reference[m].rows if exact else api.ksm_sweep(paper_design(m), GRID, exact=False).rows
            np.testing.assert_array_equal(api.ksm_rows(paper_design(m), GRID, exact=exact), expected)
