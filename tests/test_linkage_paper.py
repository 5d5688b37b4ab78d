"""The paper's finger as a linkage (configs/paper-linkage.yaml) against the closed forms.

Two independent implementations of the same finger: the generic model
(``core.model.linkage``: loop closure by Newton, derivatives by the implicit
function theorem, V assembled element by element) and the paper's closed
forms (``core.model.qg2011``, Eqs. 12-18). They must give the same
equilibria, contact events, K_M and T.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from core.linkage_config import load_linkage_config
from core.model import api
from core.model.design import paper_design
from core.model.linkage import api as lapi
from core.model.linkage import ksm as lksm
from core.model.qg2011 import four_bar
from core.model.stiffness import generalized_stiffness, transmission

CONFIG = Path(__file__).resolve().parents[1] / "configs" / "paper-linkage.yaml"
MECHANISMS = "abcd"


@pytest.fixture(scope="module")
def config():
    return load_linkage_config(CONFIG)


@pytest.fixture(scope="module")
def sweeps(config):
    """(generic rows, closed-form rows) of each mechanism on the config's grid."""
    out = {}
    for m in MECHANISMS:
        cl = config.mechanisms[m]
        grid = config.sweep.grid()
        out[m] = (lapi.ksm_rows(cl.linkage, cl.q_closed, cl.mode_sign, grid),
                  api.ksm_sweep(paper_design(m), grid).rows)
    return out


def test_same_rest_configuration(config):
    """Loop closure at th_1 = pi/2 lands on Eq. (12)'s th_2, th_3 (not the stated rest
    angles, which do not close: gap reported)."""
    cl = config.mechanisms["a"]
    th2, th3, th4 = four_bar(np.pi / 2, paper_design("a").as_vector())
    np.testing.assert_allclose(cl.q_closed, [np.pi / 4, np.pi / 2, th2, th3], atol=1e-13)
    assert cl.names.coordinates == ("th_p", "th_1")
    assert 1e-3 < cl.rest_gap < 1e-2  # [m]: th_20 = 1.437 rad does not close the four-bar


@pytest.mark.parametrize("m", MECHANISMS)
def test_sweep_equals_closed_form(sweeps, m):
    """Every row: the same rho0 (grid points exactly, events to 1e-12 m: both locate them
    to a 1e-13 m bracket), contact state and psi to 1e-10 rad (both are polished to
    round-off), and lambda equal to Eq. (12) at that th_1."""
    rows, ref = sweeps[m]
    assert rows.shape[0] == ref.shape[0]
    np.testing.assert_allclose(rows[:, lksm.R_U], ref[:, 0], rtol=0, atol=1e-12)
    grid = rows[:, lksm.R_EVENT] == 0.0
    np.testing.assert_array_equal(rows[grid, lksm.R_U], ref[grid, 0])
    mask = {0: 0, 1: 1, 2: 3}
    np.testing.assert_array_equal(rows[:, lksm.R_STATE], [mask[int(s)] for s in ref[:, 3]])
    psi = rows[:, lksm.R_Q:lksm.R_Q + 2]
    np.testing.assert_allclose(psi, ref[:, 1:3], rtol=0, atol=1e-10)
    p = paper_design(m).as_vector()
    lam = np.array([four_bar(th1, p)[:2] for th1 in ref[:, 2]])
    np.testing.assert_allclose(rows[:, lksm.R_Q + 2:lksm.R_Q + 4], lam, rtol=0, atol=1e-10)


@pytest.mark.parametrize("m", MECHANISMS)
def test_contact_events_agree(sweeps, m):
    """Both contact events at the same rho0 to 1e-9 mm."""
    rows, ref = sweeps[m]
    ev = rows[rows[:, lksm.R_EVENT] == 1.0, lksm.R_U]
    ev_ref = ref[ref[:, 5] == 1.0, 0]
    assert ev.size == ev_ref.size == 2
    np.testing.assert_allclose(ev, ev_ref, rtol=0, atol=1e-12)


@pytest.mark.parametrize("m", MECHANISMS)
def test_stiffness_and_transmission_agree(config, sweeps, m):
    """K_M and T of the generic model equal the closed forms' (Sect. 3.2.6) to 1e-8
    relative, in every contact state along the sweep."""
    cl = config.mechanisms[m]
    rows, ref = sweeps[m]
    p = paper_design(m).as_vector()
    m_q = rows.shape[1] - 2 * 2 - lksm.R_Q
    for i in range(0, rows.shape[0], 7):
        r = rows[i]
        state = int(ref[i, 3])
        q = r[lksm.R_Q:lksm.R_Q + m_q]
        states = [(int(r[lksm.R_STATE]) >> c) & 1 for c in range(2)]
        pts = r[lksm.R_Q + m_q:].reshape(2, 2)
        _, _, K, T = lapi.statics_at(cl.linkage, q, states, pts, r[lksm.R_U], cl.mode_sign)
        K_ref = generalized_stiffness(ref[i, 1], ref[i, 2], ref[i, 0], p, state, ref[i, 4])
        T_ref = transmission(ref[i, 1], ref[i, 2], ref[i, 0], p, state, ref[i, 4])
        np.testing.assert_allclose(K, K_ref, rtol=1e-8, atol=1e-8 * np.abs(K_ref).max())
        np.testing.assert_allclose(T, T_ref, rtol=1e-8, atol=1e-8 * np.abs(T_ref).max())


@pytest.mark.parametrize("m", MECHANISMS)
def test_ejection_margins_agree(config, m):
    """The linkage check's least compressive normal force per contact (grid rows only, Eq. 22)
    equals the closed-form diagnostics' min margin, at the same rho0: two independent
    force computations (Eq. 19 through the generic J, and the closed forms)."""
    from core import linkage_study
    from core.diagnostics import diagnose

    d = linkage_study.run_ksm(config, m).diagnostics
    ref = diagnose(api.ksm_sweep(paper_design(m), config.sweep.grid()), paper_design(m).as_vector())
    for c in "pq":
        assert d["min_compressive_force_N"][c] == pytest.approx(getattr(ref, f"min_margin_{c}_N"), abs=1e-9)
        assert d["min_compressive_force_rho0"][c] == pytest.approx(getattr(ref, f"min_margin_{c}_rho0_m"),
                                                                   abs=1e-15)
