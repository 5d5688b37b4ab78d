"""Many equilibria in one call: the compiled KSM over batches of (design, rho0).

Three entry points, all running the kernels of ``ksm.py`` (no other copy of
the equations), in parallel over the cores numba is allowed
(``numba.set_num_threads``):

* ``solve``: independent equilibria S(psi, rho0_i; design_i) = 0, each by
  Newton from its own guess in a given contact state -- what
  ``api.solve_equilibrium`` does, many at once (design studies warm-started
  from a nominal solution, Monte-Carlo over tolerances);
* ``ksm_points``: independent equilibria from scratch, each the exact KSM from
  the open finger to its rho0 along ``approach_grid`` (steps of at most
  ``max_step``), contact events located on the way -- the last row of
  ``api.ksm_sweep(design, approach_grid(design, rho0, max_step))``;
* ``ksm_sweeps``: designs x one rho0 grid, the exact or paper-switching KSM
  sweep of each design (``api.ksm_sweep`` for each).

Designs are ``float64[N_PARAMS]`` vectors (``FingerDesign.as_vector``), one
per row of a 2-D array, or one vector for all. SI units: rho0 [m], angles
[rad], |S| [N*m]. Failures are reported per point in ``status`` (``ksm.OK``,
``ksm.NOT_CONVERGED``, ``ksm.OUT_OF_WORKSPACE``); ``check=True`` raises the
first one as ``EquilibriumNotFound`` / ``WorkspaceExit``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import api, ksm
from .design import N_PARAMS
from .jit import get_num_threads, njit, prange
from .mechanism import (
    N_PSI, NO_CONTACT, fill_kinematics, fill_springs, new_workspace, rest_configuration_into,
)
from .statics import borrowed
from .workspace import W_RHO

MAX_STEP = 0.5e-3  # [m] largest rho0 step of ``ksm_points``' approach from the open finger


@dataclass
class Equilibria:
    """One equilibrium per input point: psi (n, 2) [rad], status, Newton iterations, |S|_inf [N*m]."""

    psi: np.ndarray
    status: np.ndarray
    iterations: np.ndarray
    residual: np.ndarray
    state: np.ndarray  # contact state of each equilibrium (0, 1, 2)
    l_q: np.ndarray  # frozen l_q [m]

    @property
    def ok(self) -> np.ndarray:
        return self.status == ksm.OK


@dataclass
class SweepBatch:
    """KSM sweeps of many designs along one grid: ``rows[i, :counts[i]]`` in the ``ksm.C_*`` layout."""

    designs: np.ndarray
    rows: np.ndarray
    counts: np.ndarray
    status: np.ndarray
    fail_rho0: np.ndarray  # rho0 [m] where sweep i failed (status != OK)

    def __len__(self):
        return self.counts.size

    def sweep(self, i: int) -> api.Sweep:
        """Design i's sweep as an ``api.Sweep`` (derived columns evaluated now)."""
        return api.Sweep("ksm", self.designs[i], self.rows[i, :self.counts[i]].copy())


# --------------------------------------------------------------------------
# Compiled kernels
# --------------------------------------------------------------------------
@njit(cache=True)
def _solve_on(P, rho0, psi, state, l_q, status, iters, res, lo, hi, ws, S):
    """Newton for points lo..hi-1 on one workspace (owned by the caller), psi in place."""
    ws, S, P, psi = borrowed(ws), borrowed(S), borrowed(P), borrowed(psi)
    for i in range(lo, hi):
        p = P[i]
        fill_springs(p, state[i], ws)
        st, it, r = ksm.newton(psi[i], rho0[i], p, l_q[i], ws, S)
        status[i], iters[i], res[i] = st, it, r


@njit(cache=True)
def _solve_range(P, rho0, psi, state, l_q, status, iters, res, lo, hi):
    """``_solve_on`` with a workspace of its own (one per parallel chunk)."""
    _solve_on(P, rho0, psi, state, l_q, status, iters, res, lo, hi, new_workspace(), np.empty(2))


@njit(cache=True, parallel=True)
def _solve_many(P, rho0, psi, state, l_q, status, iters, res, chunks):
    """Newton for every point, ``chunks`` contiguous ranges in parallel (one workspace each)."""
    n = rho0.shape[0]
    for c in prange(chunks):
        _solve_range(P, rho0, psi, state, l_q, status, iters, res, c * n // chunks, (c + 1) * n // chunks)


@njit(cache=True)
def _approach_grid(p, rho0, max_step):
    """rho0 grid [m] from the actuator length of the open finger (rest configuration) to
    ``rho0`` in equal steps of at most ``max_step``; empty outside the four-bar workspace."""
    ws = new_workspace()
    fill_springs(p, NO_CONTACT, ws)
    rest = np.empty(N_PSI)
    rest_configuration_into(p, rest)
    if not fill_kinematics(rest[0], rest[1], p, 0.0, ws):
        return np.empty(0)
    rho_rest = ws[W_RHO][0]
    n = max(1, int(math.ceil(abs(rho0 - rho_rest) / max_step)))
    grid = rho_rest + (rho0 - rho_rest) * (np.arange(1, n + 1) / n)
    grid[n - 1] = rho0
    return grid


@njit(cache=True)
def _ksm_point(p, rho0, max_step, row):
    """Exact KSM from the open finger to rho0 along ``_approach_grid``; its last row into ``row``."""
    grid = _approach_grid(p, rho0, max_step)
    if grid.size == 0:
        return ksm.OUT_OF_WORKSPACE
    start = np.empty(N_PSI)
    rest_configuration_into(p, start)
    out = np.zeros((grid.size + 2 * api.MAX_EVENTS, ksm.N_ROW))
    n, st, _, _ = ksm.sweep(grid, p, start, NO_CONTACT, 0.0, True, out)
    if st == ksm.OK:
        row[:] = out[n - 1]
    return st


@njit(cache=True, parallel=True)
def _ksm_points(P, rho0, max_step, rows, status):
    for i in prange(rho0.shape[0]):
        status[i] = _ksm_point(P[i], rho0[i], max_step, rows[i])


@njit(cache=True, parallel=True)
def _ksm_sweeps(rho0s, P, exact, rows, counts, status, fail_rho0):
    for i in prange(P.shape[0]):
        start = np.empty(N_PSI)
        rest_configuration_into(P[i], start)
        n, st, _, r = ksm.sweep(rho0s, P[i], start, NO_CONTACT, 0.0, exact, rows[i])
        counts[i], status[i], fail_rho0[i] = n, st, r


# --------------------------------------------------------------------------
# Python entry points
# --------------------------------------------------------------------------
def _matrix(designs) -> np.ndarray:
    """A FingerDesign, a vector or a 2-D array of vectors, as a float64 array."""
    if hasattr(designs, "as_vector"):
        return designs.as_vector()
    return np.asarray([d.as_vector() if hasattr(d, "as_vector") else d for d in designs]
                      if isinstance(designs, (list, tuple)) else designs, dtype=np.float64)


def _designs(designs, n: int) -> np.ndarray:
    """(n, N_PARAMS) contiguous float64 array from one design or one per point."""
    P = _matrix(designs)
    if P.ndim == 1:
        P = np.broadcast_to(P, (n, P.size))
    if P.shape != (n, N_PARAMS):
        raise ValueError(f"designs: expected {N_PARAMS} parameters for each of {n} points, got shape {P.shape}")
    return np.ascontiguousarray(P)


def _points(rho0) -> np.ndarray:
    rho0 = np.ascontiguousarray(rho0, dtype=np.float64)
    if rho0.ndim != 1:
        raise ValueError(f"rho0: expected a 1-D array [m], got shape {rho0.shape}")
    return rho0


def _raise_first(status, rho0, P, iters=None, res=None):
    bad = np.flatnonzero(status != ksm.OK)
    if bad.size:
        i = bad[0]
        api._raise_for(int(status[i]), float(rho0[i]), P[i],
                       0 if iters is None else int(iters[i]), np.nan if res is None else float(res[i]))


def solve(designs, rho0, guess, state=NO_CONTACT, l_q=0.0, *, check: bool = True) -> Equilibria:
    """Independent equilibria by Newton from ``guess`` (n, 2) [rad] in contact ``state``
    (0/1/2, scalar or per point) with frozen ``l_q`` [m]; one per rho0 [m].

    Point i equals ``api.solve_equilibrium(designs[i], rho0[i], guess[i], state[i], l_q[i])``.
    """
    rho0 = _points(rho0)
    n = rho0.size
    P = _designs(designs, n)
    psi = np.array(np.broadcast_to(np.asarray(guess, dtype=np.float64), (n, 2)))
    states = np.ascontiguousarray(np.broadcast_to(np.asarray(state, dtype=np.int64), (n,)))
    l_qs = np.ascontiguousarray(np.broadcast_to(np.asarray(l_q, dtype=np.float64), (n,)))
    status = np.zeros(n, dtype=np.int64)
    iters = np.zeros(n, dtype=np.int64)
    res = np.zeros(n)
    if n:
        _solve_many(P, rho0, psi, states, l_qs, status, iters, res, min(n, 4 * get_num_threads()))
    if check:
        _raise_first(status, rho0, P, iters, res)
    return Equilibria(psi, status, iters, res, states.copy(), l_qs.copy())


def approach_grid(design, rho0: float, max_step: float = MAX_STEP) -> np.ndarray:
    """The rho0 grid [m] along which ``ksm_points`` reaches ``rho0`` from the open finger."""
    return _approach_grid(api.design_vector(design), float(rho0), float(max_step))


def ksm_points(designs, rho0, *, max_step: float = MAX_STEP, check: bool = True) -> Equilibria:
    """Independent equilibria from scratch: for each (design_i, rho0_i) [m] the exact KSM
    from the open finger (contact events located) along ``approach_grid`` -- the last row
    of ``api.ksm_sweep(design_i, approach_grid(design_i, rho0_i, max_step))``."""
    rho0 = _points(rho0)
    n = rho0.size
    P = _designs(designs, n)
    rows = np.full((n, ksm.N_ROW), np.nan)
    status = np.zeros(n, dtype=np.int64)
    if n:
        _ksm_points(P, rho0, float(max_step), rows, status)
    if check:
        _raise_first(status, rho0, P)
    return Equilibria(rows[:, [ksm.C_THP, ksm.C_TH1]], status, rows[:, ksm.C_ITER],
                      rows[:, ksm.C_RES], rows[:, ksm.C_STATE], rows[:, ksm.C_LQ])


def ksm_sweeps(designs, rho0s, *, exact: bool = True, check: bool = True) -> SweepBatch:
    """The KSM sweep of each design along the same grid ``rho0s`` [m] (``api.ksm_sweep`` for each)."""
    rho0s = _points(rho0s)
    P = _matrix(designs)
    P = _designs(P, 1 if P.ndim == 1 else P.shape[0])
    m = P.shape[0]
    rows = np.zeros((m, rho0s.size + 2 * api.MAX_EVENTS, ksm.N_ROW))
    counts = np.zeros(m, dtype=np.int64)
    status = np.zeros(m, dtype=np.int64)
    fail_rho0 = np.zeros(m)
    if m:
        _ksm_sweeps(rho0s, P, exact, rows, counts, status, fail_rho0)
    if check:
        _raise_first(status, fail_rho0, P)
    return SweepBatch(P, rows, counts, status, fail_rho0)
