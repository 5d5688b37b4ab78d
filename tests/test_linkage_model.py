"""Independent checks of the generic linkage model (core.model.linkage).

1. Finite differences: S = dV/dpsi, K_M = dS/dpsi = d2V/dpsi2 (symmetric),
   G = d lambda/d psi and Q2 = dE/dpsi, with the loops re-closed at every
   perturbed psi, on configs/paper-linkage.yaml (a-d) and
   configs/three-phalanx.yaml (stick, frictionless), at configurations of their
   KSM sweeps in every contact state that occurs, and at random psi near them.
2. A SymPy derivation of the three-phalanx finger (``tests/sympy_linkage.py``:
   absolute body angles, vector loops, nsolve at 30 digits): every joint angle
   and V against the tool.
3. Birglen & Gosselin's force model f = J^-T T^-T t (``tests/birglen.py``):
   the KSM's normal forces with frictionless contacts tend to it like 1/k_c.

``pytest -s`` prints the measured discrepancies and the Birglen table.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from core.linkage_config import load_linkage_config
from core.model.linkage import api as lapi
from core.model.linkage import ksm as lksm
from core.model.linkage.statics import joint_angle
from tests import birglen as BG
from tests import sympy_linkage as SL
from tests.fd_probe import Probe, gradient, hessian

CONFIGS = Path(__file__).resolve().parents[1] / "configs"
CASES = [("paper-linkage.yaml", m) for m in "abcd"] + [("three-phalanx.yaml", m)
                                                       for m in ("stick", "frictionless")]
IDS = [f"{f.split('.')[0]}-{m}" for f, m in CASES]

# Step sizes [rad]. Fourth-order central differences: error ~ h^4 f^(5) / 30 plus
# round-off ~ eps |f| / h (first derivatives) or eps |f| / h^2 (the Hessian of V), and
# the loop closure's own accuracy (|Phi| <= 1e-13 of the length scale: lambda to about
# 1e-12 rad) divided by h. The three-phalanx finger closes near the second four-bar's
# fold (|Q2| up to ~250), where the higher derivatives are large: there the K_M error
# falls like h^4 (measured 2e-6, 2e-8, 2.5e-10 relative at h = 1e-3, 3e-4, 1e-4; the
# Hessian of V 4e-4, 5e-6, 4e-8 at 3e-3, 1e-3, 3e-4): truncation, not a wrong K_M.
H_FIRST = 1e-4     # S from V, K_M from S, G from lambda, Q2 from E
H_HESSIAN = 3e-4   # K_M from V twice: its round-off ~ eps |V| / h^2 wants a larger step
PERTURB = 3e-3     # [rad] random offsets of psi around the sweep's equilibria (kept
                   # small: a few degrees further the three-phalanx loops stop closing)
# Tolerances, each relative to the quantity's own scale (max |K_M| [N*m/rad] times
# 1 rad for S, max |K_M| for K_M, max(1, max |G|), max(1, max |Q2|)), 10 to 100 times
# the largest discrepancy measured over every configuration below (S 4e-12, K_M 7e-10
# from S and 1.1e-7 from V, G 2.4e-9 and Q2 2.8e-9, bounded by the closure's 1e-12 rad
# over h). K_M is assembled symmetric: sym is exact.
TOL = dict(S=1e-10, K_from_S=1e-8, K_from_V=2e-6, G=1e-7, Q2=1e-7, sym=1e-14)
MEASURED: dict = {}   # largest discrepancies seen, printed at the end with -s


def _note(key, value):
    MEASURED[key] = max(MEASURED.get(key, 0.0), float(value))


@pytest.fixture(scope="module")
def configs():
    return {f: load_linkage_config(CONFIGS / f) for f in {f for f, _ in CASES}}


@pytest.fixture(scope="module")
def sweeps(configs):
    """KSM rows of every mechanism on its config's grid."""
    out = {}
    for f, m in CASES:
        cl = configs[f].mechanisms[m]
        out[f, m] = lapi.ksm_rows(cl.linkage, cl.q_closed, cl.mode_sign, configs[f].sweep.grid())
    return out


@pytest.fixture(scope="module", autouse=True)
def report():
    yield
    if MEASURED:
        print("\nlargest discrepancies (relative to each quantity's scale):")
        for k, v in sorted(MEASURED.items()):
            print(f"  {k:28s} {v:.2e}")


def sample_rows(rows):
    """Indices of the first, middle and last row of every contact state, every event, and
    nine rows evenly spread along the sweep."""
    idx = set(np.flatnonzero(rows[:, lksm.R_EVENT] == 1.0))
    idx |= set(np.linspace(0, len(rows) - 1, 9).round().astype(int))
    for s in np.unique(rows[:, lksm.R_STATE]):
        where = np.flatnonzero(rows[:, lksm.R_STATE] == s)
        idx |= {where[0], where[len(where) // 2], where[-1]}
    return sorted(int(i) for i in idx)


def check_derivatives(p: Probe, psi, label: str):
    """S, K_M, G, Q2 of the tool at psi against finite differences; K_M symmetric."""
    lk = p.lk
    lam = lk.lam_idx
    c = p.at(psi)
    K_scale = np.abs(c["K"]).max()
    assert K_scale > 0
    S_fd = gradient(lambda x: p.at(x)["V"], psi, H_FIRST)
    K_fd = gradient(lambda x: p.at(x)["S"], psi, H_FIRST)
    K_hess = hessian(lambda x: p.at(x)["V"], psi, H_HESSIAN)
    G_fd = gradient(lambda x: p.at(x)["q"][lam], psi, H_FIRST)
    Q2_fd = gradient(lambda x: p.at(x)["E"], psi, H_FIRST)
    errs = dict(
        S=np.abs(S_fd - c["S"]).max() / K_scale,
        K_from_S=np.abs(K_fd - c["K"]).max() / K_scale,
        K_from_V=np.abs(K_hess - c["K"]).max() / K_scale,
        G=np.abs(G_fd - c["E"][lam]).max() / max(1.0, np.abs(c["E"]).max()),
        Q2=np.abs(Q2_fd - c["Q2"]).max() / max(1.0, np.abs(c["Q2"]).max()),
        sym=np.abs(c["K"] - c["K"].T).max() / K_scale,
    )
    # E's psi rows are the identity, Q2's vanish: the tree joints that are psi.
    np.testing.assert_array_equal(c["E"][lk.psi_idx], np.eye(len(lk.psi_idx)))
    assert not c["Q2"][lk.psi_idx].any()
    for k, e in errs.items():
        _note(f"{k} ({label})", e)
        assert e <= TOL[k], f"{label}: {k} off by {e:.3g} (> {TOL[k]:g}) at psi = {psi}, state {p.mask}"


@pytest.mark.parametrize("case", CASES, ids=IDS)
def test_finite_differences_along_the_sweep(configs, sweeps, case):
    """At the sweep's equilibria in every contact state (``sample_rows``; an event row in
    the state after the event), and at a random psi within PERTURB of each: S, K_M, G and
    Q2 equal their finite differences."""
    f, m = case
    cl = configs[f].mechanisms[m]
    rows = sweeps[case]
    rng = np.random.default_rng(20110301)
    states = set()
    for i in sample_rows(rows):
        p = Probe(cl, rows[i])
        states.add(p.mask)
        check_derivatives(p, p.psi, f.split(".")[0])
        check_derivatives(p, p.psi + PERTURB * rng.uniform(-1, 1, p.psi.size), f.split(".")[0])
    # The frictionless three-phalanx finger ejects its middle phalanx (state 7 -> 5).
    expected = {("paper-linkage.yaml", m): {0, 1, 3}, ("three-phalanx.yaml", "stick"): {0, 1, 3, 7},
                ("three-phalanx.yaml", "frictionless"): {0, 1, 3, 5, 7}}[f, m]
    assert states == expected


@pytest.mark.parametrize("m", ["stick", "frictionless"])
def test_finite_differences_in_every_contact_state(configs, sweeps, m):
    """At the three-phalanx sweep's last row (every stick contact's material point frozen
    by then), all 2^3 contact states, established or not, at a psi off equilibrium."""
    cl = configs["three-phalanx.yaml"].mechanisms[m]
    row = sweeps["three-phalanx.yaml", m][-1]
    C = cl.linkage.ct_body.shape[0]
    if m == "stick":
        assert np.all(np.hypot(*row[lksm.R_Q + cl.linkage.tj_parent.shape[0]:].reshape(C, 2).T) > 0)
    rng = np.random.default_rng(7)
    for mask in range(2 ** C):
        p = Probe(cl, row, state_mask=mask)
        check_derivatives(p, p.psi + PERTURB * rng.uniform(-1, 1, p.psi.size), "three-phalanx")


EXACT = 1e-12  # [rad] every KSM row's distance to its equilibrium, in every coordinate


@pytest.mark.parametrize("case", CASES, ids=IDS)
def test_every_sweep_row_is_an_exact_equilibrium(configs, sweeps, case):
    """Every row of the KSM sweep is its equilibrium to EXACT: the Newton step left there,
    K_M^-1 S with K_M and S evaluated at the row, is below 1e-12 rad in every psi. An
    event row is checked in the state before its switch: the event is located on that
    state's path (after it, a stick contact released with a tangential force left is no
    equilibrium; an established one starts from delta at the event's bracket, ~0)."""
    f, m = case
    cl = configs[f].mechanisms[m]
    rows = sweeps[case]
    worst = 0.0
    for i, row in enumerate(rows):
        mask = int(rows[i - 1, lksm.R_STATE]) if row[lksm.R_EVENT] == 1.0 else None
        c = Probe(cl, row, state_mask=mask).at(Probe(cl, row).psi)
        worst = max(worst, np.abs(np.linalg.solve(c["K"], c["S"])).max())
    _note(f"Newton step at the rows [rad] ({f.split('.')[0]})", worst)
    assert worst <= EXACT, f"{f} {m}: a row is {worst:.3g} rad from its equilibrium"


# --- 2. SymPy ---------------------------------------------------------------------------------
THREE = CONFIGS / "three-phalanx.yaml"
SYMPY_ROWS = 7        # sweep rows per mechanism (evenly spread, events included)
LAMBDA_TOL = 1e-10    # [rad]
V_RTOL = 1e-12        # V at the same (SymPy) configuration
V_RTOL_OWN = 2e-11    # V at the tool's own closure (see the test)


@pytest.fixture(scope="module")
def sympy_models():
    """The SymPy model of each three-phalanx mechanism (built once: ~1 s)."""
    return {m: SL.Model(f) for m, f in SL.read(THREE).items()}


def sympy_points(rows):
    """(row index, perturbed?) pairs: SYMPY_ROWS rows spread along the sweep plus the events."""
    idx = set(np.linspace(0, len(rows) - 1, SYMPY_ROWS).round().astype(int))
    idx |= set(np.flatnonzero(rows[:, lksm.R_EVENT] == 1.0))
    return sorted(int(i) for i in idx)


def _v_error(got, ref):
    """Relative error of V; at the open, unloaded start V is 0 up to round-off (< 1e-20 J)."""
    if abs(ref) <= 1e-20:
        assert abs(got - ref) <= 1e-20
        return 0.0
    return abs(got - ref) / abs(ref)


@pytest.mark.parametrize("m", ["stick", "frictionless"])
def test_sympy_loop_closure_and_energy(configs, sweeps, sympy_models, m):
    """At sweep rows and at psi 0.02 rad off them, in the row's contact state with its
    frozen material points: every joint angle (tree and cut) of the tool's closure within
    LAMBDA_TOL of the SymPy closure; V of the tool posed at the SymPy closure within
    V_RTOL of the SymPy V; and V of the tool's own closure within V_RTOL_OWN (the closure
    stops at |Phi| <= 1e-13 of the length scale, so lambda is ~1e-12 rad off, which moves
    V by dV/dlambda * 1e-12: measured up to 4e-12 relative where stretched stick contacts
    hold ~1 J, 6e-13 at an event row)."""
    cl = configs["three-phalanx.yaml"].mechanisms[m]
    lk, names = cl.linkage, cl.names
    model = sympy_models[m]
    rows = sweeps["three-phalanx.yaml", m]
    rng = np.random.default_rng(3)
    assert tuple(names.coordinates) == SL.PSI
    worst = dict(angle=0.0, V=0.0, V_own=0.0)
    for i in sympy_points(rows):
        p = Probe(cl, rows[i])
        for psi in (p.psi, p.psi + 0.02 * rng.uniform(-1, 1, 3)):
            own = p.at(psi)
            wk = lapi.start_work(lk, own["q"])
            ref = model.joint_angles(tuple(psi))
            for J, name in enumerate(names.joints):
                got = own["q"][J] if J < len(names.tree_joints) else joint_angle(lk, wk, J)
                err = abs(got - float(ref[name]))
                worst["angle"] = max(worst["angle"], err)
                assert err <= LAMBDA_TOL, f"{name} at psi = {psi}: {got} vs {ref[name]}"
            q_ref = np.array([float(ref[n]) for n in names.tree_joints])
            at_ref = p.reposed(q_ref).at(psi)
            # The tool keeps a closed configuration as given, but for the last Newton step
            # its loop closure always takes: a change at round-off.
            assert np.abs(at_ref["q"] - q_ref).max() <= 1e-13
            V_ref = float(model.V(tuple(psi), p.u, p.state, p.pts))
            for key, got, tol in (("V", at_ref["V"], V_RTOL), ("V_own", own["V"], V_RTOL_OWN)):
                err = _v_error(got, V_ref)
                worst[key] = max(worst[key], err)
                assert err <= tol, f"{key} at psi = {psi}, state {p.mask}: {got} vs {V_ref}"
    _note(f"sympy joint angles [rad] ({m})", worst["angle"])
    _note(f"sympy V at its closure ({m})", worst["V"])
    _note(f"sympy V, tool's closure ({m})", worst["V_own"])


def test_sympy_closure_at_the_drawing(sympy_models):
    """The drawing is the rest pose: the SymPy loops close with every angle 0 at psi = 0."""
    ref = sympy_models["stick"].joint_angles((0.0, 0.0, 0.0))
    assert max(abs(float(v)) for v in ref.values()) < 1e-25


# --- 3. Birglen & Gosselin ----------------------------------------------------------------------
@pytest.fixture(scope="module")
def birglen(tmp_path_factory):
    return BG.table(tmp_path_factory.mktemp("birglen"))


def test_birglen_force_model(birglen):
    """With a torque actuator and frictionless contacts, all three contacts established and
    compressive at the final torque; the KSM's normal forces tend to f = J^-T T^-T t with
    a relative error falling like 1/k_c (slope 0.8 to 1.2 per decade on a log-log plot),
    below 2e-4 at k_c = 1e8, and the 1/k_c extrapolation of the two stiffest within 1e-3."""
    rows, f_ref, grasp = birglen
    print("\n" + BG.format_table(rows, f_ref))
    assert np.all(f_ref > 0)
    assert [r["k_c"] for r in rows] == list(BG.K_C)
    for r in rows:
        assert "failed" not in r, r
        assert r["mask"] == 7 and np.all(r["f"] > 0)
    k = np.array([r["k_c"] for r in rows])
    err = np.array([r["err"] for r in rows])          # [k_c, contact]
    slope = -np.diff(np.log(err), axis=0) / np.diff(np.log(k))[:, None]
    assert np.all((0.8 < slope) & (slope < 1.2)), slope
    assert err[-1].max() < 2e-4
    (k1, f1), (k2, f2) = [(r["k_c"], r["f"]) for r in rows[-2:]]
    extrapolated = (k2 * f2 - k1 * f1) / (k2 - k1)   # f(k) = f_inf + a / k
    assert np.all(np.abs(extrapolated - f_ref) / f_ref < 1e-3), extrapolated
    _note("birglen extrapolated relative", np.max(np.abs(extrapolated - f_ref) / f_ref))
    # and the grasp itself: the KSM's phalanx and motor angles tend to the limiting ones,
    # also like 1/k_c (the contacts sink in by f / k_c: 1.8e-6 m at c_1 for k_c = 1e6)
    off = np.array([np.abs([r["q"][j] - g for j, g in zip(BG.GRASP_JOINTS, grasp)]).max()
                    for r in rows])
    grasp_slope = -np.diff(np.log(off)) / np.diff(np.log(k))
    assert np.all((0.8 < grasp_slope) & (grasp_slope < 1.2)), grasp_slope
    assert off[-1] < 1e-3
    _note("birglen grasp [rad] at k_c = 1e6", off[-1])
