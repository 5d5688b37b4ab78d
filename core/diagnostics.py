"""Design diagnostics from a KSM sweep: how a finger closes, holds and squeezes.

From one sweep of rho0 (``core.model.api.Sweep``; the exact KSM with located
contact events is the intended input) this module reports, in SI units:

* the closing sequence (Sect. 3.3.2, Fig. 5): ``sequential`` when th_q changes
  by less than ``SEQUENTIAL_TOL_RAD`` before the first contact, ``simultaneous``
  when it changes by at least ``SIMULTANEOUS_RATIO`` times the change of th_p
  over the same interval, ``coupled`` in between (the paper's mechanisms a/b,
  d and c);
* whether the second phalanx would reach the object before the first: the
  second contact's geometry th_q >= th_qc(th_p) is evaluated along the
  no-contact path, where the contact rule of Sect. 3.3.1 does not look at it,
  with the rho0 where it happens (located by root finding on the equilibrium
  path) and the smallest clearance th_qc - th_q;
* ejection (Eq. 22): the smallest normal-force margin -f_ni of each
  established contact and where a contact would be lost;
* the grasp at the end of the sweep: contact forces in the phalanx frames and
  the actuator force tau_rho = k_rho (rho - rho0);
* the four-bar workspace (Eq. 12, reading R7): the range of th_1 along the sweep
  against the workspace, and the rho0 where the sweep leaves it.

``diagnose_design`` runs the sweep itself and turns a failure into a
diagnostic, so a design map gets one row per design and never an exception.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields, replace

import numpy as np

from .model import ksm
from .model.api import COLUMN_UNITS, Sweep, design_vector, ksm_sweep, rest_configuration
from .model.errors import ModelError, WorkspaceExit
from .model.mechanism import NO_CONTACT, event_values, fill_springs, four_bar_workspace, new_workspace
from .model.mechanism import actuator_length

SEQUENTIAL_TOL_RAD = 1e-3  # [rad] th_q change before the first contact below which closing is sequential
SIMULTANEOUS_RATIO = 0.5  # |d th_q| / |d th_p| before the first contact from which closing is simultaneous
EJECTION_TOL_N = 1e-6  # [N] a margin below -EJECTION_TOL_N means the contact is lost; located
#                        events carry |margin| ~ 1e-11 N from the root-finding tolerance
LOCATE_RHO0_TOL = 1e-12  # [m] bracket width for the rho0 of a second-phalanx contact or a workspace exit
CLOSING_CLASSES = ("sequential", "coupled", "simultaneous")


@dataclass(frozen=True)
class Diagnostics:
    """What one sweep says about a design. Every quantity is SI, its unit in its name;
    None where it does not apply (e.g. no second contact within the sweep)."""

    rho0_start_m: float
    rho0_stop_m: float
    rho0_reached_m: float | None  # last rho0 solved (== stop unless the sweep failed)
    first_contact_rho0_m: float | None
    second_contact_rho0_m: float | None
    closing_class: str | None  # one of CLOSING_CLASSES; None if the sweep has no point
    theta_q_change_before_first_contact_rad: float | None
    theta_p_change_before_first_contact_rad: float | None
    closing_tolerance_rad: float
    simultaneous_ratio: float
    second_phalanx_first: bool
    second_phalanx_first_rho0_m: float | None
    second_contact_clearance_rad: float | None  # min of th_qc - th_q on the no-contact path
    min_margin_p_N: float | None
    min_margin_p_rho0_m: float | None
    min_margin_q_N: float | None
    min_margin_q_rho0_m: float | None
    min_margin_p_after_second_N: float | None  # first contact once the second is made
    min_margin_p_after_second_rho0_m: float | None
    ejected: bool
    ejection_contact: str | None  # "p" or "q"
    ejection_rho0_m: float | None
    grasp_rho0_m: float | None
    grasp_contact_state: int | None
    grasp_f_tp_N: float | None
    grasp_f_np_N: float | None
    grasp_f_tq_N: float | None
    grasp_f_nq_N: float | None
    grasp_actuator_force_N: float | None  # tau_rho = k_rho (rho - rho0)
    theta_1_min_rad: float | None
    theta_1_max_rad: float | None
    workspace_theta_1_min_rad: float
    workspace_theta_1_max_rad: float
    workspace_margin_rad: float | None  # closest approach of th_1 to a workspace bound
    workspace_exit: bool
    workspace_exit_rho0_m: float | None
    failure: str | None  # why the sweep stopped early (exception type and message)
    failure_rho0_m: float | None

    def as_dict(self) -> dict:
        """Plain JSON-able dict (floats, ints, bools, strings, None; NaN becomes None)."""
        return {k: _plain(v) for k, v in asdict(self).items()}

    def summary(self) -> list[str]:
        """Human-readable lines (mm, rad, N) for ``finger check`` and the report."""
        mm = _mm
        lines = [
            f"closing sequence: {self.closing_class} (th_q changes by "
            f"{_num(self.theta_q_change_before_first_contact_rad)} rad before the first contact, "
            f"th_p by {_num(self.theta_p_change_before_first_contact_rad)} rad; "
            f"sequential below {self.closing_tolerance_rad:g} rad, simultaneous from "
            f"|d th_q| >= {self.simultaneous_ratio:g} |d th_p|)",
            f"contacts: first at rho0 = {mm(self.first_contact_rho0_m)}, "
            f"second at rho0 = {mm(self.second_contact_rho0_m)}",
        ]
        if self.second_phalanx_first:
            lines.append(f"second phalanx reaches the object first, at rho0 = "
                         f"{mm(self.second_phalanx_first_rho0_m)}")
        else:
            lines.append(f"second phalanx does not reach the object first (clearance "
                         f"th_qc - th_q >= {_num(self.second_contact_clearance_rad)} rad)")
        lines.append(
            f"ejection (Eq. 22): min margin p {_num(self.min_margin_p_N)} N at rho0 = "
            f"{mm(self.min_margin_p_rho0_m)}, q {_num(self.min_margin_q_N)} N at rho0 = "
            f"{mm(self.min_margin_q_rho0_m)}, p after the second contact "
            f"{_num(self.min_margin_p_after_second_N)} N; "
            + (f"contact {self.ejection_contact} lost at rho0 = {mm(self.ejection_rho0_m)}"
               if self.ejected else "no contact lost"))
        lines.append(
            f"grasp at rho0 = {mm(self.grasp_rho0_m)}: f_p = ({_num(self.grasp_f_tp_N)}, "
            f"{_num(self.grasp_f_np_N)}) N, f_q = ({_num(self.grasp_f_tq_N)}, "
            f"{_num(self.grasp_f_nq_N)}) N (t, n), actuator k_rho (rho - rho0) = "
            f"{_num(self.grasp_actuator_force_N)} N")
        lines.append(
            f"four-bar workspace [{self.workspace_theta_1_min_rad:.4f}, "
            f"{self.workspace_theta_1_max_rad:.4f}] rad, th_1 in [{_num(self.theta_1_min_rad)}, "
            f"{_num(self.theta_1_max_rad)}] rad: "
            + (f"leaves it at rho0 = {mm(self.workspace_exit_rho0_m)}" if self.workspace_exit
               else f"inside (margin {_num(self.workspace_margin_rad)} rad)"))
        if self.failure:
            lines.append(f"sweep failed at rho0 = {mm(self.failure_rho0_m)}: {self.failure}")
        return lines


FIELDS = tuple(f.name for f in fields(Diagnostics))


# --------------------------------------------------------------------------
# Entry points
# --------------------------------------------------------------------------
def diagnose(sweep: Sweep, p, *, rho0_stop: float | None = None, failure: str | None = None,
             failure_rho0: float | None = None, exit_rho0: float | None = None) -> Diagnostics:
    """Diagnostics of a KSM ``sweep`` of design ``p`` (FingerDesign or vector).

    ``rho0_stop`` [m] is the end of the intended sweep when ``sweep`` stopped
    early; ``failure``, ``failure_rho0`` and ``exit_rho0`` describe why
    (``diagnose_design`` fills them).
    """
    p = design_vector(p)
    rho0 = sweep["rho0"]
    lo, hi = four_bar_workspace(p)
    empty = len(sweep) == 0
    first, second = _first_row(sweep, 1), _first_row(sweep, 2)
    parts = dict(
        rho0_start_m=None if empty else float(rho0[0]),
        rho0_stop_m=float(rho0_stop) if rho0_stop is not None else (None if empty else float(rho0[-1])),
        rho0_reached_m=None if empty else float(rho0[-1]),
        first_contact_rho0_m=None if first is None else float(rho0[first]),
        second_contact_rho0_m=None if second is None else float(rho0[second]),
        closing_tolerance_rad=SEQUENTIAL_TOL_RAD, simultaneous_ratio=SIMULTANEOUS_RATIO,
        workspace_theta_1_min_rad=float(lo), workspace_theta_1_max_rad=float(hi),
        workspace_exit=exit_rho0 is not None, workspace_exit_rho0_m=exit_rho0,
        failure=failure, failure_rho0_m=failure_rho0,
    )
    th_1 = sweep["theta_1"]
    for found in (_closing(sweep, first), _second_phalanx(sweep, p, first), _ejection(sweep), _grasp(sweep)):
        parts.update(found)
    parts.update(theta_1_min_rad=None if empty else float(th_1.min()),
                 theta_1_max_rad=None if empty else float(th_1.max()),
                 workspace_margin_rad=None if empty else float(min(th_1.min() - lo, hi - th_1.max())))
    return Diagnostics(**parts)


def diagnose_design(p, rho0s, *, exact: bool = True) -> Diagnostics:
    """Run the KSM sweep of design ``p`` along ``rho0s`` [m] and diagnose it.

    A failure of the model (``ModelError``, or an arithmetic error inside the
    kernels) becomes the ``failure`` field, with the diagnostics of the part
    of the sweep that was solved; a ``WorkspaceExit`` also gives the rho0
    where the equilibrium path leaves the four-bar workspace. Deterministic.
    """
    p = design_vector(p)
    rho0s = np.ascontiguousarray(rho0s, dtype=np.float64)
    try:
        return diagnose(ksm_sweep(p, rho0s, exact=exact), p)
    except ModelError as err:
        failed_at = float(err.rho0)
        reason = f"{type(err).__name__}: {err}"
        exit_rho0 = failed_at if isinstance(err, WorkspaceExit) else None
    except ArithmeticError as err:  # a kernel divided by zero: no rho0 is known
        failed_at, reason, exit_rho0 = None, f"{type(err).__name__}: {err}", None
    partial = _partial_sweep(p, rho0s, failed_at, exact)
    if exit_rho0 is not None:
        exit_rho0 = _last_solvable_rho0(p, _rest_row(p) if partial is None else partial.rows[-1], failed_at)
    if partial is None:
        partial = Sweep("ksm", p, np.zeros((0, ksm.N_ROW)), _empty_columns())
    found = diagnose(partial, p, rho0_stop=float(rho0s[-1]), failure=reason,
                     failure_rho0=failed_at, exit_rho0=exit_rho0)
    return replace(found, rho0_start_m=float(rho0s[0]))


# --------------------------------------------------------------------------
# The diagnostics, one function each
# --------------------------------------------------------------------------
def _first_row(sweep: Sweep, state: int) -> int | None:
    """Index of the first row whose contact state is at least ``state`` (the event row if located)."""
    hits = np.flatnonzero(sweep["contact_state"] >= state)
    return int(hits[0]) if hits.size else None


def _closing(sweep: Sweep, first: int | None) -> dict:
    """Closing class from the th_q and th_p changes between the first row and the first contact."""
    if len(sweep) == 0:
        return dict(closing_class=None, theta_q_change_before_first_contact_rad=None,
                    theta_p_change_before_first_contact_rad=None)
    end = len(sweep) - 1 if first is None else first
    d_q = float(sweep["theta_q"][end] - sweep["theta_q"][0])
    d_p = float(sweep["theta_p"][end] - sweep["theta_p"][0])
    if abs(d_q) < SEQUENTIAL_TOL_RAD:
        kind = "sequential"
    elif abs(d_q) >= SIMULTANEOUS_RATIO * abs(d_p):
        kind = "simultaneous"
    else:
        kind = "coupled"
    return dict(closing_class=kind, theta_q_change_before_first_contact_rad=d_q,
                theta_p_change_before_first_contact_rad=d_p)


def _second_phalanx(sweep: Sweep, p: np.ndarray, first: int | None) -> dict:
    """Would the second phalanx reach q_c (th_q >= th_qc) on the no-contact path?

    Rows up to the first contact (its event row included: it ends the
    no-contact path) are checked; a crossing between two rows is located on
    the no-contact equilibrium path.
    """
    out = dict(second_phalanx_first=False, second_phalanx_first_rho0_m=None,
               second_contact_clearance_rad=None)
    if len(sweep) == 0:
        return out
    end = len(sweep) if first is None else first + 1
    e_q = sweep["event_q"][:end]
    out["second_contact_clearance_rad"] = float(np.min(-e_q))
    # event_q is wrapped into (-pi, pi]: a jump across +-pi is not a crossing.
    crossed = (e_q[1:] >= 0.0) & (e_q[:-1] < 0.0) & (e_q[1:] - e_q[:-1] < math.pi)
    if e_q[0] >= 0.0:
        out.update(second_phalanx_first=True, second_phalanx_first_rho0_m=float(sweep["rho0"][0]))
    elif crossed.any():
        i = int(np.flatnonzero(crossed)[0]) + 1
        rho0 = _locate_on_path(p, sweep.rows[i - 1], sweep.rows[i], lambda psi: event_values(psi[0], psi[1], p)[1])
        out.update(second_phalanx_first=True, second_phalanx_first_rho0_m=rho0)
    return out


def _ejection(sweep: Sweep) -> dict:
    """Smallest margin -f_ni (Eq. 22) of each contact while established, and the first loss.

    Only rows on the rho0 grid count: at a located event row the margin of the
    contact just made is zero by construction. A contact is lost where its
    margin drops below -EJECTION_TOL_N (rho0 interpolated linearly between the
    bracketing rows) or where the contact state falls (rho0 of the row where it
    does: the located event in an exact sweep). ``min_margin_p_after_second_N``
    is the paper's concern: the first contact once the second is made.
    """
    out = dict(ejected=False, ejection_contact=None, ejection_rho0_m=None)
    rho0, state = sweep["rho0"], sweep["contact_state"]
    grid = sweep["is_event"] == 0.0
    losses = []
    for name, level in (("p", 1), ("q", 2)):
        margin = sweep[f"margin_{name}"]
        held = ~np.isnan(margin) & grid
        out[f"min_margin_{name}_N"], out[f"min_margin_{name}_rho0_m"] = _argmin(margin, rho0, held)
        lost = np.flatnonzero(held & (margin < -EJECTION_TOL_N))
        if lost.size:
            k = int(lost[0])
            before = np.flatnonzero(held[:k])
            r = float(rho0[k])
            if before.size and margin[before[-1]] >= 0.0:
                j = int(before[-1])
                r = float(rho0[j] + margin[j] / (margin[j] - margin[k]) * (rho0[k] - rho0[j]))
            losses.append((k, r, name))
        fall = np.flatnonzero((state[:-1] >= level) & (state[1:] < level))
        if fall.size:
            k = int(fall[0]) + 1
            losses.append((k, float(rho0[k]), name))
    both = grid & (state >= 2)
    out["min_margin_p_after_second_N"], out["min_margin_p_after_second_rho0_m"] = _argmin(
        sweep["margin_p"], rho0, both & ~np.isnan(sweep["margin_p"]))
    if losses:  # the first in sweep order (a sweep may also open the finger again)
        _, r, name = min(losses)
        out.update(ejected=True, ejection_contact=name, ejection_rho0_m=r)
    return out


def _argmin(values, rho0, mask):
    """(min of values[mask], its rho0) as floats, or (None, None) when mask is empty."""
    if not mask.any():
        return None, None
    k = int(np.flatnonzero(mask)[np.argmin(values[mask])])
    return float(values[k]), float(rho0[k])


def _grasp(sweep: Sweep) -> dict:
    """Contact forces (t, n in the phalanx frames, Eq. 19) and tau_rho at the last row."""
    keys = dict(grasp_f_tp_N="f_tp", grasp_f_np_N="f_np", grasp_f_tq_N="f_tq", grasp_f_nq_N="f_nq",
                grasp_actuator_force_N="tau_rho", grasp_rho0_m="rho0")
    if len(sweep) == 0:
        return {k: None for k in keys} | {"grasp_contact_state": None}
    out = {k: float(sweep[c][-1]) for k, c in keys.items()}
    out["grasp_contact_state"] = int(sweep["contact_state"][-1])
    return out


# --------------------------------------------------------------------------
# Helpers: a failed sweep, root finding on the equilibrium path
# --------------------------------------------------------------------------
def _partial_sweep(p: np.ndarray, rho0s: np.ndarray, failed_at: float | None, exact: bool) -> Sweep | None:
    """The sweep over the grid points before ``failed_at`` [m] (None if there are none).

    When the failing rho0 is unknown (arithmetic error), the longest solvable
    prefix of the grid is found by bisection on its length.
    """
    ascending = rho0s[-1] >= rho0s[0]
    if failed_at is not None:
        keep = rho0s < failed_at if ascending else rho0s > failed_at
        n = int(np.argmin(keep)) if not keep.all() else rho0s.size
        return _try_sweep(p, rho0s[:n], exact)
    good, bad = 0, rho0s.size  # prefix lengths: solvable / not solvable
    while bad - good > 1:
        mid = (good + bad) // 2
        if _try_sweep(p, rho0s[:mid], exact) is None:
            bad = mid
        else:
            good = mid
    return _try_sweep(p, rho0s[:good], exact)


def _try_sweep(p, rho0s, exact):
    if rho0s.size == 0:
        return None
    try:
        return ksm_sweep(p, rho0s, exact=exact)
    except (ModelError, ArithmeticError):
        return None


def _rest_row(p: np.ndarray) -> np.ndarray:
    """A row (``ksm.C_*``) at the rest configuration psi_0 and its unloaded actuator length
    rho0 = rho(psi_0): where every KSM sweep starts (``ksm.sweep``)."""
    row = np.zeros(ksm.N_ROW)
    psi0 = rest_configuration(p)
    row[ksm.C_RHO0] = actuator_length(psi0[0], psi0[1], p)
    row[ksm.C_THP], row[ksm.C_TH1], row[ksm.C_STATE] = psi0[0], psi0[1], NO_CONTACT
    return row


def _continue(p, row, psi, rho_from, rho_to):
    """Equilibrium at rho_to [m] continued from (psi, rho_from) in ``row``'s contact
    state and l_q (``ksm.solve_from``: tangent predictor, sub-stepping), or None."""
    state, l_q = int(row[ksm.C_STATE]), float(row[ksm.C_LQ])
    ws = new_workspace()
    fill_springs(p, state, ws)
    out = np.empty(2)
    try:
        status, _, _ = ksm.solve_from(np.array(psi, dtype=np.float64), float(rho_from), float(rho_to),
                                      p, l_q, ws, np.empty(2), out)
    except ArithmeticError:
        return None
    return out if status == ksm.OK else None


def _locate_on_path(p, row_a, row_b, fn) -> float:
    """rho0 [m] between two rows where fn(psi) crosses 0 on the equilibrium path of row_a's
    contact state (Illinois regula falsi to LOCATE_RHO0_TOL; each solve continues from
    the nearer bracket end)."""
    a, b = float(row_a[ksm.C_RHO0]), float(row_b[ksm.C_RHO0])
    pa = row_a[[ksm.C_THP, ksm.C_TH1]].copy()
    pb = row_b[[ksm.C_THP, ksm.C_TH1]].copy()
    fa, fb = fn(pa), fn(pb)
    for _ in range(100):
        if abs(b - a) <= LOCATE_RHO0_TOL or fb == 0.0 or fa == fb:
            break
        c = b - fb * (b - a) / (fb - fa)
        if not (min(a, b) < c < max(a, b)):
            c = 0.5 * (a + b)
        near_b = abs(c - b) < abs(c - a)
        pc = _continue(p, row_a, pb if near_b else pa, b if near_b else a, c)
        if pc is None:
            break
        fc = fn(pc)
        if fc * fb < 0.0:
            a, fa, pa = b, fb, pb
        else:
            fa *= 0.5
        b, fb, pb = c, fc, pc
    return b


def _last_solvable_rho0(p, row: np.ndarray, failed_at: float) -> float:
    """The rho0 [m] beyond which continuation from ``row`` (the last solved point) fails:
    where the sweep leaves the workspace (bisection to LOCATE_RHO0_TOL in row's contact state)."""
    good, bad = float(row[ksm.C_RHO0]), float(failed_at)
    psi = row[[ksm.C_THP, ksm.C_TH1]].copy()
    start = _continue(p, row, psi, good, good)  # the rest row is not yet an equilibrium
    if start is None:
        return good
    psi = start
    for _ in range(80):
        if abs(bad - good) <= LOCATE_RHO0_TOL:
            break
        mid = 0.5 * (good + bad)
        sol = _continue(p, row, psi, good, mid)
        if sol is None:
            bad = mid
        else:
            good, psi = mid, sol
    return good


def _empty_columns() -> dict:
    return {name: np.zeros(0) for name in COLUMN_UNITS}


def _plain(v):
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, (int, np.integer)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        return None if not math.isfinite(float(v)) else float(v)
    return v


def _num(x) -> str:
    return "n/a" if x is None else f"{x:.6g}"


def _mm(x) -> str:
    return "n/a" if x is None else f"{x * 1e3:.6g} mm"
