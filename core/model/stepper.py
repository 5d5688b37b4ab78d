"""The paper's QSM one step at a time, for control loops (Sect. 3.3.3).

``QSMStepper`` holds the configuration psi, the contact state, the frozen l_q
and the commanded rho0, plus a preallocated workspace; each ``step`` makes one
compiled call of ``qsm.paper_step`` -- the same step ``qsm.sweep`` runs, so a
stepper driven along a grid reproduces ``api.qsm_sweep`` row for row.

    stepper = QSMStepper(paper_design("a"), 15e-3)   # KSM equilibrium at 15 mm
    for _ in range(1000):
        th_p, th_1 = stepper.step(2e-6)               # rho0 += 2 um

SI units: rho0 [m], angles [rad], l_q [m].
"""
from __future__ import annotations

import numpy as np

from .jit import bound_call, njit

from . import api, ksm
from .mechanism import fill_springs, new_workspace
from .qsm import paper_step
from .statics import borrowed

# Layout of the stepper's state vector.
X_THP, X_TH1, X_RHO0, X_STATE, X_LQ = range(5)


@njit(cache=True)
def _advance(x, p, ws, T, drho0, rho0_new):
    """One paper QSM step of the state ``x`` in place: psi += T(psi, rho0) drho0, contact test.

    Returns the status of ``qsm.paper_step``; on failure ``x`` is unchanged.
    """
    ws, p, T = borrowed(ws), borrowed(p), borrowed(T)
    psi = x[X_THP:X_TH1 + 1]
    status, state, l_q = paper_step(psi, x[X_RHO0], drho0, p, int(x[X_STATE]), x[X_LQ], ws, T)
    if status == ksm.OK:
        x[X_RHO0], x[X_STATE], x[X_LQ] = rho0_new, state, l_q
    return status


class QSMStepper:
    """Advance the paper's QSM one rho0 increment per call, cheap enough for a control loop
    driven from Python (its cost per call: ``make bench``, quoted in the README).

    ``design``: a ``FingerDesign`` or its vector. Without ``psi`` the stepper
    starts from the exact KSM equilibrium at ``rho0`` (contact state and l_q
    included), as ``api.qsm_sweep`` does; otherwise from ``psi`` [rad] in
    ``state`` with ``l_q`` [m].
    """

    def __init__(self, design, rho0: float, psi=None, state: int | None = None, l_q: float | None = None):
        self._p = api.design_vector(design)
        if psi is None:
            row = api.ksm_sweep(self._p, [rho0]).rows[-1]
            psi, state, l_q = row[[ksm.C_THP, ksm.C_TH1]], int(row[ksm.C_STATE]), float(row[ksm.C_LQ])
        state = 0 if state is None else int(state)
        l_q = 0.0 if l_q is None else float(l_q)
        self._x = np.array([psi[0], psi[1], rho0, state, l_q], dtype=np.float64)
        self._ws = new_workspace()
        self._T = np.empty(2)
        fill_springs(self._p, state, self._ws)
        self._step = bound_call(_advance, (self._x, self._p, self._ws, self._T, 0.0, 0.0))

    def step(self, drho0: float) -> tuple[float, float]:
        """rho0 += drho0 [m]; returns the new (th_p, th_1) [rad]."""
        return self._advance(float(drho0), float(self._x[X_RHO0] + drho0))

    def step_to(self, rho0: float) -> tuple[float, float]:
        """One step to the commanded ``rho0`` [m] exactly (drho0 = rho0 - current rho0)."""
        return self._advance(float(rho0 - self._x[X_RHO0]), float(rho0))

    def _advance(self, drho0, rho0_new):
        x = self._x
        status = self._step(x, self._p, self._ws, self._T, drho0, rho0_new)
        if status != ksm.OK:
            api._raise_for(status, float(x[X_RHO0]), self._p)
        return x[X_THP], x[X_TH1]

    @property
    def psi(self) -> np.ndarray:
        """(th_p, th_1) [rad] (a copy)."""
        return self._x[X_THP:X_TH1 + 1].copy()

    @property
    def rho0(self) -> float:
        return float(self._x[X_RHO0])

    @property
    def state(self) -> int:
        return int(self._x[X_STATE])

    @property
    def l_q(self) -> float:
        return float(self._x[X_LQ])

    def row(self) -> np.ndarray:
        """The current point as a sweep row (``ksm.C_*`` layout, as ``qsm.sweep`` writes it)."""
        r = np.zeros(ksm.N_ROW)
        r[ksm.C_RHO0], r[ksm.C_THP], r[ksm.C_TH1] = self._x[X_RHO0], self._x[X_THP], self._x[X_TH1]
        r[ksm.C_STATE], r[ksm.C_LQ] = self._x[X_STATE], self._x[X_LQ]
        return r
