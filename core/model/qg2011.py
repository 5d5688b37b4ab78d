"""Everything specific to the paper's 2-DOF finger (Sects. 3.1-3.2.3).

This is the only module that knows the finger's geometry. It provides, at a
configuration psi = (th_p, th_1), the quantities the general formulation of
Section 2 needs (``core/model/statics.py``, ``stiffness.py``):

* dependent joints lambda = (th_2, th_3, th_4), G = d lambda / d psi and its
  second derivatives (four-bar, Eqs. 12-13);
* the actuated coordinate rho, H = d rho / d psi and d2 rho / d psi2 (Eqs. 14-15);
* the contact points x_p, x_q, their Jacobians and second derivatives, and the
  angle of each phalanx's local frame (Eqs. 16-18);
* the contact rule of Sect. 3.3.1 and the event functions it is made of.

Another finger is added as another module with the same functions, bound in
``core/model/mechanism.py``; the solvers do not change.

Units: lengths [m], angles [rad]. ``p`` is the design vector of ``design.py``.
"""
from __future__ import annotations

import math

import numpy as np

from .design import (
    I_A, I_B, I_C, I_D, I_D1, I_E, I_G, I_K1, I_K2,
    I_K3, I_K4, I_KCP, I_KCQ, I_KP, I_KRHO, I_L, I_LP, I_M, I_PHI, I_R1, I_TH10,
    I_TH20, I_TH30, I_TH40, I_THP0, I_THPC, I_XPC, I_XQC, I_YPC, I_YQC,
    I_COS_B, I_COS_GA, I_SIN_B, I_SIN_GA,
)
from .jit import acos, njit, sqrt
from .workspace import (
    W_ANCHOR, W_DFRAME, W_DG, W_DH, W_DJ, W_FRAME, W_FRAME_CS, W_G, W_H, W_J, W_KACT, W_KCON, W_KLAM,
    W_KPSI, W_LAM, W_LAM0, W_PSI0, W_RHO, W_X, N_KTERMS, N_VEC, field_sizes,
)

N_PSI = 2  # generalized coordinates psi = (th_p, th_1)
N_LAM = 3  # dependent four-bar joints lambda = (th_2, th_3, th_4)
N_ACT = 1  # actuated coordinates: rho
N_CONTACT = 2  # contact p (first phalanx), contact q (second phalanx)

# Contact states of Sect. 3.3.1.
NO_CONTACT, FIRST_CONTACT, BOTH_CONTACTS = 0, 1, 2



# --------------------------------------------------------------------------
# Four-bar linkage (Sect. 3.2.1)
# --------------------------------------------------------------------------
@njit(cache=True)
def diagonal_length(th_1, p):
    """Diagonal r = sqrt(a^2 + d^2 - 2 a d cos th_1) of the four-bar [m] (Sect. 3.2.1)."""
    return _diagonal_from_cos(math.cos(th_1), p)


@njit(cache=True, inline='always')
def _diagonal_from_cos(c1, p):
    """``diagonal_length`` from c1 = cos th_1."""
    a, d = p[I_A], p[I_D]
    return sqrt(a * a + d * d - 2.0 * a * d * c1)


@njit(cache=True)
def four_bar_workspace(p):
    """Range (th_1_min, th_1_max) [rad] where Eq. (12) holds.

    Eq. (12) needs both triangles (a, d, r) and (b, c, r) to exist:
    max(|c - b|, |a - d|) <= r <= min(b + c, a + d). The paper prints
    0.9818 <= th_1 <= 1.8177; the stated lengths give about 0.922..1.797
    (reading R7 of ``docs/reading.md``).
    """
    a, b, c, d = p[I_A], p[I_B], p[I_C], p[I_D]
    r_lo = max(abs(c - b), abs(a - d))
    r_hi = min(b + c, a + d)
    lo = acos(min(1.0, max(-1.0, (a * a + d * d - r_lo * r_lo) / (2.0 * a * d))))
    hi = acos(min(1.0, max(-1.0, (a * a + d * d - r_hi * r_hi) / (2.0 * a * d))))
    return lo, hi


@njit(cache=True, inline='always')
def _four_bar_cosines(r, p):
    """Cosines of the five triangle angles of Eq. (12) at diagonal r:
    th_2 = acos(u_A) + acos(u_B), th_3 = acos(u_C), th_4 = acos(u_D) + acos(u_E)."""
    a, b, c, d = p[I_A], p[I_B], p[I_C], p[I_D]
    return ((r * r + a * a - d * d) / (2 * a * r), (b * b + r * r - c * c) / (2 * b * r),
            (b * b + c * c - r * r) / (2 * b * c),
            (r * r + c * c - b * b) / (2 * c * r), (d * d + r * r - a * a) / (2 * d * r))


@njit(cache=True, inline='always')
def _four_bar_angles(uA, uB, uC, uD, uE):
    """(th_2, th_3, th_4) [rad] from ``_four_bar_cosines``, Eq. (12)."""
    return acos(uA) + acos(uB), acos(uC), acos(uD) + acos(uE)


@njit(cache=True)
def four_bar(th_1, p):
    """Dependent angles (th_2, th_3, th_4) [rad] of the four-bar, Eq. (12).

    Valid inside ``four_bar_workspace``; NaN outside (acos of |x| > 1).
    """
    uA, uB, uC, uD, uE = _four_bar_cosines(diagonal_length(th_1, p), p)
    return _four_bar_angles(uA, uB, uC, uD, uE)


@njit(cache=True)
def loop_matrices(th_1, th_2, th_3, p):
    """S_psi (3x2) and S_lambda (3x3) of the instantaneous loop constraint, Eq. (13) [m, 1]."""
    a, b, c = p[I_A], p[I_B], p[I_C]
    s1, c1 = math.sin(th_1), math.cos(th_1)
    s12, c12 = math.sin(th_1 + th_2), math.cos(th_1 + th_2)
    s123, c123 = math.sin(th_1 + th_2 + th_3), math.cos(th_1 + th_2 + th_3)
    S_psi = np.zeros((3, 2))
    S_psi[0, 1] = -a * s1 + b * s12 - c * s123
    S_psi[1, 1] = a * c1 - b * c12 + c * c123
    S_psi[2, 1] = 1.0
    S_lam = np.array([
        [b * s12 - c * s123, -c * s123, 0.0],
        [-b * c12 + c * c123, c * c123, 0.0],
        [1.0, 1.0, 1.0],
    ])
    return S_psi, S_lam


@njit(cache=True, error_model="numpy")
def four_bar_jacobian(th_1, th_2, th_3, p):
    """d(th_2, th_3, th_4)/d th_1 [1] from G = -S_lambda^-1 S_psi, Eq. (13).

    Solved by Cramer's rule on the two position rows, then the angle-sum row.
    (The column of G for th_p is zero: the four-bar does not depend on th_p.)
    """
    a, b, c = p[I_A], p[I_B], p[I_C]
    s1, c1 = math.sin(th_1), math.cos(th_1)
    s12, c12 = math.sin(th_1 + th_2), math.cos(th_1 + th_2)
    s123, c123 = math.sin(th_1 + th_2 + th_3), math.cos(th_1 + th_2 + th_3)
    m11, m12 = b * s12 - c * s123, -c * s123
    m21, m22 = -b * c12 + c * c123, c * c123
    r1 = -(-a * s1 + b * s12 - c * s123)
    r2 = -(a * c1 - b * c12 + c * c123)
    det = m11 * m22 - m12 * m21
    g2 = (r1 * m22 - m12 * r2) / det
    g3 = (m11 * r2 - m21 * r1) / det
    return g2, g3, -1.0 - g2 - g3


@njit(cache=True)
def eta(th_2, th_3, p):
    """eta = d th_q / d th_1 = (a sin(th_2 + th_3) - b sin th_3) / (b sin th_3) [1], Sect. 3.2.3 (after Eq. 18)."""
    a, b = p[I_A], p[I_B]
    return (a * math.sin(th_2 + th_3) - b * math.sin(th_3)) / (b * math.sin(th_3))


@njit(cache=True, error_model="numpy")
def _acos_chain(u, du, ddu):
    """First and second derivative of acos(u(x)) from u, u', u''.

    Infinite at |u| = 1 (a workspace boundary); ``error_model="numpy"`` makes
    that an inf for ``fill_kinematics`` to reject instead of an exception."""
    w = 1.0 - u * u
    sw = sqrt(w)
    return -du / sw, -ddu / sw - u * du * du / (w * sw)


@njit(cache=True)
def _ratio_terms(r, dr, ddr, X, K):
    """u = r/(2X) + K/(2X r) with its x-derivatives, given r(x), r', r''."""
    u = r / (2 * X) + K / (2 * X * r)
    u_r = 1 / (2 * X) - K / (2 * X * r * r)
    u_rr = K / (X * r * r * r)
    return u, u_r * dr, u_rr * dr * dr + u_r * ddr


@njit(cache=True, inline='always', error_model="numpy")
def _four_bar_closed_form(c1, s1, p):
    """Eq. (12) and its first and second th_1-derivatives from cos, sin th_1, sharing one diagonal r.

    Returns (r [m], (th_2, th_3, th_4) [rad], first [1], second [1/rad]); the
    angles are ``four_bar``'s to the bit. Derivatives by the chain rule through
    r(th_1) (see ``four_bar_derivatives``).
    """
    a, b, c, d = p[I_A], p[I_B], p[I_C], p[I_D]
    r = _diagonal_from_cos(c1, p)
    dr = a * d * s1 / r
    ddr = (a * d * c1 - dr * dr) / r
    uA, uB, uC, uD, uE = _four_bar_cosines(r, p)
    dA = _ratio_terms(r, dr, ddr, a, a * a - d * d)
    dB = _ratio_terms(r, dr, ddr, b, b * b - c * c)
    dD = _ratio_terms(r, dr, ddr, c, c * c - b * b)
    dE = _ratio_terms(r, dr, ddr, d, d * d - a * a)
    A1, A2 = _acos_chain(uA, dA[1], dA[2])
    B1, B2 = _acos_chain(uB, dB[1], dB[2])
    C1, C2 = _acos_chain(uC, -r * dr / (b * c), -(dr * dr + r * ddr) / (b * c))
    D1, D2 = _acos_chain(uD, dD[1], dD[2])
    E1, E2 = _acos_chain(uE, dE[1], dE[2])
    return r, _four_bar_angles(uA, uB, uC, uD, uE), (A1 + B1, C1, D1 + E1), (A2 + B2, C2, D2 + E2)


@njit(cache=True)
def four_bar_derivatives(th_1, p):
    """First and second derivatives of (th_2, th_3, th_4) w.r.t. th_1 [1, 1/rad].

    Obtained by the chain rule on the closed form Eq. (12) through the diagonal
    r(th_1); the first derivatives equal Eq. (13)'s G (tested), and are what
    ``fill_kinematics`` uses for G (they share the square roots of the
    closed form, where Eq. 13 needs six more sines and cosines). The second
    derivatives feed K_l (Eq. 23) and the Jacobian of x_q.
    """
    _, _, first, second = _four_bar_closed_form(math.cos(th_1), math.sin(th_1), p)
    return first, second


@njit(cache=True, inline='always')
def in_four_bar_workspace(th_1, r, p):
    """Whether th_1 [rad], with diagonal r = r(th_1) [m], is inside ``four_bar_workspace``.

    The same test without its two acos: r(th_1) increases on (0, pi), so
    th_1_min < th_1 < th_1_max there is r_min < r < r_max.
    """
    a, b, c, d = p[I_A], p[I_B], p[I_C], p[I_D]
    return 0.0 < th_1 < math.pi and max(abs(c - b), abs(a - d)) < r < min(b + c, a + d)


@njit(cache=True)
def distal_angle(th_2, p):
    """th_q = th_2 + phi - pi [rad], Sect. 3.2: the second phalanx relative to the first."""
    return th_2 + p[I_PHI] - math.pi


# --------------------------------------------------------------------------
# Actuation loop (Sect. 3.2.2)
# --------------------------------------------------------------------------
@njit(cache=True, inline='always')
def _actuator_angles_from(c_p, s_p, c_1, s_1, p):
    """``_actuator_angles`` from cos, sin of th_p and th_1, rotated by the constant
    offsets (cos, sin of gamma - alpha and beta are in ``p``)."""
    cp = c_p * p[I_COS_GA] - s_p * p[I_SIN_GA]  # th'_p = th_p + (gamma - alpha)
    sp = s_p * p[I_COS_GA] + c_p * p[I_SIN_GA]
    c1 = c_1 * p[I_COS_B] + s_1 * p[I_SIN_B]  # th'_1 = th_1 - beta
    s1 = s_1 * p[I_COS_B] - c_1 * p[I_SIN_B]
    return cp, sp, c1, s1, cp * c1 + sp * s1, sp * c1 - cp * s1


@njit(cache=True)
def _actuator_angles(th_p, th_1, p):
    """cos and sin of th'_p = th_p - alpha + gamma, th'_1 = th_1 - beta and th'_p - th'_1 (Eq. 14)."""
    return _actuator_angles_from(math.cos(th_p), math.sin(th_p), math.cos(th_1), math.sin(th_1), p)


@njit(cache=True)
def _actuator_terms_from(cp, sp, c1, s1, cd, sd, p):
    """rho^2 and its first and second partial derivatives w.r.t. (th_p, th_1), from ``_actuator_angles``."""
    r1, d1, l = p[I_R1], p[I_D1], p[I_L]
    q = r1 * r1 + d1 * d1 + l * l + 2 * d1 * r1 * c1 - 2 * r1 * l * cp - 2 * d1 * l * cd
    q_p = 2 * r1 * l * sp + 2 * d1 * l * sd
    q_1 = -2 * d1 * r1 * s1 - 2 * d1 * l * sd
    q_pp = 2 * r1 * l * cp + 2 * d1 * l * cd
    q_p1 = -2 * d1 * l * cd
    q_11 = -2 * d1 * r1 * c1 + 2 * d1 * l * cd
    return q, q_p, q_1, q_pp, q_p1, q_11


@njit(cache=True)
def _actuator_terms(th_p, th_1, p):
    """rho^2 and its first and second partial derivatives w.r.t. (th_p, th_1)."""
    cp, sp, c1, s1, cd, sd = _actuator_angles(th_p, th_1, p)
    return _actuator_terms_from(cp, sp, c1, s1, cd, sd, p)


@njit(cache=True)
def _actuator_jacobian_from(rho, sp, s1, sd, p):
    """H^T of Eq. (15) from rho and the sines of ``_actuator_angles``."""
    r1, d1, l = p[I_R1], p[I_D1], p[I_L]
    h_p = l / rho * (r1 * sp + d1 * sd)
    h_1 = -d1 / rho * (r1 * s1 + l * sd)
    return h_p, h_1


@njit(cache=True)
def _actuator_hessian_from(q, q_p, q_1, q_pp, q_p1, q_11):
    """d2 rho / d psi2 from q = rho^2 and its derivatives: rho_ij = q_ij/(2 rho) - rho_i rho_j / rho."""
    rho = sqrt(q)
    h_p, h_1 = q_p / (2 * rho), q_1 / (2 * rho)
    return (q_pp / (2 * rho) - h_p * h_p / rho,
            q_p1 / (2 * rho) - h_p * h_1 / rho,
            q_11 / (2 * rho) - h_1 * h_1 / rho)


@njit(cache=True)
def actuator_length(th_p, th_1, p):
    """Actuated coordinate rho(th_p, th_1) [m], Eq. (14).

    rho = sqrt(r_1^2 + d_1^2 + l^2 + 2 d_1 r_1 cos th'_1 - 2 r_1 l cos th'_p
               - 2 d_1 l cos(th'_p - th'_1)), th'_p = th_p - alpha + gamma,
    th'_1 = th_1 - beta.
    """
    return sqrt(_actuator_terms(th_p, th_1, p)[0])


@njit(cache=True)
def actuator_jacobian(th_p, th_1, p):
    """H^T = (d rho/d th_p, d rho/d th_1) [m/rad], Eq. (15):
    h_p = l/rho (r_1 sin th'_p + d_1 sin(th'_p - th'_1)),
    h_1 = -d_1/rho (r_1 sin th'_1 + l sin(th'_p - th'_1))."""
    cp, sp, c1, s1, cd, sd = _actuator_angles(th_p, th_1, p)
    rho = sqrt(_actuator_terms_from(cp, sp, c1, s1, cd, sd, p)[0])
    return _actuator_jacobian_from(rho, sp, s1, sd, p)


@njit(cache=True)
def actuator_hessian(th_p, th_1, p):
    """d2 rho / d psi2 [m/rad^2] (needed by K_rho, Eq. 25): rho_ij = q_ij/(2 rho) - rho_i rho_j / rho, q = rho^2."""
    q, q_p, q_1, q_pp, q_p1, q_11 = _actuator_terms(th_p, th_1, p)
    return _actuator_hessian_from(q, q_p, q_1, q_pp, q_p1, q_11)


# --------------------------------------------------------------------------
# Contact points (Sect. 3.2.3)
# --------------------------------------------------------------------------
@njit(cache=True)
def first_contact_angle(p):
    """th_pc = atan2(y_pc, x_pc) [rad], Sect. 3.2.3."""
    return p[I_THPC]


@njit(cache=True)
def second_contact_angle(th_p, p):
    """th_qc(th_p) [rad], relative to the first phalanx (reading R4, docs/reading.md):
    atan2(y_qc - m sin th_p, x_qc - m cos th_p) - th_p.

    The printed formula omits ``- th_p`` (it gives the absolute direction),
    while th_q and x_q in Eq. (16) are relative. Recorded in the errata.
    """
    m = p[I_M]
    return math.atan2(p[I_YQC] - m * math.sin(th_p), p[I_XQC] - m * math.cos(th_p)) - th_p


@njit(cache=True)
def second_contact_distance(th_p, p):
    """l_q = |q_c - m (cos th_p, sin th_p)| [m], Sect. 3.2.3, evaluated at th_p = th_p^q."""
    m = p[I_M]
    return math.hypot(p[I_XQC] - m * math.cos(th_p), p[I_YQC] - m * math.sin(th_p))


@njit(cache=True)
def _contact_points_from(cp, sp, cpq, spq, p, l_q):
    """Eq. (16) from c_p, s_p = cos, sin th_p and c_pq, s_pq = cos, sin (th_p + th_q)."""
    l_p, m = p[I_LP], p[I_M]
    return l_p * cp, l_p * sp, m * cp + l_q * cpq, m * sp + l_q * spq


@njit(cache=True)
def contact_points(th_p, th_q, p, l_q):
    """x_p = l_p (c_p, s_p), x_q = m (c_p, s_p) + l_q (c_pq, s_pq) [m], Eq. (16)."""
    cp, sp = math.cos(th_p), math.sin(th_p)
    cpq, spq = math.cos(th_p + th_q), math.sin(th_p + th_q)
    return _contact_points_from(cp, sp, cpq, spq, p, l_q)


@njit(cache=True)
def local_frame(angle):
    """Rotation Q_i from the base frame to a phalanx's frame (t^i, n^i), Eq. (17)."""
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, s], [-s, c]])


@njit(cache=True)
def local_jacobians(th_p, th_q, eta_, p, l_q):
    """J_p^p and J_q^q [m/rad], Eq. (18): rows (tangential, normal), columns (th_p, th_1).

    J_p^p = [[0, 0], [l_p, 0]],  J_q^q = [[m s_q, 0], [m c_q + l_q, l_q eta]].
    """
    l_p, m = p[I_LP], p[I_M]
    Jp = np.array([[0.0, 0.0], [l_p, 0.0]])
    Jq = np.array([[m * math.sin(th_q), 0.0], [m * math.cos(th_q) + l_q, l_q * eta_]])
    return Jp, Jq


# --------------------------------------------------------------------------
# Contact rule of Sect. 3.3.1 and its event functions
# --------------------------------------------------------------------------
@njit(cache=True)
def wrap_angle(x):
    """x wrapped into (-pi, pi] [rad]."""
    return math.atan2(math.sin(x), math.cos(x))


@njit(cache=True)
def _first_event(th_p, p):
    """th_p - th_pc [rad]: contact p is reached where it crosses 0."""
    return th_p - p[I_THPC]


@njit(cache=True)
def _second_event(th_p, th_1, p):
    """th_q - th_qc(th_p), wrapped [rad]: contact q is reached where it crosses 0."""
    th_2 = four_bar(th_1, p)[0]
    th_q = distal_angle(th_2, p)
    return wrap_angle(th_q - second_contact_angle(th_p, p))


@njit(cache=True)
def event_values(th_p, th_1, p):
    """(th_p - th_pc, th_q - th_qc(th_p)) [rad]: a contact is reached where its value crosses 0."""
    return _first_event(th_p, p), _second_event(th_p, th_1, p)


@njit(cache=True)
def state_of_angles(th_p, th_q, p):
    """Contact state of Sect. 3.3.1 from the phalanx angles (th_p, th_q) [rad].

    0 if th_p < th_pc; else 2 if th_q >= th_qc(th_p), else 1. th_q - th_qc is an
    angle wrapped to (-pi, pi]: only a phalanx that has turned less than a
    quarter turn past q_c touches it; past that the line meets q_c's direction
    from behind (the wrap through +-pi), which is no contact.
    """
    if _first_event(th_p, p) < 0.0:
        return NO_CONTACT
    e_q = wrap_angle(th_q - second_contact_angle(th_p, p))
    if e_q < 0.0 or e_q > 0.5 * math.pi:
        return FIRST_CONTACT
    return BOTH_CONTACTS


@njit(cache=True)
def contact_rule(th_p, th_1, p):
    """Contact state of Sect. 3.3.1 at psi = (th_p, th_1), see ``state_of_angles``.

    The four-bar is only solved once th_p >= th_pc.
    """
    if _first_event(th_p, p) < 0.0:
        return NO_CONTACT
    return state_of_angles(th_p, distal_angle(four_bar(th_1, p)[0], p), p)


@njit(cache=True)
def event_index(state, new_state):
    """Which event function (0: th_p - th_pc, 1: th_q - th_qc) a state change crosses."""
    if state == NO_CONTACT or new_state == NO_CONTACT:
        return 0
    return 1


@njit(cache=True)
def state_after(idx, state):
    """Contact state just past a crossing of event function ``idx`` from ``state`` (Sect. 3.3.1)."""
    if idx == 0:
        return FIRST_CONTACT if state == NO_CONTACT else NO_CONTACT
    return BOTH_CONTACTS if state == FIRST_CONTACT else FIRST_CONTACT


@njit(cache=True, inline='always')
def rest_configuration_into(p, psi):
    """psi_0 = (th_p0, th_10) [rad] into ``psi``: the rest angles of the psi joints, where
    the finger starts open (Sect. 3.3.2)."""
    psi[0], psi[1] = p[I_THP0], p[I_TH10]


@njit(cache=True, inline='always')
def torque_scale(p, rho0):
    """k_rho |rho0| l [N*m]: the actuator spring's torque on the finger at rho0 through
    the lever l = |(l_x, l_y)| (Sect. 3.2.2); the scale against which |S| is judged."""
    return p[I_KRHO] * abs(rho0) * p[I_L]


@njit(cache=True)
def frozen_l_q(th_p, th_1, p):
    """l_q to freeze when the second contact is established at (th_p, th_1) [m] (reading R5)."""
    return second_contact_distance(th_p, p)


# --------------------------------------------------------------------------
# What the general formulation needs, filled into a preallocated workspace
# --------------------------------------------------------------------------
_WS_SIZES = field_sizes(N_PSI, N_LAM, N_ACT, N_CONTACT)
_WS_OFFSETS = tuple(sum(_WS_SIZES[:k]) for k in range(len(_WS_SIZES) + 1))
WORKSPACE_SIZE = _WS_OFFSETS[-1]


@njit(cache=True)
def new_workspace():
    """Preallocated arrays for one configuration, in the layout of ``workspace.py``
    (its W_* names, with N_PSI, N_LAM, N_ACT, N_CONTACT of this finger).

    All are views of one zeroed buffer: one allocation per workspace.
    """
    return workspace_views(np.zeros(WORKSPACE_SIZE))


@njit(cache=True)
def workspace_views(buf):
    """The workspace tuple of ``new_workspace`` as views of ``buf`` [WORKSPACE_SIZE].

    Lets a caller keep a workspace alive between calls from Python as one array.
    """
    o = _WS_OFFSETS
    return (
        buf[o[0]:o[1]], buf[o[1]:o[2]].reshape((N_LAM, N_PSI)),
        buf[o[2]:o[3]].reshape((N_LAM, N_PSI, N_PSI)),
        buf[o[3]:o[4]], buf[o[4]:o[5]].reshape((N_ACT, N_PSI)),
        buf[o[5]:o[6]].reshape((N_ACT, N_PSI, N_PSI)),
        buf[o[6]:o[7]].reshape((N_CONTACT, 2)), buf[o[7]:o[8]].reshape((N_CONTACT, 2, N_PSI)),
        buf[o[8]:o[9]].reshape((N_CONTACT, 2, N_PSI, N_PSI)), buf[o[9]:o[10]],
        buf[o[10]:o[11]].reshape((N_CONTACT, N_PSI)),
        buf[o[11]:o[12]], buf[o[12]:o[13]], buf[o[13]:o[14]], buf[o[14]:o[15]], buf[o[15]:o[16]],
        buf[o[16]:o[17]], buf[o[17]:o[18]].reshape((N_CONTACT, 2)),
        buf[o[18]:o[19]].reshape((N_KTERMS, N_PSI, N_PSI)), buf[o[19]:o[20]].reshape((N_VEC, N_PSI)),
        buf[o[20]:o[21]].reshape((N_CONTACT, N_CONTACT + 1)), buf[o[21]:o[22]].reshape((N_CONTACT, 2)),
    )


@njit(cache=True)
def fill_springs(p, state, ws):
    """Joint, actuator and object stiffnesses and rest values into ``ws``.

    Torsional [N*m/rad], linear [N/m], rest angles [rad], anchors [m]. The object
    stiffness of a contact is k_c once it is established and 0 before (Sect. 3.3.1).
    """
    k_psi, psi0, k_lam, lam0 = ws[W_KPSI], ws[W_PSI0], ws[W_KLAM], ws[W_LAM0]
    k_act, k_con, anchor = ws[W_KACT], ws[W_KCON], ws[W_ANCHOR]
    k_psi[0], k_psi[1] = p[I_KP], p[I_K1]
    rest_configuration_into(p, psi0)
    k_lam[0], k_lam[1], k_lam[2] = p[I_K2], p[I_K3], p[I_K4]
    lam0[0], lam0[1], lam0[2] = p[I_TH20], p[I_TH30], p[I_TH40]
    k_act[0] = p[I_KRHO]
    k_con[0] = p[I_KCP] if state >= FIRST_CONTACT else 0.0
    k_con[1] = p[I_KCQ] if state >= BOTH_CONTACTS else 0.0
    anchor[0, 0], anchor[0, 1] = p[I_XPC], p[I_YPC]
    anchor[1, 0], anchor[1, 1] = p[I_XQC], p[I_YQC]


@njit(cache=True, inline='always')
def fill_kinematics(th_p, th_1, p, l_q, ws):
    """Fill the kinematic arrays of ``ws`` at psi = (th_p, th_1) [rad].

    Returns False (and fills nothing) when th_1 is outside the four-bar
    workspace, where Eq. (12) has no solution.
    """
    # Inlined, passing only the 12 kinematic arrays on: a compiled call taking
    # the whole 22-array workspace reference-counts every array it is passed.
    return _fill_kinematics(th_p, th_1, p, l_q, ws[W_LAM], ws[W_G], ws[W_DG], ws[W_RHO], ws[W_H],
                            ws[W_DH], ws[W_X], ws[W_J], ws[W_DJ], ws[W_FRAME], ws[W_DFRAME],
                            ws[W_FRAME_CS])


@njit(cache=True, error_model="numpy")
def _fill_kinematics(th_p, th_1, p, l_q, lam, G, dG, rho, H, dH, x, J, dJ, frame, dframe, frame_cs):
    """``fill_kinematics`` on the workspace's kinematic arrays (W_LAM .. W_DFRAME, W_FRAME_CS).

    Speed (it runs twice per KSM point): one diagonal r serves Eq. (12), its
    derivatives and the workspace test, and G comes from the chain rule (equal
    to Eq. 13, tested) rather than from Eq. 13's six extra sines and cosines.
    The closed form is evaluated before the workspace test (it gives r), hence
    ``error_model="numpy"``: outside, a division by zero is an inf, not an exception.
    """
    c1, s1 = math.cos(th_1), math.sin(th_1)
    r, angles, g, dg = _four_bar_closed_form(c1, s1, p)
    if not in_four_bar_workspace(th_1, r, p):
        return False
    th_2, th_3, th_4 = angles
    lam[0], lam[1], lam[2] = th_2, th_3, th_4
    if not (math.isfinite(g[0]) and math.isfinite(g[1]) and math.isfinite(dg[0])
            and math.isfinite(dg[1]) and math.isfinite(dg[2])):
        return False  # on the workspace boundary to round-off: the linkage is singular
    for k in range(N_LAM):
        G[k, 0], G[k, 1] = 0.0, g[k]
        dG[k, 0, 0], dG[k, 0, 1], dG[k, 1, 0] = 0.0, 0.0, 0.0
        dG[k, 1, 1] = dg[k]
    # Eqs. (14)-(15) and the Hessian of rho, from the same cos, sin of th_p and th_1.
    cp, sp = math.cos(th_p), math.sin(th_p)
    cp_, sp_, c1_, s1_, cd_, sd_ = _actuator_angles_from(cp, sp, c1, s1, p)
    q, q_p, q_1, q_pp, q_p1, q_11 = _actuator_terms_from(cp_, sp_, c1_, s1_, cd_, sd_, p)
    rho[0] = sqrt(q)
    H[0, 0], H[0, 1] = _actuator_jacobian_from(rho[0], sp_, s1_, sd_, p)
    h_pp, h_p1, h_11 = _actuator_hessian_from(q, q_p, q_1, q_pp, q_p1, q_11)
    dH[0, 0, 0], dH[0, 0, 1], dH[0, 1, 0], dH[0, 1, 1] = h_pp, h_p1, h_p1, h_11
    # Contact points, Eq. (16), and their derivatives (psi = (th_p, th_1)).
    th_q = distal_angle(th_2, p)
    eta_, deta = g[0], dg[0]
    l_p, m = p[I_LP], p[I_M]
    cs, ss = math.cos(th_p + th_q), math.sin(th_p + th_q)
    x[0, 0], x[0, 1], x[1, 0], x[1, 1] = _contact_points_from(cp, sp, cs, ss, p, l_q)
    J[0, 0, 0], J[0, 1, 0], J[0, 0, 1], J[0, 1, 1] = -l_p * sp, l_p * cp, 0.0, 0.0
    J[1, 0, 0], J[1, 1, 0] = -m * sp - l_q * ss, m * cp + l_q * cs
    J[1, 0, 1], J[1, 1, 1] = -l_q * eta_ * ss, l_q * eta_ * cs
    dJ[0, :, :, :] = 0.0
    dJ[0, 0, 0, 0], dJ[0, 1, 0, 0] = -l_p * cp, -l_p * sp
    dJ[1, 0, 0, 0], dJ[1, 1, 0, 0] = -m * cp - l_q * cs, -m * sp - l_q * ss
    dJ[1, 0, 0, 1], dJ[1, 1, 0, 1] = -l_q * eta_ * cs, -l_q * eta_ * ss
    dJ[1, 0, 1, 0], dJ[1, 1, 1, 0] = dJ[1, 0, 0, 1], dJ[1, 1, 0, 1]
    dJ[1, 0, 1, 1] = -l_q * eta_ * eta_ * cs - l_q * deta * ss
    dJ[1, 1, 1, 1] = -l_q * eta_ * eta_ * ss + l_q * deta * cs
    # Local frames, Eq. (17): tangent angle th_p (first phalanx), th_p + th_q (second).
    frame[0], frame[1] = th_p, th_p + th_q
    frame_cs[0, 0], frame_cs[0, 1], frame_cs[1, 0], frame_cs[1, 1] = cp, sp, cs, ss
    dframe[0, 0], dframe[0, 1], dframe[1, 0], dframe[1, 1] = 1.0, 0.0, 1.0, eta_
    return True
