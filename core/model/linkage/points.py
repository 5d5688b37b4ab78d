"""Everything a sweep row of the generic model implies (the derived dataset columns).

A row (``ksm.R_*``) holds the command, q, the contact states and the frozen
contact points; ``evaluate`` re-poses the linkage there (lambda re-closed from
the row's q) and returns, per row, in the order of ``layout(lk)``: V [J], the
actuator's length [m] or angle [rad] and its force [N] or torque [N*m], every
cut joint's angle [rad], each phalanx's angle relative to the previous one
[rad], per contact (x, y) [m], (f_t, f_n) [N] (Eq. 19; f_n < 0 compressive) and
the depth of the object point behind the contact line [m], then S [N*m],
T [rad per unit command] and the upper triangle of K_M [N*m/rad].
"""
from __future__ import annotations

import math

import numpy as np

from core.model.jit import njit
from .arrays import PRISMATIC, ROTARY, new_work
from .refs import as_ref, flag, views
from .kinematics import configure
from .ksm import R_Q, R_STATE, R_U
from .statics import (contact_force, contact_point, joint_angle, line_depth, spring_length,
                      statics_into, transmission_into)


def layout(lk) -> dict[str, int]:
    """Block name -> width of ``evaluate``'s output columns."""
    n, C = lk.psi_idx.shape[0], lk.ct_body.shape[0]
    return {"V": 1, "actuator": 2, "cut": lk.cut_a.shape[0], "phalanx": lk.phalanx.shape[0],
            "contact": 5 * C, "S": n, "T": n, "K": n * (n + 1) // 2}


def evaluate(lk, rows: np.ndarray, mode_sign: float) -> np.ndarray:
    """Derived columns of every row (module docstring); NaN where the row cannot be posed."""
    width = sum(layout(lk).values())
    out = np.full((rows.shape[0], width), np.nan)
    _evaluate(lk, new_work(lk), np.ascontiguousarray(rows), mode_sign, out)
    return out


@njit(cache=True)
def _evaluate(lk, wk, rows, mode, out):
    lr, wr = as_ref(lk), as_ref(wk)  # passed on to the kernels called below
    lk, wk = views(lr), views(wr)
    m, n, C = lk.tj_parent.shape[0], lk.psi_idx.shape[0], lk.ct_body.shape[0]
    L, F = lk.cut_a.shape[0], lk.phalanx.shape[0]
    psi, T = np.empty(n), np.empty(n)
    for r in range(rows.shape[0]):
        for k in range(m):
            wk.q[k] = rows[r, R_Q + k]
        for a in range(n):
            psi[a] = wk.q[lk.psi_idx[a]]
        mask = int(rows[r, R_STATE])
        for c in range(C):
            wk.state[c] = (mask >> c) & 1
            wk.contact_pt[c, 0] = rows[r, R_Q + m + 2 * c]
            wk.contact_pt[c, 1] = rows[r, R_Q + m + 2 * c + 1]
        if not configure(lr, wr, psi, mode, flag(True)):
            continue
        u = rows[r, R_U]
        col = 0
        out[r, col] = statics_into(lr, wr, u, flag(True))
        col += 1
        kind, idx = lk.act_kind[0], lk.act_index[0]
        if kind == PRISMATIC:
            length = spring_length(lk, wk, idx)
            out[r, col], out[r, col + 1] = length, lk.act_k[0] * (length - u)
        else:
            a = joint_angle(lk, wk, idx)
            out[r, col] = a
            out[r, col + 1] = lk.act_k[0] * (u - a) if kind == ROTARY else u
        col += 2
        for c in range(L):
            out[r, col + c] = joint_angle(lk, wk, m + c)
        col += L
        for f in range(F):
            b = lk.phalanx[f]
            out[r, col + f] = wk.theta[b] - (wk.theta[lk.phalanx[f - 1]] if f > 0 else 0.0)
        col += F
        for c in range(C):
            x, y = contact_point(lk, wk, c)
            if wk.state[c] == 0 and lk.ct_model[c] != 1:
                x, y = math.nan, math.nan  # no material point before a stick contact
            ft, fn = contact_force(lk, wk, c)
            out[r, col], out[r, col + 1], out[r, col + 2], out[r, col + 3] = x, y, ft, fn
            out[r, col + 4] = line_depth(lk, wk, c)[0]
            col += 5
        for a in range(n):
            out[r, col + a] = wk.S[a]
        col += n
        if transmission_into(lr, wr, T):
            for a in range(n):
                out[r, col + a] = T[a]
        col += n
        for a in range(n):
            for b in range(a, n):
                out[r, col] = wk.K[a, b]
                col += 1
