"""QSM variants against the exact KSM and against hand-made steps.

The reference everywhere is the exact KSM with located contact events
(``ksm_sweep(p, grid, exact=True).grid_only()``); its own th_p error is below
1e-8 rad (measured in ``core.variant_study``), far below what is asserted here.
"""
import json

import numpy as np
import pytest

from core.model import api, ksm
from core.model.api_variants import VARIANTS, VariantSweep, canonical_variant, qsm_variant_rows, qsm_variant_sweep
from core.model.design import I_LP, I_THPC
from core.model.errors import WorkspaceExit
from core.model.mechanism import event_values
from core.model.qsm_variants import VARIANT_KERNELS, distal_angles, polished_rows
from core.model.statics import residual
from core.model.stiffness import generalized_stiffness, transmission
from core.variant_study import (
    ERROR_FLOOR_RAD, fit_order, fitted_orders, reference_rows, run_variant_error_study,
)

START, STOP = 15e-3, 35e-3  # [m] the paper's sweep (reading R11)


def errors(p, step, variant):
    """|th_p(variant) - th_p(exact KSM)| [rad] on the grid rows, with the grid and both sweeps."""
    grid = api.qsm_grid(START, STOP, step)
    ref = api.ksm_sweep(p, grid, exact=True).grid_only()
    run = qsm_variant_sweep(p, grid, variant)
    on_grid = run.grid_only()
    return np.abs(on_grid["theta_p"] - ref["theta_p"]), grid, run, ref


def test_required_target_event_corrector_mechanism_a(designs):
    """Issue 6: event + corrector at d(rho0) = 0.2 mm (100 steps) stays within 1e-6 rad of the
    exact KSM over the whole sweep of mechanism (a); the paper's QSM is 4e-3 rad off."""
    err, grid, run, _ = errors(designs["a"], 0.2e-3, "event+corrector")
    assert grid.size - 1 == 100
    assert err.size == grid.size
    assert err.max() < 1e-6
    paper, *_ = errors(designs["a"], 0.2e-3, "paper")
    assert 3e-3 < paper.max() < 5e-3  # the paper's Fig. 6 at 0.2 mm (4.1e-3 rad here)


def test_paper_variant_is_the_papers_qsm_row_for_row(designs):
    grid = api.qsm_grid(START, STOP, 0.2e-3)
    mine = qsm_variant_sweep(designs["c"], grid)  # the default
    theirs = api.qsm_sweep(designs["c"], grid)
    assert mine.variant == "paper"
    np.testing.assert_array_equal(mine.rows, theirs.rows)


@pytest.mark.parametrize("m", ["a", "b", "c", "d"])
def test_event_corrector_on_every_paper_mechanism(designs, m):
    """Within 1e-6 rad everywhere at 0.2 mm, with the two contact events where the KSM finds them."""
    err, grid, run, ref = errors(designs[m], 0.2e-3, "event+corrector")
    assert err.max() < 1e-6
    exact = api.ksm_sweep(designs[m], grid, exact=True).events
    np.testing.assert_allclose(run.events[:, ksm.C_RHO0], exact[:, ksm.C_RHO0], atol=1e-10)
    np.testing.assert_array_equal(run.events[:, ksm.C_STATE], [1, 2])


@pytest.mark.parametrize("variant", [v for v in VARIANTS if v.startswith("event")])
def test_event_variants_put_the_contact_on_the_object_surface(designs, variant):
    """At each located event the event function of the contact just made is zero (no
    penetration enters), and th_p right after the first contact is the KSM's to 1e-6 rad,
    where the paper's QSM has pushed the first phalanx l_p * d th_p ~ 0.1 mm into the object."""
    p = designs["a"]
    err, grid, run, ref = errors(p, 0.2e-3, variant)
    for row in run.events:
        idx = 0 if row[ksm.C_STATE] == 1 else 1
        value = event_values(row[ksm.C_THP], row[ksm.C_TH1], p)[idx]
        assert 0.0 <= value < 1e-9
    first = int(np.flatnonzero(run.grid_only()["contact_state"] >= 1)[0])
    assert err[first] < 1e-6
    paper, *_ = errors(p, 0.2e-3, "paper")
    paper_run = qsm_variant_sweep(p, grid, "paper")
    depth = p[I_LP] * (paper_run["theta_p"][first] - p[I_THPC])  # [m]
    assert paper[first] > 1e-3 and 0.05e-3 < depth < 0.2e-3


def test_corrector_is_one_newton_iteration_from_the_euler_prediction(designs):
    """Two steps by hand: pred_k = psi_(k-1) + h T_(k-1), psi_k = pred_k - K_M(pred_k)^-1 S(pred_k, rho0_k),
    where T_0 = T(psi_0) and then T_k = T(pred_k, rho0_k), from the corrector's own K_M."""
    p = designs["c"]
    h = 0.2e-3
    grid = np.array([START, START + h, START + 2 * h])
    start = api.ksm_sweep(p, grid[:1]).rows[-1]
    psi = start[[ksm.C_THP, ksm.C_TH1]].copy()
    T = np.array(transmission(psi[0], psi[1], grid[0], p, 0, 0.0))
    by_hand = []
    for rho0 in grid[1:]:
        pred = psi + h * T
        K = generalized_stiffness(pred[0], pred[1], rho0, p, 0, 0.0)
        S = np.array(residual(pred[0], pred[1], rho0, p, 0, 0.0))
        psi = pred - np.linalg.solve(K, S)
        T = np.array(transmission(pred[0], pred[1], rho0, p, 0, 0.0))
        by_hand.append(psi)
    rows = qsm_variant_rows(p, grid, "corrector", start=start)
    np.testing.assert_allclose(rows[1:, [ksm.C_THP, ksm.C_TH1]], by_hand, rtol=0, atol=1e-13)
    np.testing.assert_array_equal(rows[1:, ksm.C_ITER], [1, 1])


def test_heun_is_the_trapezoidal_predictor(designs):
    """One step by hand: psi + h/2 (T(psi, rho0) + T(psi + h T, rho0 + h))."""
    p = designs["d"]
    h = 0.5e-3
    grid = np.array([START, START + h])
    start = api.ksm_sweep(p, grid[:1]).rows[-1]
    psi = start[[ksm.C_THP, ksm.C_TH1]]
    T0 = np.array(transmission(psi[0], psi[1], grid[0], p, 0, 0.0))
    mid = psi + h * T0
    T1 = np.array(transmission(mid[0], mid[1], grid[1], p, 0, 0.0))
    rows = qsm_variant_rows(p, grid, "heun", start=start)
    np.testing.assert_allclose(rows[-1, [ksm.C_THP, ksm.C_TH1]], psi + 0.5 * h * (T0 + T1), rtol=0, atol=1e-14)


def test_orders_before_contact(designs):
    """Halving the step before the first contact (rho0 = 21 mm, mechanism a) divides the error
    by ~2 for the Euler predictor and ~4 for Heun's; the corrector makes it far smaller."""
    at = {}
    for variant in ("paper", "heun", "event+corrector"):
        for step in (0.2e-3, 0.1e-3):
            err, grid, *_ = errors(designs["a"], step, variant)
            k = int(np.argmin(np.abs(grid - 21e-3)))
            assert abs(grid[k] - 21e-3) < 1e-12
            at[variant, step] = err[k]
    order = {v: np.log2(at[v, 0.2e-3] / at[v, 0.1e-3]) for v in ("paper", "heun")}
    assert 0.9 < order["paper"] < 1.1
    assert 1.8 < order["heun"] < 2.2
    assert at["event+corrector", 0.2e-3] < 1e-3 * at["heun", 0.2e-3]


@pytest.mark.parametrize("variant", VARIANTS)
def test_every_variant_runs_the_paper_mechanisms(designs, variant):
    """Each variant closes (b) (compliant object) on both contacts; end-of-sweep th_p error below
    the paper QSM's, except for the variants that keep its end-of-step contact test."""
    err, grid, run, ref = errors(designs["b"], 0.2e-3, variant)
    assert isinstance(run, VariantSweep) and run.variant == variant
    assert run.grid_only()["contact_state"][-1] == 2
    paper, *_ = errors(designs["b"], 0.2e-3, "paper")
    if "event" in variant or "corrector" in variant:
        assert err[-1] < 0.1 * paper[-1]
    assert np.all(np.isfinite(run["theta_p"]))


@pytest.mark.parametrize("variant", ["event+corrector", "event"])
def test_opening_the_finger_releases_the_contacts_where_they_were_made(designs, variant):
    """From the grasp at 35 mm back to 15 mm: the second, then the first contact are released at
    the rho0 where the exact KSM makes them on the way in (the path is reversible)."""
    p = designs["a"]
    up = api.qsm_grid(START, STOP, 0.2e-3)
    closed = api.ksm_sweep(p, up)
    down = up[::-1].copy()
    run = qsm_variant_sweep(p, down, variant, start=closed)
    np.testing.assert_array_equal(run.events[:, ksm.C_STATE], [1, 0])
    np.testing.assert_allclose(run.events[::-1, ksm.C_RHO0], closed.events[:, ksm.C_RHO0],
                               atol=1e-10 if variant == "event+corrector" else 1e-4)
    both = api.ksm_sweep(p, np.concatenate([up, down[1:]])).grid_only()
    ref = both["theta_p"][up.size - 1:]
    err = np.abs(run.grid_only()["theta_p"] - ref)
    assert err.max() < (1e-6 if variant == "event+corrector" else 5e-3)  # the paper's QSM: 1.6e-2 rad


def test_variant_names_and_registry():
    assert canonical_variant("corrector+event") == "event+corrector"
    assert canonical_variant(" Heun + event ") == "event+heun"
    assert set(VARIANTS) == set(VARIANT_KERNELS) and VARIANTS[0] == "paper"
    for bad in ("rk4", "event+event", "paper+event", ""):
        with pytest.raises(ValueError, match="unknown QSM variant"):
            canonical_variant(bad)


def test_workspace_exit_is_an_error_naming_rho0(designs):
    """Object point q_c out of reach: th_1 runs out of the four-bar workspace near 27.7 mm."""
    from core.model.design import paper_design

    p = paper_design("a").replace(x_qc=25e-3, y_qc=45e-3).as_vector()
    grid = api.qsm_grid(START, STOP, 0.2e-3)
    with pytest.raises(WorkspaceExit) as info:
        qsm_variant_sweep(p, grid, "event+corrector")
    assert 27e-3 < info.value.rho0 < 28.5e-3
    assert "mm" in str(info.value)


def test_polished_rows_measure_the_ksm_convergence_error(designs):
    grid = api.qsm_grid(START, STOP, 0.2e-3)
    ref = api.ksm_sweep(designs["a"], grid).grid_only()
    once = polished_rows(ref.rows, designs["a"], 3)
    twice = polished_rows(once, designs["a"], 3)
    assert np.abs(once[:, ksm.C_THP] - ref.rows[:, ksm.C_THP]).max() < ERROR_FLOOR_RAD
    assert np.abs(twice - once).max() < 1e-13  # at round-off after three iterations
    np.testing.assert_allclose(distal_angles(ref.rows, designs["a"]), ref["theta_q"], rtol=0, atol=1e-14)


def test_error_study_records(designs):
    records = run_variant_error_study(designs["a"], START, STOP, [0.4e-3, 0.2e-3], ["paper", "event+corrector"])
    assert [(r["step_m"], r["variant"]) for r in records] == [
        (0.4e-3, "paper"), (0.4e-3, "event+corrector"), (0.2e-3, "paper"), (0.2e-3, "event+corrector")]
    json.dumps(records, allow_nan=False)
    by = {(r["step_m"], r["variant"]): r for r in records}
    err, *_ = errors(designs["a"], 0.2e-3, "paper")
    assert by[0.2e-3, "paper"]["max_error_theta_p_rad"] == pytest.approx(err.max(), rel=1e-12)
    assert by[0.2e-3, "paper"]["end_error_theta_p_rad"] == pytest.approx(err[-1], rel=1e-12)
    assert by[0.2e-3, "event+corrector"]["max_error_theta_p_rad"] < 1e-6
    assert by[0.2e-3, "event+corrector"]["events"] == 2 and by[0.2e-3, "paper"]["events"] == 0
    assert by[0.2e-3, "event+corrector"]["newton_iterations"] >= 100
    assert all(r["wall_time_s"] > 0 and r["steps"] == round(0.02 / r["step_m"]) for r in records)
    assert all(r["reference_error_theta_p_rad"] < ERROR_FLOOR_RAD for r in records)
    orders = fitted_orders(records)
    assert 0.5 < orders["paper"] < 1.5
    assert orders["event+corrector"] > 3.0


def test_error_study_records_from_given_references(designs):
    """References passed in (as the error study's own runs hold them) give the records
    computed from scratch, every number but the measured times to the bit; a step
    without one is computed."""
    steps, names = [0.4e-3, 0.2e-3], ["paper", "event"]
    own = run_variant_error_study(designs["a"], START, STOP, steps, names)
    refs = {0.4e-3: reference_rows(designs["a"], api.qsm_grid(START, STOP, 0.4e-3))}
    given = run_variant_error_study(designs["a"], START, STOP, steps, names, references=refs)
    assert refs[0.4e-3].shape[0] == 51 and not refs[0.4e-3][:, ksm.C_EVENT].any()  # 20 mm / 0.4 mm + 1
    timed = {"wall_time_s", "time_per_step_s"}
    assert [{k: v for k, v in r.items() if k not in timed} for r in given] == \
        [{k: v for k, v in r.items() if k not in timed} for r in own]


def test_fit_order_recovers_a_power_law_and_skips_the_floor():
    steps = np.array([1e-3, 1e-4, 1e-5, 1e-6])
    assert fit_order(steps, 3.0 * steps**2, floor=0.0) == pytest.approx(2.0)
    assert fit_order(steps, np.maximum(5.0 * steps**2, 1e-12), floor=1e-11) == pytest.approx(2.0)
    assert fit_order(steps[:1], steps[:1]) is None


@pytest.mark.image
def test_variant_figures(designs):
    from core.report.variant_figures import plot_error_vs_step, plot_error_vs_wall_time

    records = run_variant_error_study(designs["a"], START, STOP, [0.4e-3, 0.2e-3, 0.1e-3], ["paper", "event+heun"])
    fig = plot_error_vs_step(records)
    ax = fig.axes[0]
    assert ax.get_xscale() == "log" and ax.get_yscale() == "log"
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    order = fitted_orders(records)["event+heun"]
    assert f"event+heun (order {order:.2f})" in labels
    assert "mm" in ax.get_xlabel() and "rad" in ax.get_ylabel()
    fig2 = plot_error_vs_wall_time(records)
    assert "[s]" in fig2.axes[0].get_xlabel()
    line = [l for l in fig2.axes[0].get_lines() if l.get_label() == "paper"][0]
    np.testing.assert_allclose(line.get_xdata(), [r["wall_time_s"] for r in records if r["variant"] == "paper"])


def test_variant_timing_repeats_add_up_to_the_timed_steps():
    """The fewest timed runs whose steps add up to VARIANT_TIMED_STEPS, at least one."""
    from core.study_plan import VARIANT_TIMED_STEPS, variant_timing_repeats

    for steps in (1, 100, 999, 1_000, 10_000, 19_999, 20_000, 100_000, 10**6):
        n = variant_timing_repeats(steps)
        assert n >= 1 and n * steps >= VARIANT_TIMED_STEPS
        assert n == 1 or (n - 1) * steps < VARIANT_TIMED_STEPS
    assert variant_timing_repeats(100_000) == 1 and variant_timing_repeats(10_000) == 2
