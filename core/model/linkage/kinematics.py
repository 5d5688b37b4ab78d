"""Kinematics of any planar linkage (Sect. 2.1.1): poses, loop closure, G and its derivatives.

Bodies are posed along the spanning tree of ``arrays.Linkage``: a child turns
by sign * (q_j - offset) relative to its parent about the joint's point. Loop
closure solves Phi(psi, lambda) = 0 for lambda by Newton on Phi_lambda; then,
by the implicit function theorem (Sect. 3.2.1 generalized),

    G = d lambda / d psi = -Phi_lambda^-1 Phi_psi,
    d2 lambda / d psi_a d psi_b = -Phi_lambda^-1 (d2 Phi / d psi_a d psi_b at fixed lambda''),

and every point X of body b has, with om_b = d theta_b / d psi and
mom_b = sum over the joints j below b of sign_j E_j X_j (X_j the joint's position),

    dX/dpsi_a = R90 (om_b,a X - mom_b,a),
    d2X/dpsi_a dpsi_b = R90 (om2_b,ab X + om_b,a dX/dpsi_b - mom2_b,ab),

R90 the quarter turn (x, y) -> (-y, x). A planar chain is a sum of
l (cos, sin) terms, so these are exact. Units: [m], [rad].
"""
from __future__ import annotations

import math

from core.model.jit import njit

from .arrays import V_DPSI
from .refs import as_ref, flag, views

CLOSURE_TOL = 1e-13  # |Phi|_inf relative to the linkage's length scale
MAX_CLOSURE = 40
MAX_CLOSURE_STEP = 0.5  # [rad] a larger Newton step on lambda is a jump between assembly modes


@njit(cache=True)
def solve_in_place(A, n, r):
    """Gaussian elimination with partial pivoting on the augmented A[:n, :n + r].

    On return A[:n, n:n + r] holds the solution. Returns the determinant of
    A[:n, :n] (0 when singular); its sign tells the assembly mode apart.
    """
    det = 1.0
    for col in range(n):
        piv = col
        best = abs(A[col, col])
        for i in range(col + 1, n):
            if abs(A[i, col]) > best:
                best, piv = abs(A[i, col]), i
        if best == 0.0 or not math.isfinite(best):
            return 0.0
        if piv != col:
            det = -det
            for k in range(col, n + r):
                A[col, k], A[piv, k] = A[piv, k], A[col, k]
        d = A[col, col]
        det *= d
        for k in range(col, n + r):
            A[col, k] /= d
        for i in range(n):
            if i != col:
                f = A[i, col]
                if f != 0.0:
                    for k in range(col, n + r):
                        A[i, k] -= f * A[col, k]
    return det


@njit(cache=True, inline='always')
def world_point(lk, wk, b, px, py):
    """Base-frame position [m] of the point (px, py) of body b's frame."""
    c, s = wk.cs[b, 0], wk.cs[b, 1]
    return wk.origin[b, 0] + c * px - s * py, wk.origin[b, 1] + s * px + c * py


@njit(cache=True)
def pose(lk, wk):
    """Every body's angle and origin, and every tree joint's position, from ``wk.q``."""
    lk, wk = views(lk), views(wk)
    wk.theta[0] = 0.0
    wk.cs[0, 0], wk.cs[0, 1] = 1.0, 0.0
    wk.origin[0, 0], wk.origin[0, 1] = 0.0, 0.0
    for j in range(lk.tj_parent.shape[0]):
        P, C = lk.tj_parent[j], lk.tj_child[j]
        x, y = world_point(lk, wk, P, lk.tj_ppt[j, 0], lk.tj_ppt[j, 1])
        wk.jpos[j, 0], wk.jpos[j, 1] = x, y
        th = wk.theta[P] + lk.tj_sign[j] * (wk.q[j] - lk.tj_offset[j])
        wk.theta[C] = th
        c, s = math.cos(th), math.sin(th)
        wk.cs[C, 0], wk.cs[C, 1] = c, s
        wk.origin[C, 0] = x - (c * lk.tj_cpt[j, 0] - s * lk.tj_cpt[j, 1])
        wk.origin[C, 1] = y - (s * lk.tj_cpt[j, 0] + c * lk.tj_cpt[j, 1])


@njit(cache=True)
def closure_residual(lk, wk):
    """Phi = X_A(p_A) - X_B(p_B) of every cut joint into ``wk.phi`` [m]; returns |Phi|_inf."""
    lk, wk = views(lk), views(wk)
    worst = 0.0
    for c in range(lk.cut_a.shape[0]):
        ax, ay = world_point(lk, wk, lk.cut_a[c], lk.cut_apt[c, 0], lk.cut_apt[c, 1])
        bx, by = world_point(lk, wk, lk.cut_b[c], lk.cut_bpt[c, 0], lk.cut_bpt[c, 1])
        wk.phi[2 * c], wk.phi[2 * c + 1] = ax - bx, ay - by
        worst = max(worst, abs(ax - bx), abs(ay - by))
    return worst


@njit(cache=True)
def closure_jacobian(lk, wk):
    """Phi_q = d Phi / d q [m/rad] into ``wk.phi_q``: dX/dq_j = sign_j R90 (X - X_j) on the path."""
    lk, wk = views(lk), views(wk)
    for c in range(lk.cut_a.shape[0]):
        ax, ay = world_point(lk, wk, lk.cut_a[c], lk.cut_apt[c, 0], lk.cut_apt[c, 1])
        bx, by = world_point(lk, wk, lk.cut_b[c], lk.cut_bpt[c, 0], lk.cut_bpt[c, 1])
        for j in range(lk.tj_parent.shape[0]):
            s = lk.tj_sign[j]
            gx, gy = 0.0, 0.0
            if lk.on_path[lk.cut_a[c], j]:
                gx -= s * (ay - wk.jpos[j, 1])
                gy += s * (ax - wk.jpos[j, 0])
            if lk.on_path[lk.cut_b[c], j]:
                gx += s * (by - wk.jpos[j, 1])
                gy -= s * (bx - wk.jpos[j, 0])
            wk.phi_q[2 * c, j], wk.phi_q[2 * c + 1, j] = gx, gy


@njit(cache=True, inline='always')
def _lambda_system(lk, wk, r):
    """Copy Phi_lambda into ``wk.mat[0]`` with room for r right-hand sides; returns the matrix."""
    A = wk.mat[0]
    L2 = lk.lam_idx.shape[0]
    for i in range(L2):
        for k in range(L2):
            A[i, k] = wk.phi_q[i, lk.lam_idx[k]]
    return A


@njit(cache=True)
def close_loops(lk, wk, mode_sign):
    """Solve Phi(psi, lambda) = 0 for lambda in place, psi = ``wk.q[psi_idx]``, from ``wk.q[lam_idx]``.

    ``mode_sign`` is the sign of det Phi_lambda on the assembly mode to stay on
    (0: any). Returns True with ``wk`` posed at the closed configuration and
    ``wk.phi_q`` filled; False where the loops do not close (outside the
    workspace, or only on another assembly mode).
    """
    lr, wr = as_ref(lk), as_ref(wk)  # passed on to the kernels called below
    lk, wk = views(lr), views(wr)
    L2 = lk.lam_idx.shape[0]
    pose(lr, wr)
    if L2 == 0:
        return True
    tol = CLOSURE_TOL * lk.scale[0]
    for _ in range(MAX_CLOSURE):
        worst = closure_residual(lr, wr)
        if not math.isfinite(worst):
            return False
        closure_jacobian(lr, wr)
        A = _lambda_system(lk, wk, 1)
        for i in range(L2):
            A[i, L2] = -wk.phi[i]
        det = solve_in_place(A, L2, 1)
        if det == 0.0 or (mode_sign != 0.0 and det * mode_sign < 0.0):
            return False
        if worst <= tol:
            # Converged: the step already solved takes lambda to round-off (~1e-16 rad
            # instead of ~1e-12); Phi_q is kept from before it, a change below round-off.
            for k in range(L2):
                wk.q[lk.lam_idx[k]] += A[k, L2]
            pose(lr, wr)
            return True
        big = 0.0
        for k in range(L2):
            big = max(big, abs(A[k, L2]))
        if big > MAX_CLOSURE_STEP:
            return False
        for k in range(L2):
            wk.q[lk.lam_idx[k]] += A[k, L2]
        pose(lr, wr)
    return False


@njit(cache=True)
def assembly_sign(lk, wk):
    """Sign of det Phi_lambda at the configuration ``wk`` is posed at (1 with no loop)."""
    lr, wr = as_ref(lk), as_ref(wk)  # passed on to the kernels called below
    lk, wk = views(lr), views(wr)
    L2 = lk.lam_idx.shape[0]
    if L2 == 0:
        return 1.0
    closure_jacobian(lr, wr)
    A = _lambda_system(lk, wk, 0)
    det = solve_in_place(A, L2, 0)
    return 1.0 if det > 0.0 else (-1.0 if det < 0.0 else 0.0)


@njit(cache=True)
def _first_order_rates(lk, wk):
    """om and mom of every body from E (module docstring), down the tree."""
    lk, wk = views(lk), views(wk)
    n = lk.psi_idx.shape[0]
    wk.om[0, :] = 0.0
    wk.mom[0, :, :] = 0.0
    for j in range(lk.tj_parent.shape[0]):
        P, C = lk.tj_parent[j], lk.tj_child[j]
        s = lk.tj_sign[j]
        xj, yj = wk.jpos[j, 0], wk.jpos[j, 1]
        for a in range(n):
            e = s * wk.E[j, a]
            wk.om[C, a] = wk.om[P, a] + e
            wk.mom[C, a, 0] = wk.mom[P, a, 0] + e * xj
            wk.mom[C, a, 1] = wk.mom[P, a, 1] + e * yj


@njit(cache=True)
def _second_order_rates(lk, wk):
    """om2 and mom2 of every body from E, Q2 and the first-order rates, down the tree."""
    lk, wk = views(lk), views(wk)
    n = lk.psi_idx.shape[0]
    wk.om2[0, :, :] = 0.0
    wk.mom2[0, :, :, :] = 0.0
    for j in range(lk.tj_parent.shape[0]):
        P, C = lk.tj_parent[j], lk.tj_child[j]
        s = lk.tj_sign[j]
        xj, yj = wk.jpos[j, 0], wk.jpos[j, 1]
        for a in range(n):
            e = s * wk.E[j, a]
            for b in range(n):
                # Velocity of the joint's point (on the parent) along psi_b.
                vx = -(wk.om[P, b] * yj - wk.mom[P, b, 1])
                vy = wk.om[P, b] * xj - wk.mom[P, b, 0]
                q2 = s * wk.Q2[j, a, b]
                wk.om2[C, a, b] = wk.om2[P, a, b] + q2
                wk.mom2[C, a, b, 0] = wk.mom2[P, a, b, 0] + q2 * xj + e * vx
                wk.mom2[C, a, b, 1] = wk.mom2[P, a, b, 1] + q2 * yj + e * vy


@njit(cache=True, inline='always')
def point_rate(wk, b, x, y, a):
    """dX/dpsi_a [m/rad] of the base-frame point (x, y) of body b."""
    return -(wk.om[b, a] * y - wk.mom[b, a, 1]), wk.om[b, a] * x - wk.mom[b, a, 0]


@njit(cache=True, inline='always')
def point_curvature(wk, b, x, y, a, c):
    """d2X/dpsi_a dpsi_c [m/rad^2] of the base-frame point (x, y) of body b."""
    vx, vy = point_rate(wk, b, x, y, c)
    ux = wk.om2[b, a, c] * x + wk.om[b, a] * vx - wk.mom2[b, a, c, 0]
    uy = wk.om2[b, a, c] * y + wk.om[b, a] * vy - wk.mom2[b, a, c, 1]
    return -uy, ux


@njit(cache=True)
def derivatives(lk, wk, first, second):
    """At the closed configuration ``close_loops`` left in ``wk``: with ``first``, E =
    dq/dpsi (G in lambda's rows) and the first-order body rates, Q2 set to zero (enough
    for S, not for K_M); with ``second``, Q2 = d2q/dpsi2 (the derivatives of G in
    lambda's rows) and the second-order body rates, from the first-order ones (computed
    now, or by an earlier call at the same configuration, which left Q2 zero).

    Returns False where Phi_lambda is singular (a fold of the linkage).
    """
    lr, wr = as_ref(lk), as_ref(wk)  # passed on to the kernels called below
    lk, wk = views(lr), views(wr)
    n, L2 = lk.psi_idx.shape[0], lk.lam_idx.shape[0]
    if first:
        wk.E[:, :] = 0.0
        wk.Q2[:, :, :] = 0.0
        for a in range(n):
            wk.E[lk.psi_idx[a], a] = 1.0
        if L2 > 0:
            A = _lambda_system(lk, wk, n)
            for i in range(L2):
                for a in range(n):
                    A[i, L2 + a] = -wk.phi_q[i, lk.psi_idx[a]]
            if solve_in_place(A, L2, n) == 0.0:
                return False
            for k in range(L2):
                for a in range(n):
                    wk.E[lk.lam_idx[k], a] = A[k, L2 + a]
        _first_order_rates(lr, wr)
    if not second:
        return True
    _second_order_rates(lr, wr)  # with Q2 = 0: the curvature of Phi at fixed lambda''
    if L2 == 0:
        return True
    A = _lambda_system(lk, wk, n * n)
    for c in range(lk.cut_a.shape[0]):
        ax, ay = world_point(lk, wk, lk.cut_a[c], lk.cut_apt[c, 0], lk.cut_apt[c, 1])
        bx, by = world_point(lk, wk, lk.cut_b[c], lk.cut_bpt[c, 0], lk.cut_bpt[c, 1])
        for a in range(n):
            for b in range(n):
                cax, cay = point_curvature(wk, lk.cut_a[c], ax, ay, a, b)
                cbx, cby = point_curvature(wk, lk.cut_b[c], bx, by, a, b)
                A[2 * c, L2 + a * n + b] = -(cax - cbx)
                A[2 * c + 1, L2 + a * n + b] = -(cay - cby)
    if solve_in_place(A, L2, n * n) == 0.0:
        return False
    for k in range(L2):
        for a in range(n):
            for b in range(n):
                wk.Q2[lk.lam_idx[k], a, b] = A[k, L2 + a * n + b]
    _second_order_rates(lr, wr)
    return True


@njit(cache=True)
def configure(lk, wk, psi, mode_sign, second=True):
    """Pose ``wk`` at psi [rad] (lambda by loop closure from ``wk.q``) with its derivatives
    (the second ones too with ``second``).

    Returns False outside the workspace of the assembly mode ``mode_sign``.
    """
    lr, wr = as_ref(lk), as_ref(wk)  # passed on to the kernels called below
    lk, wk = views(lr), views(wr)
    _predict_lambda(lk, wk, psi)
    for a in range(psi.shape[0]):
        wk.q[lk.psi_idx[a]] = psi[a]
    if not close_loops(lr, wr, mode_sign):
        return False
    return derivatives(lr, wr, flag(True), second)


@njit(cache=True, inline='always')
def _lambda_change(wk, j, d):
    """G_j d + 1/2 d^T (d2 lambda_j / d psi2) d: the second-order change of q_j [rad] for
    the psi change d, from ``wk.E`` and ``wk.Q2`` (Q2 is zero after first derivatives only)."""
    n = d.shape[0]
    dl = 0.0
    for a in range(n):
        curv = 0.0
        for b in range(n):
            curv += wk.Q2[j, a, b] * d[b]
        dl += (wk.E[j, a] + 0.5 * curv) * d[a]
    return dl


@njit(cache=True, inline='always')
def _predict_lambda(lk, wk, psi):
    """lambda += G (psi - psi_now) + 1/2 (psi - psi_now)^T d2 lambda/d psi2 (psi - psi_now),
    from ``wk.E`` and ``wk.Q2``: the start of loop closure, within O(|d psi|^3) of the
    solution, so that it usually closes in one Newton iteration.
    Skipped where E is not finite or the change is large (E from another pose)."""
    n, L2 = psi.shape[0], lk.lam_idx.shape[0]
    d = wk.vec[V_DPSI]
    for a in range(n):
        d[a] = psi[a] - wk.q[lk.psi_idx[a]]
    for k in range(L2):
        if not (abs(_lambda_change(wk, lk.lam_idx[k], d)) < MAX_CLOSURE_STEP):
            return
    for k in range(L2):
        j = lk.lam_idx[k]
        wk.q[j] += _lambda_change(wk, j, d)
