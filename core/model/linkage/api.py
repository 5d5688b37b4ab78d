"""Python entry points of the generic model: arrays in, rows out, exceptions on failure.

SI units: the command u in the actuator's unit ([m], [rad] or [N*m]), angles [rad].
"""
from __future__ import annotations

import numpy as np

from core.model.errors import LinkageEquilibriumNotFound, LinkageWorkspaceExit
from core.model.jit import njit
from . import ksm, qsm, qsm_variants
from .arrays import Linkage, new_work
from .entry import configure, statics_into, transmission_into
from .statics import joint_angle, spring_length
from .arrays import PRISMATIC, ROTARY

MAX_EVENT_ROWS = 64


def start_work(lk: Linkage, q_closed: np.ndarray, contact_state=None):
    """A ``Work`` posed for continuation from the closed configuration ``q_closed``."""
    wk = new_work(lk)
    wk.q[:] = q_closed
    if contact_state is not None:
        wk.state[:] = contact_state
    return wk


@njit(cache=True)
def unloaded_command(lk: Linkage, wk) -> float:
    """The command at which the actuator is unloaded at the configuration ``wk`` holds
    (compiled: ``batch`` calls it from its parallel kernel)."""
    kind = int(lk.act_kind[0])
    if kind == PRISMATIC:
        return spring_length(lk, wk, int(lk.act_index[0]))
    if kind == ROTARY:
        return joint_angle(lk, wk, int(lk.act_index[0]))
    return 0.0


def _raise_for(status: int, u: float, lk: Linkage):
    if status == ksm.OUT_OF_WORKSPACE:
        raise LinkageWorkspaceExit(u)
    raise LinkageEquilibriumNotFound(u)


def ksm_rows(lk: Linkage, q_closed, mode_sign: float, us, *, exact: bool = True) -> np.ndarray:
    """KSM rows (``ksm.R_*``) along the command grid ``us``, from the rest configuration."""
    us = np.ascontiguousarray(us, dtype=np.float64)
    wk = start_work(lk, q_closed)
    configure(lk, wk, wk.q[lk.psi_idx].copy(), mode_sign)
    u0 = unloaded_command(lk, wk)
    out = np.zeros((us.size + MAX_EVENT_ROWS, ksm.row_width(lk)))
    psi0 = np.ascontiguousarray(q_closed[lk.psi_idx], dtype=np.float64)
    n, status, k, u = ksm.sweep(lk, wk, us, psi0, u0, mode_sign, exact, out)
    if status != ksm.OK:
        _raise_for(status, u, lk)
    if n > out.shape[0]:
        raise LinkageEquilibriumNotFound(float(us[-1]), "more contact events than rows")
    return out[:n].copy()


def statics_at(lk: Linkage, q, contact_state, contact_pt, u, mode_sign: float):
    """(V [J], S [N*m], K_M [N*m/rad], T) at the configuration q (psi taken from q,
    lambda re-closed from q) with the given contact states and material points."""
    wk = start_work(lk, np.asarray(q, float), contact_state)
    wk.contact_pt[:] = contact_pt
    psi = np.ascontiguousarray(np.asarray(q, float)[lk.psi_idx])
    if not configure(lk, wk, psi, mode_sign):
        raise LinkageWorkspaceExit(u)
    V = statics_into(lk, wk, u, True)
    T = np.empty(lk.psi_idx.shape[0])
    transmission_into(lk, wk, T)
    return V, wk.S.copy(), wk.K.copy(), T


def work_from_row(lk: Linkage, row: np.ndarray):
    """(``Work``, psi) at a sweep row (``ksm.R_*``): its q, contact states and material points."""
    m, C = lk.tj_parent.shape[0], lk.ct_body.shape[0]
    q = row[ksm.R_Q:ksm.R_Q + m]
    mask = int(row[ksm.R_STATE])
    wk = start_work(lk, q, [(mask >> c) & 1 for c in range(C)])
    wk.contact_pt[:] = row[ksm.R_Q + m:ksm.R_Q + m + 2 * C].reshape(C, 2)
    return wk, np.ascontiguousarray(q[lk.psi_idx])


def qsm_rows(lk: Linkage, start_row: np.ndarray, mode_sign: float, us) -> np.ndarray:
    """The paper's QSM rows along ``us`` from a KSM row at us[0] (its q, states, contact points)."""
    us = np.ascontiguousarray(us, dtype=np.float64)
    wk, psi0 = work_from_row(lk, start_row)
    out = np.zeros((us.size, ksm.row_width(lk)))
    n, status, k = qsm.sweep(lk, wk, us, psi0, mode_sign, out)
    if status != ksm.OK:
        _raise_for(status, float(us[min(k, us.size - 1)]), lk)
    return out[:n].copy()


def qsm_variant_rows(lk: Linkage, start_row: np.ndarray, mode_sign: float, us,
                     variant: str = qsm_variants.DEFAULT_VARIANT) -> np.ndarray:
    """Rows of a QSM variant (``qsm_variants``; "paper" is ``qsm_rows``) along ``us`` from a
    KSM row at us[0]. Events (variants with "event") are located to ``ksm.EVENT_TOL``
    of the sweep's range, as the exact KSM locates its own."""
    key = qsm_variants.canonical_variant(variant)
    if key == qsm_variants.DEFAULT_VARIANT:
        return qsm_rows(lk, start_row, mode_sign, us)
    us = np.ascontiguousarray(us, dtype=np.float64)
    event, heun, corrector = qsm_variants.VARIANT_FLAGS[key]
    span = abs(us[-1] - us[0]) if us.size > 1 else 1.0
    wk, psi0 = work_from_row(lk, start_row)
    out = np.zeros((us.size + MAX_EVENT_ROWS, ksm.row_width(lk)))
    n, status, k = qsm_variants.variant_sweep(lk, wk, us, psi0, float(mode_sign), event, heun, corrector,
                                              ksm.EVENT_TOL * span, out)
    if status != ksm.OK:
        _raise_for(status, float(us[min(k, us.size - 1)]), lk)
    if n > out.shape[0]:
        raise LinkageEquilibriumNotFound(float(us[-1]), f"QSM variant {key!r}: more contact events than rows")
    return out[:n].copy()
