"""The formulas of Section 3.2 of Quennouelle & Gosselin 2011 *as printed*.

Test code only (nothing in ``core`` imports it). Each function transcribes one
printed formula of the paper (doi:10.5194/ms-2-73-2011) as literally
as its text allows, so that ``tests/test_printed_formulas.py`` can
hold it against central finite differences of the closed forms and of the
total potential energy V, and against the model (``core.model``). Where the
printed form is a misprint, the function still computes the printed form; the
corrected form lives in the model (named in ``docs/errata.md``), and, where
the test needs it for the comparison, in a ``*_corrected`` function here.

Arguments are plain floats in SI units and radians: ``p`` is the design vector
of ``core.model.design`` (only its *primary* entries are read: the derived
constants a, d, l, r_1, alpha, beta, gamma, m, l_p are recomputed here from
their printed definitions, ``derived``), psi = (th_p, th_1).

Notation of the paper: s_i = sin th_i, c_i = cos th_i, s_{i..k} =
sin(th_i + .. + th_k); in Sects. 3.2.3-3.2.5 s_p = sin th_p, s_q = sin th_q,
s_pq = sin(th_p + th_q) (th_q relative to the first phalanx).

Ambiguities of the printed text (symbols whose index or meaning the text leaves open):

* Eq. (19) prints f_{ii} for the tangential component f_ti, and (c_i, s_i) for
  the rotation of Q_i; for i = q these can only be (c_pq, s_pq), the entries of
  Q_q in Eq. (17) (read literally as cos th_q they would give the wrong frame).
* Eq. (24) K_En: k_p and k_q are the object stiffnesses of the two contacts
  (k_i <- k_c once contact i is established, Sect. 3.3.1), not the joint
  stiffness k_p of Sect. 3.3.2. The fourth entry is printed as ``G``, the
  same letter as the Jacobian G of Eq. (13); it is called ``G_`` here.
* Eq. (23): "d(G^T tau_lambda)/d lambda G" does not say whether G is held
  fixed in d/d lambda; both readings are given (``dependent_stiffness_eq23``).
* Eq. (25): d2 rho/d psi2 is not printed; it is an argument.
* Eq. (14) prints c'_1, c'_p for cos th'_1, cos th'_p.
"""
from __future__ import annotations

import math

import numpy as np

from core.model.design import (
    I_B, I_C, I_D1, I_D2, I_E, I_G, I_H, I_K1, I_K2, I_K3, I_K4, I_KP, I_KRHO,
    I_LX, I_LY, I_PHI, I_TH20, I_TH30, I_TH40, I_XPC, I_XQC, I_YPC, I_YQC,
)

#: Sect. 3.2.1: "these relations are only valid for 0.9818 <= th_1 <= 1.8177" [rad].
WORKSPACE_PRINTED = (0.9818, 1.8177)


def derived(p) -> dict:
    """The constants defined in Sects. 3.2.1-3.2.3 from the primary lengths [m, rad].

    a = sqrt(h^2 + g^2), d = d_1 + d_2 (3.2.1); l = sqrt(l_x^2 + l_y^2),
    r_1 = sqrt(e^2 + g^2), alpha = arctan(g/e), beta = pi - alpha - arctan(g/h),
    gamma = pi/2 - arctan(l_x/l_y) (3.2.2); m = h + e, l_p = sqrt(x_pc^2 + y_pc^2) (3.2.3).
    """
    e, h, g = p[I_E], p[I_H], p[I_G]
    alpha = math.atan(g / e)
    return {
        "a": math.sqrt(h * h + g * g), "b": p[I_B], "c": p[I_C], "d": p[I_D1] + p[I_D2],
        "l": math.sqrt(p[I_LX] ** 2 + p[I_LY] ** 2), "r_1": math.sqrt(e * e + g * g),
        "alpha": alpha, "beta": math.pi - alpha - math.atan(g / h),
        "gamma": math.pi / 2 - math.atan(p[I_LX] / p[I_LY]),
        "m": h + e, "l_p": math.sqrt(p[I_XPC] ** 2 + p[I_YPC] ** 2), "d_1": p[I_D1],
    }


# --------------------------------------------------------------------------
# Sect. 3.2.1, four-bar linkage
# --------------------------------------------------------------------------
def four_bar_eq12(th_1, p):
    """(th_2, th_3, th_4) [rad], Eq. (12), with r = sqrt(a^2 + d^2 - 2 a d cos th_1)."""
    k = derived(p)
    a, b, c, d = k["a"], k["b"], k["c"], k["d"]
    r = math.sqrt(a * a + d * d - 2 * a * d * math.cos(th_1))
    th_2 = math.acos((r * r + a * a - d * d) / (2 * a * r)) + math.acos((b * b + r * r - c * c) / (2 * b * r))
    th_3 = math.acos((b * b + c * c - r * r) / (2 * b * c))
    th_4 = math.acos((r * r + c * c - b * b) / (2 * c * r)) + math.acos((d * d + r * r - a * a) / (2 * d * r))
    return th_2, th_3, th_4


def workspace_from_lengths(a, b, c, d):
    """th_1 range [rad] where Eq. (12) is real: |c - b| <= r <= b + c (and |a - d| <= r <= a + d).

    Not printed: the "simple analysis" of Sect. 3.2.1, redone here to check the
    printed 0.9818..1.8177 (errata E5).
    """
    r_lo, r_hi = max(abs(c - b), abs(a - d)), min(b + c, a + d)
    return tuple(math.acos((a * a + d * d - r * r) / (2 * a * d)) for r in (r_lo, r_hi))


def loop_closure(th_1, th_2, th_3, th_4, p):
    """Residual of the four-bar loop whose derivative is Eq. (13) [m, m, rad]:
    (a c_1 - b c_12 + c c_123 - d, a s_1 - b s_12 + c s_123, th_1 + .. + th_4 - 2 pi).

    Not printed as such: the rows of S_psi and S_lambda in Eq. (13) are the
    partial derivatives of exactly these three functions.
    """
    k = derived(p)
    a, b, c, d = k["a"], k["b"], k["c"], k["d"]
    t12, t123 = th_1 + th_2, th_1 + th_2 + th_3
    return (a * math.cos(th_1) - b * math.cos(t12) + c * math.cos(t123) - d,
            a * math.sin(th_1) - b * math.sin(t12) + c * math.sin(t123),
            th_1 + th_2 + th_3 + th_4 - 2 * math.pi)


def loop_matrices_eq13(th_1, th_2, th_3, p):
    """S_psi (3x2) and S_lambda (3x3) of Eq. (13) [m, 1]."""
    k = derived(p)
    a, b, c = k["a"], k["b"], k["c"]
    s1, c1 = math.sin(th_1), math.cos(th_1)
    s12, c12 = math.sin(th_1 + th_2), math.cos(th_1 + th_2)
    s123, c123 = math.sin(th_1 + th_2 + th_3), math.cos(th_1 + th_2 + th_3)
    S_psi = np.array([[0.0, -a * s1 + b * s12 - c * s123],
                      [0.0, a * c1 - b * c12 + c * c123],
                      [0.0, 1.0]])
    S_lam = np.array([[b * s12 - c * s123, -c * s123, 0.0],
                      [-b * c12 + c * c123, c * c123, 0.0],
                      [1.0, 1.0, 1.0]])
    return S_psi, S_lam


def G_eq13(th_1, p):
    """G = d lambda/d psi = -S_lambda^-1 S_psi (3x2) [1], Sect. 3.2.1, at Eq. (12)'s th_2, th_3."""
    th_2, th_3, _ = four_bar_eq12(th_1, p)
    S_psi, S_lam = loop_matrices_eq13(th_1, th_2, th_3, p)
    return -np.linalg.solve(S_lam, S_psi)


def eta_printed(th_2, th_3, p):
    """eta = d th_q/d th_1 = (a s_23 - b s_3)/(b s_3) [1] (after Eq. 18)."""
    k = derived(p)
    a, b = k["a"], k["b"]
    return (a * math.sin(th_2 + th_3) - b * math.sin(th_3)) / (b * math.sin(th_3))


def deta_printed(th_2, th_3, p):
    """The factor multiplying -l_q f_nq in the entry G of K_En (Eq. 24), as printed:
    a s_2 (c + a c_23 - b c_3) / (b c s_3^2) [1/rad].

    Where it stands it must be d eta/d th_1; it is not (errata E12).
    """
    k = derived(p)
    a, b, c = k["a"], k["b"], k["c"]
    return (a * math.sin(th_2) * (c + a * math.cos(th_2 + th_3) - b * math.cos(th_3))
            / (b * c * math.sin(th_3) ** 2))


def th_q_printed(th_2, p):
    """th_q = th_2 + phi - pi [rad] (Sect. 3.2)."""
    return th_2 + p[I_PHI] - math.pi


# --------------------------------------------------------------------------
# Sect. 3.2.2, actuation loop
# --------------------------------------------------------------------------
def _primed(th_p, th_1, k, beta=None):
    beta = k["beta"] if beta is None else beta
    return th_p - k["alpha"] + k["gamma"], th_1 - beta


def rho_eq14(th_p, th_1, p, beta=None):
    """rho [m], Eq. (14), th'_p = th_p - alpha + gamma, th'_1 = th_1 - beta.

    ``beta`` overrides the printed beta (to show that the layout drawn from the
    text reproduces Eq. (14) only with pi - beta, errata E9).
    """
    k = derived(p)
    r1, d1, l = k["r_1"], k["d_1"], k["l"]
    tp, t1 = _primed(th_p, th_1, k, beta)
    return math.sqrt(r1 * r1 + d1 * d1 + l * l + 2 * d1 * r1 * math.cos(t1)
                     - 2 * r1 * l * math.cos(tp) - 2 * d1 * l * math.cos(tp - t1))


def H_eq15(th_p, th_1, p):
    """H^T = (d rho/d th_p, d rho/d th_1) [m/rad], Eq. (15)."""
    k = derived(p)
    r1, d1, l = k["r_1"], k["d_1"], k["l"]
    tp, t1 = _primed(th_p, th_1, k)
    rho = rho_eq14(th_p, th_1, p)
    return np.array([l / rho * (r1 * math.sin(tp) + d1 * math.sin(tp - t1)),
                     -d1 / rho * (r1 * math.sin(t1) + l * math.sin(tp - t1))])


def rho_text_layout(th_p, th_1, p):
    """rho [m] of the actuation loop drawn from the words of Sects. 3.1-3.2.2 (errata E9).

    Not printed: a reconstruction. Fixed end of the actuator at (l_x, -l_y);
    pivot of d at (e, -g) in the phalanx frame (so that the angle between the
    two is th_p - alpha + gamma, as in th'_p); link a from the pivot to the
    distal joint (m, 0); link d is a turned clockwise by th_1, and the actuator
    is attached on d at d_1 from the pivot, between the pivot and d's far end.
    """
    k = derived(p)
    e, g, h = p[I_E], p[I_G], p[I_H]
    cp, sp = math.cos(th_p), math.sin(th_p)
    pivot = np.array([e * cp + g * sp, e * sp - g * cp])  # (e, -g) turned by th_p
    th_d = th_p + math.atan2(g, h) - th_1  # a points along (h, +g) in the phalanx frame
    attach = pivot + k["d_1"] * np.array([math.cos(th_d), math.sin(th_d)])
    return float(np.hypot(*(attach - np.array([p[I_LX], -p[I_LY]]))))


# --------------------------------------------------------------------------
# Sect. 3.2.3, contact points
# --------------------------------------------------------------------------
def th_pc_printed(p):
    """th_pc = arctan(y_pc, x_pc) [rad] (two-argument arctangent)."""
    return math.atan2(p[I_YPC], p[I_XPC])


def th_qc_printed(th_p, p):
    """th_qc = arctan(y_qc - m s_p, x_qc - m c_p) [rad], as printed: the *absolute*
    direction of q_c seen from the distal joint (errata E2; the model subtracts th_p)."""
    m = derived(p)["m"]
    return math.atan2(p[I_YQC] - m * math.sin(th_p), p[I_XQC] - m * math.cos(th_p))


def l_q_printed(th_p_q, p):
    """l_q = sqrt((x_qc - m c_p^q)^2 + (y_qc - m s_p^q)^2) [m], th_p^q = th_p at the second contact."""
    m = derived(p)["m"]
    return math.sqrt((p[I_XQC] - m * math.cos(th_p_q)) ** 2 + (p[I_YQC] - m * math.sin(th_p_q)) ** 2)


def contact_points_eq16(th_p, th_q, p, l_q):
    """x_p = l_p (c_p, s_p), x_q = (m c_p + l_q c_pq, m s_p + l_q s_pq) [m], Eq. (16)."""
    k = derived(p)
    l_p, m = k["l_p"], k["m"]
    cp, sp = math.cos(th_p), math.sin(th_p)
    cpq, spq = math.cos(th_p + th_q), math.sin(th_p + th_q)
    return np.array([l_p * cp, l_p * sp]), np.array([m * cp + l_q * cpq, m * sp + l_q * spq])


def Q_eq17(th_p, th_q):
    """Q_p and Q_q, Eq. (17): base frame -> frames (t^i, n^i) of the two phalanges."""
    def rot(x):
        c, s = math.cos(x), math.sin(x)
        return np.array([[c, s], [-s, c]])
    return rot(th_p), rot(th_p + th_q)


def local_points_printed(th_p, th_q, p, l_q):
    """x_p^p = [l_p; 0] and x_q^q = [m c_p + l_q; -m s_p] [m], as printed (errata E3)."""
    k = derived(p)
    m = k["m"]
    return (np.array([k["l_p"], 0.0]),
            np.array([m * math.cos(th_p) + l_q, -m * math.sin(th_p)]))


def local_point_q_corrected(th_q, p, l_q):
    """x_q^q = Q_q x_q = [m c_q + l_q; -m s_q] [m] (errata E3)."""
    m = derived(p)["m"]
    return np.array([m * math.cos(th_q) + l_q, -m * math.sin(th_q)])


def local_jacobians_eq18(th_q, eta, p, l_q):
    """J_p^p = [[0, 0], [l_p, 0]] and J_q^q = [[m s_q, 0], [m c_q + l_q, l_q eta]] [m/rad], Eq. (18)."""
    k = derived(p)
    m = k["m"]
    return (np.array([[0.0, 0.0], [k["l_p"], 0.0]]),
            np.array([[m * math.sin(th_q), 0.0], [m * math.cos(th_q) + l_q, l_q * eta]]))


# --------------------------------------------------------------------------
# Sect. 3.2.4, static model
# --------------------------------------------------------------------------
def local_force_eq19(k_i, angle_i, dx_i):
    """f_i^i = (f_ti, f_ni) = [-k_i (c_i dx + s_i dy); -k_i (-s_i dx + c_i dy)] [N], Eq. (19).

    ``angle_i`` is the angle of Q_i: th_p for contact p, th_p + th_q for q
    (the printed c_i, s_i; see the module docstring). dx_i = x_i - x_ic [m].
    """
    c, s = math.cos(angle_i), math.sin(angle_i)
    return np.array([-k_i * (c * dx_i[0] + s * dx_i[1]), -k_i * (-s * dx_i[0] + c * dx_i[1])])


def contact_jacobians_eq20(th_q, eta, p, l_q):
    """J_t = [[0, 0], [m s_q, 0]] and J_n = [[l_p, 0], [m c_q + l_q, l_q eta]] [m/rad], Eq. (20)."""
    k = derived(p)
    m = k["m"]
    return (np.array([[0.0, 0.0], [m * math.sin(th_q), 0.0]]),
            np.array([[k["l_p"], 0.0], [m * math.cos(th_q) + l_q, l_q * eta]]))


def joint_torques(th_p, th_1, rho0, p, th_p0, th_10):
    """tau_psi [N*m], tau_lambda [N*m], tau_rho [N] (Sect. 3.2.4: tau_v = K_v (v - v_0))."""
    lam = np.array(four_bar_eq12(th_1, p))
    lam0 = np.array([p[I_TH20], p[I_TH30], p[I_TH40]])
    tau_psi = np.array([p[I_KP] * (th_p - th_p0), p[I_K1] * (th_1 - th_10)])
    tau_lam = np.array([p[I_K2], p[I_K3], p[I_K4]]) * (lam - lam0)
    tau_rho = p[I_KRHO] * (rho_eq14(th_p, th_1, p) - rho0)
    return tau_psi, tau_lam, tau_rho


def statics_eq21(tau_psi, H, tau_rho, G, tau_lam, J_n, f_n, J_t, f_t):
    """S = tau_psi + H^T tau_rho + G^T tau_lambda - J_n^T f_n - J_t^T f_t [N*m], Eq. (21)."""
    return tau_psi + H * tau_rho + G.T @ tau_lam - J_n.T @ f_n - J_t.T @ f_t


def normal_forces_eq22(tau_psi, H, tau_rho, G, tau_lam, J_t, f_t, J_n):
    """[f_np; f_nq] = J_n^-T (tau_psi + H^T tau_rho + G^T tau_lambda - J_t^T f_t) [N], Eq. (22).

    Only meaningful with both contacts established (J_n singular otherwise).
    """
    return np.linalg.solve(J_n.T, tau_psi + H * tau_rho + G.T @ tau_lam - J_t.T @ f_t)


def no_ejection_printed(f_np, f_nq):
    """The conditions printed in Eq. (22): f_np >= 0 and f_nq >= 0 (errata E4)."""
    return f_np >= 0.0 and f_nq >= 0.0


# --------------------------------------------------------------------------
# Sect. 3.2.5, stiffness matrices
# --------------------------------------------------------------------------
def _G_of_lambda(lam, p):
    """G (3x2) of Eq. (13) as a function of lambda alone, th_1 = 2 pi - th_2 - th_3 - th_4."""
    th_1 = 2 * math.pi - lam[0] - lam[1] - lam[2]
    S_psi, S_lam = loop_matrices_eq13(th_1, lam[0], lam[1], p)
    return -np.linalg.solve(S_lam, S_psi)


def dependent_stiffness_eq23(th_1, p, reading="total", h=1e-5):
    """K_l = d(G^T tau_lambda)/d lambda G [N*m/rad], Eq. (23), tau_lambda = K_lambda (lambda - lambda_0).

    ``reading``:
    * "fixed_G": G held constant in d/d lambda, i.e. K_l = G^T K_lambda G;
    * "total": G = G(lambda) of Eq. (13) with th_1 = 2 pi - th_2 - th_3 - th_4,
      differentiated too (central differences in lambda, step ``h`` [rad]).
    (errata E10).
    """
    lam = np.array(four_bar_eq12(th_1, p))
    K_lam = np.diag([p[I_K2], p[I_K3], p[I_K4]])
    lam0 = np.array([p[I_TH20], p[I_TH30], p[I_TH40]])
    G = G_eq13(th_1, p)
    if reading == "fixed_G":
        return G.T @ K_lam @ G
    if reading != "total":
        raise ValueError(reading)

    def gen_force(lam_):
        return _G_of_lambda(lam_, p).T @ (K_lam @ (lam_ - lam0))

    D = np.column_stack([(gen_force(lam + h * e) - gen_force(lam - h * e)) / (2 * h) for e in np.eye(3)])
    return D @ G


def tangential_stiffness_T_eq24(th_p, th_q, eta, f_tq, k_q, p, use_qc=False):
    """K_Et^T (printed *transposed*) [N*m/rad], Eq. (24):

        [[k_q m s_q (s_pq x_pc - c_pq y_pc), 0],
         [(-m c_q f_tq + k_q m s_q (-m s_q + s_pq x_pc - c_pq y_pc)) eta, 0]]

    ``use_qc=True`` puts (x_qc, y_qc) where (x_pc, y_pc) is printed (errata E11).
    k_q: object stiffness at contact q [N/m]; f_tq [N].
    """
    m = derived(p)["m"]
    x, y = (p[I_XQC], p[I_YQC]) if use_qc else (p[I_XPC], p[I_YPC])
    sq, cq = math.sin(th_q), math.cos(th_q)
    spq, cpq = math.sin(th_p + th_q), math.cos(th_p + th_q)
    return np.array([[k_q * m * sq * (spq * x - cpq * y), 0.0],
                     [(-m * cq * f_tq + k_q * m * sq * (-m * sq + spq * x - cpq * y)) * eta, 0.0]])


def normal_stiffness_eq24(th_p, th_q, th_2, th_3, eta, f_nq, k_p, k_q, p, l_q, deta=None):
    """K_En = [[D, E], [F, G_]] [N*m/rad], Eq. (24), exactly as printed:

        D  = l_p k_p (c_p x_pc + s_p y_pc) + k_q (m c_q + l_q)(c_pq x_qc + s_pq y_qc)
        E  = -(-m s_q f_nq + k_q (m c_q + l_q)(m c_q - c_pq x_qc - s_pq y_qc)) eta
        F  = l_q k_q (c_pq x_qc + s_pq y_qc) eta
        G_ = -l_q k_q (m c_q - c_pq x_qc - s_pq y_qc) eta^2
             - l_q f_nq a s_2 (c + a c_23 - b c_3) / (b c s_3^2)

    k_p, k_q: object stiffnesses at contacts p and q [N/m] (0 while not
    established); f_nq [N]. ``deta`` replaces the printed last factor by a
    given d eta/d th_1 (errata E12).
    """
    k = derived(p)
    l_p, m = k["l_p"], k["m"]
    xpc, ypc, xqc, yqc = p[I_XPC], p[I_YPC], p[I_XQC], p[I_YQC]
    cp, sp = math.cos(th_p), math.sin(th_p)
    cq, sq = math.cos(th_q), math.sin(th_q)
    cpq, spq = math.cos(th_p + th_q), math.sin(th_p + th_q)
    last = deta_printed(th_2, th_3, p) if deta is None else deta
    D = l_p * k_p * (cp * xpc + sp * ypc) + k_q * (m * cq + l_q) * (cpq * xqc + spq * yqc)
    E = -(-m * sq * f_nq + k_q * (m * cq + l_q) * (m * cq - cpq * xqc - spq * yqc)) * eta
    F = l_q * k_q * (cpq * xqc + spq * yqc) * eta
    G_ = -l_q * k_q * (m * cq - cpq * xqc - spq * yqc) * eta ** 2 - l_q * f_nq * last
    return np.array([[D, E], [F, G_]])


def actuator_stiffness_eq25(H, d2rho, tau_rho, k_rho):
    """K_rho = [d2 rho/d psi2] tau_rho + H^T k_rho H [N*m/rad], Eq. (25)."""
    return np.asarray(d2rho) * tau_rho + k_rho * np.outer(H, H)


def joint_stiffness(p):
    """K_psi = diag(k_p, k_1) [N*m/rad] (Sect. 3.2.4, K_v diagonal)."""
    return np.diag([p[I_KP], p[I_K1]])


def transmission_printed(K_M, H, k_rho):
    """T = K_M^-1 K_rho0^* [rad/m] (Sect. 3.2.6), K_rho0^* = H^T k_rho (Eqs. 7-8, 11)."""
    return np.linalg.solve(K_M, k_rho * np.asarray(H))
