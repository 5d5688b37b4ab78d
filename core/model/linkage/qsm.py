"""The paper's quasi-static model (Sect. 3.3.3) for any linkage: psi <- psi + T(psi) du.

An explicit Euler step along T = K_M^-1 K*_0, lambda re-closed at the new psi,
then the contact test at the end of the step: a contact whose event function
(``ksm.event_value``) crossed 0 during the step switches (established where the
object point's foot is on the contact segment, released where its normal force
turned tensile). Rows use ``ksm.R_*``. Units: u as the actuator's, angles [rad].
"""
from __future__ import annotations

import numpy as np

from core.model.jit import njit
from .refs import as_ref, copy_into, flag, views
from .kinematics import configure
from .ksm import (OK, OUT_OF_WORKSPACE, NOT_CONVERGED, _foot_on_segment, _write_row,
                  event_values_into, switch_contact)
from .statics import statics_into, transmission_into


@njit(cache=True)
def paper_step(lk, wk, psi, u, du, mode, T, g_before, g_after):
    """One QSM step in place from the configuration ``wk`` holds at psi; returns a status."""
    lr, wr = as_ref(lk), as_ref(wk)  # passed on to the kernels called below
    lk, wk = views(lr), views(wr)
    statics_into(lr, wr, u, flag(True))
    if not transmission_into(lr, wr, T):
        return NOT_CONVERGED
    for i in range(psi.shape[0]):
        psi[i] += T[i] * du
    if not configure(lr, wr, psi, mode, flag(True)):
        return OUT_OF_WORKSPACE
    event_values_into(lr, wr, g_after)
    switched = False
    for c in range(g_after.shape[0]):
        if g_before[c] < 0.0 and g_after[c] >= 0.0 and (wk.state[c] != 0 or _foot_on_segment(lr, wr, c)):
            switch_contact(lr, wr, c)
            switched = True
    if switched:
        event_values_into(lr, wr, g_after)
    copy_into(g_before, g_after)
    return OK


@njit(cache=True)
def sweep(lk, wk, us, psi_start, mode, out):
    """Paper QSM along ``us`` from the equilibrium psi_start at us[0] (``wk`` holds its
    contact states and closure). One row per grid point; returns (rows, status, index)."""
    lr, wr = as_ref(lk), as_ref(wk)  # passed on to the kernels called below
    lk, wk = views(lr), views(wr)
    n, C = psi_start.shape[0], wk.state.shape[0]
    psi, T = psi_start.copy(), np.empty(n)
    g_before, g_after = np.empty(C), np.empty(C)
    if not configure(lr, wr, psi, mode, flag(True)):
        return 0, OUT_OF_WORKSPACE, 0
    event_values_into(lr, wr, g_before)
    for k in range(us.shape[0]):
        if k > 0:
            status = paper_step(lr, wr, psi, us[k - 1], us[k] - us[k - 1], mode, T, g_before, g_after)
            if status != OK:
                return k, status, k
        _write_row(lr, wr, out, k, us[k], 0.0, 0.0, 0.0)
    return us.shape[0], OK, -1
