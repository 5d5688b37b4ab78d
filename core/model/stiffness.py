"""Stiffness matrices of Sect. 3.2.5-3.2.6 and the transmission matrix T.

    K_M = K_psi + K_l + K_rho + K_Et + K_En           (Sect. 3.2.6)
    T   = K_M^-1 K_rho0^*,  K_rho0^* = -dS/drho0 = k_rho H^T   (Eqs. 7-8, 11)

K_M = dS/dpsi is the Hessian of the total potential energy, hence symmetric
(K_Et and K_En are not, separately; their sum is). Each term is the derivative
of one term of Eq. (21):

    K_psi = diag(k_p, k_1)
    K_l   = d(G^T tau_lambda)/dpsi = G^T K_lambda G + sum_k tau_lambda,k d2 lambda_k/dpsi2   (Eq. 23)
    K_rho = d2rho/dpsi2 tau_rho + k_rho H^T H                                           (Eq. 25)
    K_Et  = d(-J_t^T f_t)/dpsi,  K_En = d(-J_n^T f_n)/dpsi                              (Eq. 24)

with J_t, J_n the tangential / normal rows of the contact Jacobians in the
phalanx frames (Eq. 20). Units: stiffness [N*m/rad], T [rad/m].

Each term is computed once, by a ``*_into`` kernel writing into a given
matrix; the solvers call ``stiffness_into`` / ``transmission_from_workspace``,
which use the workspace's scratch (``ws[W_KTERMS]``) and allocate nothing. The
functions returning new matrices wrap the same kernels.
"""
from __future__ import annotations

import numpy as np

from .dense import solve_small
from .jit import njit

from .statics import borrowed, contact_force, prepared_workspace
from .workspace import (
    K_EN, K_ET, K_LAM, K_M, K_PSI, K_RHO, W_DFRAME, W_DG, W_DH, W_DJ, W_FRAME_CS, W_G, W_H, W_J,
    W_KACT, W_KCON, W_KLAM, W_KPSI, W_KTERMS, W_LAM, W_LAM0, W_RHO, W_X,
)


@njit(cache=True)
def joint_stiffness_into(ws, K):
    """K_psi = diag(k_psi) [N*m/rad] into ``K`` (Sect. 3.2.5)."""
    k_psi = ws[W_KPSI]
    n = k_psi.shape[0]
    for i in range(n):
        for j in range(n):
            K[i, j] = k_psi[i] if i == j else 0.0


@njit(cache=True)
def dependent_joint_stiffness_into(ws, K):
    """K_l = G^T K_lambda G + sum_k tau_lambda,k d2 lambda_k / dpsi2 [N*m/rad] into ``K``, Eq. (23)."""
    lam, G, dG, k_lam, lam0 = ws[W_LAM], ws[W_G], ws[W_DG], ws[W_KLAM], ws[W_LAM0]
    n = G.shape[1]
    K[:, :] = 0.0
    for k in range(lam.shape[0]):
        tau = k_lam[k] * (lam[k] - lam0[k])
        for i in range(n):
            for j in range(n):
                K[i, j] += k_lam[k] * G[k, i] * G[k, j] + tau * dG[k, i, j]


@njit(cache=True)
def actuator_stiffness_into(rho0, ws, K):
    """K_rho = d2rho/dpsi2 tau_rho + k_rho H^T H [N*m/rad] into ``K``, Eq. (25)."""
    rho, H, dH, k_act = ws[W_RHO], ws[W_H], ws[W_DH], ws[W_KACT]
    n = H.shape[1]
    tau = k_act[0] * (rho[0] - rho0)
    for i in range(n):
        for j in range(n):
            K[i, j] = dH[0, i, j] * tau + k_act[0] * H[0, i] * H[0, j]


@njit(cache=True)
def contact_stiffness_split_into(ws, Kt, Kn):
    """(K_Et, K_En) [N*m/rad] into ``Kt``, ``Kn``: derivatives of -J_t^T f_t and -J_n^T f_n, Eq. (24).

    Per established contact i with tangent t_i = (cos a_i, sin a_i), normal
    n_i = (-sin a_i, cos a_i), a_i the frame angle (Eq. 17), f_i = -k_i (x_i - x_ic):
    d(-(J^T t)(t.f))/dpsi_j = -(dJ_j^T t + J^T n da_j)(t.f) - (J^T t)(n.f da_j - k_i t.J_j),
    and the same with (t, n) -> (n, -t) for the normal part.
    """
    x, J, dJ, dframe = ws[W_X], ws[W_J], ws[W_DJ], ws[W_DFRAME]
    k_con, frame_cs = ws[W_KCON], ws[W_FRAME_CS]
    n = J.shape[2]
    Kt[:, :] = 0.0
    Kn[:, :] = 0.0
    for i in range(x.shape[0]):
        k = k_con[i]
        if k == 0.0:
            continue
        c, s = frame_cs[i, 0], frame_cs[i, 1]  # cos, sin of the frame angle a_i
        fx, fy = contact_force(ws, i)
        ft, fn = c * fx + s * fy, -s * fx + c * fy
        for r in range(n):
            jt_r = c * J[i, 0, r] + s * J[i, 1, r]  # (J^T t)_r
            jn_r = -s * J[i, 0, r] + c * J[i, 1, r]  # (J^T n)_r
            for q in range(n):
                da = dframe[i, q]
                djt = c * dJ[i, 0, r, q] + s * dJ[i, 1, r, q]
                djn = -s * dJ[i, 0, r, q] + c * dJ[i, 1, r, q]
                jt_q = c * J[i, 0, q] + s * J[i, 1, q]
                jn_q = -s * J[i, 0, q] + c * J[i, 1, q]
                Kt[r, q] += -(djt + jn_r * da) * ft - jt_r * (fn * da - k * jt_q)
                Kn[r, q] += -(djn - jt_r * da) * fn - jn_r * (-ft * da - k * jn_q)


@njit(cache=True)
def stiffness_terms_into(rho0, ws):
    """The five terms of Sect. 3.2.6 and their sum K_M [N*m/rad], kinematics filled.

    Returns the workspace's (N_KTERMS, n, n) scratch: K_psi, K_l, K_rho, K_Et,
    K_En, K_M. Valid until the next call on ``ws``.
    """
    terms = ws[W_KTERMS]  # returned as it came (never return a borrowed view)
    # Borrowed (see ``statics.borrowed``): the term views below are then not reference counted.
    ws = borrowed(ws)
    scratch = ws[W_KTERMS]
    joint_stiffness_into(ws, scratch[K_PSI])
    dependent_joint_stiffness_into(ws, scratch[K_LAM])
    actuator_stiffness_into(rho0, ws, scratch[K_RHO])
    contact_stiffness_split_into(ws, scratch[K_ET], scratch[K_EN])
    n = scratch.shape[1]
    for i in range(n):
        for j in range(n):
            # Summed in this order so K_M is bit-for-bit K_psi + K_l + K_rho + K_Et + K_En.
            scratch[K_M, i, j] = (scratch[K_PSI, i, j] + scratch[K_LAM, i, j] + scratch[K_RHO, i, j]
                                  + scratch[K_ET, i, j] + scratch[K_EN, i, j])
    return terms


@njit(cache=True, inline='always')
def stiffness_into(rho0, ws):
    """K_M [N*m/rad] (Sect. 3.2.6) as a view of the workspace's scratch, kinematics filled."""
    return stiffness_terms_into(rho0, ws)[K_M]


@njit(cache=True)
def joint_stiffness(ws):
    """K_psi = diag(k_psi) [N*m/rad] (Sect. 3.2.5)."""
    n = ws[W_KPSI].shape[0]
    K = np.empty((n, n))
    joint_stiffness_into(ws, K)
    return K


@njit(cache=True)
def dependent_joint_stiffness(ws):
    """K_l = G^T K_lambda G + sum_k tau_lambda,k d2 lambda_k / dpsi2 [N*m/rad], Eq. (23)."""
    n = ws[W_G].shape[1]
    K = np.empty((n, n))
    dependent_joint_stiffness_into(ws, K)
    return K


@njit(cache=True)
def actuator_stiffness(rho0, ws):
    """K_rho = d2rho/dpsi2 tau_rho + k_rho H^T H [N*m/rad], Eq. (25)."""
    n = ws[W_H].shape[1]
    K = np.empty((n, n))
    actuator_stiffness_into(rho0, ws, K)
    return K


@njit(cache=True)
def contact_stiffness_split(ws):
    """(K_Et, K_En) [N*m/rad]: derivatives of -J_t^T f_t and -J_n^T f_n, Eq. (24)."""
    n = ws[W_J].shape[2]
    Kt = np.empty((n, n))
    Kn = np.empty((n, n))
    contact_stiffness_split_into(ws, Kt, Kn)
    return Kt, Kn


@njit(cache=True)
def stiffness_from_workspace(rho0, ws):
    """K_M = K_psi + K_l + K_rho + K_Et + K_En [N*m/rad] (Sect. 3.2.6), kinematics filled; a new array."""
    return stiffness_into(rho0, ws).copy()


@njit(cache=True)
def stiffness_terms(th_p, th_1, rho0, p, state, l_q):
    """(K_psi, K_l, K_rho, K_Et, K_En) [N*m/rad] at psi = (th_p, th_1), each term separately."""
    ws = prepared_workspace(th_p, th_1, p, state, l_q)
    terms = stiffness_terms_into(rho0, ws)
    return (terms[K_PSI].copy(), terms[K_LAM].copy(), terms[K_RHO].copy(), terms[K_ET].copy(),
            terms[K_EN].copy())


@njit(cache=True)
def generalized_stiffness(th_p, th_1, rho0, p, state, l_q):
    """K_M = dS/dpsi [N*m/rad] (Sect. 3.2.6) at psi = (th_p, th_1) [rad], rho0 [m]."""
    ws = prepared_workspace(th_p, th_1, p, state, l_q)
    return stiffness_from_workspace(rho0, ws)


@njit(cache=True, inline='always')
def transmission_from_stiffness(K, ws, T):
    """T = K^-1 k_rho H^T [rad/m] into ``T`` for a given K_M (``dense.solve_small``)."""
    H, k_act = ws[W_H], ws[W_KACT]
    for j in range(T.shape[0]):
        T[j] = k_act[0] * H[0, j]
    if solve_small(K, T, T) == 0.0:
        # Raised as numba's error model does for the division; also when run uncompiled (core.model.jit).
        raise ZeroDivisionError("division by zero")


@njit(cache=True, inline='always')
def transmission_from_workspace(rho0, ws, T):
    """T = K_M^-1 k_rho H^T [rad/m] into ``T`` (Eqs. 7, 11; K_rho0^* = -dS/drho0 = k_rho H^T)."""
    transmission_from_stiffness(stiffness_into(rho0, ws), ws, T)


@njit(cache=True)
def transmission(th_p, th_1, rho0, p, state, l_q):
    """T = d psi / d rho0 = (T_p, T_1) [rad/m] at psi = (th_p, th_1)."""
    ws = prepared_workspace(th_p, th_1, p, state, l_q)
    T = np.zeros(2)
    transmission_from_workspace(rho0, ws, T)
    return T[0], T[1]
