"""The QSM variants (``core.model.qsm_variants``) for any linkage: event-located steps,
a Newton corrector and a Heun predictor, combined freely.

The paper's QSM (``qsm.sweep``, the variant "paper") takes explicit Euler steps
psi <- psi + T(psi) du and tests the contacts at the end of each step. The three
options remove its two error sources (Sect. 3.3.3, Fig. 6) as the closed-form
finger's variants do, for any number of coordinates and contacts:

* ``event``: when a contact's event function g_c (``ksm.event_value``: the
  depth of the object point behind the contact line before the contact, f_n / k_c
  once established, Eq. 22 generalized) crosses 0 over a step, the step fraction
  where it does *along the variant's own step path* is located by Illinois regula
  falsi, to a bracket of ``tol`` in the command. The step is split there: the
  contact switches at the event (a stick contact freezes its material point
  there), the event is written as a row of its own (is_event = 1, as in the exact
  KSM), and the rest of the step runs in the new state. Of several contacts
  crossing in one step the earliest is taken first.
* ``corrector``: after the predictor, one Newton iteration on S(psi, u) = 0
  (Eq. 21) at the new command with K_M at the prediction, which also gives the
  next step's tangent T: one K_M per step, as a controller re-initialised by
  sensors computes.
* ``heun``: the explicit trapezoidal predictor
  psi <- psi + du/2 (T(psi, u) + T(psi + du T, u + du)), second order.

Without ``event`` the contacts are tested at the end of the predictor (with
``corrector``: the Newton iteration then runs in the state found there). A
contact is established where g_c crossed 0 with the object point's foot on the
contact segment; an established contact whose g_c is >= 0 is released only if
the finger, freed of it, would move away from the object (``contact_releases``):
just after a contact is made its compression is far smaller than a step's error,
and the sign alone would make the state chatter.

Rows use ``ksm.R_*`` (|S| is not computed and left 0, as in ``qsm.py``; the
iteration column counts the corrector iterations spent reaching the row).
Units: u as the actuator's (rho0 [m], angle [rad], torque [N*m]), angles [rad],
T [rad per unit command], S [N*m].
"""
from __future__ import annotations

import math

import numpy as np

from core.model.jit import njit
from core.model.variant_names import DEFAULT_VARIANT, VARIANTS, canonical_variant  # noqa: F401
from .refs import as_ref, copy_into, flag, views
from .kinematics import configure
from .ksm import (NOT_CONVERGED, OK, OUT_OF_WORKSPACE, _foot_on_segment, _newton_step, _write_row,
                  event_value, event_values_into, switch_contact)
from .statics import line_depth, statics_into, transmission_into

MAX_EVENTS_PER_STEP = 8  # state changes allowed inside one step
MAX_EVENT_ITER = 100  # regula falsi iterations per event
PROBE_RAD = 1e-7  # [rad] length of the probe along the freed finger's Newton step (contact_releases)
# Scratch n-vectors of ``variant_sweep``: S-step, T0, T1, Tn, psi, next psi, event psi,
# trial, the earliest event's psi, the release probe.
(X_STEP, X_T0, X_T1, X_TN, X_PSI, X_NEXT, X_EVENT, X_TRIAL, X_FIRST, X_PROBE) = range(10)
N_SCRATCH = 10

#: variant name (``core.model.variant_names.VARIANTS``) -> (event, heun, corrector).
#: "paper" is ``qsm.sweep`` itself and has no flags.
VARIANT_FLAGS = {
    "event": (True, False, False),
    "corrector": (False, False, True),
    "heun": (False, True, False),
    "event+corrector": (True, False, True),
    "event+heun": (True, True, False),
    "heun+corrector": (False, True, True),
    "event+heun+corrector": (True, True, True),
}


# --------------------------------------------------------------------------
# The pieces of one step
# --------------------------------------------------------------------------
@njit(cache=True)
def transmission_at(lk, wk, psi, u, mode, posed, T):
    """T(psi, u) = K_M^-1 K*_0 (Eq. 11) into ``T``; ``posed``: ``wk`` already holds psi
    with its second derivatives. Returns a status code."""
    lr, wr = as_ref(lk), as_ref(wk)  # passed on to the kernels called below
    if not posed and not configure(lr, wr, psi, mode, flag(True)):
        return OUT_OF_WORKSPACE
    statics_into(lr, wr, u, flag(True))
    if not transmission_into(lr, wr, T):
        return NOT_CONVERGED
    for i in range(T.shape[0]):
        if not math.isfinite(T[i]):
            return NOT_CONVERGED
    return OK


@njit(cache=True)
def newton_once(lk, wk, psi, u, mode, posed, d, T):
    """One Newton iteration in place, psi <- psi - K_M(psi)^-1 S(psi, u) (Eq. 21), without
    line search; the same K_M gives ``T`` = K_M^-1 K*_0 at psi before the update (the
    next step's tangent). ``posed``: ``wk`` already holds psi with its second
    derivatives. ``d`` is scratch. Returns a status code."""
    lr, wr = as_ref(lk), as_ref(wk)  # passed on to the kernels called below
    status = transmission_at(lr, wr, psi, u, mode, posed, T)
    if status != OK:
        return status
    lk, wk = views(lr), views(wr)
    if not _newton_step(lk, wk, d):
        return NOT_CONVERGED
    for i in range(psi.shape[0]):
        psi[i] += d[i]
    return OK


@njit(cache=True)
def predict(lk, wk, psi0, u, du, T0, mode, heun, T1, out):
    """Predictor over du from (psi0, u), T0 = T(psi0, u) given: Euler, or (``heun``)
    out = psi0 + du/2 (T0 + T(psi0 + du T0, u + du)). Returns a status code."""
    lr, wr = as_ref(lk), as_ref(wk)  # passed on to the kernels called below
    n = psi0.shape[0]
    for i in range(n):
        out[i] = psi0[i] + du * T0[i]
    if not heun:
        return OK
    status = transmission_at(lr, wr, out, u + du, mode, flag(False), T1)
    if status != OK:
        return status
    for i in range(n):
        out[i] = psi0[i] + 0.5 * du * (T0[i] + T1[i])
    return OK


@njit(cache=True)
def step_path(lk, wk, psi0, u, du, T0, mode, heun, corrector, d, T1, Tn, out):
    """The variant's configuration ``out`` after a step du in the current contact state:
    the predictor, then (``corrector``) one Newton iteration at u + du, which leaves the
    next step's tangent in ``Tn``; ``wk`` is then posed at ``out`` (second derivatives
    unless ``corrector``), so that the event functions can be read. Returns a status code."""
    lr, wr = as_ref(lk), as_ref(wk)  # passed on to the kernels called below
    status = predict(lr, wr, psi0, u, du, T0, mode, heun, T1, out)
    if status == OK and corrector:
        status = newton_once(lr, wr, out, u + du, mode, flag(False), d, Tn)
    if status != OK:
        return status
    for i in range(out.shape[0]):
        if not math.isfinite(out[i]):
            return NOT_CONVERGED
    if not configure(lr, wr, out, mode, flag(not corrector)):
        return OUT_OF_WORKSPACE
    return OK


@njit(cache=True)
def locate_event(lk, wk, c, g_start, g_end, psi0, u, du, T0, mode, heun, corrector, tol,
                 d, T1, Tn, trial, out):
    """Step s between 0 and du (either sign) where g_c crosses 0 upwards on ``step_path``.

    ``g_start`` and ``g_end`` are g_c at the start and the end of the path. Illinois
    regula falsi on the fraction v of the step, bracket [lo, hi] with g_c < 0 at lo and
    >= 0 at hi, to |du| (hi - lo) <= ``tol``; ``out`` is the configuration at hi (the
    new state's side) and ``wk`` is left posed there. Returns (status, s, corrector
    iterations spent).
    """
    lr, wr = as_ref(lk), as_ref(wk)  # passed on to the kernels called below
    n = psi0.shape[0]
    if g_start >= 0.0:  # already on the new side at the start of the step
        for i in range(n):
            out[i] = psi0[i]
        status = OK if configure(lr, wr, out, mode, flag(not corrector)) else OUT_OF_WORKSPACE
        return status, 0.0, 0
    f_lo, f_hi = g_start, g_end
    lo, hi = 0.0, 1.0
    rel = tol / abs(du)
    side = 0  # which end moved last (+1 hi, -1 lo): the Illinois rule halves the other end's value
    iters = 0
    have_best = False
    for _ in range(MAX_EVENT_ITER):
        if hi - lo <= rel:
            break
        v = hi - f_hi * (hi - lo) / (f_hi - f_lo)
        if not (lo < v < hi) or not math.isfinite(v):
            v = 0.5 * (lo + hi)
        status = step_path(lr, wr, psi0, u, v * du, T0, mode, heun, corrector, d, T1, Tn, trial)
        if status != OK:
            return status, v * du, iters
        if corrector:
            iters += 1
        f_v = event_value(lr, wr, c)
        if f_v >= 0.0:
            hi, f_hi = v, f_v
            for i in range(n):
                out[i] = trial[i]
            have_best = True
            if side == 1:
                f_lo *= 0.5
            side = 1
        else:
            lo, f_lo = v, f_v
            if side == -1:
                f_hi *= 0.5
            side = -1
    if not have_best:  # hi is still the end of the step: its path again
        status = step_path(lr, wr, psi0, u, du, T0, mode, heun, corrector, d, T1, Tn, out)
        if status != OK:
            return status, du, iters
    elif not configure(lr, wr, out, mode, flag(not corrector)):
        return OUT_OF_WORKSPACE, hi * du, iters
    return OK, hi * du, iters


@njit(cache=True)
def contact_releases(lk, wk, c, psi, u, mode, d, probe):
    """Whether established contact c, whose g_c says it is lost, really lets go: the
    finger freed of it, moved along its Newton step d = -K_M^-1 S (springs without c)
    by a ``PROBE_RAD`` probe, must leave the object (the object point's depth behind
    the contact line decreases): the contact force pulls rather than pushes (the sign
    of Eq. 22). At an exact equilibrium this is the sign of f_n. ``wk`` is left posed
    at psi with its second derivatives, contact c still established."""
    lr, wr = as_ref(lk), as_ref(wk)  # passed on to the kernels called below
    lk, wk = views(lr), views(wr)
    n = psi.shape[0]
    release = True
    wk.state[c] = 0
    if configure(lr, wr, psi, mode, flag(True)):
        statics_into(lr, wr, u, flag(True))
        e0 = line_depth(lk, wk, c)[0]
        if _newton_step(lk, wk, d):
            size = 0.0
            for i in range(n):
                size = max(size, abs(d[i]))
            if size > 0.0 and math.isfinite(size):
                t = PROBE_RAD / size
                for i in range(n):
                    probe[i] = psi[i] + t * d[i]
                if configure(lr, wr, probe, mode, flag(False)):
                    release = line_depth(lk, wk, c)[0] < e0
    wk.state[c] = 1
    configure(lr, wr, psi, mode, flag(True))
    return release


@njit(cache=True)
def _changes(lk, wk, g_before, g_after, psi, u, mode, d, probe, wanted):
    """Mark in ``wanted`` the contacts that switch at the end of a step (module
    docstring); returns how many. ``wk`` is posed at psi on entry and on return."""
    lr, wr = as_ref(lk), as_ref(wk)  # passed on to the kernels called below
    lk, wk = views(lr), views(wr)
    count = 0
    for c in range(g_after.shape[0]):
        wanted[c] = False
        if wk.state[c] == 0:
            wanted[c] = g_before[c] < 0.0 and g_after[c] >= 0.0 and _foot_on_segment(lr, wr, c)
        elif g_after[c] >= 0.0:
            wanted[c] = contact_releases(lr, wr, c, psi, u, mode, d, probe)
        if wanted[c]:
            count += 1
    return count


# --------------------------------------------------------------------------
# The sweep
# --------------------------------------------------------------------------
@njit(cache=True)
def variant_sweep(lk, wk, us, psi_start, mode, event, heun, corrector, tol, out):
    """QSM variant along the command grid ``us`` from the equilibrium ``psi_start`` at us[0]
    (``wk`` holds its contact states, material points and closure).

    ``tol``: bracket width of a located event, in the command's unit. ``out`` needs
    len(us) rows plus one per located event. Returns (rows written, status, index of
    the failing grid point or -1).
    """
    lr, wr = as_ref(lk), as_ref(wk)  # passed on to the kernels called below
    lk, wk = views(lr), views(wr)
    n, C = psi_start.shape[0], wk.state.shape[0]
    x = np.empty((N_SCRATCH, n))
    d, T0, T1, Tn, psi, nxt, ev, trial, first_ev, probe = (
        x[X_STEP], x[X_T0], x[X_T1], x[X_TN], x[X_PSI], x[X_NEXT], x[X_EVENT], x[X_TRIAL],
        x[X_FIRST], x[X_PROBE])
    g_before, g_after = np.empty(C), np.empty(C)
    wanted = np.zeros(C, dtype=np.bool_)
    copy_into(psi, psi_start)
    if not configure(lr, wr, psi, mode, flag(True)):
        return 0, OUT_OF_WORKSPACE, 0
    _write_row(lr, wr, out, 0, us[0], 0.0, 0.0, 0.0)
    row = 1
    have_T = False  # T0 holds the tangent at (psi, u_now): the corrector's, from its K_M
    # At the start of every step ``wk`` is posed at psi (with second derivatives
    # unless the corrector left it, which then has the tangent already).
    for k in range(1, us.shape[0]):
        u_now, u_next = us[k - 1], us[k]
        iters = 0
        event_values_into(lr, wr, g_before)
        for n_events in range(MAX_EVENTS_PER_STEP + 1):
            if not have_T:
                status = transmission_at(lr, wr, psi, u_now, mode, flag(True), T0)
                if status != OK:
                    return row, status, k
            have_T = False
            du = u_next - u_now
            if event or not corrector:
                status = step_path(lr, wr, psi, u_now, du, T0, mode, heun, corrector, d, T1, Tn, nxt)
            else:  # corrector with end-of-predictor switching: sense the contacts, then correct
                status = predict(lr, wr, psi, u_now, du, T0, mode, heun, T1, nxt)
                if status == OK:
                    status = OK if configure(lr, wr, nxt, mode, flag(True)) else OUT_OF_WORKSPACE
                if status == OK:
                    event_values_into(lr, wr, g_after)
                    _changes(lr, wr, g_before, g_after, nxt, u_next, mode, d, probe, wanted)
                    for c in range(C):
                        if wanted[c]:
                            switch_contact(lr, wr, c)
                    status = newton_once(lr, wr, nxt, u_next, mode, flag(True), d, Tn)
                if status == OK:
                    status = OK if configure(lr, wr, nxt, mode, flag(False)) else OUT_OF_WORKSPACE
            if status != OK:
                return row, status, k
            if corrector:
                iters += 1
            # The step ends here unless a contact switches inside it. With the corrector,
            # its K_M (at the prediction) gives the next step's tangent.
            changes = 0
            if event or not corrector:  # else the contacts were sensed at the prediction
                event_values_into(lr, wr, g_after)
                changes = _changes(lr, wr, g_before, g_after, nxt, u_next, mode, d, probe, wanted)
            if changes == 0:
                if corrector:
                    copy_into(T0, Tn)
                    have_T = True
                break
            if not event:  # the paper's end-of-step switching, for the next step
                for c in range(C):
                    if wanted[c]:
                        switch_contact(lr, wr, c)
                break
            if n_events == MAX_EVENTS_PER_STEP:
                return row, NOT_CONVERGED, k
            first, first_s, first_it = -1, 0.0, 0
            for c in range(C):
                if not wanted[c]:
                    continue
                status, s, it = locate_event(lr, wr, c, g_before[c], g_after[c], psi, u_now, du, T0,
                                             mode, heun, corrector, tol, d, T1, Tn, trial, ev)
                if status != OK:
                    return row, status, k
                if first < 0 or abs(s) < abs(first_s):
                    first, first_s, first_it = c, s, it
                    copy_into(first_ev, ev)
            if not configure(lr, wr, first_ev, mode, flag(True)):
                return row, OUT_OF_WORKSPACE, k
            switch_contact(lr, wr, first)
            u_now = u_now + first_s
            copy_into(psi, first_ev)
            _write_row(lr, wr, out, row, u_now, 1.0, float(iters + first_it), 0.0)
            row += 1
            iters = 0
            event_values_into(lr, wr, g_before)
            if (u_next - u_now) * du <= 0.0:  # the event ends the step
                copy_into(nxt, psi)
                break
        copy_into(psi, nxt)
        if corrector and not have_T:
            # A switch after the corrector: the next tangent is the new state's, from
            # statics at nxt, which needs its second derivatives.
            if not configure(lr, wr, psi, mode, flag(True)):
                return row, OUT_OF_WORKSPACE, k
        _write_row(lr, wr, out, row, u_next, 0.0, float(iters), 0.0)
        row += 1
    return row, OK, -1
