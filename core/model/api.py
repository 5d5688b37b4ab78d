"""Python entry points of the model: arrays in, results out, exceptions on failure.

These wrap the compiled kernels (``ksm.sweep``, ``qsm.sweep``, ``points.evaluate``)
and turn their status codes into ``EquilibriumNotFound`` / ``WorkspaceExit``
naming rho0. SI units throughout: rho0 [m], angles [rad].
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from . import ksm, points, qsm
from .design import FingerDesign
from .errors import EquilibriumNotFound, WorkspaceExit
from .grid import qsm_grid  # noqa: F401  (re-exported)
from .mechanism import (
    N_PSI, NO_CONTACT, fill_kinematics, fill_springs, four_bar_workspace, new_workspace,
    rest_configuration_into,
)

# Sweep row columns (ksm.C_*), named as in the datasets.
ROW_COLUMNS = {
    "rho0": "m", "theta_p": "rad", "theta_1": "rad", "contact_state": "1", "l_q": "m",
    "is_event": "1", "newton_iterations": "1", "residual_norm": "N*m",
}
COLUMN_UNITS = {**ROW_COLUMNS, **points.DERIVED_COLUMNS}
MAX_EVENTS = 16


@dataclass
class Sweep:
    """One run along rho0: ``rows`` in the ``ksm.C_*`` layout and every named column."""

    kind: str  # "ksm" or "qsm"
    design: np.ndarray
    rows: np.ndarray
    columns: dict = field(default_factory=dict)

    def __post_init__(self):
        if not self.columns:
            derived = points.evaluate(self.rows, self.design)
            self.columns = {name: self.rows[:, i].copy() for i, name in enumerate(ROW_COLUMNS)}
            self.columns.update({name: derived[:, i] for i, name in enumerate(points.DERIVED_COLUMNS)})

    def __len__(self):
        return self.rows.shape[0]

    def __getitem__(self, name):
        return self.columns[name]

    @property
    def events(self) -> np.ndarray:
        """Rows written at located contact events (exact KSM only)."""
        return self.rows[self.rows[:, ksm.C_EVENT] == 1.0]

    def grid_only(self) -> "Sweep":
        """The same sweep without its event rows."""
        keep = self.rows[:, ksm.C_EVENT] == 0.0
        return Sweep(self.kind, self.design, self.rows[keep],
                     {k: v[keep] for k, v in self.columns.items()})


def design_vector(design) -> np.ndarray:
    """A FingerDesign or an already packed vector, as the kernels' float64 array."""
    if isinstance(design, FingerDesign):
        return design.as_vector()
    return np.ascontiguousarray(design, dtype=np.float64)


def rest_configuration(p: np.ndarray) -> np.ndarray:
    """psi_0 [rad]: where the finger starts open (``mechanism.rest_configuration_into``)."""
    psi = np.empty(N_PSI)
    rest_configuration_into(p, psi)
    return psi


def _raise_for(status: int, rho0: float, p: np.ndarray, iterations=0, residual=math.nan):
    if status == ksm.OUT_OF_WORKSPACE:
        raise WorkspaceExit(rho0, *four_bar_workspace(p))
    raise EquilibriumNotFound(rho0, iterations, residual)


def ksm_rows(design, rho0s, *, exact: bool = True, psi_start=None) -> np.ndarray:
    """The rows (``ksm.C_*`` layout) of ``ksm_sweep``, without its derived columns.

    For callers that only need the angles: the derived columns take several times
    the memory of the rows.
    """
    p = design_vector(design)
    rho0s = np.ascontiguousarray(rho0s, dtype=np.float64)
    start = rest_configuration(p) if psi_start is None else np.asarray(psi_start, float)
    out = np.zeros((rho0s.size + 2 * MAX_EVENTS, ksm.N_ROW))
    n, status, k, r = ksm.sweep(rho0s, p, start, NO_CONTACT, 0.0, exact, out)
    if n > out.shape[0]:  # more events than the buffer holds: run again with room for all
        out = np.zeros((n, ksm.N_ROW))
        n, status, k, r = ksm.sweep(rho0s, p, start, NO_CONTACT, 0.0, exact, out)
    if status != ksm.OK:
        _raise_for(status, r, p)
    return out[:n].copy()


def ksm_sweep(design, rho0s, *, exact: bool = True, psi_start=None) -> Sweep:
    """KSM along ``rho0s`` [m] starting open with no contact (Sect. 3.3.1).

    ``exact`` locates each contact event and adds it as a row; otherwise the
    paper's end-of-step switching is used.
    """
    p = design_vector(design)
    return Sweep("ksm", p, ksm_rows(p, rho0s, exact=exact, psi_start=psi_start))


def qsm_rows(design, rho0s, *, start: Sweep | None = None) -> np.ndarray:
    """The rows (``ksm.C_*`` layout) of ``qsm_sweep``, without its derived columns."""
    p = design_vector(design)
    rho0s = np.ascontiguousarray(rho0s, dtype=np.float64)
    if start is None:
        start = ksm_sweep(p, rho0s[:1])
    row = start.rows[-1]
    out = np.zeros((rho0s.size, ksm.N_ROW))
    n, status, k = qsm.sweep(rho0s, p, row[[ksm.C_THP, ksm.C_TH1]].copy(),
                             int(row[ksm.C_STATE]), float(row[ksm.C_LQ]), out)
    if status != ksm.OK:
        _raise_for(status, rho0s[k], p)
    return out


def qsm_sweep(design, rho0s, *, start: Sweep | None = None) -> Sweep:
    """The paper's QSM (Sect. 3.3.3) along ``rho0s`` [m], from the KSM solution at rho0s[0]."""
    p = design_vector(design)
    return Sweep("qsm", p, qsm_rows(p, rho0s, start=start))


def solve_equilibrium(design, rho0: float, guess, state: int = NO_CONTACT, l_q: float = 0.0):
    """One equilibrium S(psi, rho0) = 0 from ``guess`` [rad]: returns (psi, iterations, |S| [N*m])."""
    p = design_vector(design)
    ws = new_workspace()
    fill_springs(p, state, ws)
    psi = np.array(guess, dtype=float)
    status, it, res = ksm.newton(psi, rho0, p, l_q, ws, np.empty(2))
    if status != ksm.OK:
        _raise_for(status, rho0, p, it, res)
    return psi, it, res
