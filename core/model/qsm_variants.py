"""QSM variants beyond the paper (Sect. 3.3.3 and its two stated weaknesses).

The paper's QSM (``qsm.py``, kept unchanged as the default) takes explicit
Euler steps psi <- psi + T(psi) drho0 and tests the contact rule at the end of
each step. Its two error sources (Sect. 3.3.3, Fig. 6) are removed by three
independent options, combined freely:

* ``event``: when the contact rule changes over a step, the rho0 where the
  event function (th_p - th_pc, then th_q - th_qc; ``mechanism.event_values``)
  crosses zero *along the variant's own step path* is located by Illinois
  regula falsi, to ``EVENT_RHO0_TOL``. The step is split there: the contact is
  switched on at the event (l_q frozen there, reading R5), the event is written
  as a row of its own (is_event = 1, as in the exact KSM), and the rest of the
  step runs with the new springs. No penetration enters.
* ``corrector``: after the predictor, one Newton iteration on S(psi, rho0) = 0
  (Eq. 21) at the new rho0, with K_M = dS/dpsi evaluated at the predicted
  configuration (what a controller re-initialised by sensors does). Errors no
  longer accumulate from step to step. The same K_M, with H at the predicted
  configuration, gives the tangent T of the next step: one K_M per step, as
  the controller would compute (T there differs from T at the corrected
  configuration by O(drho0^2), which moves the next prediction by O(drho0^3)).
* ``heun``: the explicit trapezoidal (Heun) predictor for d psi / d rho0 = T,
  psi <- psi + drho0/2 (T(psi, rho0) + T(psi + drho0 T, rho0 + drho0)),
  second order instead of first.

Without ``event`` the contact rule is tested at the end of the predictor, as
the paper does; with ``corrector`` the Newton iteration then uses the springs
of the state the rule found (the contact is sensed at the predicted
configuration), and the rule is not tested again at the corrected one.

A contact the rule says is lost is released only if the finger, freed of it,
would move away from the object (``contact_releases``, the sign of Eq. 22):
just after a contact is made its compression is far smaller than the error of
a step, and the geometric rule alone would make the state chatter.

Every kernel has the signature and row layout of ``qsm.sweep`` (columns
``ksm.C_*``; residual_norm is not computed and left 0, as in ``qsm.py``;
newton_iterations counts the corrector iterations spent reaching the row).
``VARIANT_KERNELS`` maps each variant name (``variant_names.VARIANTS``) to its kernel
(the paper's ``qsm.sweep`` included), for ``api_variants.py``.
Units: rho0 [m], angles [rad], T [rad/m], S [N*m].
"""
from __future__ import annotations

import math

import numpy as np

from .dense import solve_small
from .jit import njit

from . import qsm
from .ksm import C_LQ, C_RHO0, C_STATE, C_TH1, C_THP, OK, OUT_OF_WORKSPACE, _write_row
from .mechanism import (
    BOTH_CONTACTS, FIRST_CONTACT, NO_CONTACT, contact_rule, distal_angle, event_index, event_values,
    fill_kinematics, fill_springs, four_bar, four_bar_workspace, frozen_l_q, new_workspace, state_after,
)
from .statics import borrowed, residual_into
from .stiffness import stiffness_into, transmission_from_stiffness, transmission_from_workspace
from .variant_names import DEFAULT_VARIANT, VARIANT_DESCRIPTIONS, VARIANTS, canonical_variant  # noqa: F401

STEP_FAILED = 1  # K_M singular or a non-finite step: reported as EquilibriumNotFound
EVENT_RHO0_TOL = 1e-13  # [m] bracket width at which an event inside a step is located
MAX_EVENT_ITER = 100  # regula falsi iterations per event (a bisection would need ~31 at 0.2 mm)
MAX_EVENTS_PER_STEP = 4  # state changes allowed inside one step (0 -> 1 -> 2 at most, twice)
MAX_EVENTS = 16  # event rows a sweep may add; callers size ``out`` with len(rho0s) + MAX_EVENTS
N_SCRATCH = 8  # vectors of ``_variant_sweep``: S, T0, T1, Tn, psi, next psi, event psi, trial


# --------------------------------------------------------------------------
# The pieces of one step
# --------------------------------------------------------------------------
@njit(cache=True)
def newton_once(psi, rho0, p, l_q, ws, S, T):
    """One Newton iteration in place: psi <- psi - K_M(psi)^-1 S(psi, rho0) (Eq. 21, Sect. 3.2.6).

    No line search: the corrector is a single full step. ``ws`` holds the
    springs of the current contact state. The same K_M also gives ``T`` =
    K_M^-1 k_rho H^T at the configuration before the update (the tangent of
    the next step, Eqs. 7, 11). ``S`` is scratch (it ends holding K_M^-1 S).
    Returns a status code.
    """
    if not fill_kinematics(psi[0], psi[1], p, l_q, ws):
        return OUT_OF_WORKSPACE
    residual_into(psi, rho0, ws, S)
    K = stiffness_into(rho0, ws)  # a view of the workspace's scratch
    det = solve_small(K, S, S)  # S <- K_M^-1 S, the step with its sign reversed
    if det == 0.0 or not math.isfinite(det):
        return STEP_FAILED
    transmission_from_stiffness(K, ws, T)
    psi[0] -= S[0]
    psi[1] -= S[1]
    return OK


@njit(cache=True)
def transmission_at(psi, rho0, p, l_q, ws, T):
    """T(psi, rho0) = K_M^-1 k_rho H^T [rad/m] into ``T`` (Eqs. 7, 11). Returns a status code."""
    if not fill_kinematics(psi[0], psi[1], p, l_q, ws):
        return OUT_OF_WORKSPACE
    transmission_from_workspace(rho0, ws, T)
    if not (math.isfinite(T[0]) and math.isfinite(T[1])):
        return STEP_FAILED
    return OK


@njit(cache=True)
def predict(psi0, rho0, ds, T0, p, l_q, ws, heun, T1, out):
    """Predictor over ds [m] from (psi0, rho0), T0 = T(psi0, rho0) given: Euler, or Heun.

    Heun: out = psi0 + ds/2 (T0 + T(psi0 + ds T0, rho0 + ds)). Returns a status code.
    """
    out[0] = psi0[0] + ds * T0[0]
    out[1] = psi0[1] + ds * T0[1]
    if not heun:
        return OK
    status = transmission_at(out, rho0 + ds, p, l_q, ws, T1)
    if status != OK:
        return status
    out[0] = psi0[0] + 0.5 * ds * (T0[0] + T1[0])
    out[1] = psi0[1] + 0.5 * ds * (T0[1] + T1[1])
    return OK


@njit(cache=True)
def step_path(psi0, rho0, ds, T0, p, l_q, ws, heun, corrector, S, T1, Tn, out):
    """The variant's configuration after a step ds [m] in the current contact state.

    Predictor, then (``corrector``) one Newton iteration at rho0 + ds, which
    also leaves the next step's tangent in ``Tn``. This is the path on which
    events are located. Returns a status code.
    """
    status = predict(psi0, rho0, ds, T0, p, l_q, ws, heun, T1, out)
    if status == OK and corrector:
        status = newton_once(out, rho0 + ds, p, l_q, ws, S, Tn)
    if status == OK and not (math.isfinite(out[0]) and math.isfinite(out[1])):
        status = STEP_FAILED
    return status


@njit(cache=True)
def locate_event(idx, entering, psi0, rho0, ds, T0, psi_end, p, l_q, ws, heun, corrector, S, T1, Tn, trial, out):
    """Step s* between 0 and ds [m] (either sign) where event function ``idx`` crosses 0 on ``step_path``.

    ``psi_end`` is the path's configuration at ds (already computed by the
    caller). Illinois regula falsi on the fraction u of the step, bracket
    [lo, hi] with lo on the side of the current state and hi on the side of the
    new one (``entering``: the new side is f >= 0, where the contact rule counts
    the contact as established), to |ds| (hi - lo) <= EVENT_RHO0_TOL. The
    configuration returned in ``out`` is the one at hi, so the rule agrees with
    the new state there. ``Tn`` and ``trial`` are scratch.
    Returns (status, s* [m], corrector iterations spent).
    """
    f_lo = event_values(psi0[0], psi0[1], p)[idx]
    if (f_lo >= 0.0) == entering:  # already on the new side at the start of the step
        out[0], out[1] = psi0[0], psi0[1]
        return OK, 0.0, 0
    iters = 0
    f_hi = event_values(psi_end[0], psi_end[1], p)[idx]
    lo, hi = 0.0, 1.0
    tol = EVENT_RHO0_TOL / abs(ds)
    side = 0  # which end moved last (+1 hi, -1 lo): the Illinois rule halves the other end's value
    best0, best1 = psi_end[0], psi_end[1]
    for _ in range(MAX_EVENT_ITER):
        if hi - lo <= tol:
            break
        u = hi - f_hi * (hi - lo) / (f_hi - f_lo)
        if not (lo < u < hi) or not math.isfinite(u):
            u = 0.5 * (lo + hi)
        status = step_path(psi0, rho0, u * ds, T0, p, l_q, ws, heun, corrector, S, T1, Tn, trial)
        if status != OK:
            return status, u * ds, iters
        if corrector:
            iters += 1
        f_u = event_values(trial[0], trial[1], p)[idx]
        if (f_u >= 0.0) == entering:
            hi, f_hi = u, f_u
            best0, best1 = trial[0], trial[1]
            if side == 1:
                f_lo *= 0.5
            side = 1
        else:
            lo, f_lo = u, f_u
            if side == -1:
                f_hi *= 0.5
            side = -1
    out[0], out[1] = best0, best1
    return OK, hi * ds, iters


@njit(cache=True)
def contact_releases(idx, psi, rho0, p, state, l_q, ws, S):
    """Unilateral test of a contact the rule says is lost: does the finger, freed
    of it, move away from the object?

    The rule of Sect. 3.3.1 is geometric: a contact is lost when its event
    function is negative. Just after a contact is made the compression is
    ~1e-9 rad while a step without full convergence leaves errors ~1e-6 rad, so
    the rule alone would release and re-make the contact at every step. Here a
    release needs the Newton step of the freed finger, d = -K_M^-1 S (springs
    without that contact), to decrease the event function: the contact force
    pulls rather than pushes (the sign of Eq. 22). At an exact equilibrium this
    is the geometric rule. ``ws`` gets back the springs of ``state``.
    """
    fill_springs(p, NO_CONTACT if idx == 0 else FIRST_CONTACT, ws)
    release = True
    if fill_kinematics(psi[0], psi[1], p, l_q, ws):
        residual_into(psi, rho0, ws, S)
        # S <- K_M^-1 S; a singular K_M raises, as a division by its zero determinant would.
        if solve_small(stiffness_into(rho0, ws), S, S) == 0.0:
            raise ZeroDivisionError("division by zero")
        d0, d1 = -S[0], -S[1]
        size = max(abs(d0), abs(d1))
        if size > 0.0 and math.isfinite(size):
            t = 1e-7 / size  # a 1e-7 rad probe along d: the sign of the directional derivative
            e0 = event_values(psi[0], psi[1], p)[idx]
            e1 = event_values(psi[0] + t * d0, psi[1] + t * d1, p)[idx]
            release = e1 < e0
    fill_springs(p, state, ws)
    return release


# --------------------------------------------------------------------------
# The sweep
# --------------------------------------------------------------------------
@njit(cache=True)
def _switch(state, target, psi, p, l_q, ws):
    """Springs of ``target`` into ``ws``; l_q frozen at psi when the second contact is made."""
    if target == BOTH_CONTACTS and state != BOTH_CONTACTS:
        l_q = frozen_l_q(psi[0], psi[1], p)
    fill_springs(p, target, ws)
    return l_q


@njit(cache=True)
def variant_sweep(rho0s, p, psi_start, state0, l_q0, event, heun, corrector, out):
    """QSM variant along ``rho0s`` [m] from the equilibrium ``psi_start`` at rho0s[0].

    ``out`` needs len(rho0s) + MAX_EVENTS rows (event rows only with ``event``).
    Returns (rows written, status, index of the failing grid point or -1).
    """
    return _variant_sweep(rho0s, p, psi_start, state0, l_q0, event, heun, corrector, out,
                          new_workspace(), np.empty((N_SCRATCH, 2)))



@njit(cache=True)
def _variant_sweep(rho0s, p, psi_start, state0, l_q0, event, heun, corrector, out, ws, vecs):
    """``variant_sweep`` on a workspace and scratch vectors owned by the caller.

    Everything the loop passes on is borrowed (``statics.borrowed``): numba
    would otherwise incref and decref each of the workspace's arrays at every
    call, which costs more than a step's arithmetic.
    """
    ws, p, vecs, out, rho0s = borrowed(ws), borrowed(p), borrowed(vecs), borrowed(out), borrowed(rho0s)
    S, T0, T1, Tn, psi, nxt, ev, trial = vecs[0], vecs[1], vecs[2], vecs[3], vecs[4], vecs[5], vecs[6], vecs[7]
    psi[0], psi[1] = psi_start[0], psi_start[1]
    state, l_q = state0, l_q0
    fill_springs(p, state, ws)
    _write_row(out, 0, rho0s[0], psi, state, l_q, 0.0, 0.0, 0.0)
    row, max_rows = 1, out.shape[0]
    have_T = False  # T0 already holds the tangent at (psi, rho_now)
    for k in range(1, rho0s.shape[0]):
        rho_now, rho_next = rho0s[k - 1], rho0s[k]
        iters = 0
        for n_events in range(MAX_EVENTS_PER_STEP + 1):
            if not have_T:
                status = transmission_at(psi, rho_now, p, l_q, ws, T0)
                if status != OK:
                    return row, status, k
            have_T = False
            ds = rho_next - rho_now
            if event or not corrector:
                status = step_path(psi, rho_now, ds, T0, p, l_q, ws, heun, corrector, S, T1, Tn, nxt)
            else:  # corrector with end-of-predictor switching: sense the contact, then correct
                status = predict(psi, rho_now, ds, T0, p, l_q, ws, heun, T1, nxt)
                if status == OK:
                    new_state = contact_rule(nxt[0], nxt[1], p)
                    if new_state != state and (new_state > state or contact_releases(
                            event_index(state, new_state), nxt, rho_next, p, state, l_q, ws, S)):
                        l_q = _switch(state, new_state, nxt, p, l_q, ws)
                        state = new_state
                    status = newton_once(nxt, rho_next, p, l_q, ws, S, Tn)
            if status != OK:
                return row, status, k
            if corrector:
                iters += 1
            # The step ends here unless a contact event lies inside it. With the
            # corrector, its K_M (at the prediction) gives the next step's tangent:
            # one K_M per step, as a controller re-initialised by sensors computes.
            done = corrector and not event  # the contact was sensed at the prediction
            if not done:
                new_state = contact_rule(nxt[0], nxt[1], p)
                idx = event_index(state, new_state)
                done = new_state == state or (
                    new_state < state and not contact_releases(idx, nxt, rho_next, p, state, l_q, ws, S))
            if done:
                if corrector:
                    T0[0], T0[1] = Tn[0], Tn[1]
                    have_T = True
                break
            if not event:  # the paper's end-of-step switching, for the next step
                l_q = _switch(state, new_state, nxt, p, l_q, ws)
                state = new_state
                break
            if n_events == MAX_EVENTS_PER_STEP:
                return row, STEP_FAILED, k
            target = state_after(idx, state)
            entering = target > state
            status, s, it = locate_event(idx, entering, psi, rho_now, ds, T0, nxt, p, l_q, ws,
                                         heun, corrector, S, T1, Tn, trial, ev)
            if status != OK:
                return row, status, k
            l_q = _switch(state, target, ev, p, l_q, ws)
            state = target
            rho_now = rho_now + s
            psi[0], psi[1] = ev[0], ev[1]
            if row < max_rows:
                _write_row(out, row, rho_now, psi, state, l_q, 1.0, iters + it, 0.0)
            row += 1
            iters = 0
            if (rho_next - rho_now) * ds <= 0.0:  # the event ends the step
                nxt[0], nxt[1] = psi[0], psi[1]
                break
        psi[0], psi[1] = nxt[0], nxt[1]
        if row < max_rows:
            _write_row(out, row, rho_next, psi, state, l_q, 0.0, iters, 0.0)
        row += 1
    return row, OK, -1


# One entry point per variant, each with qsm.sweep's signature, so that callers treat
# the paper's algorithm and the variants alike. They are called from Python, so the
# flags reach ``variant_sweep`` as plain booleans: one compiled signature serves every
# variant (constant flags from compiled code would compile one specialization each).
def sweep_event(rho0s, p, psi_start, state0, l_q0, out):
    """Euler predictor, contact events located inside the step."""
    return variant_sweep(rho0s, p, psi_start, state0, l_q0, True, False, False, out)


def sweep_corrector(rho0s, p, psi_start, state0, l_q0, out):
    """Euler predictor, one Newton iteration per step, end-of-predictor contact switching."""
    return variant_sweep(rho0s, p, psi_start, state0, l_q0, False, False, True, out)


def sweep_heun(rho0s, p, psi_start, state0, l_q0, out):
    """Heun predictor, the paper's end-of-step contact switching."""
    return variant_sweep(rho0s, p, psi_start, state0, l_q0, False, True, False, out)


def sweep_event_corrector(rho0s, p, psi_start, state0, l_q0, out):
    """Euler predictor, one Newton iteration per step, events located inside the step."""
    return variant_sweep(rho0s, p, psi_start, state0, l_q0, True, False, True, out)


def sweep_event_heun(rho0s, p, psi_start, state0, l_q0, out):
    """Heun predictor, events located inside the step."""
    return variant_sweep(rho0s, p, psi_start, state0, l_q0, True, True, False, out)


def sweep_heun_corrector(rho0s, p, psi_start, state0, l_q0, out):
    """Heun predictor, one Newton iteration per step, end-of-predictor contact switching."""
    return variant_sweep(rho0s, p, psi_start, state0, l_q0, False, True, True, out)


def sweep_event_heun_corrector(rho0s, p, psi_start, state0, l_q0, out):
    """Heun predictor, one Newton iteration per step, events located inside the step."""
    return variant_sweep(rho0s, p, psi_start, state0, l_q0, True, True, True, out)


# name -> kernel (rho0s, p, psi_start, state0, l_q0, out) -> (rows, status, index).
# "paper" is the paper's algorithm, ``qsm.sweep`` itself, and the default.
VARIANT_KERNELS = {
    "paper": qsm.sweep,
    "event": sweep_event,
    "corrector": sweep_corrector,
    "heun": sweep_heun,
    "event+corrector": sweep_event_corrector,
    "event+heun": sweep_event_heun,
    "heun+corrector": sweep_heun_corrector,
    "event+heun+corrector": sweep_event_heun_corrector,
}


@njit(cache=True)
def polished_rows(rows, p, iterations):
    """Copy of ``rows`` with ``iterations`` more Newton iterations at each row's rho0, state
    and l_q (no tolerance test): a reference against which the KSM's own convergence
    error (its residual tolerance) can be measured. A row that fails stays as it was."""
    out = rows.copy()
    _polish_in_place(out, p, iterations, new_workspace(), np.empty((3, 2)))
    return out


@njit(cache=True)
def _polish_in_place(rows, p, iterations, ws, vecs):
    ws, p, vecs = borrowed(ws), borrowed(p), borrowed(vecs)
    S, psi, T = vecs[0], vecs[1], vecs[2]
    for r in range(rows.shape[0]):
        fill_springs(p, int(rows[r, C_STATE]), ws)
        psi[0], psi[1] = rows[r, C_THP], rows[r, C_TH1]
        ok = True
        for _ in range(iterations):
            if newton_once(psi, rows[r, C_RHO0], p, rows[r, C_LQ], ws, S, T) != OK:
                ok = False
                break
        if ok and math.isfinite(psi[0]) and math.isfinite(psi[1]):
            rows[r, C_THP], rows[r, C_TH1] = psi[0], psi[1]


@njit(cache=True)
def distal_angles(rows, p):
    """th_q = th_2(th_1) + phi - pi [rad] of each row (Sect. 3.2; NaN outside the workspace)."""
    out = np.full(rows.shape[0], np.nan)
    lo, hi = four_bar_workspace(p)
    for r in range(rows.shape[0]):
        th_1 = rows[r, C_TH1]
        if lo < th_1 < hi:
            out[r] = distal_angle(four_bar(th_1, p)[0], p)
    return out
