"""Kinemastatic model of any planar linkage: the exact equilibrium S(psi, u) = 0 along a sweep.

The same algorithm as the paper finger's ``core/model/ksm.py``, for any number
of coordinates and contacts: Newton on the analytic K_M with a backtracking
line search, continued in the command u with the tangent predictor psi + T du
(plus, past the first point of a path, the curvature of the quadratic through
the equilibrium before: ``_extrapolate``), and every equilibrium polished by one
more Newton step (to round-off: ``newton``).

Contact events, in any order (Sect. 3.3.1 generalized). Each contact c has an
event function g_c that crosses 0 upwards where its state changes:

* not established: g_c = delta, the depth of the object point behind the
  phalanx's contact line; the contact is established where delta reaches 0
  with the foot of the object point on the contact segment;
* established: g_c = f_n / k_c (Eq. 22 generalized): the contact is released
  where its normal force turns tensile, and the sweep goes on.

In exact mode the crossing is located by Illinois regula falsi on the
equilibrium path and written as a row of its own (a released stick contact
still carries a tangential force there, so the finger snaps to the
equilibrium without it, followed by ``let_go``; the next rows are past the
snap); in paper mode the state
switches at the end of the step in which g_c crossed. A stick contact freezes
its material point when established: the point of the contact line at the
object point's distance from the line's origin (the paper's l_q, Sect. 3.2.3).

Rows (``R_*``): command, is_event, Newton iterations, |S|, contact-state mask
(bit c: contact c established), q [m] (psi and lambda), the frozen material
points [C, 2]. Units: u as the actuator's, angles [rad], |S| [N*m].
"""
from __future__ import annotations

import math

import numpy as np

from core.model.jit import njit
from .arrays import STICK, V_CUR, V_GUESS, V_STEP, V_T, V_TRIAL
from .refs import as_ref, copy_into, flag, views
from .kinematics import configure, derivatives, solve_in_place, world_point
from .statics import contact_axes, line_depth, release_value, statics_into, transmission_into

OK, NOT_CONVERGED, OUT_OF_WORKSPACE = 0, 1, 2
RESIDUAL_TOL = 1e-10  # |S|_inf relative to the linkage's torque scale
MAX_NEWTON = 60
MAX_EVENTS_PER_POINT = 8
EVENT_TOL = 5e-12  # event bracket width, relative to the sweep's range
EVENT_FLOOR = 1e-15  # |g_c| this small, relative to the length scale, is g_c = 0 to round-off
MIN_SUBSTEP = 5e-8  # smallest command increment tried, relative to the sweep's range
STEP_FLOOR = 1e-13  # [rad] a Newton step this small is round-off: the point is converged
LET_GO_STEPS = 16  # steps of the homotopy that releases a stick contact (``let_go``)
MAX_EXTRAPOLATION = 4.0  # the quadratic predictor reaches at most this many times its baseline
POLISH_TOL = 1e-13  # [rad] a Newton step left after polishing with an earlier K_M; more: polish again

R_U, R_EVENT, R_ITER, R_RES, R_STATE = range(5)
R_Q = 5


def row_width(lk) -> int:
    """Columns of a sweep row for linkage ``lk``."""
    return R_Q + lk.tj_parent.shape[0] + 2 * lk.ct_body.shape[0]


@njit(cache=True, inline='always')
def _max_abs(v):
    m = 0.0
    for i in range(v.shape[0]):
        m = max(m, abs(v[i]))
    return m


@njit(cache=True, inline='always')
def _keep(wk, slot):
    copy_into(wk.q_keep[slot], wk.q)


@njit(cache=True, inline='always')
def _restore(wk, slot):
    copy_into(wk.q, wk.q_keep[slot])


@njit(cache=True)
def statics_at(lk, wk, psi, u, mode, stiffness):
    """Configure at psi and fill S, and K_M when ``stiffness`` (otherwise K_M is left as
    it was); returns (ok, |S|_inf [N*m])."""
    lr, wr = as_ref(lk), as_ref(wk)  # passed on to the kernels called below
    lk, wk = views(lr), views(wr)
    if not configure(lr, wr, psi, mode, stiffness):
        return False, math.inf
    statics_into(lr, wr, u, stiffness)
    return True, _max_abs(wk.S)


@njit(cache=True, inline='always')
def evaluate(lk, wk, psi, u, mode):
    """``statics_at`` with K_M: configure at psi and fill S, K_M; returns (ok, |S|_inf [N*m])."""
    return statics_at(lk, wk, psi, u, mode, flag(True))


@njit(cache=True, inline='always')
def _newton_step(lk, wk, d):
    """d = -K_M^-1 S; False where K_M is singular."""
    n = d.shape[0]
    A = wk.mat[2]
    for i in range(n):
        for k in range(n):
            A[i, k] = wk.K[i, k]
        A[i, n] = -wk.S[i]
    if solve_in_place(A, n, 1) == 0.0:
        return False
    for i in range(n):
        d[i] = A[i, n]
    return True


@njit(cache=True)
def newton(lk, wk, psi, u, mode):
    """Solve S(psi, u) = 0 in place from the guess ``psi``; then one more Newton step.

    Each trial point is evaluated with S only, and K_M is added where the trial is
    taken and is not yet within the tolerance. The step from a point within it (the
    polishing one) uses the K_M of the iterate before, off by O(|step|), so a point
    that passes the test needs no second derivatives; where the Newton step left
    after it (with that K_M) exceeds ``POLISH_TOL``, K_M is evaluated there and one
    more step taken.

    Returns (status, iterations, |S|_inf [N*m]); on OK ``wk`` holds the
    configuration and S at the solution, and the K_M of the last iterate
    evaluated with it (the predictor's).
    """
    lr, wr = as_ref(lk), as_ref(wk)  # passed on to the kernels called below
    lk, wk = views(lr), views(wr)
    n = psi.shape[0]
    tol = RESIDUAL_TOL * lk.scale[1]
    d, trial = wk.vec[V_STEP], wk.vec[V_TRIAL]
    _keep(wk, 0)
    ok, norm = evaluate(lr, wr, psi, u, mode)
    if not ok:
        _restore(wk, 0)
        return OUT_OF_WORKSPACE, 0, math.inf
    have_K = True  # wk.K is K_M at psi
    need_K = False  # the next step wants K_M at psi even within the tolerance
    polished = False  # psi is the result of the polishing step,
    chord = False  # ... taken with an earlier iterate's K_M
    for it in range(MAX_NEWTON + 1):
        converged = norm <= tol
        if converged and polished and not chord:
            return OK, it, norm
        if not have_K and (need_K or not converged):
            # K_M at psi, where the trial was evaluated with S only: its second
            # derivatives, then the statics (S again) with them.
            if not derivatives(lr, wr, flag(False), flag(True)):
                return NOT_CONVERGED, it, norm
            statics_into(lr, wr, u, flag(True))
            have_K = True
        if not _newton_step(lk, wk, d):
            return NOT_CONVERGED, it, norm
        if converged and polished:
            # Polished with an earlier K_M: d, the step left with it, tells whether that did.
            if _max_abs(d) <= POLISH_TOL:
                return OK, it, norm
            need_K, polished = True, False
            continue
        chord = not have_K
        _keep(wk, 0)
        step = 1.0
        accepted = False
        for _ in range(40):
            for i in range(n):
                trial[i] = psi[i] + step * d[i]
            ok, new_norm = statics_at(lr, wr, trial, u, mode, flag(False))
            if ok and (new_norm < norm or new_norm <= tol):
                accepted = True
                break
            _restore(wk, 0)
            if converged:
                break  # the polishing step would not lower |S|: keep the solution
            step *= 0.5
        if not accepted:
            ok, _ = evaluate(lr, wr, psi, u, mode)
            if converged or _max_abs(d) <= STEP_FLOOR:
                # |S| at its round-off floor: large contact forces can hold it above the
                # tolerance while the Newton step is already below 1e-13 rad.
                return OK, it, norm
            return NOT_CONVERGED, it, norm
        for i in range(n):
            psi[i] = trial[i]
        norm = new_norm
        have_K = False
        polished = converged
    return NOT_CONVERGED, MAX_NEWTON, norm


@njit(cache=True, inline='always')
def _extrapolation(du, h_back):
    """du / h_back where the quadratic predictor may reach that far (``MAX_EXTRAPOLATION``), else 0."""
    return du / h_back if h_back != 0.0 and abs(du) <= MAX_EXTRAPOLATION * abs(h_back) else 0.0


@njit(cache=True, inline='always')
def _extrapolate(psi_from, T, du, out, psi_back, h_back):
    """out = psi_from + T du + c du^2 [rad], T the tangent at psi_from and c the curvature of
    the quadratic in u through the equilibrium psi_back at u_from - h_back with that slope:
    c = (psi_back - psi_from + T h_back) / h_back^2. With h_back = 0 (no such point), or du
    beyond ``MAX_EXTRAPOLATION`` h_back, c = 0: the tangent alone."""
    r = _extrapolation(du, h_back)
    for i in range(out.shape[0]):
        out[i] = psi_from[i] + T[i] * du
        if r != 0.0:
            out[i] += (psi_back[i] - psi_from[i] + T[i] * h_back) * r * r


@njit(cache=True)
def _tangent(lk, wk, T):
    """T = K_M^-1 K*_0 from the K_M ``wk`` holds; False (T zero) where it is singular or not finite."""
    lr, wr = as_ref(lk), as_ref(wk)  # passed on to the kernels called below
    finite = transmission_into(lr, wr, T)
    for i in range(T.shape[0]):
        finite = finite and math.isfinite(T[i])
    if not finite:
        T[:] = 0.0
    return finite


@njit(cache=True)
def _predict(lk, wk, psi_from, du, out, psi_back, h_back):
    """``_extrapolate`` from psi_from with the tangent of the K_M ``wk`` holds (``_tangent``);
    out = psi_from where du = 0 or there is no tangent."""
    lr, wr = as_ref(lk), as_ref(wk)  # passed on to the kernels called below
    lk, wk = views(lr), views(wr)
    if du != 0.0 and _tangent(lr, wr, wk.vec[V_T]):
        _extrapolate(psi_from, wk.vec[V_T], du, out, psi_back, h_back)
    else:
        copy_into(out, psi_from)


@njit(cache=True)
def solve_from(lk, wk, psi_from, u_from, u_to, mode, psi_out, have_K, psi_back, h_back):
    """Equilibrium at u_to continued from the equilibrium (psi_from, u_from).

    Tries the predictor (``_predict``: the tangent, ``have_K`` where ``wk`` holds
    K_M at psi_from, with the curvature through the earlier equilibrium psi_back
    at u_from - h_back of the same path), then psi_from itself, then equal
    sub-steps (up to 4096). Returns (status, iterations); on OK ``wk`` holds the
    solution.
    """
    lr, wr = as_ref(lk), as_ref(wk)  # passed on to the kernels called below
    lk, wk = views(lr), views(wr)
    n = psi_from.shape[0]
    guess = wk.vec[V_GUESS]
    total = 0
    _keep(wk, 1)
    status = NOT_CONVERGED
    for kind in range(2):
        if kind == 0:
            if not have_K:
                ok, _ = evaluate(lr, wr, psi_from, u_from, mode)
                if not ok:
                    continue
            _predict(lr, wr, psi_from, u_to - u_from, guess, psi_back, h_back)
        else:
            _restore(wk, 1)
            for i in range(n):
                guess[i] = psi_from[i]
        status, it, _ = newton(lr, wr, guess, u_to, mode)
        total += it
        if status == OK:
            copy_into(psi_out, guess)
            return OK, total
    cur = wk.vec[V_CUR]
    parts = 2
    while parts <= 4096:
        _restore(wk, 1)
        for i in range(n):
            cur[i] = psi_from[i]
        ok, _ = evaluate(lr, wr, cur, u_from, mode)
        good = ok
        for j in range(1, parts + 1):
            if not good:
                break
            u_prev = u_from + (u_to - u_from) * (j - 1) / parts
            u_next = u_from + (u_to - u_from) * j / parts
            _predict(lr, wr, cur, u_next - u_prev, guess, cur, 0.0)
            status, it, _ = newton(lr, wr, guess, u_next, mode)
            total += it
            if status != OK:
                good = False
            else:
                copy_into(cur, guess)
        if good:
            copy_into(psi_out, cur)
            return OK, total
        if status == OUT_OF_WORKSPACE:
            return status, total
        parts *= 4
    return status, total


@njit(cache=True)
def event_value(lk, wk, c):
    """g_c (module docstring) at the configuration ``wk`` holds [m]."""
    lk, wk = views(lk), views(wk)
    if wk.state[c] == 0:
        return line_depth(lk, wk, c)[0]
    return -release_value(lk, wk, c)


@njit(cache=True)
def _foot_on_segment(lk, wk, c):
    """Whether the foot of contact c's object point lies on its contact segment (to 1e-12
    of the length scale). Not inlined: called only where an event function crossed 0."""
    lk, wk = views(lk), views(wk)
    s = line_depth(lk, wk, c)[1]
    return -1e-12 * lk.scale[0] <= s <= lk.ct_len[c] + 1e-12 * lk.scale[0]


@njit(cache=True)
def event_values_into(lk, wk, out):
    lr, wr = as_ref(lk), as_ref(wk)  # passed on to the kernels called below
    for c in range(out.shape[0]):
        out[c] = event_value(lr, wr, c)


@njit(cache=True)
def switch_contact(lk, wk, c):
    """Establish or release contact c at the configuration ``wk`` holds; a stick
    contact freezes its material point (module docstring)."""
    lk, wk = views(lk), views(wk)
    if wk.state[c] != 0:
        wk.state[c] = 0
        return
    wk.state[c] = 1
    if lk.ct_model[c] == STICK:
        tx, ty, nx, ny, ox, oy = contact_axes(lk, wk, c)
        dist = math.hypot(lk.ct_anchor[c, 0] - ox, lk.ct_anchor[c, 1] - oy)
        wk.contact_pt[c, 0] = lk.ct_o[c, 0] + dist * lk.ct_t[c, 0]
        wk.contact_pt[c, 1] = lk.ct_o[c, 1] + dist * lk.ct_t[c, 1]


@njit(cache=True)
def let_go(lk, wk, c, psi, u, mode):
    """Follow the snap of a stick contact c released with a tangential force left:
    its stiffness is lowered to 0 in LET_GO_STEPS steps, each equilibrium continuing
    the last, then the contact is released. Returns the status; psi is the new
    equilibrium at u (``wk`` holds it)."""
    lr, wr = as_ref(lk), as_ref(wk)  # passed on to the kernels called below
    lk, wk = views(lr), views(wr)
    status = OK
    wk.state[c] = 1
    for j in range(1, LET_GO_STEPS + 1):
        wk.k_scale[c] = 1.0 - j / LET_GO_STEPS
        status, _, _ = newton(lr, wr, psi, u, mode)
        if status != OK:
            break
    wk.state[c] = 0
    wk.k_scale[c] = 1.0
    if status == OK:
        status, _, _ = newton(lr, wr, psi, u, mode)
    return status


@njit(cache=True)
def state_mask(wk):
    wk = views(wk)
    m = 0
    for c in range(wk.state.shape[0]):
        if wk.state[c] != 0:
            m |= 1 << c
    return m


@njit(cache=True)
def locate_event(lk, wk, c, u_a, psi_a, u_b, psi_b, mode, tol, psi_out):
    """u in [u_a, u_b] where g_c crosses 0 on the current path (Illinois, bracket to ``tol``
    or |g_c| to ``EVENT_FLOOR``).

    ``wk`` holds the equilibrium at (psi_b, u_b), with a K_M for its tangent, and
    ``wk.q_keep[2]`` the q of the one at (psi_a, u_a). Each bracket end keeps its q
    and tangent, so that the next point starts from them.
    Returns (status, u*, iterations); on OK ``wk`` holds the equilibrium at u*.
    """
    lr, wr = as_ref(lk), as_ref(wk)  # passed on to the kernels called below
    lk, wk = views(lr), views(wr)
    n = psi_a.shape[0]
    pa, pb, pc = psi_a.copy(), psi_b.copy(), np.empty(n)
    qa, qb = wk.q_keep[2].copy(), wk.q.copy()
    Ta, Tb = np.empty(n), np.empty(n)
    fb = event_value(lr, wr, c)
    _tangent(lr, wr, Tb)
    copy_into(wk.q, qa)
    evaluate(lr, wr, pa, u_a, mode)
    fa = event_value(lr, wr, c)
    _tangent(lr, wr, Ta)
    at_b = False  # wk holds the equilibrium at b
    a, b = u_a, u_b
    iters = 0
    floor = EVENT_FLOOR * lk.scale[0]
    for _ in range(200):
        # At |g_c| <= floor, b is the crossing to round-off: Illinois would go on halving
        # fa, shrinking the bracket by about half a step per iteration, to no gain.
        if abs(b - a) <= tol or abs(fb) <= floor:
            break
        x = b - fb * (b - a) / (fb - fa)
        if not (min(a, b) < x < max(a, b)) or not math.isfinite(x):
            x = 0.5 * (a + b)
        # Continue from the bracket end closest to x: Newton from the quadratic through
        # both ends with its tangent, else solve_from.
        if abs(x - b) < abs(x - a):
            p_end, q_end, T_end, u_end, p_other, u_other = pb, qb, Tb, b, pa, a
        else:
            p_end, q_end, T_end, u_end, p_other, u_other = pa, qa, Ta, a, pb, b
        copy_into(wk.q, q_end)
        _extrapolate(p_end, T_end, x - u_end, pc, p_other, u_end - u_other)
        status, it, _ = newton(lr, wr, pc, x, mode)
        iters += it
        if status != OK:
            copy_into(wk.q, q_end)
            status, it = solve_from(lr, wr, p_end, u_end, x, mode, pc, flag(False), p_other, u_end - u_other)
            iters += it
        if status != OK:
            return status, x, iters
        fx = event_value(lr, wr, c)
        if fx * fb < 0.0:
            a, fa = b, fb
            copy_into(pa, pb)
            copy_into(qa, qb)
            copy_into(Ta, Tb)
        else:
            fa *= 0.5
        b, fb = x, fx
        copy_into(pb, pc)
        copy_into(qb, wk.q)
        _tangent(lr, wr, Tb)
        at_b = True
    if not at_b:
        copy_into(wk.q, qb)
        evaluate(lr, wr, pb, b, mode)
    copy_into(psi_out, pb)
    return OK, b, iters


@njit(cache=True)
def _write_row(lk, wk, out, row, u, is_event, iters, res):
    lr, wr = as_ref(lk), as_ref(wk)  # passed on to the kernels called below
    lk, wk = views(lr), views(wr)
    if row >= out.shape[0]:
        return
    m, C = wk.q.shape[0], wk.state.shape[0]
    out[row, R_U], out[row, R_EVENT], out[row, R_ITER], out[row, R_RES] = u, is_event, iters, res
    out[row, R_STATE] = state_mask(wr)
    for k in range(m):
        out[row, R_Q + k] = wk.q[k]
    for c in range(C):
        out[row, R_Q + m + 2 * c] = wk.contact_pt[c, 0]
        out[row, R_Q + m + 2 * c + 1] = wk.contact_pt[c, 1]


@njit(cache=True)
def sweep(lk, wk, us, psi_start, u_unloaded, mode, exact, out):
    """KSM along the command grid ``us`` (monotonic), from the guess ``psi_start``.

    The first point is reached by continuation from ``u_unloaded`` (the command
    at which the start pose is unloaded, e.g. rho(psi_start)). ``wk`` carries the
    initial contact states and the closure guess. Rows go into ``out`` (R_*;
    it needs len(us) + rows for the events). Returns (rows, status, index of
    the failing grid point or -1, command of the failure).
    """
    lr, wr = as_ref(lk), as_ref(wk)  # passed on to the kernels called below
    lk, wk = views(lr), views(wr)
    n, C = psi_start.shape[0], wk.state.shape[0]
    span = abs(us[-1] - us[0]) if us.shape[0] > 1 else max(abs(us[0]), 1.0)
    tol = EVENT_TOL * span
    min_step = MIN_SUBSTEP * span
    prev, psi, ev, ev_first = psi_start.copy(), np.empty(n), np.empty(n), np.empty(n)
    back, h_back = np.empty(n), 0.0  # the equilibrium before prev on its path, at u_prev - h_back
    g_prev, g_new, g_before = np.empty(C), np.empty(C), np.empty(C)
    status, it, _ = newton(lr, wr, prev, u_unloaded, mode)
    if status != OK:
        copy_into(prev, psi_start)
        if not configure(lr, wr, prev, mode, flag(True)):
            return 0, OUT_OF_WORKSPACE, 0, us[0]
    have_K = status == OK
    _keep(wk, 2)
    u_prev = u_unloaded
    event_values_into(lr, wr, g_prev)
    copy_into(g_before, g_prev)
    row = int(0)  # a plain int64, as ``first`` below
    for k in range(us.shape[0]):
        u = us[k]
        if not exact:
            if k > 0:
                for c in range(C):
                    if g_prev[c] >= 0.0 and g_before[c] < 0.0 and (wk.state[c] != 0 or _foot_on_segment(lr, wr, c)):
                        switch_contact(lr, wr, c)
                        have_K = False
                        h_back = 0.0
            status, iters = solve_from(lr, wr, prev, u_prev, u, mode, psi, have_K, back, h_back)
            if status != OK:
                return row, status, k, u
            res = _max_abs(wk.S)
            copy_into(g_before, g_prev)
            event_values_into(lr, wr, g_prev)
        else:
            target = u
            events = 0
            while True:
                status, iters = solve_from(lr, wr, prev, u_prev, target, mode, psi, have_K, back, h_back)
                if status != OK:
                    if abs(target - u_prev) <= min_step:
                        return row, status, k, (target if k > 0 else u)
                    target = 0.5 * (u_prev + target)
                    _restore(wk, 2)  # lambda of prev, for the loop closure of the retry
                    have_K = False
                    continue
                have_K = True
                res = _max_abs(wk.S)
                event_values_into(lr, wr, g_new)
                first, first_u = int(-1), 0.0  # int(): a plain int64 (a literal -1 would compile the callees again)
                located = False
                _keep(wk, 3)  # q of the step's solution, restored before each location
                for c in range(C):
                    if g_prev[c] < 0.0 and g_new[c] >= 0.0:
                        if located:  # an earlier location moved wk: back to the step's solution
                            _restore(wk, 3)
                            evaluate(lr, wr, psi, target, mode)
                        located = True
                        status, u_c, it_c = locate_event(lr, wr, c, u_prev, prev, target, psi, mode, tol, ev)
                        if status != OK:
                            return row, status, k, u_c
                        if wk.state[c] == 0 and not _foot_on_segment(lr, wr, c):
                            continue  # the line passed the object point off the segment
                        if first < 0 or abs(u_c - u_prev) < abs(first_u - u_prev):
                            first, first_u, it = c, u_c, it_c
                            copy_into(ev_first, ev)
                            _keep(wk, 4)  # q of the earliest event's equilibrium
                if first < 0:
                    if located:  # wk holds a located event's equilibrium: back to the step's
                        _restore(wk, 3)
                        evaluate(lr, wr, psi, target, mode)
                    copy_into(g_prev, g_new)
                    if target == u:
                        break
                    copy_into(back, prev)
                    h_back = target - u_prev
                    copy_into(prev, psi)
                    _keep(wk, 2)
                    u_prev = target
                    target = u
                    continue
                events += 1
                if events > MAX_EVENTS_PER_POINT:
                    return row, NOT_CONVERGED, k, target
                u_e = first_u
                copy_into(ev, ev_first)
                _restore(wk, 4)
                evaluate(lr, wr, ev, u_e, mode)
                # The event row is the equilibrium reached, in the state after the switch.
                # A stick contact released with a tangential force left is no equilibrium
                # of the new state: the path snaps from there, so |S| is the old state's.
                res_e = _max_abs(wk.S)
                released = wk.state[first] != 0
                switch_contact(lr, wr, first)
                evaluate(lr, wr, ev, u_e, mode)
                _write_row(lr, wr, out, row, u_e, 1.0, float(it), res_e)
                row += 1
                if released and lk.ct_model[first] == STICK:
                    status = let_go(lr, wr, first, ev, u_e, mode)
                    if status != OK:
                        return row, status, k, u_e
                event_values_into(lr, wr, g_prev)
                if released:
                    # Reached again only once its line has first left the object point
                    # (after a snap the phalanx may lie past it, without contact).
                    g_prev[first] = max(g_prev[first], 0.0)
                copy_into(prev, ev)
                _keep(wk, 2)
                u_prev = u_e
                h_back = 0.0  # a new path starts at the event
                target = u
        _write_row(lr, wr, out, row, u, 0.0, float(iters), res)
        row += 1
        copy_into(back, prev)
        h_back = u - u_prev
        copy_into(prev, psi)
        _keep(wk, 2)
        u_prev = u
    return row, OK, -1, 0.0
