"""The printed formulas of Sect. 3.2 (``tests/printed_formulas.py``) against
central finite differences of the closed forms and of the total potential
energy V, and against the model.

A formula that passes gets a test saying so (and that the model's function
equals it). A misprint gets a test that the printed form misses the finite
differences by a stated margin, and one that the model's corrected form meets
them. Each misprint is an entry of ``docs/errata.md`` (E1..E13), which quotes
the numbers these tests check.

Errors are measured entry by entry, relative to the reference entry, with a
floor for entries near zero: ``rel_err(got, ref, floor)`` =
max_ij |got - ref| / max(|ref_ij|, floor, 1e-9 max|ref|), the floor in the
quantity's unit.
Configurations: th_1 in [0.97, 1.76] (inside the four-bar workspace), th_p in
[0.62, 1.18], each contact state 0/1/2 imposed, mechanisms a, c, b, rho0 a few
mm from rho(psi) so that the actuator spring is loaded.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from core.model import api, layout, statics, stiffness
from core.model import qg2011 as fq
from core.model.design import (
    I_K1, I_KCP, I_KCQ, I_KP, I_KRHO, I_TH10, I_THP0, I_XPC, I_XQC, I_YPC, I_YQC, paper_design,
)
from core.model.errors import WorkspaceExit
from tests import printed_formulas as pf

MECHS = ("a", "c", "b")
STATES = (0, 1, 2)
# (th_p, th_1, rho0 - rho(psi)) [rad, rad, m]
PSIS = ((0.62, 0.97, -2e-3), (0.93, 1.155, 1e-3), (1.05, 1.40, -4e-3), (1.18, 1.76, 3e-3), (0.75, 1.60, -1e-3))
RTOL = 1e-6
H_ANGLE = 1e-4  # FD step for first derivatives [rad] (Richardson: error O(h^4))
H_HESS = 1e-3  # FD step for second differences of V [rad]: roundoff ~ eps V / h^2 vs truncation O(h^4)


@pytest.fixture(scope="module")
def designs():
    return {m: paper_design(m).as_vector() for m in ("a", "b", "c", "d")}


# --------------------------------------------------------------------------
# finite differences and errors
# --------------------------------------------------------------------------
def d_central(f, x, h=H_ANGLE):
    """df/dx by central differences, Richardson-extrapolated (error O(h^4))."""
    d_h = (np.asarray(f(x + h), float) - np.asarray(f(x - h), float)) / (2 * h)
    d_h2 = (np.asarray(f(x + h / 2), float) - np.asarray(f(x - h / 2), float)) / h
    return (4 * d_h2 - d_h) / 3


def fd_psi(F, psi, h=H_ANGLE):
    """dF/dpsi, psi = (th_p, th_1): array of shape F.shape + (2,)."""
    th_p, th_1 = psi
    return np.stack([d_central(lambda t: F(t, th_1), th_p, h),
                     d_central(lambda t: F(th_p, t), th_1, h)], axis=-1)


def fd_hessian(V, psi, h=H_HESS):
    """d2V/dpsi2 from values of V only (second differences, Richardson-extrapolated)."""
    def second(hh):
        x = np.asarray(psi, float)
        E = np.eye(2) * hh
        K = np.empty((2, 2))
        v0 = V(*x)
        for i in range(2):
            K[i, i] = (V(*(x + E[i])) - 2 * v0 + V(*(x - E[i]))) / hh ** 2
        K[0, 1] = K[1, 0] = (V(*(x + E[0] + E[1])) - V(*(x + E[0] - E[1]))
                             - V(*(x - E[0] + E[1])) + V(*(x - E[0] - E[1]))) / (4 * hh ** 2)
        return K
    return (4 * second(h / 2) - second(h)) / 3


def rel_err(got, ref, floor):
    """max_ij |got - ref| / max(|ref_ij|, floor, 1e-9 max|ref|), entry by entry.

    ``floor`` is in the quantity's unit; entries of a matrix more than 1e9
    times smaller than its largest one are compared absolutely (they are
    double-precision roundoff of the large terms, e.g. the zero row of K_Et).
    """
    got, ref = np.asarray(got, float), np.asarray(ref, float)
    den = np.maximum(np.abs(ref), max(floor, 1e-9 * float(np.max(np.abs(ref)))))
    return float(np.max(np.abs(got - ref) / den))


# --------------------------------------------------------------------------
# the configuration at which the printed pieces are evaluated
# --------------------------------------------------------------------------
def l_q_frozen(p):
    """l_q of Eq. (16) with th_p^q = th_pc [m]; the KSM freezes it at the actual th_p^q
    (0.1 um away in mechanism a, 0.18 mm in b). Any l_q > 0 serves the FD checks."""
    return pf.l_q_printed(pf.th_pc_printed(p), p)


def kin(th_p, th_1, p, l_q):
    """Printed kinematics at psi: th_2..4, th_q, eta, x_p, x_q, frames, J_t, J_n."""
    th_2, th_3, th_4 = pf.four_bar_eq12(th_1, p)
    th_q = pf.th_q_printed(th_2, p)
    eta = pf.eta_printed(th_2, th_3, p)
    x_p, x_q = pf.contact_points_eq16(th_p, th_q, p, l_q)
    J_t, J_n = pf.contact_jacobians_eq20(th_q, eta, p, l_q)
    return dict(th_2=th_2, th_3=th_3, th_4=th_4, th_q=th_q, eta=eta, x_p=x_p, x_q=x_q,
                J_t=J_t, J_n=J_n, angles=(th_p, th_p + th_q))


def contact_k(p, state):
    """Object stiffness (k_p, k_q) of each contact in ``state`` [N/m] (Sect. 3.3.1)."""
    return (p[I_KCP] if state >= 1 else 0.0, p[I_KCQ] if state >= 2 else 0.0)


def printed_forces(th_p, th_1, p, state, l_q):
    """f_t = (f_tp, f_tq), f_n = (f_np, f_nq) [N] from Eq. (19) with Eq. (16)."""
    k = kin(th_p, th_1, p, l_q)
    kp, kq = contact_k(p, state)
    fp = pf.local_force_eq19(kp, k["angles"][0], k["x_p"] - [p[I_XPC], p[I_YPC]])
    fq_ = pf.local_force_eq19(kq, k["angles"][1], k["x_q"] - [p[I_XQC], p[I_YQC]])
    return np.array([fp[0], fq_[0]]), np.array([fp[1], fq_[1]])


def model_forces(th_p, th_1, p, state, l_q):
    """(f_t, f_n) [N] from the model's ``local_contact_forces``."""
    ws = statics.prepared_workspace(th_p, th_1, p, state, l_q)
    f_t, f_n = np.zeros(2), np.zeros(2)
    statics.local_contact_forces(ws, f_t, f_n)
    return f_t, f_n


def model_local_jacobians(th_p, th_1, p, l_q):
    """(J_t, J_n) [m/rad] from the model's ``local_jacobians`` (rows: contacts p, q)."""
    th_2, th_3, _ = fq.four_bar(th_1, p)
    Jp, Jq = fq.local_jacobians(th_p, fq.distal_angle(th_2, p), fq.eta(th_2, th_3, p), p, l_q)
    return np.array([Jp[0], Jq[0]]), np.array([Jp[1], Jq[1]])


def grid(mechs=MECHS, states=STATES):
    return [(m, s, tp, t1, dr) for m in mechs for s in states for (tp, t1, dr) in PSIS]


def rho0_at(th_p, th_1, p, offset):
    return pf.rho_eq14(th_p, th_1, p) + offset


# ==========================================================================
# Eq. (12): the four-bar, its workspace (E5) and rest angles (E6)
# ==========================================================================
@pytest.mark.parametrize("th_1", np.linspace(0.95, 1.78, 9))
def test_eq12_closes_the_loop_of_eq13_and_is_the_models_four_bar(designs, th_1):
    p = designs["a"]
    lam = pf.four_bar_eq12(th_1, p)
    assert np.max(np.abs(pf.loop_closure(th_1, *lam, p))) < 1e-14
    assert fq.four_bar(th_1, p) == pytest.approx(lam, rel=1e-14)


def test_eq12_workspace_printed_range_comes_from_other_lengths(designs):
    """E5: the stated lengths give 0.9220..1.7965, the printed 0.9818..1.8177 follows from a = 54, d = 20 mm."""
    p = designs["a"]
    k = pf.derived(p)
    lo, hi = pf.workspace_from_lengths(k["a"], k["b"], k["c"], k["d"])
    assert (lo, hi) == pytest.approx((0.92197, 1.79649), abs=1e-5)
    assert fq.four_bar_workspace(p) == pytest.approx((lo, hi), abs=1e-12)
    printed_lo, printed_hi = pf.WORKSPACE_PRINTED
    assert printed_lo - lo > 0.05 and printed_hi - hi > 0.02
    # Inside the printed range but beyond the geometric one, Eq. (12) has no solution.
    with pytest.raises(ValueError):
        pf.four_bar_eq12(0.5 * (hi + printed_hi), p)
    assert pf.workspace_from_lengths(0.054, k["b"], k["c"], 0.020) == pytest.approx(pf.WORKSPACE_PRINTED, abs=5e-5)


def test_eq12_rest_angles_do_not_close_the_loop(designs):
    """E6: (th_20, th_30, th_40) = (1.437, 1.819, 1.457) vs Eq. (12) at th_10 = pi/2."""
    p = designs["a"]
    lam = pf.four_bar_eq12(math.pi / 2, p)
    assert lam == pytest.approx((1.3039, 2.0482, 1.3603), abs=1e-4)
    res = pf.loop_closure(math.pi / 2, 1.437, 1.819, 1.457, p)
    assert math.hypot(res[0], res[1]) == pytest.approx(4.911e-3, abs=1e-6)  # [m]
    assert res[2] == pytest.approx(6.11e-4, abs=1e-6)  # angle sum - 2 pi [rad]


# ==========================================================================
# Eq. (13): S_psi, S_lambda, G; eta (after Eq. 18)
# ==========================================================================
@pytest.mark.parametrize("th_1", np.linspace(0.97, 1.76, 6))
def test_eq13_loop_matrices_are_the_loop_derivatives(designs, th_1):
    p = designs["a"]
    th_2, th_3, th_4 = pf.four_bar_eq12(th_1, p)
    S_psi, S_lam = pf.loop_matrices_eq13(th_1, th_2, th_3, p)
    fd_1 = d_central(lambda t: pf.loop_closure(t, th_2, th_3, th_4, p), th_1)
    fd_lam = np.column_stack([
        d_central(lambda t: pf.loop_closure(th_1, t, th_3, th_4, p), th_2),
        d_central(lambda t: pf.loop_closure(th_1, th_2, t, th_4, p), th_3),
        d_central(lambda t: pf.loop_closure(th_1, th_2, th_3, t, p), th_4)])
    # (S_psi's first row vanishes on the closed loop: it is minus the loop's y residual.)
    assert rel_err(S_psi[:, 1], fd_1, 1e-4) < RTOL
    assert np.all(S_psi[:, 0] == 0.0)  # the four-bar does not depend on th_p
    assert rel_err(S_lam, fd_lam, 1e-4) < RTOL
    m_psi, m_lam = fq.loop_matrices(th_1, th_2, th_3, p)
    assert rel_err(m_psi, S_psi, 1e-3) < 1e-12 and rel_err(m_lam, S_lam, 1e-3) < 1e-12


@pytest.mark.parametrize("th_1", np.linspace(0.97, 1.76, 6))
def test_eq13_G_and_eta_match_fd_of_eq12(designs, th_1):
    p = designs["a"]
    G = pf.G_eq13(th_1, p)
    fd = d_central(lambda t: pf.four_bar_eq12(t, p), th_1)
    assert np.all(G[:, 0] == 0.0)
    assert rel_err(G[:, 1], fd, 1e-6) < RTOL
    th_2, th_3, _ = pf.four_bar_eq12(th_1, p)
    eta = pf.eta_printed(th_2, th_3, p)
    fd_q = d_central(lambda t: pf.th_q_printed(pf.four_bar_eq12(t, p)[0], p), th_1)
    assert rel_err(eta, fd_q, 1e-6) < RTOL
    assert rel_err(fq.four_bar_jacobian(th_1, th_2, th_3, p), G[:, 1], 1e-12) < 1e-12
    assert fq.eta(th_2, th_3, p) == pytest.approx(eta, rel=1e-13)


# ==========================================================================
# Eqs. (14), (15): rho and H; the layout of Eq. (14) (E9)
# ==========================================================================
@pytest.mark.parametrize("th_p, th_1, _", PSIS)
def test_eq14_is_the_reading12_layout_and_the_models_rho(designs, th_p, th_1, _):
    p = designs["a"]
    rho = pf.rho_eq14(th_p, th_1, p)
    j = layout.joint_positions(th_p, th_1, p)
    assert float(np.hypot(*(j["attach"] - j["ground"]))) == pytest.approx(rho, rel=1e-13)
    assert fq.actuator_length(th_p, th_1, p) == pytest.approx(rho, rel=1e-14)


def test_eq14_text_layout_needs_pi_minus_beta_and_is_too_short(designs):
    """E9: the layout drawn from the words is Eq. (14) with beta -> pi - beta; its rho
    stays below 27 mm on th_p in [0.6, 1.2] x the workspace, short of the 35 mm sweep."""
    p = designs["a"]
    beta = pf.derived(p)["beta"]
    lo, hi = fq.four_bar_workspace(p)
    box = [(tp, t1) for tp in np.linspace(0.6, 1.2, 13) for t1 in np.linspace(lo + 1e-3, hi - 1e-3, 25)]
    text = np.array([pf.rho_text_layout(tp, t1, p) for tp, t1 in box])
    swapped = np.array([pf.rho_eq14(tp, t1, p, beta=math.pi - beta) for tp, t1 in box])
    printed = np.array([pf.rho_eq14(tp, t1, p) for tp, t1 in box])
    assert rel_err(text, swapped, 1e-3) < 1e-13
    assert np.max(np.abs(text - printed)) > 5e-3  # [m]
    assert 0.0105 < text.min() < 0.0112 and 0.0265 < text.max() < 0.0270  # [m]
    assert printed.max() > 0.032


@pytest.mark.parametrize("th_p, th_1, _", PSIS)
def test_eq15_H_matches_fd_of_eq14(designs, th_p, th_1, _):
    p = designs["a"]
    H = pf.H_eq15(th_p, th_1, p)
    assert rel_err(H, fd_psi(lambda a, b: pf.rho_eq14(a, b, p), (th_p, th_1)), 1e-6) < RTOL
    assert rel_err(fq.actuator_jacobian(th_p, th_1, p), H, 1e-12) < 1e-13
    # The model's d2 rho/d psi2 (not printed; needed by Eq. 25) against FD of Eq. (15).
    d2 = fd_psi(lambda a, b: pf.H_eq15(a, b, p), (th_p, th_1))
    hpp, hp1, h11 = fq.actuator_hessian(th_p, th_1, p)
    assert rel_err([[hpp, hp1], [hp1, h11]], d2, 1e-6) < RTOL


# ==========================================================================
# Eqs. (16)-(18): contact points, frames, local points and Jacobians
# ==========================================================================
@pytest.mark.parametrize("th_p, th_1, _", PSIS)
def test_eq16_contact_points_and_their_jacobian(designs, th_p, th_1, _):
    p = designs["a"]
    l_q = l_q_frozen(p)
    k = kin(th_p, th_1, p, l_q)
    ws = statics.prepared_workspace(th_p, th_1, p, 2, l_q)
    assert rel_err(ws[6], [k["x_p"], k["x_q"]], 1e-6) < 1e-14
    assert rel_err(fq.contact_points(th_p, k["th_q"], p, l_q), np.r_[k["x_p"], k["x_q"]], 1e-6) < 1e-14

    def x_of(a, b):
        kk = kin(a, b, p, l_q)
        return np.array([kk["x_p"], kk["x_q"]])
    assert rel_err(ws[7], fd_psi(x_of, (th_p, th_1)), 1e-6) < RTOL
    assert ws[9] == pytest.approx(k["angles"], rel=1e-14)


def test_eq2_J_is_dx_dpsi_not_dlambda_dpsi(designs):
    """E1: the contact term of Eq. (2) is -J^T f with J = dx/dpsi (4x2); G = d lambda/d psi
    is 3x2 and cannot multiply the 4 force components."""
    p = designs["a"]
    l_q = l_q_frozen(p)
    th_p, th_1, off = PSIS[1]
    rho0 = rho0_at(th_p, th_1, p, off)

    def contact_energy(a, b):
        return (statics.potential_energy(a, b, rho0, p, 2, l_q) - statics.potential_energy(a, b, rho0, p, 0, l_q))
    ws = statics.prepared_workspace(th_p, th_1, p, 2, l_q)
    f = np.zeros((2, 2))
    statics.contact_forces(ws, f)
    J = ws[7].reshape(4, 2)  # dx/dpsi, rows (x_p, y_p, x_q, y_q)
    assert rel_err(-J.T @ f.ravel(), fd_psi(contact_energy, (th_p, th_1)), 1e-6) < RTOL
    assert pf.G_eq13(th_1, p).shape == (3, 2) and f.size == 4


@pytest.mark.parametrize("th_p, th_1, _", PSIS)
def test_eq17_local_points_xp_passes_xq_is_misprinted(designs, th_p, th_1, _):
    """E3: x_q^q = Q_q x_q = [m c_q + l_q; -m s_q]; printed [m c_p + l_q; -m s_p]."""
    p = designs["a"]
    l_q = l_q_frozen(p)
    k = kin(th_p, th_1, p, l_q)
    Q_p, Q_q = pf.Q_eq17(th_p, k["th_q"])
    xpp, xqq_printed = pf.local_points_printed(th_p, k["th_q"], p, l_q)
    assert rel_err(Q_p @ k["x_p"], xpp, 1e-6) < 1e-12
    # printed - true = m (c_p - c_q, s_q - s_p): |.| = 2 m |sin((th_p - th_q)/2)|, > 5 mm here
    miss = float(np.hypot(*(xqq_printed - Q_q @ k["x_q"])))
    assert miss == pytest.approx(2 * pf.derived(p)["m"] * abs(math.sin((th_p - k["th_q"]) / 2)), rel=1e-9)
    assert miss > 5e-3 and rel_err(xqq_printed, Q_q @ k["x_q"], 1e-6) > 0.05
    assert rel_err(pf.local_point_q_corrected(k["th_q"], p, l_q), Q_q @ k["x_q"], 1e-6) < 1e-13
    ws = statics.prepared_workspace(th_p, th_1, p, 2, l_q)
    assert rel_err(fq.local_frame(ws[9][0]), Q_p, 1e-12) < 1e-14
    assert rel_err(fq.local_frame(ws[9][1]), Q_q, 1e-12) < 1e-14


@pytest.mark.parametrize("th_p, th_1, _", PSIS)
def test_eq18_local_jacobians_match_fd(designs, th_p, th_1, _):
    p = designs["c"]
    l_q = l_q_frozen(p)
    k = kin(th_p, th_1, p, l_q)
    Q_p, Q_q = pf.Q_eq17(th_p, k["th_q"])
    Jpp, Jqq = pf.local_jacobians_eq18(k["th_q"], k["eta"], p, l_q)
    fd_p = fd_psi(lambda a, b: kin(a, b, p, l_q)["x_p"], (th_p, th_1))
    fd_q = fd_psi(lambda a, b: kin(a, b, p, l_q)["x_q"], (th_p, th_1))
    assert rel_err(Jpp, Q_p @ fd_p, 1e-6) < RTOL
    assert rel_err(Jqq, Q_q @ fd_q, 1e-6) < RTOL
    m_p, m_q = fq.local_jacobians(th_p, k["th_q"], k["eta"], p, l_q)
    assert rel_err(m_p, Jpp, 1e-12) < 1e-14 and rel_err(m_q, Jqq, 1e-12) < 1e-14
    # Eq. (20): J_t, J_n are the tangential / normal rows of Eq. (18).
    assert np.array_equal(k["J_t"], [Jpp[0], Jqq[0]]) and np.array_equal(k["J_n"], [Jpp[1], Jqq[1]])
    J_t, J_n = model_local_jacobians(th_p, th_1, p, l_q)
    assert rel_err(J_t, k["J_t"], 1e-12) < 1e-14 and rel_err(J_n, k["J_n"], 1e-12) < 1e-14


# ==========================================================================
# th_pc, th_qc, l_q (Sect. 3.2.3; E2)
# ==========================================================================
def test_th_pc_and_l_p_put_x_p_on_p_c(designs):
    p = designs["a"]
    th_pc = pf.th_pc_printed(p)
    x_p, _ = pf.contact_points_eq16(th_pc, 0.0, p, 0.0)
    assert np.max(np.abs(x_p - [p[I_XPC], p[I_YPC]])) < 1e-17
    assert fq.first_contact_angle(p) == pytest.approx(th_pc, rel=1e-15)


@pytest.mark.parametrize("th_p", (0.75, 0.927295218, 1.1))
def test_th_qc_printed_is_absolute_model_is_relative(designs, th_p):
    """E2: with th_q = th_qc and l_q(th_p), x_q must be q_c. The model's
    atan2(..) - th_p puts it there; the printed atan2(..) misses by 2 l_q sin(th_p / 2)."""
    p = designs["a"]
    l_q = pf.l_q_printed(th_p, p)
    q_c = np.array([p[I_XQC], p[I_YQC]])
    printed = pf.th_qc_printed(th_p, p)
    model = fq.second_contact_angle(th_p, p)
    assert model == pytest.approx(printed - th_p, abs=1e-15)
    _, x_q_model = pf.contact_points_eq16(th_p, model, p, l_q)
    _, x_q_printed = pf.contact_points_eq16(th_p, printed, p, l_q)
    assert np.max(np.abs(x_q_model - q_c)) < 1e-16
    miss = float(np.hypot(*(x_q_printed - q_c)))
    assert miss == pytest.approx(2 * l_q * math.sin(th_p / 2), rel=1e-12) and miss > 0.015
    assert fq.second_contact_distance(th_p, p) == pytest.approx(l_q, rel=1e-15)


# ==========================================================================
# Eqs. (19)-(21): forces and equilibrium
# ==========================================================================
@pytest.mark.parametrize("mech, state, th_p, th_1, off", grid())
def test_eq19_local_forces_are_minus_energy_gradient_and_the_models(designs, mech, state, th_p, th_1, off):
    p = designs[mech]
    l_q = l_q_frozen(p)
    f_t, f_n = printed_forces(th_p, th_1, p, state, l_q)
    k = kin(th_p, th_1, p, l_q)
    kp, kq = contact_k(p, state)
    anchors = (np.array([p[I_XPC], p[I_YPC]]), np.array([p[I_XQC], p[I_YQC]]))
    for i, (x, kk, angle) in enumerate(zip((k["x_p"], k["x_q"]), (kp, kq), k["angles"])):
        # f_i = -d/dx (k/2 |x - x_c|^2), by FD in x; then f_i^i = Q_i f_i.
        def energy(v):
            return 0.5 * kk * float((v - anchors[i]) @ (v - anchors[i]))
        f = -np.array([d_central(lambda s: energy(x + s * e), 0.0, 1e-6) for e in np.eye(2)])
        Q = pf.Q_eq17(angle, 0.0)[0]
        assert rel_err([f_t[i], f_n[i]], Q @ f, 1e-6) < RTOL
    m_t, m_n = model_forces(th_p, th_1, p, state, l_q)
    assert rel_err(m_t, f_t, 1e-6) < 1e-12 and rel_err(m_n, f_n, 1e-6) < 1e-12


@pytest.mark.parametrize("mech, state, th_p, th_1, off", grid())
def test_eq21_from_printed_pieces_is_gradient_of_V(designs, mech, state, th_p, th_1, off):
    p = designs[mech]
    l_q = l_q_frozen(p)
    rho0 = rho0_at(th_p, th_1, p, off)
    k = kin(th_p, th_1, p, l_q)
    tau_psi, tau_lam, tau_rho = pf.joint_torques(th_p, th_1, rho0, p, p[I_THP0], p[I_TH10])
    f_t, f_n = printed_forces(th_p, th_1, p, state, l_q)
    S = pf.statics_eq21(tau_psi, pf.H_eq15(th_p, th_1, p), tau_rho, pf.G_eq13(th_1, p), tau_lam,
                        k["J_n"], f_n, k["J_t"], f_t)
    fd = fd_psi(lambda a, b: statics.potential_energy(a, b, rho0, p, state, l_q), (th_p, th_1))
    assert rel_err(S, fd, 1e-9) < RTOL
    assert rel_err(statics.residual(th_p, th_1, rho0, p, state, l_q), S, 1e-9) < 1e-10


# ==========================================================================
# Eq. (22): normal forces at equilibrium, and the sign of the conditions (E4)
# ==========================================================================
def polish(psi, rho0, p, state, l_q):
    """Newton on the model's S and K_M until |S| stops decreasing (to ~1e-16 N*m)."""
    psi = np.array(psi, float)
    best = np.inf
    for _ in range(20):
        S = np.array(statics.residual(psi[0], psi[1], rho0, p, state, l_q))
        if np.max(np.abs(S)) >= best:
            break
        best = np.max(np.abs(S))
        psi = psi - np.linalg.solve(stiffness.generalized_stiffness(psi[0], psi[1], rho0, p, state, l_q), S)
    return psi


@pytest.fixture(scope="module")
def equilibria(designs):
    """KSM equilibria (mech, rho0, th_p, th_1, state, l_q) in states 1 and 2, a c b."""
    out = []
    for mech in MECHS:
        p = designs[mech]
        sweep = api.ksm_sweep(p, np.linspace(0.015, 0.035, 21))
        for state in (1, 2):
            rows = sweep.grid_only().rows
            rows = rows[rows[:, 3] == state]
            for r in rows[[1, -1]]:
                psi = polish(r[1:3], r[0], p, state, r[4])
                out.append((mech, r[0], psi[0], psi[1], state, r[4]))
    return out


def eq22_at(p, rho0, th_p, th_1, state, l_q):
    """Printed Eq. (22) at an equilibrium, with the l_q of the second contact in J_n."""
    l_q_n = l_q if state == 2 else l_q_frozen(p)  # any l_q > 0: f_nq = 0 in state 1
    k = kin(th_p, th_1, p, l_q_n)
    tau_psi, tau_lam, tau_rho = pf.joint_torques(th_p, th_1, rho0, p, p[I_THP0], p[I_TH10])
    f_t, f_n = printed_forces(th_p, th_1, p, state, l_q)
    f_n22 = pf.normal_forces_eq22(tau_psi, pf.H_eq15(th_p, th_1, p), tau_rho, pf.G_eq13(th_1, p),
                                  tau_lam, k["J_t"], f_t, k["J_n"])
    return f_n22, f_n


def test_eq22_normal_forces_equal_the_contact_law_at_equilibrium(designs, equilibria):
    for mech, rho0, th_p, th_1, state, l_q in equilibria:
        p = designs[mech]
        f_n22, f_n = eq22_at(p, rho0, th_p, th_1, state, l_q)
        assert rel_err(f_n22, f_n, 1e-3) < RTOL, (mech, rho0, state)
        model = statics.ejection_normal_forces(th_p, th_1, rho0, p, state, l_q)
        assert rel_err(model, f_n, 1e-3) < RTOL, (mech, rho0, state)


def test_eq22_printed_sign_rejects_every_held_grasp(designs, equilibria):
    """E4: at every KSM equilibrium the object is squeezed (dn_i > 0), so
    f_ni = -k_i dn_i < 0 and the printed f_ni >= 0 fails; the model's margin -f_ni > 0."""
    for mech, rho0, th_p, th_1, state, l_q in equilibria:
        p = designs[mech]
        f_n22, _ = eq22_at(p, rho0, th_p, th_1, state, l_q)
        k = kin(th_p, th_1, p, l_q)
        dn_p = (pf.Q_eq17(th_p, 0.0)[0] @ (k["x_p"] - [p[I_XPC], p[I_YPC]]))[1]
        assert dn_p > 0 and f_n22[0] < -1e-3, (mech, rho0, state)
        if state == 2:
            dn_q = (pf.Q_eq17(th_p, k["th_q"])[1] @ (k["x_q"] - [p[I_XQC], p[I_YQC]]))[1]
            assert dn_q > 0 and f_n22[1] < -1e-3, (mech, rho0, state)
        assert not pf.no_ejection_printed(f_n22[0], f_n22[1] if state == 2 else 0.0)
        margin = -np.array(statics.ejection_normal_forces(th_p, th_1, rho0, p, state, l_q))
        assert margin[0] > 0 and (state == 1 or margin[1] > 0)


# ==========================================================================
# Eq. (23): K_l (E10)
# ==========================================================================
def gen_force_lambda(a, b, p):
    """G^T tau_lambda [N*m] from Eqs. (12), (13)."""
    _, tau_lam, _ = pf.joint_torques(a, b, 0.0, p, p[I_THP0], p[I_TH10])
    return pf.G_eq13(b, p).T @ tau_lam


@pytest.mark.parametrize("th_p, th_1, off", PSIS)
def test_eq23_K_l_total_derivative_reading_passes(designs, th_p, th_1, off):
    p = designs["c"]  # k_2..k_4 = 0 in a and b, so K_l = 0 there
    fd = fd_psi(lambda a, b: gen_force_lambda(a, b, p), (th_p, th_1))
    K = pf.dependent_stiffness_eq23(th_1, p, "total")
    assert rel_err(K, fd, 1e-9) < RTOL
    assert np.all(K[:, 0] == 0) and np.all(K[0, :] == 0) and abs(K[1, 1]) > 1e-6  # bottom-right only
    model = stiffness.stiffness_terms(th_p, th_1, rho0_at(th_p, th_1, p, off), p, 0, 0.0)[1]
    assert rel_err(model, fd, 1e-9) < RTOL


@pytest.mark.parametrize("th_p, th_1, off", PSIS)
def test_eq23_K_l_with_G_held_fixed_misses_the_prestress_term(designs, th_p, th_1, off):
    p = designs["c"]
    fd = fd_psi(lambda a, b: gen_force_lambda(a, b, p), (th_p, th_1))
    assert rel_err(pf.dependent_stiffness_eq23(th_1, p, "fixed_G"), fd, 1e-9) > 0.01


# ==========================================================================
# Eq. (24): K_Et (E11) and K_En (E12)
# ==========================================================================
def fd_contact_terms(th_p, th_1, p, state, l_q, source):
    """FD of -J_t^T f_t and -J_n^T f_n [N*m/rad]: ``source`` "model" (local_contact_forces,
    local_jacobians) or "printed" (Eqs. 16, 19, 20)."""
    def terms(a, b):
        if source == "model":
            f_t, f_n = model_forces(a, b, p, state, l_q)
            J_t, J_n = model_local_jacobians(a, b, p, l_q)
        else:
            f_t, f_n = printed_forces(a, b, p, state, l_q)
            k = kin(a, b, p, l_q)
            J_t, J_n = k["J_t"], k["J_n"]
        return np.array([-J_t.T @ f_t, -J_n.T @ f_n])
    fd = fd_psi(terms, (th_p, th_1))
    return fd[0], fd[1]


def printed_contact_stiffness(th_p, th_1, p, state, l_q, corrected=False):
    """(K_Et, K_En) from Eq. (24) as printed (K_Et = printed K_Et^T transposed), or with E11, E12 fixed."""
    k = kin(th_p, th_1, p, l_q)
    f_t, f_n = printed_forces(th_p, th_1, p, state, l_q)
    kp, kq = contact_k(p, state)
    K_EtT = pf.tangential_stiffness_T_eq24(th_p, k["th_q"], k["eta"], f_t[1], kq, p, use_qc=corrected)
    deta = fq.four_bar_derivatives(th_1, p)[1][0] if corrected else None
    K_En = pf.normal_stiffness_eq24(th_p, k["th_q"], k["th_2"], k["th_3"], k["eta"], f_n[1], kp, kq, p, l_q,
                                    deta=deta)
    return K_EtT.T, K_En


FLOOR_K = 1e-5  # [N*m/rad] entries below this are compared absolutely (1 % of k_1 = 1e-3 N*m/rad)


@pytest.mark.parametrize("mech, state, th_p, th_1, off", grid())
def test_eq24_models_K_Et_K_En_match_fd_of_tangential_and_normal_terms(designs, mech, state, th_p, th_1, off):
    p = designs[mech]
    l_q = l_q_frozen(p)
    fd_t, fd_n = fd_contact_terms(th_p, th_1, p, state, l_q, "model")
    _, _, _, K_Et, K_En = stiffness.stiffness_terms(th_p, th_1, rho0_at(th_p, th_1, p, off), p, state, l_q)
    assert rel_err(K_Et, fd_t, FLOOR_K) < RTOL
    assert rel_err(K_En, fd_n, FLOOR_K) < RTOL
    # The printed pieces (Eqs. 16, 19, 20) give the same terms.
    pr_t, pr_n = fd_contact_terms(th_p, th_1, p, state, l_q, "printed")
    assert rel_err(pr_t, fd_t, FLOOR_K) < RTOL and rel_err(pr_n, fd_n, FLOOR_K) < RTOL


@pytest.mark.parametrize("mech, th_p, th_1, off", [(m, *c) for m in MECHS for c in PSIS])
def test_eq24_K_Et_printed_uses_p_c_where_q_c_belongs(designs, mech, th_p, th_1, off):
    """E11: K_Et^T as printed has (x_pc, y_pc) in both entries; with (x_qc, y_qc) it matches FD."""
    p = designs[mech]
    l_q = l_q_frozen(p)
    fd_t, _ = fd_contact_terms(th_p, th_1, p, 2, l_q, "printed")
    printed, _ = printed_contact_stiffness(th_p, th_1, p, 2, l_q)
    fixed, _ = printed_contact_stiffness(th_p, th_1, p, 2, l_q, corrected=True)
    assert rel_err(printed, fd_t, FLOOR_K) > 0.1
    assert rel_err(fixed, fd_t, FLOOR_K) < RTOL
    # The label K_Et^T is right: the matrix itself (not transposed) is not K_Et.
    assert rel_err(fixed.T, fd_t, FLOOR_K) > 0.1
    assert np.all(fd_t[1] == 0.0)  # -J_t^T f_t has no th_1 component: J_t's th_1 column is 0


@pytest.mark.parametrize("mech, th_p, th_1, off", [(m, *c) for m in MECHS for c in PSIS])
def test_eq24_K_En_D_E_F_pass_G_has_a_wrong_deta(designs, mech, th_p, th_1, off):
    """E12: D, E, F of K_En as printed match FD; G does not, because its factor
    a s_2 (c + a c_23 - b c_3)/(b c s_3^2) is not d eta/d th_1. With d eta/d th_1 it matches."""
    p = designs[mech]
    l_q = l_q_frozen(p)
    _, fd_n = fd_contact_terms(th_p, th_1, p, 2, l_q, "printed")
    _, printed = printed_contact_stiffness(th_p, th_1, p, 2, l_q)
    _, fixed = printed_contact_stiffness(th_p, th_1, p, 2, l_q, corrected=True)
    entries = [(0, 0), (0, 1), (1, 0)]
    assert max(rel_err(printed[ij], fd_n[ij], FLOOR_K) for ij in entries) < RTOL
    assert rel_err(printed[1, 1], fd_n[1, 1], FLOOR_K) > 1e-3
    assert rel_err(fixed, fd_n, FLOOR_K) < RTOL
    th_2, th_3, _ = pf.four_bar_eq12(th_1, p)
    deta_fd = d_central(lambda t: pf.eta_printed(*pf.four_bar_eq12(t, p)[:2], p), th_1)
    assert fq.four_bar_derivatives(th_1, p)[1][0] == pytest.approx(float(deta_fd), rel=RTOL)
    assert abs(pf.deta_printed(th_2, th_3, p) / deta_fd - 1) > 1.0


@pytest.mark.parametrize("mech, state, th_p, th_1, off", grid(states=(0, 1)))
def test_eq24_printed_K_Et_K_En_pass_without_the_second_contact(designs, mech, state, th_p, th_1, off):
    """With k_q = 0 and f_q = 0 the misprinted terms vanish: Eq. (24) as printed is right in states 0, 1."""
    p = designs[mech]
    l_q = l_q_frozen(p)
    fd_t, fd_n = fd_contact_terms(th_p, th_1, p, state, l_q, "printed")
    K_Et, K_En = printed_contact_stiffness(th_p, th_1, p, state, l_q)
    assert rel_err(K_Et, fd_t, FLOOR_K) < RTOL and rel_err(K_En, fd_n, FLOOR_K) < RTOL


# ==========================================================================
# Eq. (25), K_M and T (Sect. 3.2.6)
# ==========================================================================
@pytest.mark.parametrize("mech, th_p, th_1, off", [(m, *c) for m in MECHS for c in PSIS])
def test_eq25_K_rho_matches_fd(designs, mech, th_p, th_1, off):
    p = designs[mech]
    rho0 = rho0_at(th_p, th_1, p, off)

    def act_force(a, b):
        return pf.H_eq15(a, b, p) * p[I_KRHO] * (pf.rho_eq14(a, b, p) - rho0)
    fd = fd_psi(act_force, (th_p, th_1))
    H = pf.H_eq15(th_p, th_1, p)
    d2rho = fd_psi(lambda a, b: pf.H_eq15(a, b, p), (th_p, th_1))
    K = pf.actuator_stiffness_eq25(H, d2rho, p[I_KRHO] * (pf.rho_eq14(th_p, th_1, p) - rho0), p[I_KRHO])
    assert rel_err(K, fd, FLOOR_K) < RTOL
    model = stiffness.stiffness_terms(th_p, th_1, rho0, p, 0, 0.0)[2]
    assert rel_err(model, fd, FLOOR_K) < RTOL


def printed_K_M(th_p, th_1, rho0, p, state, l_q, corrected):
    """K_M = K_psi + K_l + K_rho + K_Et + K_En from the printed formulas (E10-E12 fixed if ``corrected``)."""
    H = pf.H_eq15(th_p, th_1, p)
    hpp, hp1, h11 = fq.actuator_hessian(th_p, th_1, p)
    K_rho = pf.actuator_stiffness_eq25(H, [[hpp, hp1], [hp1, h11]],
                                       p[I_KRHO] * (pf.rho_eq14(th_p, th_1, p) - rho0), p[I_KRHO])
    K_l = pf.dependent_stiffness_eq23(th_1, p, "total" if corrected else "fixed_G")
    K_Et, K_En = printed_contact_stiffness(th_p, th_1, p, state, l_q, corrected)
    return pf.joint_stiffness(p) + K_l + K_rho + K_Et + K_En


@pytest.mark.parametrize("mech, state, th_p, th_1, off", grid())
def test_K_M_is_the_hessian_of_V(designs, mech, state, th_p, th_1, off):
    p = designs[mech]
    l_q = l_q_frozen(p)
    rho0 = rho0_at(th_p, th_1, p, off)
    hess = fd_hessian(lambda a, b: statics.potential_energy(a, b, rho0, p, state, l_q), (th_p, th_1))
    terms = stiffness.stiffness_terms(th_p, th_1, rho0, p, state, l_q)
    K_M = stiffness.generalized_stiffness(th_p, th_1, rho0, p, state, l_q)
    assert rel_err(K_M, hess, FLOOR_K) < RTOL
    fd_S = fd_psi(lambda a, b: statics.residual(a, b, rho0, p, state, l_q), (th_p, th_1))
    assert rel_err(K_M, fd_S, FLOOR_K) < RTOL
    assert rel_err(sum(terms), K_M, FLOOR_K) < 1e-12
    assert rel_err(printed_K_M(th_p, th_1, rho0, p, state, l_q, True), hess, FLOOR_K) < RTOL


@pytest.mark.parametrize("mech", MECHS)
def test_K_M_from_the_printed_formulas_is_wrong_with_both_contacts(designs, mech):
    """E11 + E12 (+ E10 for c): K_M summed from Eq. (24) as printed misses the Hessian of V."""
    p = designs[mech]
    l_q = l_q_frozen(p)
    th_p, th_1, off = PSIS[1]
    rho0 = rho0_at(th_p, th_1, p, off)
    hess = fd_hessian(lambda a, b: statics.potential_energy(a, b, rho0, p, 2, l_q), (th_p, th_1))
    K_printed = printed_K_M(th_p, th_1, rho0, p, 2, l_q, False)
    assert rel_err(K_printed, hess, FLOOR_K) > 1.0
    # ... and is not even symmetric, as a Hessian must be.
    assert abs(K_printed[0, 1] - K_printed[1, 0]) > 0.5 * np.max(np.abs(hess))


def test_transmission_is_dpsi_drho0_along_the_equilibrium(designs, equilibria):
    h = 1e-4  # [m]: psi is known to |S|/K_M ~ 1e-15 rad, T_1 dpsi ~ 1e-8 rad
    for mech, rho0, th_p, th_1, state, l_q in equilibria:
        p = designs[mech]

        def psi_at(r):
            return polish((th_p, th_1), r, p, state, l_q)
        fd = d_central(psi_at, rho0, h)
        K_M = stiffness.generalized_stiffness(th_p, th_1, rho0, p, state, l_q)
        T = pf.transmission_printed(K_M, pf.H_eq15(th_p, th_1, p), p[I_KRHO])
        assert rel_err(T, fd, 1e-9) < RTOL, (mech, rho0, state)
        assert rel_err(stiffness.transmission(th_p, th_1, rho0, p, state, l_q), T, 1e-9) < 1e-12


# ==========================================================================
# Sect. 3.3.2: units (E7), the stiffness list (E8), "k_p (rho - rho0)" (E13)
# ==========================================================================
def stage_lag(p):
    """max |rho - rho0| [m] while only the first contact holds, rho0 from 15 to 35 mm."""
    sweep = api.ksm_sweep(p, np.linspace(0.015, 0.035, 201))
    first = sweep["contact_state"] == 1
    return float(np.max(np.abs(sweep["rho"] - sweep["rho0"])[first])), sweep


def test_stiffness_units_read_as_N_mm_per_rad(designs):
    """E7: read as N*m/rad, k_1 = 1 makes rho lag rho0 by > 10 mm while the second
    phalanx closes (Fig. 4 says rho = rho0 until the object is grasped); as N*mm/rad by < 0.1 mm."""
    p_mm = designs["a"]
    lag_mm, sweep_mm = stage_lag(p_mm)
    p_m = p_mm.copy()
    p_m[I_K1] = 1.0  # N*m/rad
    lag_m, sweep_m = stage_lag(p_m)
    assert lag_mm < 1e-4 and lag_m > 1e-2
    assert np.any(sweep_mm["contact_state"] == 2)
    assert not np.any(sweep_m["contact_state"] == 2)  # the object is never grasped by 35 mm


def test_second_k_p_of_the_list_is_not_the_joint_stiffness(designs):
    """E8: "k_p = 0, ..., k_1 = 1, k_p = 10^3": read as the joint's k_p (10^3 N*mm/rad),
    the finger cannot even start the 15-35 mm sweep (th_1 leaves the workspace at 15 mm);
    read as k_rho = 10^3 N/m it closes with both contacts inside the sweep."""
    p = designs["a"].copy()
    p[I_KP] = 1.0  # 10^3 N*mm/rad
    with pytest.raises(WorkspaceExit) as exit_:
        api.ksm_sweep(p, np.linspace(0.015, 0.035, 21))
    assert exit_.value.rho0 == pytest.approx(0.015)
    events = api.ksm_sweep(designs["a"], np.linspace(0.015, 0.035, 21)).events
    assert designs["a"][I_KRHO] == 1e3 and events[:, 0] == pytest.approx([0.0216374, 0.0256632], abs=1e-7)


def test_force_on_the_object_is_k_rho_not_k_p(designs):
    """E13: with both contacts the force "k_p (rho - rho0)" on the object is
    tau_rho = k_rho (rho - rho0) = -9.38 N at 35 mm, while k_p = 0 in mechanism a."""
    p = designs["a"]
    sweep = api.ksm_sweep(p, np.linspace(0.015, 0.035, 41))
    last = -1
    assert sweep["contact_state"][last] == 2
    tau = sweep["tau_rho"][last]
    assert tau == pytest.approx(p[I_KRHO] * (sweep["rho"][last] - sweep["rho0"][last]), rel=1e-12)
    assert tau == pytest.approx(-9.382, abs=1e-3)  # [N]: the spring is compressed against the object
    assert min(math.hypot(sweep["f_tp"][last], sweep["f_np"][last]),
               math.hypot(sweep["f_tq"][last], sweep["f_nq"][last])) > 0.9  # [N] on the object
    assert p[I_KP] * (sweep["rho"][last] - sweep["rho0"][last]) == 0.0
