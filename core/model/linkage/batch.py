"""Many linkage designs at once: the generic KSM sweep of each, in parallel over the cores.

The counterpart of ``core.model.batch.ksm_sweeps`` for linkages: designs of one
topology (every ``Linkage`` array of the same shape, as the patched designs of a
design map are) are stacked into one ``Linkage`` whose arrays have a leading
design axis (``stack``), and one compiled call runs ``ksm.sweep`` for each
design in a ``prange`` (numba's threads, ``numba.set_num_threads``). Design i's
rows are those of ``api.ksm_rows(linkages[i], q_closed[i], mode_signs[i], us)``
bit for bit: the same kernel from the same start.

Units: the command u in the actuator's unit ([m], [rad] or [N*m]), angles [rad].
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from core.model.jit import njit, prange
from . import api, ksm
from .arrays import Linkage, Work, new_work
from .kinematics import configure


@dataclass
class LinkageSweeps:
    """KSM sweeps of many designs along one grid: ``rows[i, :counts[i]]`` in the ``ksm.R_*``
    layout; ``status[i]`` (``ksm.OK``, ``NOT_CONVERGED``, ``OUT_OF_WORKSPACE``) and the
    command ``fail_u[i]`` where sweep i failed."""

    rows: np.ndarray
    counts: np.ndarray
    status: np.ndarray
    fail_u: np.ndarray

    def __len__(self):
        return self.counts.size

    def sweep(self, i: int) -> np.ndarray:
        """Design i's rows (a copy)."""
        return self.rows[i, :self.counts[i]].copy()


def stack(linkages) -> Linkage:
    """One ``Linkage`` whose every array has a leading axis over ``linkages`` (one topology).

    Raises ValueError naming the first array whose shape differs between two designs."""
    linkages = list(linkages)
    if not linkages:
        raise ValueError("no linkage to stack")
    first = linkages[0]
    for lk in linkages[1:]:
        for name, a, b in zip(Linkage._fields, first, lk):
            if a.shape != b.shape or a.dtype != b.dtype:
                raise ValueError(f"linkages of different topologies: {name} is {a.dtype}{list(a.shape)} "
                                 f"and {b.dtype}{list(b.shape)}")
    return Linkage(*(np.ascontiguousarray(np.stack(arrays)) for arrays in zip(*linkages)))


def _stacked_work(lk: Linkage, count: int) -> Work:
    """``count`` zeroed ``Work``s for ``lk``'s topology, stacked (as ``arrays.new_work``)."""
    one = new_work(lk)
    return Work(*(np.repeat(a[np.newaxis], count, axis=0) for a in one))  # copies: writable


@njit(cache=True, inline='always')
def design_of(b, i):
    """Design i of a stacked ``Linkage`` (views of its arrays)."""
    return Linkage(
        b.tj_parent[i], b.tj_child[i], b.tj_ppt[i], b.tj_cpt[i], b.tj_sign[i], b.tj_offset[i],
        b.on_path[i], b.cut_a[i], b.cut_b[i], b.cut_apt[i], b.cut_bpt[i], b.W[i], b.w0[i],
        b.k_joint[i], b.rest_joint[i], b.sp_body[i], b.sp_pt[i], b.sp_k[i], b.sp_len0[i],
        b.act_kind[i], b.act_index[i], b.act_k[i], b.ct_body[i], b.ct_o[i], b.ct_t[i], b.ct_n[i],
        b.ct_len[i], b.ct_anchor[i], b.ct_k[i], b.ct_model[i], b.psi_idx[i], b.lam_idx[i],
        b.q_rest[i], b.phalanx[i], b.scale[i])


@njit(cache=True, inline='always')
def work_of(b, i):
    """Work i of a stacked ``Work`` (views of its arrays)."""
    return Work(
        b.q[i], b.theta[i], b.cs[i], b.origin[i], b.jpos[i], b.phi[i], b.phi_q[i], b.E[i], b.Q2[i],
        b.om[i], b.mom[i], b.om2[i], b.mom2[i], b.S[i], b.K[i], b.vec[i], b.mat[i],
        b.contact_pt[i], b.state[i], b.q_keep[i], b.k_scale[i])


@njit(cache=True, parallel=True)
def _ksm_sweeps(lb, wb, us, modes, exact, rows, counts, status, fail_u):
    """``ksm.sweep`` of every design of the stacked ``lb`` from its rest pose (``wb.q``)."""
    for i in prange(counts.shape[0]):
        lk, wk = design_of(lb, i), work_of(wb, i)
        psi0 = np.empty(lk.psi_idx.shape[0])
        for a in range(psi0.shape[0]):
            psi0[a] = wk.q[lk.psi_idx[a]]
        if configure(lk, wk, psi0.copy(), modes[i]):
            n, st, _, u = ksm.sweep(lk, wk, us, psi0, api.unloaded_command(lk, wk), modes[i], exact, rows[i])
            counts[i], status[i], fail_u[i] = n, st, u
        else:
            counts[i], status[i], fail_u[i] = 0, ksm.OUT_OF_WORKSPACE, us[0]


def ksm_sweeps(linkages, q_closed, mode_signs, us, *, exact: bool = True) -> LinkageSweeps:
    """The KSM sweep of each design along the same command grid ``us`` (``api.ksm_rows`` for
    each), in parallel. ``linkages``: ``Linkage``s of one topology; ``q_closed`` [N, m] their
    rest configurations [rad]; ``mode_signs`` [N] their assembly modes. Failures are per
    design in ``status`` (never raised). The rows take N (len(us) + ``api.MAX_EVENT_ROWS``)
    ``ksm.row_width`` floats: callers chunk large sets of designs."""
    linkages = list(linkages)
    lb = stack(linkages)
    count = len(linkages)
    us = np.ascontiguousarray(us, dtype=np.float64)
    wb = _stacked_work(linkages[0], count)
    wb.q[:] = np.asarray(q_closed, dtype=np.float64).reshape(count, -1)
    modes = np.ascontiguousarray(np.broadcast_to(np.asarray(mode_signs, dtype=np.float64), (count,)))
    rows = np.zeros((count, us.size + api.MAX_EVENT_ROWS, ksm.row_width(linkages[0])))
    counts = np.zeros(count, dtype=np.int64)
    status = np.zeros(count, dtype=np.int64)
    fail_u = np.zeros(count)
    _ksm_sweeps(lb, wb, us, modes, exact, rows, counts, status, fail_u)
    overflow = counts > rows.shape[1]  # more event rows than ``api.MAX_EVENT_ROWS``
    status[overflow], fail_u[overflow], counts[overflow] = ksm.NOT_CONVERGED, us[-1], rows.shape[1]
    return LinkageSweeps(rows, counts, status, fail_u)
