"""Every Jacobian and stiffness matrix of the model against central finite
differences of the closed forms and of the total potential energy V."""
import numpy as np
import pytest

from core.model import qg2011 as fq
from core.model import statics, stiffness
from core.model.design import I_THPC
from core.model.statics import prepared_workspace
from tests.conftest import MECHANISMS, configurations

CONFIGS = configurations()
STATES = (0, 1, 2)


def central(f, x, h):
    """Central difference of f at x with step h, Richardson-extrapolated (error O(h^4))."""
    d1 = (np.asarray(f(x + h)) - np.asarray(f(x - h))) / (2 * h)
    d2 = (np.asarray(f(x + h / 2)) - np.asarray(f(x - h / 2))) / h
    return (4 * d2 - d1) / 3


def assert_close(actual, expected, rel=1e-7, floor=1e-12):
    actual, expected = np.asarray(actual, float), np.asarray(expected, float)
    scale = max(np.max(np.abs(expected)), floor)
    assert np.max(np.abs(actual - expected)) <= rel * scale, (actual, expected)


@pytest.mark.parametrize("th_p, th_1, rho0, l_q", CONFIGS)
def test_four_bar_jacobian_eq13_and_chain_rule_match_fd(designs, th_p, th_1, rho0, l_q):
    p = designs["a"]
    fd1 = central(lambda t: fq.four_bar(t, p), th_1, 1e-4)
    fd2 = central(lambda t: fq.four_bar_derivatives(t, p)[0], th_1, 1e-4)
    th_2, th_3, _ = fq.four_bar(th_1, p)
    assert_close(fq.four_bar_jacobian(th_1, th_2, th_3, p), fd1, rel=1e-8)
    first, second = fq.four_bar_derivatives(th_1, p)
    assert_close(first, fd1, rel=1e-8)
    assert_close(second, fd2, rel=1e-7)
    assert fq.eta(th_2, th_3, p) == pytest.approx(fd1[0], rel=1e-8)
    # The angle sum stays 2*pi (third row of Eq. 13).
    assert th_1 + sum(fq.four_bar(th_1, p)) == pytest.approx(2 * np.pi, abs=1e-12)


@pytest.mark.parametrize("th_p, th_1, rho0, l_q", CONFIGS)
def test_actuator_jacobian_eq15_and_hessian_match_fd(designs, th_p, th_1, rho0, l_q):
    p = designs["a"]
    h_p, h_1 = fq.actuator_jacobian(th_p, th_1, p)
    assert h_p == pytest.approx(central(lambda t: fq.actuator_length(t, th_1, p), th_p, 1e-4), rel=1e-8)
    assert h_1 == pytest.approx(central(lambda t: fq.actuator_length(th_p, t, p), th_1, 1e-4), rel=1e-8)
    hpp, hp1, h11 = fq.actuator_hessian(th_p, th_1, p)
    assert_close([hpp, hp1], central(lambda t: fq.actuator_jacobian(t, th_1, p), th_p, 1e-4), rel=1e-7)
    assert_close([hp1, h11], central(lambda t: fq.actuator_jacobian(th_p, t, p), th_1, 1e-4), rel=1e-7)


@pytest.mark.parametrize("th_p, th_1, rho0, l_q", CONFIGS)
def test_contact_jacobians_match_fd(designs, th_p, th_1, rho0, l_q):
    p = designs["a"]

    def x_of(tp, t1):
        return prepared_workspace(tp, t1, p, 2, l_q)[6].copy()

    def J_of(tp, t1):
        return prepared_workspace(tp, t1, p, 2, l_q)[7].copy()

    ws = prepared_workspace(th_p, th_1, p, 2, l_q)
    J, dJ = ws[7], ws[8]
    assert_close(J[:, :, 0], central(lambda t: x_of(t, th_1), th_p, 1e-4))
    assert_close(J[:, :, 1], central(lambda t: x_of(th_p, t), th_1, 1e-4))
    assert_close(dJ[:, :, :, 0], central(lambda t: J_of(t, th_1), th_p, 1e-4), rel=1e-7)
    assert_close(dJ[:, :, :, 1], central(lambda t: J_of(th_p, t), th_1, 1e-4), rel=1e-7)
    assert_close(dJ, np.swapaxes(dJ, 2, 3), rel=1e-15)


@pytest.mark.parametrize("mechanism", MECHANISMS)
@pytest.mark.parametrize("state", STATES)
@pytest.mark.parametrize("th_p, th_1, rho0, l_q", CONFIGS[:4])
def test_residual_is_gradient_of_energy(designs, mechanism, state, th_p, th_1, rho0, l_q):
    p = designs[mechanism]
    S = statics.residual(th_p, th_1, rho0, p, state, l_q)
    V = statics.potential_energy
    gp = central(lambda t: V(t, th_1, rho0, p, state, l_q), th_p, 1e-4)
    g1 = central(lambda t: V(th_p, t, rho0, p, state, l_q), th_1, 1e-4)
    assert_close(S, [gp, g1], rel=1e-7)


@pytest.mark.parametrize("mechanism", MECHANISMS)
@pytest.mark.parametrize("state", STATES)
@pytest.mark.parametrize("th_p, th_1, rho0, l_q", CONFIGS[:4])
def test_generalized_stiffness_is_jacobian_of_S_and_hessian_of_V(designs, mechanism, state, th_p, th_1, rho0, l_q):
    p = designs[mechanism]
    K = stiffness.generalized_stiffness(th_p, th_1, rho0, p, state, l_q)
    S = lambda tp, t1: statics.residual(tp, t1, rho0, p, state, l_q)
    fd = np.column_stack([central(lambda t: S(t, th_1), th_p, 1e-4), central(lambda t: S(th_p, t), th_1, 1e-4)])
    assert_close(K, fd, rel=1e-7)
    # Hessian of V by second differences (coarser, independent of S).
    V = lambda tp, t1: statics.potential_energy(tp, t1, rho0, p, state, l_q)
    h = 2e-4
    H = np.empty((2, 2))
    H[0, 0] = (V(th_p + h, th_1) - 2 * V(th_p, th_1) + V(th_p - h, th_1)) / h**2
    H[1, 1] = (V(th_p, th_1 + h) - 2 * V(th_p, th_1) + V(th_p, th_1 - h)) / h**2
    H[0, 1] = H[1, 0] = (V(th_p + h, th_1 + h) - V(th_p + h, th_1 - h) - V(th_p - h, th_1 + h)
                         + V(th_p - h, th_1 - h)) / (4 * h * h)
    assert_close(K, H, rel=1e-5)
    assert K[0, 1] == pytest.approx(K[1, 0], rel=1e-12, abs=1e-15)


@pytest.mark.parametrize("state", STATES)
@pytest.mark.parametrize("th_p, th_1, rho0, l_q", CONFIGS[:4])
def test_stiffness_terms_sum_to_K_M_and_each_matches_its_force_term(designs, state, th_p, th_1, rho0, l_q):
    p = designs["c"]
    terms = stiffness.stiffness_terms(th_p, th_1, rho0, p, state, l_q)
    K = stiffness.generalized_stiffness(th_p, th_1, rho0, p, state, l_q)
    assert_close(sum(terms), K, rel=1e-13)
    K_psi, K_l, K_rho, K_Et, K_En = terms
    assert K_l[0, 0] == K_l[0, 1] == K_l[1, 0] == 0.0  # Eq. 23: only the bottom-right entry

    def split_forces(tp, t1):
        """(-J_t^T f_t, -J_n^T f_n) from the local frames (Eqs. 19-20)."""
        ws = prepared_workspace(tp, t1, p, state, l_q)
        f_t, f_n = np.zeros(2), np.zeros(2)
        statics.local_contact_forces(ws, f_t, f_n)
        J, frame = ws[7], ws[9]
        gt, gn = np.zeros(2), np.zeros(2)
        for i in range(2):
            t = np.array([np.cos(frame[i]), np.sin(frame[i])])
            n = np.array([-np.sin(frame[i]), np.cos(frame[i])])
            gt -= (t @ J[i]) * f_t[i]
            gn -= (n @ J[i]) * f_n[i]
        return np.concatenate([gt, gn])

    fd = np.column_stack([central(lambda t: split_forces(t, th_1), th_p, 1e-4),
                          central(lambda t: split_forces(th_p, t), th_1, 1e-4)])
    scale = max(np.abs(K_Et).max() + np.abs(K_En).max(), 1e-9)
    assert np.abs(K_Et - fd[:2]).max() <= 1e-7 * scale
    assert np.abs(K_En - fd[2:]).max() <= 1e-7 * scale


@pytest.mark.parametrize("mechanism", MECHANISMS)
@pytest.mark.parametrize("state", STATES)
def test_transmission_is_dpsi_drho0_along_equilibrium(designs, mechanism, state):
    """T = K_M^-1 k_rho H^T equals the derivative of the equilibrium w.r.t. rho0."""
    from core.model.api import solve_equilibrium
    p = designs[mechanism]
    th_pc = p[I_THPC]
    guess = (th_pc + 0.01, 1.3) if state else (0.8, 1.5)
    rho0 = 0.024
    psi, _, _ = solve_equilibrium(p, rho0, guess, state, 0.03)
    T = stiffness.transmission(psi[0], psi[1], rho0, p, state, 0.03)
    sol = lambda r: solve_equilibrium(p, r, psi, state, 0.03)[0]
    assert_close(T, central(sol, rho0, 1e-6), rel=1e-6)
