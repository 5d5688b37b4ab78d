"""Kinemastatic model (Sect. 3.3.2): the exact equilibrium S(psi, rho0) = 0.

Newton's method on the analytic K_M = dS/dpsi with a backtracking line search,
continued along a sweep of rho0 with the tangent predictor psi + T drho0.
Contacts follow the rule of Sect. 3.3.1 in one of two modes:

* exact (default): when the rule changes between two sweep points, the rho0
  where the event function (th_p - th_pc, then th_q - th_qc) crosses zero is
  located by Illinois regula falsi on the equilibrium path, to ``RHO0_TOL``; the
  contact switches on there and the event is written as a row of its own;
* paper: the state used at a step is the rule evaluated at the previous
  solution ("end-of-step" switching, as the paper's QSM does).

Status codes instead of exceptions inside compiled code; ``core/model/api.py``
turns them into ``EquilibriumNotFound`` / ``WorkspaceExit``.
Units: rho0 [m], angles [rad], residual [N*m].
"""
from __future__ import annotations

import math

import numpy as np

from .dense import solve_small
from .jit import njit

from .mechanism import (
    BOTH_CONTACTS, NO_CONTACT, contact_rule, event_index, event_values, fill_kinematics,
    fill_springs, four_bar_workspace, frozen_l_q, new_workspace, state_after, torque_scale,
)
from .statics import borrowed, residual_into
from .stiffness import stiffness_into, transmission_from_stiffness, transmission_from_workspace
from .workspace import K_M, VEC_GUESS, VEC_STEP, VEC_SUBSTEP, VEC_T, VEC_TRIAL, W_KTERMS, W_RHO, W_VEC

OK, NOT_CONVERGED, OUT_OF_WORKSPACE = 0, 1, 2
RESIDUAL_TOL = 1e-10  # |S|_inf relative to the torque scale k_rho * rho0 * l
RHO0_TOL = 1e-13  # [m] bracket width at which a contact event is located
MAX_NEWTON = 60
MIN_SUBSTEP = 1e-9  # [m] smallest rho0 increment tried before a failure is reported
MAX_EVENTS_PER_POINT = 8  # contact switches allowed between two grid points
WORKSPACE_NEAR = 1e-2  # [rad] a path ending this close to a th_1 bound left the workspace

# Columns of a sweep row.
C_RHO0, C_THP, C_TH1, C_STATE, C_LQ, C_EVENT, C_ITER, C_RES = range(8)
N_ROW = 8


@njit(cache=True, inline='always')
def residual_scale(p, rho0):
    """Torque scale [N*m] against which |S| is judged (``mechanism.torque_scale``)."""
    return torque_scale(p, rho0)


@njit(cache=True, inline='always')
def _max_abs(v):
    return max(abs(v[0]), abs(v[1]))


@njit(cache=True)
def newton(psi, rho0, p, l_q, ws, S):
    """Solve S(psi, rho0) = 0 in place from the guess ``psi`` (springs already in ``ws``).

    Returns (status, iterations, |S|_inf [N*m]). ``S`` is scratch; the trial
    point and K_M live in the workspace's scratch (nothing is allocated).
    """
    # Borrowed (see ``statics.borrowed``): without it each call below inc- and
    # decrefs every array it is given, which costs as much as a fill of the kinematics.
    psi, p, ws, S = borrowed(psi), borrowed(p), borrowed(ws), borrowed(S)
    tol = RESIDUAL_TOL * residual_scale(p, rho0)
    if not fill_kinematics(psi[0], psi[1], p, l_q, ws):
        return OUT_OF_WORKSPACE, 0, math.inf
    residual_into(psi, rho0, ws, S)
    norm = _max_abs(S)
    trial, dpsi = ws[W_VEC][VEC_TRIAL], ws[W_VEC][VEC_STEP]
    for it in range(MAX_NEWTON):
        if norm <= tol:
            return OK, it, norm
        det = solve_small(stiffness_into(rho0, ws), S, dpsi)  # dpsi = K_M^-1 S: the step is -dpsi
        if det == 0.0 or not math.isfinite(det):
            return NOT_CONVERGED, it, norm
        d0, d1 = -dpsi[0], -dpsi[1]
        step = 1.0
        accepted = False
        for _ in range(50):
            trial[0], trial[1] = psi[0] + step * d0, psi[1] + step * d1
            if fill_kinematics(trial[0], trial[1], p, l_q, ws):
                residual_into(trial, rho0, ws, S)
                new_norm = _max_abs(S)
                if new_norm < norm or new_norm <= tol:
                    accepted = True
                    break
            step *= 0.5
        if not accepted:
            fill_kinematics(psi[0], psi[1], p, l_q, ws)
            residual_into(psi, rho0, ws, S)
            lo_ok = fill_kinematics(psi[0] + d0, psi[1] + d1, p, l_q, ws)
            fill_kinematics(psi[0], psi[1], p, l_q, ws)
            return (NOT_CONVERGED if lo_ok else OUT_OF_WORKSPACE), it, norm
        psi[0], psi[1] = trial[0], trial[1]
        norm = new_norm
    return (OK if norm <= tol else NOT_CONVERGED), MAX_NEWTON, norm


@njit(cache=True)
def polish(psi, rho0, p, l_q, ws, S):
    """One more Newton step from an equilibrium ``newton`` just accepted (``ws`` and
    ``S`` hold its kinematics and residual), kept if |S| does not grow.

    Newton stops at the residual tolerance, i.e. th_p good to ~1e-10 rad; the
    contact events need the equilibrium to round-off to be located to 1e-12 m.
    """
    psi, p, ws, S = borrowed(psi), borrowed(p), borrowed(ws), borrowed(S)
    norm = _max_abs(S)
    trial, dpsi = ws[W_VEC][VEC_TRIAL], ws[W_VEC][VEC_STEP]
    det = solve_small(stiffness_into(rho0, ws), S, dpsi)  # the step is -dpsi
    if det == 0.0 or not math.isfinite(det):
        return
    trial[0] = psi[0] - dpsi[0]
    trial[1] = psi[1] - dpsi[1]
    if fill_kinematics(trial[0], trial[1], p, l_q, ws):
        residual_into(trial, rho0, ws, S)
        if _max_abs(S) <= norm:
            psi[0], psi[1] = trial[0], trial[1]
            return
    fill_kinematics(psi[0], psi[1], p, l_q, ws)
    residual_into(psi, rho0, ws, S)


@njit(cache=True, inline='always')
def _polished(psi, rho0, p, l_q, ws, S, iters):
    """``polish`` a sweep point, so that it is exact to round-off (~1e-15 rad), not only
    to Newton's tolerance (~1e-8 rad in th_1). Returns (iterations + 1, |S|, ``ready``):
    ``ws`` then holds the kinematics at psi and the K_M of the point before the step."""
    polish(psi, rho0, p, l_q, ws, S)
    return iters + 1, _max_abs(S), KINEMATICS_AND_K


# What the workspace holds at the point a continuation starts from (``ready``).
EMPTY, KINEMATICS, KINEMATICS_AND_K = 0, 1, 2


@njit(cache=True, inline='always')
def _predict(psi_from, rho0_from, rho0_to, p, l_q, ws, out, ready):
    """Tangent predictor out = psi_from + T (rho0_to - rho0_from) (falls back to psi_from).

    ``ready``: what ``ws`` holds at psi_from. KINEMATICS spares one fill;
    KINEMATICS_AND_K also reuses the K_M that Newton left in the scratch, the
    one of its last iterate, which differs from psi_from by Newton's last step.
    That saves one K_M per point (about a fifth of a sweep's time). The guess
    is then within twice the exact tangent's distance to the next equilibrium,
    and Newton needs as many iterations from it on the paper's sweeps (both
    tested); the equilibria themselves are Newton's, to the same tolerance.
    """
    out[0], out[1] = psi_from[0], psi_from[1]
    if rho0_to == rho0_from:
        return
    if ready == EMPTY and not fill_kinematics(psi_from[0], psi_from[1], p, l_q, ws):
        return
    T = ws[W_VEC][VEC_T]
    if ready == KINEMATICS_AND_K:
        transmission_from_stiffness(ws[W_KTERMS][K_M], ws, T)
    else:
        transmission_from_workspace(rho0_from, ws, T)
    if math.isfinite(T[0]) and math.isfinite(T[1]):
        out[0] += T[0] * (rho0_to - rho0_from)
        out[1] += T[1] * (rho0_to - rho0_from)


@njit(cache=True, inline='always')
def solve_from(psi_from, rho0_from, rho0_to, p, l_q, ws, S, psi_out):
    """Equilibrium at rho0_to, continued from the equilibrium (psi_from, rho0_from).

    Tries the tangent predictor, then the plain previous solution, then halves
    the rho0 increment (up to 2^12 sub-steps). Returns (status, iterations, |S|).
    On success ``ws`` holds the kinematics at psi_out.
    """
    # np.int64: a constant would be typed as a literal and compile _solve_from once more.
    status, total, norm, _ = _solve_from(psi_from, rho0_from, rho0_to, p, l_q, ws, S, psi_out, np.int64(EMPTY))
    return status, total, norm


@njit(cache=True, inline='always')
def _after(it):
    """What ``ws`` holds after a successful ``newton`` of ``it`` iterations (see ``_predict``)."""
    return KINEMATICS_AND_K if it > 0 else KINEMATICS


@njit(cache=True)
def _solve_from(psi_from, rho0_from, rho0_to, p, l_q, ws, S, psi_out, ready):
    """``solve_from``; ``ready``: what ``ws`` holds at psi_from (EMPTY, KINEMATICS or
    KINEMATICS_AND_K). Returns (status, iterations, |S|, what ``ws`` holds at psi_out)."""
    psi_from, p, ws, S, psi_out = borrowed(psi_from), borrowed(p), borrowed(ws), borrowed(S), borrowed(psi_out)
    tmp, cur = ws[W_VEC][VEC_GUESS], ws[W_VEC][VEC_SUBSTEP]
    total = 0
    for guess_kind in range(2):
        if guess_kind == 0:
            _predict(psi_from, rho0_from, rho0_to, p, l_q, ws, tmp, ready)
        else:
            tmp[0], tmp[1] = psi_from[0], psi_from[1]
        status, it, norm = newton(tmp, rho0_to, p, l_q, ws, S)
        total += it
        if status == OK:
            psi_out[0], psi_out[1] = tmp[0], tmp[1]
            return OK, total, norm, _after(it)
    # Sub-stepping: march from rho0_from in n equal increments.
    n = 2
    while n <= 4096:
        cur[0], cur[1] = psi_from[0], psi_from[1]
        ok = True
        for j in range(1, n + 1):
            r_prev = rho0_from + (rho0_to - rho0_from) * (j - 1) / n
            r_next = rho0_from + (rho0_to - rho0_from) * j / n
            # After the first sub-step ws holds the last one's kinematics (and K_M if it iterated).
            _predict(cur, r_prev, r_next, p, l_q, ws, tmp, EMPTY if j == 1 else _after(it))
            status, it, norm = newton(tmp, r_next, p, l_q, ws, S)
            total += it
            if status != OK:
                ok = False
                break
            cur[0], cur[1] = tmp[0], tmp[1]
        if ok:
            psi_out[0], psi_out[1] = cur[0], cur[1]
            return OK, total, norm, _after(it)
        if status == OUT_OF_WORKSPACE:
            return status, total, norm, EMPTY
        n *= 4
    return status, total, norm, EMPTY


@njit(cache=True)
def _failure_cause(cause, psi_last, p):
    """Why the equilibrium path ends at psi_last (the last converged point).

    Newton near a fold of the four-bar fails with a singular K_M before any trial
    leaves the workspace; a path that ends with th_1 within WORKSPACE_NEAR of a
    bound of Eq. (12)'s range is a workspace exit whatever the last status said.
    """
    lo, hi = four_bar_workspace(p)
    if psi_last[1] - lo < WORKSPACE_NEAR or hi - psi_last[1] < WORKSPACE_NEAR:
        return OUT_OF_WORKSPACE
    return cause


@njit(cache=True)
def locate_event(idx, rho_a, psi_a, rho_b, psi_b, p, l_q, ws, S, psi_out):
    """rho0 in [rho_a, rho_b] where event function ``idx`` crosses 0 on the current
    equilibrium path (Illinois regula falsi, bracket to RHO0_TOL). Returns (status, rho0*, iterations)."""
    fa = event_values(psi_a[0], psi_a[1], p)[idx]
    fb = event_values(psi_b[0], psi_b[1], p)[idx]
    a, b = rho_a, rho_b
    pa, pb = psi_a.copy(), psi_b.copy()
    pc = np.empty(2)
    iters = 0
    if fa == 0.0:
        psi_out[0], psi_out[1] = pa[0], pa[1]
        return OK, a, 0
    for _ in range(200):
        if abs(b - a) <= RHO0_TOL or fb == 0.0:
            break
        c = b - fb * (b - a) / (fb - fa)
        lo, hi = min(a, b), max(a, b)
        if not (lo < c < hi) or not math.isfinite(c):
            c = 0.5 * (a + b)
        # Continue from the bracket end closest to c.
        if abs(c - b) < abs(c - a):
            status, it, _ = solve_from(pb, b, c, p, l_q, ws, S, pc)
        else:
            status, it, _ = solve_from(pa, a, c, p, l_q, ws, S, pc)
        iters += it
        if status != OK:
            return status, c, iters
        polish(pc, c, p, l_q, ws, S)
        fc = event_values(pc[0], pc[1], p)[idx]
        if fc * fb < 0.0:
            a, fa, pa[0], pa[1] = b, fb, pb[0], pb[1]
        else:
            fa *= 0.5
        b, fb, pb[0], pb[1] = c, fc, pc[0], pc[1]
    psi_out[0], psi_out[1] = pb[0], pb[1]
    return OK, b, iters


@njit(cache=True, inline='always')
def _write_row(out, row, rho0, psi, state, l_q, is_event, iters, res):
    out[row, C_RHO0], out[row, C_THP], out[row, C_TH1] = rho0, psi[0], psi[1]
    out[row, C_STATE], out[row, C_LQ], out[row, C_EVENT] = state, l_q, is_event
    out[row, C_ITER], out[row, C_RES] = iters, res


@njit(cache=True)
def sweep(rho0s, p, psi_start, state0, l_q0, exact, out):
    """KSM along the rho0 grid ``rho0s`` [m] (monotonic).

    ``psi_start`` is the initial guess (the rest configuration for an open
    finger); the first point is reached by continuation from the unloaded
    actuator length there. Rows (see C_*) go into ``out``, which needs
    len(rho0s) + 2 * max_events rows. Returns (rows written, status, index of the
    failing grid point or -1, rho0 of the failure).
    """
    return _sweep(rho0s, p, psi_start, state0, l_q0, exact, out, new_workspace(), np.empty((4, 2)))


@njit(cache=True)
def _sweep(rho0s, p, psi_start, state0, l_q0, exact, out, ws, vecs):
    """``sweep`` on a workspace and four scratch vectors owned by the caller."""
    carry = np.empty(N_CARRY)
    status = sweep_start(p, psi_start, state0, l_q0, ws, vecs, carry)
    if status != OK:
        return 0, status, 0, rho0s[0]
    return sweep_continue(rho0s, np.int64(0), p, exact, out, ws, vecs, carry)


# What a sweep carries from one grid point to the next besides ``ws`` and the last
# equilibrium (``vecs[2]``): the contact state, l_q [m], the last rho0 [m] and ``ready``.
CARRY_STATE, CARRY_LQ, CARRY_RHO0, CARRY_READY = range(4)
N_CARRY = 4


@njit(cache=True)
def sweep_start(p, psi_start, state0, l_q0, ws, vecs, carry):
    """The start of ``sweep``: the equilibrium at the unloaded actuator length
    rho(psi_start) [m], from which ``sweep_continue`` continues in rho0 to rho0s[0].
    Fills ``ws``, ``vecs[2]`` (that equilibrium) and ``carry`` (see CARRY_*);
    returns OK, or OUT_OF_WORKSPACE when psi_start is outside the workspace."""
    ws, p, vecs = borrowed(ws), borrowed(p), borrowed(vecs)
    S, prev = vecs[0], vecs[2]
    prev[0], prev[1] = psi_start[0], psi_start[1]
    fill_springs(p, state0, ws)
    if not fill_kinematics(prev[0], prev[1], p, l_q0, ws):
        return OUT_OF_WORKSPACE
    prev_rho0 = ws[W_RHO][0]
    status, it, _ = newton(prev, prev_rho0, p, l_q0, ws, S)
    if status != OK:
        prev[0], prev[1] = psi_start[0], psi_start[1]
    # ``ready``: what ws holds at prev (see ``_predict``); after each successful
    # solve its kinematics and usually K_M, which spares the predictor a fill and a K_M.
    ready = _after(it) if status == OK else EMPTY
    carry[CARRY_STATE], carry[CARRY_LQ] = state0, l_q0
    carry[CARRY_RHO0], carry[CARRY_READY] = prev_rho0, ready
    return OK


@njit(cache=True)
def sweep_continue(rho0s, k0, p, exact, out, ws, vecs, carry):
    """The continuation loop of ``sweep`` along ``rho0s`` [m], grid points k0, k0 + 1, ...
    of the whole sweep, from where ``sweep_start`` or the previous call left ``ws``,
    ``vecs`` and ``carry``, which it leaves at the last point for the next call: a
    sweep continued chunk by chunk computes the same rows as in one call.
    Returns (rows written, status, grid index of the failing point or -1, its rho0)."""
    ws, p, vecs = borrowed(ws), borrowed(p), borrowed(vecs)
    S, psi, prev, ev = vecs[0], vecs[1], vecs[2], vecs[3]
    state, l_q = int(carry[CARRY_STATE]), carry[CARRY_LQ]
    prev_rho0, ready = carry[CARRY_RHO0], int(carry[CARRY_READY])
    row = 0
    max_rows = out.shape[0]
    for j in range(rho0s.shape[0]):
        k = k0 + j
        r0 = rho0s[j]
        if not exact and k > 0:
            new_state = contact_rule(prev[0], prev[1], p)
            if new_state != state:
                if new_state == BOTH_CONTACTS:
                    l_q = frozen_l_q(prev[0], prev[1], p)
                state = new_state
                fill_springs(p, state, ws)
                ready = EMPTY  # l_q and the springs may have changed
        if not exact:
            status, iters, res, ready = _solve_from(prev, prev_rho0, r0, p, l_q, ws, S, psi, ready)
            if status != OK:
                return row, status, k, r0
            iters, res, ready = _polished(psi, r0, p, l_q, ws, S, iters)
        else:
            # Advance to r0 in the current contact state. The state's own path can
            # end (the four-bar folds) beyond an event that would have switched it,
            # so a failed solve halves the increment and looks for the event on the way.
            target = r0
            events = 0
            cause = OK  # why the first attempt towards r0 failed
            while True:
                status, iters, res, ready = _solve_from(prev, prev_rho0, target, p, l_q, ws, S, psi, ready)
                if status != OK:
                    ready = EMPTY
                    if cause == OK:
                        cause = status
                    if abs(target - prev_rho0) <= MIN_SUBSTEP:
                        # Inside the sweep: the rho0 where the path ends. Before the
                        # first point (on the way from rest) the first point is unreachable.
                        return row, _failure_cause(cause, prev, p), k, (target if k > 0 else r0)
                    target = 0.5 * (prev_rho0 + target)
                    continue
                iters, res, ready = _polished(psi, target, p, l_q, ws, S, iters)
                new_state = contact_rule(psi[0], psi[1], p)
                if new_state != state:
                    events += 1
                    if events > MAX_EVENTS_PER_POINT:
                        return row, NOT_CONVERGED, k, target  # the contact state chatters
                    idx = event_index(state, new_state)
                    status, ev_rho0, it = locate_event(idx, prev_rho0, prev, target, psi, p, l_q, ws, S, ev)
                    if status != OK:
                        return row, status, k, ev_rho0
                    # The state just past the crossing; the rule is checked again after the next solve.
                    state = state_after(idx, state)
                    if state == BOTH_CONTACTS:
                        l_q = frozen_l_q(ev[0], ev[1], p)
                    fill_springs(p, state, ws)
                    # The springs changed: K_M must be computed afresh.
                    ready = KINEMATICS if fill_kinematics(ev[0], ev[1], p, l_q, ws) else EMPTY
                    residual_into(ev, ev_rho0, ws, S)
                    if row < max_rows:
                        _write_row(out, row, ev_rho0, ev, state, l_q, 1.0, it, _max_abs(S))
                    row += 1
                    prev[0], prev[1] = ev[0], ev[1]
                    prev_rho0 = ev_rho0
                    target = r0
                    continue
                if target == r0:
                    break
                prev[0], prev[1] = psi[0], psi[1]
                prev_rho0 = target
                target = r0
        if row < max_rows:
            _write_row(out, row, r0, psi, state, l_q, 0.0, iters, res)
        row += 1
        prev[0], prev[1] = psi[0], psi[1]
        prev_rho0 = r0
    carry[CARRY_STATE], carry[CARRY_LQ] = state, l_q
    carry[CARRY_RHO0], carry[CARRY_READY] = prev_rho0, ready
    return row, OK, -1, 0.0
