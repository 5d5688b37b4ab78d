"""Design diagnostics on the paper's four mechanisms and on designs made to fail."""
import json
import math

import numpy as np
import pytest

from core.diagnostics import (
    CLOSING_CLASSES, EJECTION_TOL_N, SEQUENTIAL_TOL_RAD, Diagnostics, diagnose, diagnose_design,
)
from core.model import api, ksm
from core.model.design import I_KCP, I_KRHO, paper_design
from core.model.errors import WorkspaceExit
from core.model.mechanism import event_values, four_bar_workspace
from core.model.qg2011 import actuator_length, contact_points, distal_angle, four_bar

GRID = np.linspace(15e-3, 35e-3, 201)  # [m] the paper's sweep (reading R11)
#: Fig. 5 as the paper describes it: (a), (b) close one phalanx at a time, (c) nearly so
#: ("slight coupling"), (d) closes both phalanges together.
PAPER_CLASSES = {"a": "sequential", "b": "sequential", "c": "coupled", "d": "simultaneous"}


@pytest.fixture(scope="module")
def paper_diagnostics():
    return {m: diagnose_design(paper_design(m), GRID) for m in "abcd"}


@pytest.mark.parametrize("m", "abcd")
def test_paper_mechanisms(paper_diagnostics, m):
    d = paper_diagnostics[m]
    assert d.closing_class == PAPER_CLASSES[m]
    assert not d.ejected and d.ejection_rho0_m is None
    assert not d.second_phalanx_first and d.second_contact_clearance_rad > 0.3
    assert not d.workspace_exit and d.failure is None and d.workspace_margin_rad > 0.0
    assert d.rho0_reached_m == pytest.approx(35e-3) and d.grasp_contact_state == 2
    # both contacts hold, with compressive forces, after the second is made
    assert d.min_margin_p_N > 0 and d.min_margin_q_N > 0 and d.min_margin_p_after_second_N > 0
    events = api.ksm_sweep(paper_design(m), GRID).events[:, ksm.C_RHO0]
    assert (d.first_contact_rho0_m, d.second_contact_rho0_m) == tuple(events)


def test_th_q_change_before_first_contact(paper_diagnostics):
    """(a), (b): k_p = k_2..4 = 0, so before contact tau_rho = 0 and th_1 stays at th_10 exactly;
    (c): a small but measurable change (0.028 rad); (d): larger than the change of th_p."""
    for m in "ab":
        assert abs(paper_diagnostics[m].theta_q_change_before_first_contact_rad) < 1e-9
    c = paper_diagnostics["c"]
    assert 10 * SEQUENTIAL_TOL_RAD < c.theta_q_change_before_first_contact_rad < 0.1
    # independently: th_q from Eq. (12) at the sweep start and at the first contact event
    p = paper_design("c").as_vector()
    sweep = api.ksm_sweep(p, GRID)
    ev = sweep.events[0]
    th_q = [distal_angle(four_bar(th_1, p)[0], p) for th_1 in (sweep.rows[0, ksm.C_TH1], ev[ksm.C_TH1])]
    assert c.theta_q_change_before_first_contact_rad == pytest.approx(th_q[1] - th_q[0], abs=1e-12)
    d = paper_diagnostics["d"]
    assert d.theta_q_change_before_first_contact_rad > 1.0 > d.theta_p_change_before_first_contact_rad


@pytest.mark.parametrize("m", "abcd")
def test_grasp_force_at_the_end_of_the_sweep(paper_diagnostics, m):
    """tau_rho = k_rho (rho - rho0) from Eq. (14), and the normal force of the object's spring
    (Eq. 19) equal to the one equilibrium requires (Eq. 22) at the last point."""
    d = paper_diagnostics[m]
    p = paper_design(m).as_vector()
    last = api.ksm_sweep(p, GRID).rows[-1]
    th_p, th_1 = last[ksm.C_THP], last[ksm.C_TH1]
    rho = actuator_length(th_p, th_1, p)
    assert d.grasp_actuator_force_N == pytest.approx(p[I_KRHO] * (rho - 35e-3), rel=1e-12)
    x_p, y_p, _, _ = contact_points(th_p, distal_angle(four_bar(th_1, p)[0], p), p, last[ksm.C_LQ])
    spring = p[I_KCP] * math.hypot(x_p - paper_design(m).x_pc, y_p - paper_design(m).y_pc)
    assert math.hypot(d.grasp_f_tp_N, d.grasp_f_np_N) == pytest.approx(spring, rel=1e-9)
    sweep = api.ksm_sweep(p, GRID)
    assert -d.grasp_f_np_N == pytest.approx(sweep["margin_p"][-1], rel=1e-6)
    assert -d.grasp_f_nq_N == pytest.approx(sweep["margin_q"][-1], rel=1e-6)
    assert d.grasp_f_np_N < -0.5 and d.grasp_f_nq_N < -0.5  # [N] a firm grasp: ~1 N at 35 mm


def test_second_phalanx_first():
    """Mechanism (d) with q_c moved onto the path of its second phalanx: th_q reaches th_qc before
    th_p reaches th_pc; the located rho0 is a no-contact equilibrium on the contact geometry."""
    design = paper_design("d").replace(x_qc=28e-3, y_qc=66e-3)
    d = diagnose_design(design, GRID)
    assert d.second_phalanx_first and d.second_contact_clearance_rad < 0
    assert 15e-3 < d.second_phalanx_first_rho0_m < d.first_contact_rho0_m
    sweep = api.ksm_sweep(design, GRID)
    k = int(np.searchsorted(sweep["rho0"], d.second_phalanx_first_rho0_m)) - 1
    guess = sweep.rows[k, [ksm.C_THP, ksm.C_TH1]]
    psi, _, _ = api.solve_equilibrium(design, d.second_phalanx_first_rho0_m, guess, 0, 0.0)
    e_p, e_q = event_values(psi[0], psi[1], design.as_vector())
    assert abs(e_q) < 1e-8 and e_p < 0  # to the KSM's convergence (~1e-9 rad before contact)


def test_contact_loss_when_the_finger_opens_again():
    """Closing to 35 mm and opening back to 15 mm: the second contact is lost first, at the rho0
    where it was made (the quasi-static path is reversible)."""
    up = GRID
    grid = np.concatenate([up, up[::-1][1:]])
    d = diagnose_design(paper_design("a"), grid)
    assert d.ejected and d.ejection_contact == "q"
    assert d.ejection_rho0_m == pytest.approx(d.second_contact_rho0_m, abs=1e-9)
    closing = diagnose_design(paper_design("a"), up)
    assert d.second_contact_rho0_m == closing.second_contact_rho0_m
    assert d.min_margin_q_N == pytest.approx(closing.min_margin_q_N, rel=1e-9)


def test_margin_crossing_is_located_between_rows():
    """A margin that turns negative between two grid rows: the loss is where the linear
    interpolation of the margin crosses zero."""
    sweep = api.ksm_sweep(paper_design("a"), GRID)
    cols = {k: v.copy() for k, v in sweep.columns.items()}
    held = np.flatnonzero(~np.isnan(cols["margin_p"]) & (cols["is_event"] == 0))
    j, k = held[10], held[11]
    cols["margin_p"][k:] = -1e-3 * np.arange(1, cols["margin_p"].size - k + 1)
    cols["margin_p"][j] = 3e-3
    d = diagnose(api.Sweep("ksm", sweep.design, sweep.rows, cols), paper_design("a"))
    assert d.ejected and d.ejection_contact == "p"
    r0, r1 = cols["rho0"][j], cols["rho0"][k]
    assert d.ejection_rho0_m == pytest.approx(r0 + 0.75 * (r1 - r0), abs=1e-15)
    assert EJECTION_TOL_N < 1e-3


def test_workspace_exit_inside_the_sweep():
    """q_c where the second phalanx never points (th_qc beyond the range of th_q): th_1
    runs down to the four-bar's lower bound near 27.69 mm; the exit rho0 is where the
    equilibrium path ends, located between the last solved grid point and the next.
    (This q_c is chosen well clear of the path: q_c = (25, 45) mm would be reached at
    27.627 mm, just before the fold, and a 0.1 mm grid step can step over that contact.)"""
    design = paper_design("a").replace(x_qc=0.020, y_qc=0.036)
    d = diagnose_design(design, GRID)
    assert d.workspace_exit and d.failure.startswith("WorkspaceExit")
    assert d.rho0_reached_m < d.workspace_exit_rho0_m <= d.failure_rho0_m
    assert d.rho0_reached_m < d.failure_rho0_m < d.rho0_reached_m + 0.1e-3
    assert d.failure_rho0_m == pytest.approx(27.6905e-3, abs=1e-7)
    lo, hi = four_bar_workspace(design.as_vector())
    assert (d.workspace_theta_1_min_rad, d.workspace_theta_1_max_rad) == (lo, hi)
    assert 0 < d.theta_1_min_rad - lo < 0.02  # the last solved point is close to the bound
    with pytest.raises(WorkspaceExit):
        api.ksm_sweep(design, GRID)
    # the diagnostics of what was solved are still there
    assert d.closing_class == "sequential" and d.first_contact_rho0_m == pytest.approx(21.6374e-3, abs=1e-6)


def test_workspace_exit_before_the_first_point():
    """Mechanism (d) opened below 14.25 mm leaves the workspace (th_1 above its upper bound) on
    the way from the rest configuration (rho0 = 18.67 mm) to the first grid point."""
    design = paper_design("d")
    d = diagnose_design(design, np.linspace(14e-3, 35e-3, 211))
    assert d.workspace_exit and d.rho0_reached_m is None and d.closing_class is None
    assert 14e-3 < d.workspace_exit_rho0_m < 15e-3
    assert d.rho0_start_m == 14e-3 and d.rho0_stop_m == 35e-3
    # a sweep from just above the exit is solvable, one from just below is not
    api.ksm_sweep(design, [d.workspace_exit_rho0_m + 1e-6])
    with pytest.raises(WorkspaceExit):
        api.ksm_sweep(design, [d.workspace_exit_rho0_m - 1e-6])
    json.dumps(d.as_dict(), allow_nan=False)


def test_as_dict_is_json_with_units_in_names(paper_diagnostics):
    for d in paper_diagnostics.values():
        out = d.as_dict()
        assert json.loads(json.dumps(out, allow_nan=False)) == out
        assert list(out) == [f for f in Diagnostics.__dataclass_fields__]
        unitless = {"closing_class", "second_phalanx_first", "ejected", "ejection_contact",
                    "grasp_contact_state", "workspace_exit", "failure", "simultaneous_ratio"}
        for key, value in out.items():
            if isinstance(value, float) and key not in unitless:
                assert key.endswith(("_m", "_rad", "_N")), key
    assert paper_diagnostics["a"].closing_class in CLOSING_CLASSES
    assert any("sequential" in line for line in paper_diagnostics["a"].summary())


def test_diagnose_design_is_deterministic():
    design = paper_design("c")
    assert diagnose_design(design, GRID).as_dict() == diagnose_design(design, GRID).as_dict()


def test_diagnose_paper_mode_sweep():
    """The paper's end-of-step switching (no event rows) gives the same classes; its contacts
    are switched on at most two grid points (0.2 mm) past the exact events."""
    d = diagnose(api.ksm_sweep(paper_design("c"), GRID, exact=False), paper_design("c"))
    exact = diagnose_design(paper_design("c"), GRID)
    assert d.closing_class == "coupled" and not d.ejected
    for mine, ref in ((d.first_contact_rho0_m, exact.first_contact_rho0_m),
                      (d.second_contact_rho0_m, exact.second_contact_rho0_m)):
        assert 0 < mine - ref <= 0.2e-3 + 1e-12
