"""The KSM and the paper's QSM along a grid, part by part: each part's rows as soon as
they are computed, the sweep carrying its workspace from one part to the next.

The rows are those of ``api.ksm_rows`` / ``api.qsm_rows`` on the whole grid, to the
bit (the same compiled loop, continued), while only one part's rows are held. A grid
is an array or a ``grid.QSMGrid`` (whose points are made part by part).
Units: rho0 [m], angles [rad].
"""
from __future__ import annotations

import numpy as np

from . import ksm, qsm
from .api import _raise_for, ksm_sweep, rest_configuration
from .mechanism import NO_CONTACT, new_workspace


def _parts(n: int, rows: int):
    for start in range(0, n, rows):
        yield start, min(start + rows, n)


def _points(rho0s, which) -> np.ndarray:
    """The grid points ``which`` (a slice) as a contiguous float array."""
    return np.ascontiguousarray(rho0s[which], dtype=np.float64)


def ksm_row_chunks(p: np.ndarray, rho0s: np.ndarray, rows: int):
    """The exact KSM (``api.ksm_rows(p, rho0s, exact=True)``, from rest) in parts of
    ``rows`` grid points: yields each part's rows, contact events included."""
    ws, vecs, carry = new_workspace(), np.empty((4, 2)), np.empty(ksm.N_CARRY)
    if ksm.sweep_start(p, rest_configuration(p), NO_CONTACT, 0.0, ws, vecs, carry) != ksm.OK:
        _raise_for(ksm.OUT_OF_WORKSPACE, rho0s[0], p)
    # At most MAX_EVENTS_PER_POINT event rows per grid point, else the sweep fails.
    out = np.zeros((min(rows, len(rho0s)) * (1 + ksm.MAX_EVENTS_PER_POINT), ksm.N_ROW))
    for start, stop in _parts(len(rho0s), rows):
        n, status, _, r = ksm.sweep_continue(_points(rho0s, slice(start, stop)), start, p, True, out,
                                             ws, vecs, carry)
        if status != ksm.OK:
            _raise_for(status, r, p)
        yield out[:n].copy()


def qsm_row_chunks(p: np.ndarray, rho0s: np.ndarray, rows: int):
    """The paper's QSM (``api.qsm_rows(p, rho0s)``, from the KSM at rho0s[0]) in parts
    of ``rows`` grid points: yields each part's rows."""
    row = ksm_sweep(p, _points(rho0s, slice(0, 1))).rows[-1]
    ws, vecs, carry = new_workspace(), np.empty((2, 2)), np.empty(qsm.N_CARRY)
    out = np.zeros((min(rows, len(rho0s)), ksm.N_ROW))
    qsm.sweep_start(float(rho0s[0]), p, row[[ksm.C_THP, ksm.C_TH1]].copy(), int(row[ksm.C_STATE]),
                    float(row[ksm.C_LQ]), out, ws, vecs, carry)
    first = 1  # rows of the part already in ``out``: the start's
    for start, stop in _parts(len(rho0s), rows):
        # From the last point computed (rho0s[start - 1]; the start for the first part).
        begin = max(start - 1, 0)
        n, status, k = qsm.steps_continue(_points(rho0s, slice(begin, stop)), p, out, first, ws, vecs, carry)
        if status != ksm.OK:
            _raise_for(status, rho0s[begin + k], p)
        yield out[:first + n].copy()
        first = 0
