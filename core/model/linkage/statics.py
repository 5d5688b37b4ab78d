"""Statics of any planar linkage: the energy V, S = dV/dpsi, K_M = d2V/dpsi2, T (Sect. 2).

The total potential energy of the compliant linkage against the elastic object is

    V(psi; u) = sum_joints 1/2 k_j (a_j - a_j0)^2              (tau_psi, G^T tau_lambda)
              + sum_springs 1/2 k_s (l_s - l_s0)^2              (return springs)
              + actuator: 1/2 k_rho (rho - rho0)^2, or 1/2 k_a (a - a0)^2, or -tau a
              + sum_established contacts V_c,

with a_j = W q + w0 every joint's angle, l_s = |X_A - X_B| a spring's length,
and for a contact of stiffness k_c at the object point x_c:

* stick (Eq. 19, the paper's): V_c = 1/2 k_c |x - x_c|^2, x the material
  point of the phalanx frozen when the contact is established;
* frictionless: V_c = 1/2 k_c delta^2, delta = n . (X_o - x_c) the depth of
  x_c behind the phalanx's contact line (n its closing-side normal, X_o a
  point of the line): only the normal force, so x_c slides along the line.

S is Eq. (2) / (21), S = tau_psi + G^T tau_lambda + H^T tau_rho - J^T f, here
assembled element by element as the gradient of V; K_M its Hessian (Sect.
3.2.6, Eqs. 10, 23-25), and T = K_M^-1 K*_0 (Eqs. 7, 11) with K*_0 = -dS/du
for the command u (rho0, the motor angle or the motor torque).
Units: V [J], S [N*m], K_M [N*m/rad], lengths [m], angles [rad].
"""
from __future__ import annotations

import math

from core.model.jit import njit

from .arrays import FRICTIONLESS, PRISMATIC, ROTARY, TORQUE, V_RHS, V_TERM_A, V_TERM_B, V_TERM_C
from .refs import as_ref, views
from .kinematics import point_curvature, point_rate, solve_in_place, world_point


@njit(cache=True, inline='always')
def joint_angle(lk, wk, J):
    """Angle a_J = W_J q + w0_J of joint J (tree or cut) [rad]."""
    if J < lk.tj_parent.shape[0]:
        return wk.q[J]  # a tree joint's angle is its coordinate
    a = lk.w0[J]
    for k in range(lk.W.shape[1]):
        a += lk.W[J, k] * wk.q[k]
    return a


@njit(cache=True)
def _add_angle_term(lk, wk, J, force, stiff, want_K):
    """S += force * da_J/dpsi; K += stiff * da da^T + force * d2a_J/dpsi2.

    The energy of an angle element is any phi(a); force = phi'(a), stiff = phi''(a).
    """
    lk, wk = views(lk), views(wk)
    n = lk.psi_idx.shape[0]
    da = wk.vec[V_TERM_A]
    if J < lk.tj_parent.shape[0]:  # a tree joint: W_J picks q_J, so da = E_J, d2a = Q2_J
        for a in range(n):
            da[a] = wk.E[J, a]
            wk.S[a] += force * da[a]
        if want_K:
            for a in range(n):
                for b in range(n):
                    wk.K[a, b] += stiff * da[a] * da[b] + force * wk.Q2[J, a, b]
        return
    for a in range(n):
        s = 0.0
        for k in range(lk.W.shape[1]):
            s += lk.W[J, k] * wk.E[k, a]
        da[a] = s
        wk.S[a] += force * s
    if want_K:
        for a in range(n):
            for b in range(n):
                d2 = 0.0
                for k in range(lk.W.shape[1]):
                    d2 += lk.W[J, k] * wk.Q2[k, a, b]
                wk.K[a, b] += stiff * da[a] * da[b] + force * d2


@njit(cache=True, inline='always')
def _spring_ends(lk, wk, s):
    """(body A, body B, X_A, X_B) of point-to-point spring s, base frame [m]."""
    A, B = lk.sp_body[s, 0], lk.sp_body[s, 1]
    ax, ay = world_point(lk, wk, A, lk.sp_pt[s, 0, 0], lk.sp_pt[s, 0, 1])
    bx, by = world_point(lk, wk, B, lk.sp_pt[s, 1, 0], lk.sp_pt[s, 1, 1])
    return A, B, ax, ay, bx, by


@njit(cache=True, inline='always')
def spring_length(lk, wk, s):
    """Length l_s = |X_A - X_B| of point-to-point spring s [m]."""
    _, _, ax, ay, bx, by = _spring_ends(lk, wk, s)
    return math.hypot(ax - bx, ay - by)


@njit(cache=True, inline='always')
def spring_rate(lk, wk, s, out):
    """dl_s/dpsi [m/rad] into ``out``; returns l_s [m]. For the prismatic actuator this is H (Eq. 15)."""
    A, B, ax, ay, bx, by = _spring_ends(lk, wk, s)
    dx, dy = ax - bx, ay - by
    length = math.hypot(dx, dy)
    ux, uy = dx / length, dy / length
    for a in range(lk.psi_idx.shape[0]):
        vax, vay = point_rate(wk, A, ax, ay, a)
        vbx, vby = point_rate(wk, B, bx, by, a)
        out[a] = ux * (vax - vbx) + uy * (vay - vby)
    return length


@njit(cache=True)
def _add_spring_term(lk, wk, s, k, free_length, want_K):
    """Energy 1/2 k (l_s - l0)^2 of a point-to-point spring into S and K (Eq. 25 for the
    actuator); returns the energy [J]."""
    lk, wk = views(lk), views(wk)
    n = lk.psi_idx.shape[0]
    A, B, ax, ay, bx, by = _spring_ends(lk, wk, s)
    dx, dy = ax - bx, ay - by
    length = math.hypot(dx, dy)
    ux, uy = dx / length, dy / length
    tension = k * (length - free_length)
    dl, ddx, ddy = wk.vec[V_TERM_A], wk.vec[V_TERM_B], wk.vec[V_TERM_C]
    for a in range(n):
        vax, vay = point_rate(wk, A, ax, ay, a)
        vbx, vby = point_rate(wk, B, bx, by, a)
        ddx[a], ddy[a] = vax - vbx, vay - vby
        dl[a] = ux * ddx[a] + uy * ddy[a]
        wk.S[a] += tension * dl[a]
    if want_K:
        for a in range(n):
            for b in range(a, n):
                cax, cay = point_curvature(wk, A, ax, ay, a, b)
                cbx, cby = point_curvature(wk, B, bx, by, a, b)
                d2l = ((ddx[a] * ddx[b] + ddy[a] * ddy[b] - dl[a] * dl[b]) / length
                       + ux * (cax - cbx) + uy * (cay - cby))
                kab = k * dl[a] * dl[b] + tension * d2l
                wk.K[a, b] += kab
                if b != a:
                    wk.K[b, a] += kab
    e = length - free_length
    return 0.5 * k * e * e


@njit(cache=True, inline='always')
def contact_axes(lk, wk, c):
    """Base-frame tangent t and closing normal n of contact c's phalanx, and its line origin X_o [m]."""
    b = lk.ct_body[c]
    cth, sth = wk.cs[b, 0], wk.cs[b, 1]
    tx = cth * lk.ct_t[c, 0] - sth * lk.ct_t[c, 1]
    ty = sth * lk.ct_t[c, 0] + cth * lk.ct_t[c, 1]
    nx = cth * lk.ct_n[c, 0] - sth * lk.ct_n[c, 1]
    ny = sth * lk.ct_n[c, 0] + cth * lk.ct_n[c, 1]
    ox, oy = world_point(lk, wk, b, lk.ct_o[c, 0], lk.ct_o[c, 1])
    return tx, ty, nx, ny, ox, oy


@njit(cache=True, inline='always')
def contact_point(lk, wk, c):
    """Where contact c acts on its phalanx, base frame [m]: the frozen material point
    (stick), or the foot of the object point on the contact line (frictionless)."""
    if lk.ct_model[c] == FRICTIONLESS:
        tx, ty, nx, ny, ox, oy = contact_axes(lk, wk, c)
        s = tx * (lk.ct_anchor[c, 0] - ox) + ty * (lk.ct_anchor[c, 1] - oy)
        return ox + s * tx, oy + s * ty
    return world_point(lk, wk, lk.ct_body[c], wk.contact_pt[c, 0], wk.contact_pt[c, 1])


@njit(cache=True, inline='always')
def line_depth(lk, wk, c):
    """(delta, s): depth delta = n . (X_o - x_c) of the object point behind contact c's
    line (negative while the phalanx has not reached it) and the foot's position s
    along the segment [m]. Contact c is reached where delta crosses 0 with 0 <= s <= length."""
    tx, ty, nx, ny, ox, oy = contact_axes(lk, wk, c)
    ex, ey = lk.ct_anchor[c, 0] - ox, lk.ct_anchor[c, 1] - oy
    return -(nx * ex + ny * ey), tx * ex + ty * ey


@njit(cache=True, inline='always')
def contact_force(lk, wk, c):
    """(f_t, f_n) [N]: the object's force on the phalanx at contact c in the phalanx's
    frame (t, n) (Eq. 19); f_n < 0 is compressive. Zero while not established."""
    if wk.state[c] == 0:
        return 0.0, 0.0
    tx, ty, nx, ny, ox, oy = contact_axes(lk, wk, c)
    k = lk.ct_k[c] * wk.k_scale[c]
    if lk.ct_model[c] == FRICTIONLESS:
        delta = line_depth(lk, wk, c)[0]
        return 0.0, -k * delta
    x, y = contact_point(lk, wk, c)
    fx, fy = -k * (x - lk.ct_anchor[c, 0]), -k * (y - lk.ct_anchor[c, 1])
    return tx * fx + ty * fy, nx * fx + ny * fy


@njit(cache=True, inline='always')
def release_value(lk, wk, c):
    """-f_n / k_c [m]: positive while established contact c pushes, 0 where it turns tensile."""
    return -contact_force(lk, wk, c)[1] / (lk.ct_k[c] * wk.k_scale[c])


@njit(cache=True)
def _add_stick_term(lk, wk, c, want_K):
    """1/2 k_c |x - x_c|^2: S += k_c J^T (x - x_c) = -J^T f; K += k_c J^T J + k_c (x - x_c) . d2x.
    Returns the energy [J]."""
    lk, wk = views(lk), views(wk)
    n = lk.psi_idx.shape[0]
    b, k = lk.ct_body[c], lk.ct_k[c] * wk.k_scale[c]
    x, y = world_point(lk, wk, b, wk.contact_pt[c, 0], wk.contact_pt[c, 1])
    ex, ey = x - lk.ct_anchor[c, 0], y - lk.ct_anchor[c, 1]
    jx, jy = wk.vec[V_TERM_A], wk.vec[V_TERM_B]
    for a in range(n):
        jx[a], jy[a] = point_rate(wk, b, x, y, a)
        wk.S[a] += k * (ex * jx[a] + ey * jy[a])
    if want_K:
        for a in range(n):
            for d in range(a, n):
                cx, cy = point_curvature(wk, b, x, y, a, d)
                kad = k * (jx[a] * jx[d] + jy[a] * jy[d] + ex * cx + ey * cy)
                wk.K[a, d] += kad
                if d != a:
                    wk.K[d, a] += kad
    return 0.5 * k * (ex * ex + ey * ey)


@njit(cache=True)
def _add_frictionless_term(lk, wk, c, want_K):
    """1/2 k_c delta^2 with delta = n . (X_o - x_c): S += k_c delta d delta; K += k_c (dd dd^T + delta d2 delta).
    Returns the energy [J]."""
    lk, wk = views(lk), views(wk)
    n = lk.psi_idx.shape[0]
    b, k = lk.ct_body[c], lk.ct_k[c] * wk.k_scale[c]
    tx, ty, nx, ny, ox, oy = contact_axes(lk, wk, c)
    ex, ey = ox - lk.ct_anchor[c, 0], oy - lk.ct_anchor[c, 1]
    delta = nx * ex + ny * ey
    dd = wk.vec[V_TERM_A]
    for a in range(n):
        w = wk.om[b, a]
        vx, vy = point_rate(wk, b, ox, oy, a)
        # dn/dpsi_a = R90 n om_a
        dd[a] = w * (-ny * ex + nx * ey) + nx * vx + ny * vy
        wk.S[a] += k * delta * dd[a]
    if want_K:
        for a in range(n):
            for d in range(a, n):
                wa, wd = wk.om[b, a], wk.om[b, d]
                w2 = wk.om2[b, a, d]
                # d2n = R90 n om2 - n om_a om_d
                d2nx, d2ny = -ny * w2 - nx * wa * wd, nx * w2 - ny * wa * wd
                vax, vay = point_rate(wk, b, ox, oy, a)
                vdx, vdy = point_rate(wk, b, ox, oy, d)
                cx, cy = point_curvature(wk, b, ox, oy, a, d)
                d2 = (d2nx * ex + d2ny * ey
                      + wa * (-ny * vdx + nx * vdy) + wd * (-ny * vax + nx * vay)
                      + nx * cx + ny * cy)
                kad = k * (dd[a] * dd[d] + delta * d2)
                wk.K[a, d] += kad
                if d != a:
                    wk.K[d, a] += kad
    return 0.5 * k * delta * delta


@njit(cache=True)
def statics_into(lk, wk, command, want_K):
    """S(psi, u) into ``wk.S`` and, with ``want_K``, K_M into ``wk.K`` at the configuration
    ``kinematics.configure`` left in ``wk`` (contact states in ``wk.state``), for the
    command u (rho0 [m], the motor angle [rad] or torque [N*m]). Returns V [J]."""
    lr, wr = as_ref(lk), as_ref(wk)  # passed on to the kernels called below
    lk, wk = views(lr), views(wr)
    wk.S[:] = 0.0
    if want_K:
        wk.K[:, :] = 0.0
    V = 0.0
    for J in range(lk.k_joint.shape[0]):
        k = lk.k_joint[J]
        if k != 0.0:
            e = joint_angle(lk, wk, J) - lk.rest_joint[J]
            V += 0.5 * k * e * e
            _add_angle_term(lr, wr, J, k * e, k, want_K)
    kind, idx = lk.act_kind[0], lk.act_index[0]
    if kind == ROTARY:
        e = joint_angle(lk, wk, idx) - command
        V += 0.5 * lk.act_k[0] * e * e
        _add_angle_term(lr, wr, idx, lk.act_k[0] * e, lk.act_k[0], want_K)
    elif kind == TORQUE:
        V -= command * joint_angle(lk, wk, idx)
        _add_angle_term(lr, wr, idx, -command, 0.0, want_K)
    for s in range(lk.sp_k.shape[0]):
        if kind == PRISMATIC and s == idx:
            k, l0 = lk.act_k[0], command
        else:
            k, l0 = lk.sp_k[s], lk.sp_len0[s]
        if k != 0.0:
            V += _add_spring_term(lr, wr, s, k, l0, want_K)
    for c in range(lk.ct_body.shape[0]):
        if wk.state[c] == 0:
            continue
        if lk.ct_model[c] == FRICTIONLESS:
            V += _add_frictionless_term(lr, wr, c, want_K)
        else:
            V += _add_stick_term(lr, wr, c, want_K)
    return V


@njit(cache=True)
def command_stiffness(lk, wk, out):
    """K*_0 = -dS/du into ``out`` (Eq. 8): k_rho H^T [N] for a prismatic actuator,
    k_a da/dpsi [N*m/rad] for a rotary one, da/dpsi [1] for a torque."""
    lk, wk = views(lk), views(wk)
    kind, idx = lk.act_kind[0], lk.act_index[0]
    n = lk.psi_idx.shape[0]
    if kind == PRISMATIC:
        spring_rate(lk, wk, idx, out)
        for a in range(n):
            out[a] *= lk.act_k[0]
        return
    for a in range(n):
        s = 0.0
        for k in range(lk.W.shape[1]):
            s += lk.W[idx, k] * wk.E[k, a]
        out[a] = s * (lk.act_k[0] if kind == ROTARY else 1.0)


@njit(cache=True)
def transmission_into(lk, wk, out):
    """T = K_M^-1 K*_0 [rad per unit command] (Eq. 11) into ``out`` from the K_M in ``wk.K``.

    Returns False where K_M is singular."""
    lr, wr = as_ref(lk), as_ref(wk)  # passed on to the kernels called below
    lk, wk = views(lr), views(wr)
    n = lk.psi_idx.shape[0]
    A = wk.mat[1]
    rhs = wk.vec[V_RHS]
    command_stiffness(lr, wr, rhs)
    for i in range(n):
        for k in range(n):
            A[i, k] = wk.K[i, k]
        A[i, n] = rhs[i]
    if solve_in_place(A, n, 1) == 0.0:
        return False
    for i in range(n):
        out[i] = A[i, n]
    return True
