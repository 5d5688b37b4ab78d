"""Finite differences of the generic linkage model (test helper, ``tests/test_linkage_model.py``).

``Probe`` evaluates the tool at any psi with the contact state and frozen
material points of one sweep row (loops re-closed from the row's q, on the
row's assembly mode); ``gradient`` and ``hessian`` are fourth-order central
differences (error O(h^4) plus round-off O(eps f / h) and O(eps f / h^2)).
"""
from __future__ import annotations

import copy

import numpy as np

from core.model.linkage import api as lapi
from core.model.linkage import ksm as lksm
from core.model.linkage.kinematics import configure
from core.model.linkage.statics import statics_into

D1 = ((-2, 1.0 / 12), (-1, -8.0 / 12), (1, 8.0 / 12), (2, -1.0 / 12))  # f' h = sum w f(x + k h)


class Probe:
    """The tool's V, S, K_M, q, E, Q2 at psi, in the state of the sweep row ``row``."""

    def __init__(self, cl, row, state_mask=None):
        lk = cl.linkage
        self.lk, self.mode = lk, cl.mode_sign
        m, C = lk.tj_parent.shape[0], lk.ct_body.shape[0]
        self.q = row[lksm.R_Q:lksm.R_Q + m].copy()
        mask = int(row[lksm.R_STATE]) if state_mask is None else state_mask
        self.mask = mask
        self.state = [(mask >> c) & 1 for c in range(C)]
        self.pts = row[lksm.R_Q + m:].reshape(C, 2).copy()
        self.u = float(row[lksm.R_U])
        self.psi = self.q[lk.psi_idx].copy()
        self._seen = {}

    def reposed(self, q):
        """The same probe closing its loops from the guess q (a configuration already closed
        elsewhere: the tool's closure then keeps it as it is)."""
        other = copy.copy(self)
        other.q, other._seen = np.array(q, dtype=float), {}
        return other

    def at(self, psi):
        """dict(V, S, K, q, E, Q2) at psi (cached: the stencils share their points)."""
        key = tuple(np.asarray(psi, float))
        if key not in self._seen:
            self._seen[key] = self._evaluate(psi)
        return self._seen[key]

    def _evaluate(self, psi):
        wk = lapi.start_work(self.lk, self.q, self.state)
        wk.contact_pt[:] = self.pts
        if not configure(self.lk, wk, np.ascontiguousarray(psi, dtype=float), self.mode):
            raise AssertionError(f"no closure at psi = {psi}")
        V = statics_into(self.lk, wk, self.u, True)
        return dict(V=V, S=wk.S.copy(), K=wk.K.copy(), q=wk.q.copy(), E=wk.E.copy(), Q2=wk.Q2.copy())


def gradient(f, x, h):
    """d f / d x_a (stacked on the last axis) by the 5-point stencil; f returns an array."""
    x = np.asarray(x, float)
    cols = []
    for a in range(x.size):
        acc = 0.0
        for k, w in D1:
            xk = x.copy()
            xk[a] += k * h
            acc = acc + w * np.asarray(f(xk))
        cols.append(acc / h)
    return np.stack(cols, axis=-1)


def hessian(f, x, h):
    """d2 f / d x_a d x_b of a scalar f: the 5-point stencil applied twice (16 points per pair)."""
    x = np.asarray(x, float)
    n = x.size
    H = np.zeros((n, n))
    for a in range(n):
        for b in range(a, n):
            acc = 0.0
            for ka, wa in D1:
                for kb, wb in D1:
                    xk = x.copy()
                    xk[a] += ka * h
                    xk[b] += kb * h
                    acc += wa * wb * f(xk)
            H[a, b] = H[b, a] = acc / (h * h)
    return H
