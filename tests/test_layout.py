"""core.model.layout: the drawn finger satisfies the paper's equations.

The construction follows reading R12 (docs/reading.md). These tests check it against
the closed forms it must agree with: constant link lengths, Eq. (14) for the
actuator, Eq. (12) for the four-bar angles, Eq. (16) for the contact points,
and an independent circle-intersection construction of the four-bar.
"""
import math

import numpy as np
import pytest

from core.model import api, layout, qg2011
from core.model.design import I_ALPHA, I_B, I_C, I_GAMMA, I_L, I_THPC, paper_design
from core.model.qg2011 import four_bar_workspace

TOL = 1e-12  # [m] and [rad]: every check is an identity, only rounding remains


def sweep_configurations(p, n=41):
    """(th_p, th_1) over the rectangle th_p in [0.5, 1.3] rad x the four-bar workspace."""
    lo, hi = four_bar_workspace(p)
    th_1 = np.linspace(lo + 1e-6, hi - 1e-6, n)
    th_p = np.linspace(0.5, 1.3, n)
    return list(zip(th_p, th_1)) + list(zip(th_p, th_1[::-1]))


@pytest.fixture(scope="module")
def p():
    return paper_design("a").as_vector()


def test_link_lengths_constant_along_a_sweep(p):
    want = layout.design_lengths(p)
    n = 0.03
    for th_p, th_1 in sweep_configurations(p):
        got = layout.link_lengths(layout.joint_positions(th_p, th_1, p, distal_length=n))
        for name, length in want.items():
            assert abs(got[name] - length) < TOL, (name, th_p, th_1)
        assert abs(got["n"] - n) < TOL
        # the ground point does not move and sits l from O (reading R12)
        assert abs(math.hypot(*layout.joint_positions(th_p, th_1, p)["ground"]) - p[I_L]) < TOL


def test_actuator_length_equals_eq14(p):
    for th_p, th_1 in sweep_configurations(p):
        rho = layout.link_lengths(layout.joint_positions(th_p, th_1, p))["rho"]
        assert abs(rho - qg2011.actuator_length(th_p, th_1, p)) < TOL, (th_p, th_1)


def test_actuator_ground_point_of_reading_12(p):
    x, y = layout.actuator_ground(p)
    assert math.atan2(y, x) == pytest.approx(2 * p[I_ALPHA] - p[I_GAMMA], abs=TOL)
    assert (x, y) == pytest.approx((5.88e-3, 31.47e-3), abs=0.01e-3)  # the note's numbers


def test_four_bar_angles_equal_eq12(p):
    for th_p, th_1 in sweep_configurations(p):
        joints = layout.joint_positions(th_p, th_1, p)
        got = layout.four_bar_angles(joints)
        want = (th_1, *qg2011.four_bar(th_1, p))
        np.testing.assert_allclose(got, want, rtol=0, atol=TOL)
        assert sum(got) == pytest.approx(2 * math.pi, abs=TOL)  # a convex quadrilateral


def circle_intersections(c0, r0, c1, r1):
    """The two points at r0 from c0 and r1 from c1 [m]."""
    dx = c1 - c0
    dist = math.hypot(*dx)
    along = (r0 * r0 - r1 * r1 + dist * dist) / (2 * dist)
    off = math.sqrt(r0 * r0 - along * along)
    base = c0 + along * dx / dist
    perp = np.array([-dx[1], dx[0]]) / dist
    return base + off * perp, base - off * perp


def test_four_bar_matches_independent_circle_construction(p):
    """Joint b-c from the two circles around joint th_q (radius b) and the far end of d
    (radius c): one of the two branches is the layout's point, the same branch all along."""
    branches = set()
    for th_p, th_1 in sweep_configurations(p):
        j = layout.joint_positions(th_p, th_1, p)
        candidates = circle_intersections(j["distal"], p[I_B], j["c_d"], p[I_C])
        dist = [float(np.hypot(*(c - j["b_c"]))) for c in candidates]
        assert min(dist) < 1e-11
        branches.add(int(np.argmin(dist)))
    assert len(branches) == 1


def test_contact_points_equal_eq16(p):
    l_q = 0.027
    for th_p, th_1 in sweep_configurations(p):
        j = layout.joint_positions(th_p, th_1, p, l_q=l_q)
        th_q = qg2011.distal_angle(qg2011.four_bar(th_1, p)[0], p)
        want = qg2011.contact_points(th_p, th_q, p, l_q)
        np.testing.assert_allclose([*j["x_p"], *j["x_q"]], want, rtol=0, atol=TOL)


def test_contacts_touch_the_object_at_the_contact_angles(p):
    """At th_p = th_pc the first phalanx passes through p_c; at th_q = th_qc(th_p), with
    l_q(th_p), the second phalanx passes through q_c (readings R4 and R5)."""
    th_pc = p[I_THPC]
    j = layout.joint_positions(th_pc, 1.5, p)
    np.testing.assert_allclose(j["x_p"], j["p_c"], rtol=0, atol=TOL)
    for th_p in (th_pc, th_pc + 0.05):
        th_qc = qg2011.second_contact_angle(th_p, p)
        # th_1 where th_q = th_qc: bisection on the monotone th_q(th_1)
        lo, hi = four_bar_workspace(p)
        lo, hi = lo + 1e-9, hi - 1e-9
        f = lambda t: qg2011.distal_angle(qg2011.four_bar(t, p)[0], p) - th_qc
        assert f(lo) * f(hi) < 0
        for _ in range(200):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if f(lo) * f(mid) > 0 else (lo, mid)
        l_q = qg2011.second_contact_distance(th_p, p)
        j = layout.joint_positions(th_p, 0.5 * (lo + hi), p, l_q=l_q)
        np.testing.assert_allclose(j["x_q"], j["q_c"], rtol=0, atol=1e-11)


def test_layout_rho_equals_ksm_rho_at_equilibria():
    """Along the paper's KSM sweep the drawn actuator has the dataset's length rho."""
    for name in "ad":
        s = api.ksm_sweep(paper_design(name), np.linspace(0.015, 0.035, 21))
        for th_p, th_1, rho in zip(s["theta_p"], s["theta_1"], s["rho"]):
            drawn = layout.link_lengths(layout.joint_positions(th_p, th_1, s.design))["rho"]
            assert abs(drawn - rho) < TOL


def test_outside_the_workspace_positions_are_nan(p):
    lo, _ = four_bar_workspace(p)
    j = layout.joint_positions(0.8, lo - 0.05, p)
    assert np.all(np.isnan(j["b_c"])) and np.all(np.isfinite(j["c_d"]))
