"""The numeric model against an independent SymPy derivation (``sympy_reference``).

Two groups of tests:

* ``test_reference_*`` check the reference itself: against numbers worked out
  by hand with the law of cosines, against the paper's printed Eqs. (12)-(15),
  against finite differences, and T against the equilibrium it describes.
* ``test_model_*`` check ``core.model`` against the reference at random
  configurations inside the workspace (th_1 in [0.95, 1.78], th_p in
  [0.5, 1.3], rho0 in [15, 35] mm, l_q in [20, 40] mm), for Fig. 5's mechanisms
  and the three contact states (0 none, 1 p only, 2 p and q), to 1e-9 relative
  entry by entry; entries that are ~0 are compared absolutely against the size
  of the whole quantity (1e-12 times its largest entry).  ``test_model_hand_case`` pins the
  model to numbers that need no reference at all.

Units: SI and radians throughout (lengths m, torsional stiffness N*m/rad).
"""
from __future__ import annotations

import dataclasses
import importlib
import math
import sys
from pathlib import Path

import numpy as np
import pytest

for _dir in (Path(__file__).resolve().parents[1], Path(__file__).resolve().parent):
    if str(_dir) not in sys.path:  # ``core`` and ``sympy_reference``, however pytest runs
        sys.path.insert(0, str(_dir))

import sympy_reference as R  # noqa: E402

RTOL = 1e-9
MECHS = ("a", "b", "c", "d")  # a and c are the ones the brief requires
STATES = (0, 1, 2)
N_CONFIGS = 24

# Rest configuration, worked out by hand (see test_reference_rest_values_by_hand):
# the four-bar at th_1 = pi/2 and rho at (th_p, th_1) = (pi/4, pi/2).
REST_FOUR_BAR = (1.3038756928179, 2.0482180679382, 1.3602952196286)  # rad
REST_RHO = 18.672797603175e-3  # m
# dth_i/dth_1 at th_1 = pi/2 (i = 2, 3, 4), from Eq. (13) by hand
REST_DFOUR_BAR = (-2.6149748286112, 2.7194637971488, -1.1044889685376)


def _configs(n=N_CONFIGS, seed=20110073):
    """(th_p, th_1, rho0, l_q) inside the workspace, deterministic."""
    rng = np.random.default_rng(seed)
    cfg = np.column_stack([rng.uniform(0.5, 1.3, n), rng.uniform(0.95, 1.78, n),
                           rng.uniform(15e-3, 35e-3, n), rng.uniform(20e-3, 40e-3, n)])
    # plus two special points: the rest configuration and the two-contact one
    p = R.paper_params("a")
    th_pc = R.derived(p)["th_pc"]
    extra = [(math.pi / 4, math.pi / 2, 20e-3, 30e-3),
             (th_pc, 1.1554454050515, 26.6e-3, float(R.l_q_at(p, th_pc)))]
    return [tuple(map(float, c)) for c in cfg] + [tuple(map(float, c)) for c in extra]


CONFIGS = _configs()


def _close(actual, expected, rtol=RTOL, what=""):
    """Elementwise rtol; an entry ~0 (below 1e-3 of the largest) is compared
    absolutely, to rtol * 1e-3 * max|expected|."""
    actual = np.asarray(actual, dtype=float)
    expected = np.asarray(expected, dtype=float)
    assert actual.shape == expected.shape, f"{what}: shape {actual.shape} != {expected.shape}"
    scale = float(np.max(np.abs(expected))) if expected.size else 0.0
    atol = rtol * 1e-3 * max(scale, 1e-300)
    np.testing.assert_allclose(actual, expected, rtol=rtol, atol=atol, err_msg=what)


# ----------------------------------------------------------------------------
# the reference against itself and against the paper
# ----------------------------------------------------------------------------
def test_reference_rest_values_by_hand():
    """Law of cosines at th_1 = pi/2 (cos th_1 = 0), and Eq. (14) at rest,
    written out with math only."""
    mm = 1e-3
    a, d, b, c = math.hypot(54, 10) * mm, 19 * mm, 8 * mm, 54 * mm
    r = math.hypot(a, d)  # diagonal at th_1 = pi/2
    th_2 = math.atan2(d, a) + math.acos((b * b + r * r - c * c) / (2 * b * r))
    th_3 = math.acos((b * b + c * c - r * r) / (2 * b * c))
    th_4 = math.atan2(a, d) + math.acos((c * c + r * r - b * b) / (2 * c * r))
    assert th_2 + th_3 + th_4 + math.pi / 2 == pytest.approx(2 * math.pi, abs=1e-14)
    np.testing.assert_allclose((th_2, th_3, th_4), REST_FOUR_BAR, rtol=0, atol=1e-12)
    p = R.paper_params("a")
    np.testing.assert_allclose(R.four_bar(p, math.pi / 2), REST_FOUR_BAR, rtol=0, atol=1e-12)
    # Eq. (14) at th_p = pi/4, th_1 = pi/2
    r_1, l, d_1 = math.hypot(6, 10) * mm, math.hypot(25, 20) * mm, 10 * mm
    alpha, gamma = math.atan(10 / 6), math.pi / 2 - math.atan(25 / 20)
    beta = math.pi - alpha - math.atan(10 / 54)
    tp, t1 = math.pi / 4 - alpha + gamma, math.pi / 2 - beta
    rho = math.sqrt(r_1**2 + d_1**2 + l**2 + 2 * d_1 * r_1 * math.cos(t1)
                    - 2 * r_1 * l * math.cos(tp) - 2 * d_1 * l * math.cos(tp - t1))
    assert rho == pytest.approx(REST_RHO, abs=1e-15)
    assert R.rho(p, math.pi / 4, math.pi / 2) == pytest.approx(REST_RHO, abs=1e-15)
    # the fixed end of reading R12: about (5.88, 31.47) mm
    fixed = R.actuation_points(p, math.pi / 4, math.pi / 2)["fixed_end"]
    np.testing.assert_allclose(fixed / mm, (5.882, 31.471), atol=1e-3)


@pytest.mark.parametrize("th_1", np.linspace(0.925, 1.795, 11))
def test_reference_matches_eq12(th_1):
    p = R.paper_params("a")
    fb = R.four_bar(p, th_1)
    np.testing.assert_allclose(fb, R.four_bar_eq12(p, th_1), rtol=0, atol=1e-11)
    assert sum(fb) + th_1 == pytest.approx(2 * math.pi, abs=1e-13)


def test_reference_workspace_note7():
    lo, hi = R.four_bar_workspace(R.paper_params("a"))
    assert lo == pytest.approx(0.922, abs=1e-3) and hi == pytest.approx(1.797, abs=1e-3)


def test_reference_matches_eq14_eq15():
    """Reading R12's point layout gives Eq. (14), and its derivative Eq. (15)."""
    for mech in ("a", "c"):
        assert R.check_eq14(R.paper_params(mech), n=500, seed=1) < 1e-15


@pytest.mark.parametrize("th_1", [0.95, 1.2, math.pi / 2, 1.78])
def test_reference_four_bar_derivatives_eq13(th_1):
    """dlambda/dth_1 = G = -S_lambda^-1 S_psi (Eq. 13); eta (Eq. 18);
    d2th_i/dth_1^2 against central differences of the first derivative."""
    p = R.paper_params("a")
    a, b, c = math.hypot(p["h"], p["g"]), p["b"], p["c"]
    t2, t3, _ = R.four_bar(p, th_1)
    s = lambda *x: math.sin(sum(x))  # noqa: E731
    co = lambda *x: math.cos(sum(x))  # noqa: E731
    S_psi = np.array([-a * s(th_1) + b * s(th_1, t2) - c * s(th_1, t2, t3),
                      a * co(th_1) - b * co(th_1, t2) + c * co(th_1, t2, t3), 1.0])
    S_lam = np.array([[b * s(th_1, t2) - c * s(th_1, t2, t3), -c * s(th_1, t2, t3), 0],
                      [-b * co(th_1, t2) + c * co(th_1, t2, t3), c * co(th_1, t2, t3), 0],
                      [1, 1, 1]])
    G = -np.linalg.solve(S_lam, S_psi)
    d1, d2 = R.four_bar_derivatives(p, th_1)
    np.testing.assert_allclose(d1, G, rtol=1e-12, atol=1e-12)
    assert d1[0] == pytest.approx((a * s(t2, t3) - b * s(t3)) / (b * s(t3)), rel=1e-12)
    h = 1e-6
    fd = (np.array(R.four_bar_derivatives(p, th_1 + h)[0])
          - np.array(R.four_bar_derivatives(p, th_1 - h)[0])) / (2 * h)
    np.testing.assert_allclose(d2, fd, rtol=0, atol=1e-6)
    if th_1 == math.pi / 2:
        np.testing.assert_allclose(d1, REST_DFOUR_BAR, rtol=0, atol=1e-12)


@pytest.mark.parametrize("mech", ("a", "c"))
@pytest.mark.parametrize("state", STATES)
def test_reference_derivatives_fd(mech, state):
    """S against central differences of V, K against those of S."""
    p = R.paper_params(mech)
    h = 1e-6
    for th_p, th_1, rho0, l_q in CONFIGS[:6]:
        V = lambda a, b: R.energy(p, a, b, rho0, state, l_q)  # noqa: E731
        G = lambda a, b: R.gradient(p, a, b, rho0, state, l_q)  # noqa: E731
        S = G(th_p, th_1)
        S_fd = [(V(th_p + h, th_1) - V(th_p - h, th_1)) / (2 * h),
                (V(th_p, th_1 + h) - V(th_p, th_1 - h)) / (2 * h)]
        _close(S, S_fd, rtol=1e-7, what="S vs FD")
        K = R.hessian(p, th_p, th_1, rho0, state, l_q)
        K_fd = np.column_stack([(G(th_p + h, th_1) - G(th_p - h, th_1)) / (2 * h),
                                (G(th_p, th_1 + h) - G(th_p, th_1 - h)) / (2 * h)])
        _close(K, K_fd, rtol=1e-7, what="K vs FD")
        assert K[0, 1] == K[1, 0]


def test_reference_transmission_is_dpsi_drho0():
    """T = K_M^-1 k_rho H^T equals d psi / d rho0 along the equilibrium S = 0."""
    from scipy.optimize import root

    p = R.paper_params("c")
    state, l_q, rho0 = 0, 30e-3, 20e-3

    def equilibrium(r0, guess):
        sol = root(lambda q: R.gradient(p, q[0], q[1], r0, state, l_q), guess,
                   jac=lambda q: R.hessian(p, q[0], q[1], r0, state, l_q),
                   method="lm", tol=1e-15)
        assert np.max(np.abs(R.gradient(p, *sol.x, r0, state, l_q))) < 1e-13
        return sol.x

    q0 = equilibrium(rho0, [0.8, 1.5])
    h = 1e-7
    T_fd = (equilibrium(rho0 + h, q0) - equilibrium(rho0 - h, q0)) / (2 * h)
    _close(R.transmission(p, *q0, rho0, state, l_q), T_fd, rtol=1e-7, what="T vs dpsi/drho0")


# ----------------------------------------------------------------------------
# the numeric model against the reference
# ----------------------------------------------------------------------------
def _import(name):
    try:
        return importlib.import_module(name)
    except ImportError as exc:  # a failure, not a skip: the model must exist
        pytest.fail(f"cannot import {name}: {exc}")


@pytest.fixture(scope="module")
def model():
    design = _import("core.model.design")
    return dict(design=design, qg=_import("core.model.qg2011"),
                statics=_import("core.model.statics"),
                stiffness=_import("core.model.stiffness"))


def _p(model, mech):
    """(params dict for the reference, float64 vector for the model)."""
    d = model["design"].paper_design(mech)
    return dataclasses.asdict(d), np.asarray(d.as_vector(), dtype=np.float64)


@pytest.mark.parametrize("mech", MECHS)
def test_model_design_is_the_paper(model, mech):
    """paper_design(m) carries exactly the reference's keys and the paper's values."""
    params = dataclasses.asdict(model["design"].paper_design(mech))
    ref = R.paper_params(mech)
    assert set(params) == set(R.PARAM_KEYS)
    for k in R.PARAM_KEYS:
        assert params[k] == pytest.approx(ref[k], rel=1e-15, abs=0), k


def test_model_hand_case(model):
    """Numbers that need no reference: the four-bar and rho at rest, and V, S at
    rest with rho0 = rho for mechanism c (only the flexures of the four-bar are
    loaded: V = sum k_i/2 (th_i - th_i0)^2, S = (0, sum k_i (th_i - th_i0) dth_i))."""
    qg, statics = model["qg"], model["statics"]
    _, p = _p(model, "c")
    np.testing.assert_allclose(np.asarray(qg.four_bar(math.pi / 2, p), dtype=float),
                               REST_FOUR_BAR, rtol=0, atol=1e-12)
    assert float(qg.actuator_length(math.pi / 4, math.pi / 2, p)) == pytest.approx(REST_RHO, abs=1e-15)
    k = 1e-3
    rest0 = (1.437, 1.819, 1.457)
    V = sum(0.5 * k * (t - t0) ** 2 for t, t0 in zip(REST_FOUR_BAR, rest0))
    S_1 = sum(k * (t - t0) * dt for t, t0, dt in zip(REST_FOUR_BAR, rest0, REST_DFOUR_BAR))
    # (REST_RHO is rounded to 1e-15 m: the actuator adds < 1e-14 N*m to S)
    args = (math.pi / 4, math.pi / 2, REST_RHO, p, 0, 30e-3)
    assert float(statics.potential_energy(*args)) == pytest.approx(V, rel=1e-10)
    np.testing.assert_allclose(np.asarray(statics.residual(*args), dtype=float),
                               (0.0, S_1), rtol=1e-9, atol=1e-13)
    assert S_1 == pytest.approx(1.0783e-3, rel=1e-4)
    # mechanism a at rest with rho0 = rho: nothing is loaded
    _, pa = _p(model, "a")
    args = (math.pi / 4, math.pi / 2, REST_RHO, pa, 0, 30e-3)
    assert abs(float(statics.potential_energy(*args))) < 1e-18
    np.testing.assert_allclose(np.asarray(statics.residual(*args), dtype=float), (0.0, 0.0),
                               rtol=0, atol=1e-13)


@pytest.mark.parametrize("mech", MECHS)
def test_model_four_bar(model, mech):
    params, p = _p(model, mech)
    for _, th_1, _, _ in CONFIGS:
        _close(np.asarray(model["qg"].four_bar(th_1, p), dtype=float),
               R.four_bar(params, th_1), what=f"four_bar th_1={th_1}")


@pytest.mark.parametrize("mech", MECHS)
def test_model_actuator_length(model, mech):
    params, p = _p(model, mech)
    for th_p, th_1, _, _ in CONFIGS:
        _close(float(model["qg"].actuator_length(th_p, th_1, p)), R.rho(params, th_p, th_1),
               what=f"rho at ({th_p}, {th_1})")


def _compare(model, mech, state, module, fname, ref_fn):
    params, p = _p(model, mech)
    fn = getattr(model[module], fname)
    for th_p, th_1, rho0, l_q in CONFIGS:
        got = np.asarray(fn(th_p, th_1, rho0, p, state, l_q), dtype=float)
        want = ref_fn(params, th_p, th_1, rho0, state, l_q)
        _close(got, want, what=f"{fname} mech {mech} state {state} at "
                               f"th_p={th_p} th_1={th_1} rho0={rho0} l_q={l_q}")


@pytest.mark.parametrize("state", STATES)
@pytest.mark.parametrize("mech", MECHS)
def test_model_potential_energy(model, mech, state):
    _compare(model, mech, state, "statics", "potential_energy", R.energy)


@pytest.mark.parametrize("state", STATES)
@pytest.mark.parametrize("mech", MECHS)
def test_model_residual(model, mech, state):
    _compare(model, mech, state, "statics", "residual", R.gradient)


@pytest.mark.parametrize("state", STATES)
@pytest.mark.parametrize("mech", MECHS)
def test_model_generalized_stiffness(model, mech, state):
    _compare(model, mech, state, "stiffness", "generalized_stiffness", R.hessian)


@pytest.mark.parametrize("state", STATES)
@pytest.mark.parametrize("mech", MECHS)
def test_model_transmission(model, mech, state):
    _compare(model, mech, state, "stiffness", "transmission", R.transmission)
