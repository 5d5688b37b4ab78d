"""The KSM and QSM reproduce the behaviour the paper describes (Sect. 3.3)."""
import numpy as np
import pytest

from core.model import api, ksm
from core.model.design import I_KRHO, I_L, I_THPC, paper_design
from core.model.errors import EquilibriumNotFound, WorkspaceExit
from core.model.qg2011 import event_values, four_bar_workspace

GRID = np.linspace(0.015, 0.035, 201)  # Sect. 3.3.2: rho0 from 15 to 35 mm


@pytest.fixture(scope="module")
def sweeps():
    return {m: api.ksm_sweep(paper_design(m), GRID) for m in "abcd"}


def stage(s, state):
    return s.columns["contact_state"] == state


def test_residual_below_tolerance_at_every_ksm_point(sweeps):
    for m, s in sweeps.items():
        S = np.hypot(s["S_p"], s["S_1"])
        scale = s.design[I_KRHO] * s["rho0"] * s.design[I_L]
        assert np.all(np.abs(np.column_stack([s["S_p"], s["S_1"]])).max(axis=1) <= 1e-10 * scale), m
        assert np.all(S < 1e-9), m
        assert np.all(s["K_M_pp"] > 0) and np.all(s["K_M_pp"] * s["K_M_11"] - s["K_M_p1"] ** 2 > 0), m


def test_mechanism_a_three_stages(sweeps):
    """Fig. 4: rho = rho0 and th_1 = th_10 before contact; th_p held at th_pc after the
    first contact while th_q closes; the configuration set after the second."""
    s = sweeps["a"]
    p = s.design
    free = stage(s, 0)
    assert free.sum() > 50
    np.testing.assert_allclose(s["rho"][free], s["rho0"][free], rtol=0, atol=1e-11)
    # Newton stops at |S| <= 1e-10 k_rho rho0 l: th_1 = th_10 to that tolerance / k_1.
    np.testing.assert_allclose(s["theta_1"][free], np.pi / 2, rtol=0, atol=1e-7)
    assert np.all(np.diff(s["theta_p"][free]) > 0)  # the first phalanx closes
    first = stage(s, 1)
    # k_c = 1e6 N/m: th_p stays within a micro-radian of th_pc while th_q closes.
    assert np.all(np.abs(s["theta_p"][first] - p[I_THPC]) < 1e-5)
    assert np.all(np.diff(s["theta_q"][first]) > 0)
    both = stage(s, 2)
    assert both.sum() > 50
    assert np.ptp(s["theta_p"][both]) < 1e-4 and np.ptp(s["theta_q"][both]) < 1e-4
    # rho departs from rho0; the actuator force k_rho (rho - rho0) grows linearly.
    gap = s["rho0"][both] - s["rho"][both]
    assert gap[-1] > 9e-3 and np.all(np.diff(gap) > 0)


def test_contact_events_are_located_on_the_contact_conditions(sweeps):
    for m, s in sweeps.items():
        ev = s.events
        assert ev.shape[0] == 2, m
        assert list(ev[:, ksm.C_STATE]) == [1, 2]
        e_p, _ = event_values(ev[0, ksm.C_THP], ev[0, ksm.C_TH1], s.design)
        _, e_q = event_values(ev[1, ksm.C_THP], ev[1, ksm.C_TH1], s.design)
        assert abs(e_p) < 1e-9 and abs(e_q) < 1e-9, m
        assert 0.015 < ev[0, ksm.C_RHO0] < ev[1, ksm.C_RHO0] < 0.035


def test_event_rho0_located_to_1e12_m():
    """Re-locating the first event from a finer bracket gives the same rho0 to 1e-12 m."""
    p = paper_design("a")
    coarse = api.ksm_sweep(p, GRID).events[0, ksm.C_RHO0]
    fine = api.ksm_sweep(p, np.linspace(0.0215, 0.0218, 7)).events[0, ksm.C_RHO0]
    assert abs(coarse - fine) < 1e-12


def test_event_values_reference(sweeps):
    """The events of mechanism (a) (recorded in the closing note, checked here)."""
    ev = sweeps["a"].events
    assert ev[0, ksm.C_RHO0] == pytest.approx(21.637e-3, abs=1e-6)
    assert ev[1, ksm.C_RHO0] == pytest.approx(25.663e-3, abs=1e-6)


def test_mechanism_b_keeps_closing_after_second_contact(sweeps):
    """Fig. 5 (b): with k_c = 500 N/m the finger squeezes the object after both contacts."""
    a, b = sweeps["a"], sweeps["b"]
    both = stage(b, 2)
    assert np.ptp(b["theta_p"][both]) > 0.05
    assert b["theta_p"][-1] > a["theta_p"][-1] + 0.05
    # ... but follows (a) before the second contact.
    free = stage(b, 0)
    np.testing.assert_allclose(b["theta_p"][free], a["theta_p"][stage(a, 0)][: free.sum()], atol=1e-12)


def test_mechanism_c_slight_coupling_before_contact(sweeps):
    c = sweeps["c"]
    free = stage(c, 0)
    dq = np.ptp(c["theta_q"][free])
    assert 1e-3 < dq < 0.1  # small but not zero (the "not exactly horizontal" first section)
    assert np.ptp(sweeps["a"]["theta_q"][stage(sweeps["a"], 0)]) < 1e-6


def test_mechanism_d_both_phalanges_move_before_contact(sweeps):
    d = sweeps["d"]
    free = stage(d, 0)
    assert np.ptp(d["theta_p"][free]) > 0.1 and np.ptp(d["theta_q"][free]) > 0.2


def test_paper_switching_mode_lags_the_exact_events(sweeps):
    s = api.ksm_sweep(paper_design("a"), GRID, exact=False)
    assert s.events.shape[0] == 0
    states = s["contact_state"]
    first_on = s["rho0"][np.argmax(states >= 1)]
    assert first_on > sweeps["a"].events[0, ksm.C_RHO0]
    np.testing.assert_allclose(s["theta_p"][-1], sweeps["a"]["theta_p"][-1], atol=1e-4)


def test_qsm_error_shrinks_with_step():
    """Fig. 6: the end-of-sweep th_p error of the paper QSM shrinks roughly in
    proportion to the step across 0.2 mm, 20 um, 2 um, 0.2 um."""
    p = paper_design("a").as_vector()
    errors = []
    for step in (2e-4, 2e-5, 2e-6, 2e-7):
        g = api.qsm_grid(0.015, 0.035, step)
        q = api.qsm_sweep(p, g)
        ref = api.ksm_sweep(p, g).grid_only()
        assert len(q) == len(ref) == round(0.02 / step) + 1
        errors.append(abs(q["theta_p"][-1] - ref["theta_p"][-1]))
    ratios = np.array(errors[:-1]) / np.array(errors[1:])
    assert np.all(errors[-1] < 1e-5) and np.all(ratios > 4) and np.all(ratios < 25), (errors, ratios)


def test_qsm_starts_from_ksm_and_switches_contacts_at_end_of_step():
    p = paper_design("a").as_vector()
    g = api.qsm_grid(0.015, 0.035, 2e-4)
    q = api.qsm_sweep(p, g)
    k = api.ksm_sweep(p, g[:1])
    assert q["theta_p"][0] == k["theta_p"][0]
    first = np.argmax(q["contact_state"] >= 1)
    # The step that establishes the contact overshoots th_pc (penetration ~ l_p d th_p).
    assert q["theta_p"][first] > p[I_THPC] and q["theta_p"][first - 1] < p[I_THPC]


def test_workspace_exit_is_an_exception_naming_rho0():
    p = paper_design("a")
    with pytest.raises((WorkspaceExit, EquilibriumNotFound)) as err:
        # q_c where the second phalanx never points (th_qc beyond the th_q range):
        # after the first contact th_1 closes until the four-bar folds.
        api.ksm_sweep(p.replace(x_qc=0.020, y_qc=0.036), np.linspace(0.015, 0.05, 141))
    assert isinstance(err.value, WorkspaceExit)
    # Reported where the path really ends, located between grid points.
    assert "rho0 = 27.690" in str(err.value)
    lo, hi = four_bar_workspace(p.as_vector())
    assert lo == pytest.approx(0.92197, abs=1e-5) and hi == pytest.approx(1.79649, abs=1e-5)


@pytest.mark.parametrize("mechanism", ["a", "b", "c", "d"])
@pytest.mark.parametrize("points", [3, 5])
def test_coarse_grid_finds_the_same_events_and_end_state(sweeps, mechanism, points):
    """A grid of a few points crosses both contacts between two points; the state-1
    path alone would fold the four-bar before the end, so the events must be
    found on the way (regression: a spurious WorkspaceExit on coarse grids)."""
    fine = sweeps[mechanism]
    coarse = api.ksm_sweep(paper_design(mechanism), np.linspace(0.015, 0.035, points))
    np.testing.assert_allclose(coarse.events[:, ksm.C_RHO0], fine.events[:, ksm.C_RHO0], rtol=0, atol=1e-12)
    for name in ("theta_p", "theta_1", "rho"):
        assert coarse[name][-1] == pytest.approx(fine[name][-1], abs=1e-10)
