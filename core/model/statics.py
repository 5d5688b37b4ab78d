"""Static model in the general form of Section 2, Eq. (2) / Eq. (21):

    S(psi, rho0) = tau_psi + G^T tau_lambda + H^T tau_rho - J^T f = 0

with tau_v = K_v (v - v_0) for v = psi, lambda, rho (Sect. 3.2.4; tau_rho =
k_rho (rho - rho0)) and the object forces f_i = -k_i (x_i - x_ic) (Eq. 19).
S is the gradient of the total potential energy V (``potential_energy``).

Everything finger-specific comes from the workspace filled by
``mechanism.fill_kinematics`` / ``fill_springs``. Units: torques and S [N*m],
forces [N], V [J], angles [rad], lengths [m].

Speed: the kernels write into the workspace and allocate nothing; the small
ones on the hot path are ``inline='always'`` and the loops pass ``borrowed``
(``core.model.jit``) workspaces, because a compiled call taking the 22-array workspace costs more
in reference counting than these kernels' arithmetic.
"""
from __future__ import annotations

import math

import numpy as np

from .dense import solve_augmented
from .jit import borrowed, njit  # noqa: F401  (borrowed: re-exported to the solvers)
from .mechanism import fill_kinematics, fill_springs, new_workspace
from .workspace import (
    VEC_RHS, W_ANCHOR, W_CSYS, W_FRAME_CS, W_G, W_H, W_J, W_KACT, W_KCON, W_KLAM, W_KPSI, W_LAM,
    W_LAM0, W_PSI0, W_RHO, W_VEC, W_X,
)


@njit(cache=True, inline='always')
def contact_force(ws, i):
    """Object force on the finger at contact i, f_i = -k_i (x_i - x_ic) [N], Eq. (19)."""
    x, k_con, anchor = ws[W_X], ws[W_KCON], ws[W_ANCHOR]
    return -k_con[i] * (x[i, 0] - anchor[i, 0]), -k_con[i] * (x[i, 1] - anchor[i, 1])


@njit(cache=True)
def contact_forces(ws, f):
    """Object forces on the finger f_i = -k_i (x_i - x_ic) [N] into ``f`` [N_CONTACT, 2], Eq. (19)."""
    for i in range(ws[W_X].shape[0]):
        f[i, 0], f[i, 1] = contact_force(ws, i)


@njit(cache=True)
def local_contact_forces(ws, f_t, f_n):
    """Tangential and normal components (f_ti, f_ni) = Q_i f_i [N], Eq. (19) with Q_i of Eq. (17).

    A compressive contact has f_ni < 0 (the object pushes the phalanx back).
    """
    frame_cs = ws[W_FRAME_CS]  # cos, sin of the frame angles
    for i in range(frame_cs.shape[0]):
        fx, fy = contact_force(ws, i)
        c, s = frame_cs[i, 0], frame_cs[i, 1]
        f_t[i] = c * fx + s * fy
        f_n[i] = -s * fx + c * fy


@njit(cache=True)
def actuator_torque(rho0, ws):
    """tau_rho = k_rho (rho - rho0) [N] (Sect. 3.2.4): the actuator spring's tension."""
    return ws[W_KACT][0] * (ws[W_RHO][0] - rho0)


@njit(cache=True, inline='always')
def internal_generalized_forces(psi, rho0, ws, out):
    """tau_psi + G^T tau_lambda + H^T tau_rho [N*m]: every term of Eq. (21) but the contacts."""
    lam, G, rho, H = ws[W_LAM], ws[W_G], ws[W_RHO], ws[W_H]
    k_psi, psi0, k_lam, lam0, k_act = ws[W_KPSI], ws[W_PSI0], ws[W_KLAM], ws[W_LAM0], ws[W_KACT]
    n = psi.shape[0]
    for j in range(n):
        out[j] = k_psi[j] * (psi[j] - psi0[j])
    for k in range(lam.shape[0]):
        tau = k_lam[k] * (lam[k] - lam0[k])
        for j in range(n):
            out[j] += G[k, j] * tau
    tau_rho = k_act[0] * (rho[0] - rho0)
    for j in range(n):
        out[j] += H[0, j] * tau_rho


@njit(cache=True, inline='always')
def residual_into(psi, rho0, ws, S):
    """Static equilibrium S(psi, rho0) [N*m] into ``S``, Eq. (21) (kinematics already filled)."""
    internal_generalized_forces(psi, rho0, ws, S)
    J, k_con = ws[W_J], ws[W_KCON]
    for i in range(k_con.shape[0]):
        if k_con[i] == 0.0:
            continue
        f0, f1 = contact_force(ws, i)
        for j in range(S.shape[0]):
            S[j] -= J[i, 0, j] * f0 + J[i, 1, j] * f1


@njit(cache=True)
def energy_from_workspace(psi, rho0, ws):
    """Total potential energy V [J] (docs/reading.md, "Ground truth for every derivative"), kinematics filled."""
    lam, rho, x = ws[W_LAM], ws[W_RHO], ws[W_X]
    k_psi, psi0, k_lam, lam0 = ws[W_KPSI], ws[W_PSI0], ws[W_KLAM], ws[W_LAM0]
    k_act, k_con, anchor = ws[W_KACT], ws[W_KCON], ws[W_ANCHOR]
    v = 0.0
    for j in range(psi.shape[0]):
        v += 0.5 * k_psi[j] * (psi[j] - psi0[j]) ** 2
    for k in range(lam.shape[0]):
        v += 0.5 * k_lam[k] * (lam[k] - lam0[k]) ** 2
    v += 0.5 * k_act[0] * (rho[0] - rho0) ** 2
    for i in range(x.shape[0]):
        v += 0.5 * k_con[i] * ((x[i, 0] - anchor[i, 0]) ** 2 + (x[i, 1] - anchor[i, 1]) ** 2)
    return v


@njit(cache=True)
def prepared_workspace(th_p, th_1, p, state, l_q):
    """A workspace filled at psi = (th_p, th_1) in contact ``state``; raises outside the workspace."""
    ws = new_workspace()
    fill_springs(p, state, ws)
    if not fill_kinematics(th_p, th_1, p, l_q, ws):
        raise ValueError("th_1 outside the four-bar workspace")
    return ws


@njit(cache=True)
def potential_energy(th_p, th_1, rho0, p, state, l_q):
    """V(psi; rho0) [J] at psi = (th_p, th_1) [rad], rho0 [m], contact state 0/1/2, frozen l_q [m]."""
    ws = prepared_workspace(th_p, th_1, p, state, l_q)
    return energy_from_workspace(np.array([th_p, th_1]), rho0, ws)


@njit(cache=True)
def residual(th_p, th_1, rho0, p, state, l_q):
    """S(psi, rho0) = (S_p, S_1) [N*m], Eq. (21)."""
    ws = prepared_workspace(th_p, th_1, p, state, l_q)
    S = np.zeros(2)
    residual_into(np.array([th_p, th_1]), rho0, ws, S)
    return S[0], S[1]


@njit(cache=True)
def ejection_normal_forces_into(psi, rho0, ws, n_c, f_n):
    """Normal contact forces required by equilibrium [N] into ``f_n`` [N_CONTACT], Eq. (22).

    The first ``n_c`` contacts are established (kinematics and springs filled);
    the others carry no force and get 0. Solves
    J_n^T f_n = tau_psi + H^T tau_rho + G^T tau_lambda - J_t^T f_t over the rows
    of the established contacts (NaN for them when that system is singular). Uses the
    workspace's scratch; allocates nothing.
    """
    rhs, A = ws[W_VEC][VEC_RHS], ws[W_CSYS]
    internal_generalized_forces(psi, rho0, ws, rhs)
    J, frame_cs = ws[W_J], ws[W_FRAME_CS]  # cos, sin of the frame angles
    m = A.shape[1] - 1
    for i in range(n_c):
        c, s = frame_cs[i, 0], frame_cs[i, 1]
        fx, fy = contact_force(ws, i)
        f_t = c * fx + s * fy
        for j in range(rhs.shape[0]):
            rhs[j] -= (c * J[i, 0, j] + s * J[i, 1, j]) * f_t
        for j in range(n_c):
            A[j, i] = -s * J[i, 0, j] + c * J[i, 1, j]  # (J_n^T)_ji
    for j in range(n_c):
        A[j, m] = rhs[j]
    singular = solve_augmented(A, n_c) == 0.0
    for i in range(f_n.shape[0]):
        f_n[i] = (math.nan if singular else A[i, m]) if i < n_c else 0.0


@njit(cache=True)
def ejection_normal_forces(th_p, th_1, rho0, p, state, l_q):
    """Normal contact forces (f_np, f_nq) [N] required by equilibrium, Eq. (22).

    f_n = J_n^-T (tau_psi + H^T tau_rho + G^T tau_lambda - J_t^T f_t), with the
    rows of J_t and J_n taken from the contacts that are established (a contact
    not established carries no force and its entry is 0). The paper's text says
    equilibrium needs negative normal forces (f_ni = -k_i dn_i, dn_i > 0); the
    printed conditions f_ni >= 0 have the opposite sign (errata E7). The margin
    against ejection is therefore -f_ni >= 0.
    """
    ws = prepared_workspace(th_p, th_1, p, state, l_q)
    f_n = np.zeros(2)
    ejection_normal_forces_into(np.array([th_p, th_1]), rho0, ws, state, f_n)
    return f_n[0], f_n[1]
