"""Quasi-static model (Sect. 3.3.3): psi <- psi + T(psi) * drho0.

``paper`` is the algorithm exactly as the paper runs it: an explicit Euler step
along the transmission T = K_M^-1 k_rho H^T (Sect. 3.2.6), then the contact
test of Sect. 3.3.1 at the end of the step (so a contact established inside a
step lets the phalanx penetrate the object by up to about l_i * d th_i).
Rows use the column layout of ``ksm.py``. Units: rho0 [m], angles [rad].
"""
from __future__ import annotations

import numpy as np

from .jit import njit

from .ksm import OK, OUT_OF_WORKSPACE, _write_row
from .mechanism import BOTH_CONTACTS, contact_rule, fill_kinematics, fill_springs, frozen_l_q, new_workspace
from .statics import borrowed
from .stiffness import transmission_from_workspace


@njit(cache=True, inline='always')
def paper_step(psi, rho0, drho0, p, state, l_q, ws, T):
    """One QSM step in place: psi += T(psi, rho0) drho0, then the contact test.

    ``ws`` must hold the springs of ``state``. Returns (status, new state, l_q).
    """
    if not fill_kinematics(psi[0], psi[1], p, l_q, ws):
        return OUT_OF_WORKSPACE, state, l_q
    transmission_from_workspace(rho0, ws, T)
    psi[0] += T[0] * drho0
    psi[1] += T[1] * drho0
    new_state = contact_rule(psi[0], psi[1], p)
    if new_state != state:
        if new_state == BOTH_CONTACTS:
            l_q = frozen_l_q(psi[0], psi[1], p)
        fill_springs(p, new_state, ws)
    return OK, new_state, l_q


@njit(cache=True)
def sweep(rho0s, p, psi_start, state0, l_q0, out):
    """Paper QSM along ``rho0s`` [m] from the equilibrium ``psi_start`` at rho0s[0].

    Writes one row per grid point into ``out`` and returns (rows, status, index).
    """
    return _sweep(rho0s, p, psi_start, state0, l_q0, out, new_workspace(), np.empty((2, 2)))


@njit(cache=True)
def _sweep(rho0s, p, psi_start, state0, l_q0, out, ws, vecs):
    """``sweep`` on a workspace and two scratch vectors owned by the caller."""
    carry = np.empty(N_CARRY)
    sweep_start(rho0s[0], p, psi_start, state0, l_q0, out, ws, vecs, carry)
    rows, status, k = steps_continue(rho0s, p, out, np.int64(1), ws, vecs, carry)  # np.int64: see ksm.solve_from
    return 1 + rows, status, k


# What the QSM carries from one step to the next besides ``ws`` and psi (``vecs[1]``).
CARRY_STATE, CARRY_LQ = range(2)
N_CARRY = 2


@njit(cache=True)
def sweep_start(rho0_start, p, psi_start, state0, l_q0, out, ws, vecs, carry):
    """The start of ``sweep``: psi (``vecs[1]``), the springs in ``ws`` and ``carry``
    (CARRY_*) at the equilibrium ``psi_start`` at rho0_start [m], written as row 0 of ``out``."""
    ws, p, vecs = borrowed(ws), borrowed(p), borrowed(vecs)
    psi = vecs[1]
    psi[0], psi[1] = psi_start[0], psi_start[1]
    fill_springs(p, state0, ws)
    _write_row(out, 0, rho0_start, psi, state0, l_q0, 0.0, 0.0, 0.0)
    carry[CARRY_STATE], carry[CARRY_LQ] = state0, l_q0


@njit(cache=True)
def steps_continue(rho0s, p, out, row0, ws, vecs, carry):
    """QSM steps from rho0s[0] [m], where ``sweep_start`` or the previous call left psi
    (``vecs[1]``), ``ws`` and ``carry``, to each of rho0s[1:]; the row of rho0s[k] goes
    to out[row0 + k - 1]. A sweep stepped chunk by chunk computes the same rows as in
    one call. Returns (rows written, status, index in rho0s of the failing point or -1)."""
    ws, p, vecs = borrowed(ws), borrowed(p), borrowed(vecs)
    T, psi = vecs[0], vecs[1]
    state, l_q = int(carry[CARRY_STATE]), carry[CARRY_LQ]
    for k in range(1, rho0s.shape[0]):
        status, state, l_q = paper_step(psi, rho0s[k - 1], rho0s[k] - rho0s[k - 1], p, state, l_q, ws, T)
        if status != OK:
            return k - 1, status, k
        _write_row(out, row0 + k - 1, rho0s[k], psi, state, l_q, 0.0, 0.0, 0.0)
    carry[CARRY_STATE], carry[CARRY_LQ] = state, l_q
    return rho0s.shape[0] - 1, OK, -1
