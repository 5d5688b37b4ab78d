"""Everything a sweep row implies: the derived quantities written to datasets.

A row (``ksm.C_*``) holds rho0, psi, the contact state and l_q; ``evaluate``
returns the derived columns ``DERIVED_COLUMNS`` (SI units, listed with them).
"""
from __future__ import annotations

import math

import numpy as np

from .jit import njit

from .ksm import C_LQ, C_RHO0, C_STATE, C_TH1, C_THP
from .mechanism import (
    BOTH_CONTACTS, FIRST_CONTACT, N_PSI, distal_angle, event_values, fill_kinematics, fill_springs,
    new_workspace, second_contact_angle,
)
from .statics import (
    actuator_torque, borrowed, ejection_normal_forces_into, local_contact_forces, residual_into,
)
from .stiffness import stiffness_terms_into, transmission_from_stiffness
from .workspace import K_M, W_LAM, W_RHO, W_X

# name -> unit, in column order of ``evaluate``'s output.
DERIVED_COLUMNS = {
    "rho": "m", "theta_2": "rad", "theta_3": "rad", "theta_4": "rad", "theta_q": "rad",
    "theta_qc": "rad", "tau_rho": "N", "x_p": "m", "y_p": "m", "x_q": "m", "y_q": "m",
    "f_tp": "N", "f_np": "N", "f_tq": "N", "f_nq": "N",
    "margin_p": "N", "margin_q": "N", "event_p": "rad", "event_q": "rad",
    "S_p": "N*m", "S_1": "N*m", "K_M_pp": "N*m/rad", "K_M_p1": "N*m/rad", "K_M_11": "N*m/rad",
    "T_p": "rad/m", "T_1": "rad/m",
}
N_DERIVED = len(DERIVED_COLUMNS)


@njit(cache=True)
def evaluate(rows, p):
    """Derived quantities for each row [see DERIVED_COLUMNS]; NaN where not defined
    (outside the workspace; a contact's margin while it is not established).

    margin_i = -f_ni from Eq. (22): the compressive normal force the equilibrium
    needs at contact i; negative means the contact would be lost (ejection).
    """
    out = np.full((rows.shape[0], N_DERIVED), np.nan)
    _evaluate(rows, p, out, new_workspace(), np.empty((6, 2)))
    return out


@njit(cache=True)
def _evaluate(rows, p, out, ws, vecs):
    """``evaluate`` into ``out`` on a workspace and scratch vectors owned by the caller."""
    ws, p, vecs = borrowed(ws), borrowed(p), borrowed(vecs)
    psi, S, f_t, f_n, T, f_eq = vecs[0], vecs[1], vecs[2], vecs[3], vecs[4], vecs[5]
    for r in range(rows.shape[0]):
        rho0, state, l_q = rows[r, C_RHO0], int(rows[r, C_STATE]), rows[r, C_LQ]
        psi[0], psi[1] = rows[r, C_THP], rows[r, C_TH1]
        fill_springs(p, state, ws)
        if not fill_kinematics(psi[0], psi[1], p, l_q, ws):
            continue
        lam, rho, x = ws[W_LAM], ws[W_RHO], ws[W_X]
        o = out[r]
        o[0], o[1], o[2], o[3] = rho[0], lam[0], lam[1], lam[2]
        o[4] = distal_angle(lam[0], p)
        o[5] = second_contact_angle(psi[0], p)
        o[6] = actuator_torque(rho0, ws)
        o[7], o[8], o[9], o[10] = x[0, 0], x[0, 1], x[1, 0], x[1, 1]
        local_contact_forces(ws, f_t, f_n)
        o[11], o[12], o[13], o[14] = f_t[0], f_n[0], f_t[1], f_n[1]
        if state >= FIRST_CONTACT:
            ejection_normal_forces_into(psi, rho0, ws, state, f_eq)
            o[15] = -f_eq[0]
            if state >= BOTH_CONTACTS:
                o[16] = -f_eq[1]
        o[17], o[18] = event_values(psi[0], psi[1], p)
        residual_into(psi, rho0, ws, S)
        o[19], o[20] = S[0], S[1]
        K = stiffness_terms_into(rho0, ws)[K_M]
        o[21], o[22], o[23] = K[0, 0], K[0, 1], K[1, 1]
        transmission_from_stiffness(K, ws, T)
        o[24], o[25] = T[0], T[1]


#: The columns of ``actuator_and_distal``, a subset of DERIVED_COLUMNS.
REFERENCE_DERIVED = ("rho", "theta_q")


@njit(cache=True)
def actuator_and_distal(rows, p):
    """(n, 2) array of rho [m] (Eq. 14) and th_q [rad] of each row, as ``evaluate``
    computes them (NaN outside the workspace): what a QSM's error against its KSM
    reference needs, without the other derived columns."""
    out = np.full((rows.shape[0], len(REFERENCE_DERIVED)), np.nan)
    ws = new_workspace()
    for r in range(rows.shape[0]):
        if fill_kinematics(rows[r, C_THP], rows[r, C_TH1], p, rows[r, C_LQ], ws):
            out[r, 0] = ws[W_RHO][0]
            out[r, 1] = distal_angle(ws[W_LAM][0], p)
    return out


@njit(cache=True)
def stiffness_terms_rows(rows, p):
    """(n, 5, 2, 2) array of K_psi, K_l, K_rho, K_Et, K_En [N*m/rad] for each row."""
    out = np.full((rows.shape[0], K_M, N_PSI, N_PSI), np.nan)  # the terms before their sum K_M
    _stiffness_terms_rows(rows, p, out, new_workspace())
    return out


@njit(cache=True)
def _stiffness_terms_rows(rows, p, out, ws):
    """``stiffness_terms_rows`` into ``out`` on a workspace owned by the caller."""
    ws, p = borrowed(ws), borrowed(p)
    for r in range(rows.shape[0]):
        rho0, state, l_q = rows[r, C_RHO0], int(rows[r, C_STATE]), rows[r, C_LQ]
        fill_springs(p, state, ws)
        if not fill_kinematics(rows[r, C_THP], rows[r, C_TH1], p, l_q, ws):
            continue
        terms = stiffness_terms_into(rho0, ws)
        for t in range(K_M):
            for i in range(N_PSI):
                for j in range(N_PSI):
                    out[r, t, i, j] = terms[t, i, j]
