"""Independent symbolic reference for the finger of Quennouelle & Gosselin 2011.

Test code only: nothing in ``core`` may import this module.  Everything here is
derived with SymPy from the *geometry* of the finger, not copied from the
paper's closed forms, so that the numeric model can be checked against it:

1. Four-bar (Sect. 3.2.1).  Vertices A (angle th_1, between d and a),
   B (th_2, between a and b), C (th_3, between b and c), D (th_4, between c
   and d).  A is put at the origin with d along +x, B = a (cos th_1, sin th_1),
   D = (d, 0); C is the intersection of the circles |C - B| = b, |C - D| = c
   on the side of the diagonal BD away from A (the configuration of Eq. 12).
   Every interior angle is the counter-clockwise angle, at a vertex, from the
   edge to the previous vertex to the edge to the next one, written with
   atan2(cross, dot); at B and D it is split by the diagonal, since th_2
   exceeds pi for th_1 below about 0.943.  This is the vector loop
   ``a e^{i th_1} - b e^{i th_12} + c e^{i th_123} - d = 0`` of Eq. (13), and
   th_1 + th_2 + th_3 + th_4 = 2 pi.  The first and second th_1-derivatives are
   SymPy derivatives of these closed forms (the diagonal's length is carried as
   a function R(th_1) so that the chain rule keeps them small).

2. Actuation loop (Sect. 3.2.2), laid out as reading R12 of
   ``docs/reading.md`` says, with point positions in the
   base frame: proximal phalanx at angle th_p about O; pivot of link d at
   (e, +g) in the phalanx frame; link a from that pivot to the distal joint
   (m, 0) = (h + e, 0); link d is link a turned clockwise by th_1; the
   actuator's attachment is on the line of d, d_1 from the pivot, on the side
   away from d's far end; the fixed end is at distance l from O at polar angle
   2 alpha - gamma.  rho = |attachment - fixed end|.  ``check_eq14`` compares
   it with the printed Eq. (14) at random configurations.

3. Contact points (Eq. 16) with th_q = th_2 + phi - pi, l_p = |p_c|, l_q a
   parameter, and the total potential energy (docs/reading.md, "Ground truth for every derivative")

       V = k_p/2 (th_p - th_p0)^2 + k_1/2 (th_1 - th_10)^2
         + sum_{i=2..4} k_i/2 (th_i(th_1) - th_i0)^2 + k_rho/2 (rho - rho0)^2
         + [state >= 1] k_c_p/2 |x_p - p_c|^2 + [state == 2] k_c_q/2 |x_q - q_c|^2

4. S = dV/dpsi, K_M = d2V/dpsi2 with psi = (th_p, th_1), and
   T = K_M^-1 k_rho drho/dpsi (= dpsi/drho0 along the equilibrium).

Numeric functions take a dict (or a dataclass such as ``FingerDesign``) of SI
parameters with the keys of ``PARAM_KEYS``; angles in rad, lengths in m,
torsional stiffnesses in N*m/rad, linear ones in N/m.  The symbolic work is
done once per process (``_built()`` is cached, about 2 s; each function is
lambdified on first use); evaluation is numpy.

Public functions (``params`` first; ``state`` in {0, 1, 2}):
    paper_params(mech), derived(params), symbolic()
    four_bar(params, th_1) -> (th_2, th_3, th_4)
    four_bar_derivatives(params, th_1) -> ((dth_2, dth_3, dth_4), (d2th_2, d2th_3, d2th_4))
    eta(params, th_1), th_q(params, th_1), four_bar_workspace(params) -> (lo, hi)
    four_bar_eq12(params, th_1)                          [printed Eq. 12, to compare]
    rho(params, th_p, th_1), rho_gradient(...) -> H^T, rho_hessian(...)
    rho_eq14(...), rho_gradient_eq15(...), check_eq14(params, n, seed)
    actuation_points(params, th_p, th_1) -> dict of base-frame points
    contact_points(params, th_p, th_1, l_q) -> (x_p, x_q)
    th_qc(params, th_p), l_q_at(params, th_p)             [reading R4, Eq. 16]
    energy / gradient / hessian / transmission(params, th_p, th_1, rho0, state, l_q)
"""
from __future__ import annotations

import dataclasses
import functools
import math
from typing import Mapping

import numpy as np
import sympy as sp

PARAM_KEYS = (
    "e", "h", "g", "b", "c", "l_x", "l_y", "d_1", "d_2", "phi",
    "k_p", "k_1", "k_2", "k_3", "k_4", "k_rho", "k_c_p", "k_c_q",
    "th_p0", "th_10", "th_20", "th_30", "th_40",
    "x_pc", "y_pc", "x_qc", "y_qc",
)
_LENGTHS = {"e", "h", "g", "b", "c", "l_x", "l_y", "d_1", "d_2"}

# Contact states: 0 = none, 1 = contact p only, 2 = contacts p and q.
_STATE_FLAGS = {0: (0.0, 0.0), 1: (1.0, 0.0), 2: (1.0, 1.0)}


def paper_params(mechanism: str = "a") -> dict:
    """The paper's finger (Sects. 3.1, 3.3.2) in SI units, torsional
    stiffnesses read as N*mm/rad (reading R2), for Fig. 5's mechanism a-d (reading R10).
    Written out here independently of ``core.model.design``."""
    mm = 1e-3
    nmm = 1e-3  # 1 N*mm/rad in N*m/rad
    stiff = {
        "a": (0.0, 1.0, 0.0, 0.0, 0.0, 1e6),
        "b": (0.0, 1.0, 0.0, 0.0, 0.0, 500.0),
        "c": (1.0, 2.0, 1.0, 1.0, 1.0, 1e6),
        "d": (4.0, 1.0, 0.0, 0.0, 0.0, 1e6),
    }[mechanism]
    k_p, k_1, k_2, k_3, k_4, k_c = stiff
    return {
        "e": 6 * mm, "h": 54 * mm, "g": 10 * mm, "b": 8 * mm, "c": 54 * mm,
        "l_x": 25 * mm, "l_y": 20 * mm, "d_1": 10 * mm, "d_2": 9 * mm,
        "phi": 134.5 * math.pi / 180,
        "k_p": k_p * nmm, "k_1": k_1 * nmm, "k_2": k_2 * nmm,
        "k_3": k_3 * nmm, "k_4": k_4 * nmm,
        "k_rho": 1e3, "k_c_p": k_c, "k_c_q": k_c,
        "th_p0": math.pi / 4, "th_10": math.pi / 2,
        "th_20": 1.437, "th_30": 1.819, "th_40": 1.457,
        "x_pc": 15 * mm, "y_pc": 20 * mm, "x_qc": 15 * mm, "y_qc": 65 * mm,
    }


# ----------------------------------------------------------------------------
# symbols
# ----------------------------------------------------------------------------
P = {k: sp.Symbol(k, positive=True) if k in _LENGTHS else sp.Symbol(k, real=True)
     for k in PARAM_KEYS}
th_p, th_1, rho0, l_q = sp.symbols("th_p th_1 rho0 l_q", real=True)
s_p, s_q = sp.symbols("s_p s_q", real=True)  # 0/1 contact flags
_PSYMS = [P[k] for k in PARAM_KEYS]
# th_2..th_4 and their first and second th_1-derivatives, as plain symbols
_T = list(sp.symbols("T2 T3 T4", real=True))
_DT = list(sp.symbols("dT2 dT3 dT4", real=True))
_DDT = list(sp.symbols("ddT2 ddT3 ddT4", real=True))
# four-bar layer: a, d and the diagonal R(th_1) with its first and second derivatives
_FB = list(sp.symbols("a_ d_", positive=True)) + list(sp.symbols("R dR ddR", real=True))


def _cross(u, v):
    return u[0] * v[1] - u[1] * v[0]


def _dot(u, v):
    return u[0] * v[0] + u[1] * v[1]


def _ccw_angle(u, v):
    """Counter-clockwise angle from u to v, in (-pi, pi]."""
    return sp.atan2(_cross(u, v), _dot(u, v))


def _rot(angle, v):
    c, s = sp.cos(angle), sp.sin(angle)
    return sp.Matrix([c * v[0] - s * v[1], s * v[0] + c * v[1]])


# ----------------------------------------------------------------------------
# derivation
# ----------------------------------------------------------------------------
def _derive():
    e, h, g, b, c = P["e"], P["h"], P["g"], P["b"], P["c"]
    d_1, d_2, l_x, l_y, phi = P["d_1"], P["d_2"], P["l_x"], P["l_y"], P["phi"]
    a = sp.sqrt(h**2 + g**2)
    d = d_1 + d_2

    # --- 1. four-bar: circle intersection, interior angles -------------------
    # Vertices in the four-bar's own frame: A at the origin, D = (d, 0) along
    # link d, B = a (cos th_1, sin th_1) (a is d turned counter-clockwise by
    # th_1).  The diagonal BD has length R(th_1); it is kept as a placeholder
    # function so that SymPy's chain rule keeps the derivatives small, and
    # R, R', R'' are the derivatives of |D - B| (``diag``).  The vertices are
    # then written in the frame of the diagonal (origin B, x along BD): there C
    # is the intersection of |C - B| = b and |C - D| = c on the side away from
    # A (A is on the -y side since cross(BD, BA) = -a d sin th_1 < 0).
    a_, d_ = _FB[0], _FB[1]
    A = sp.Matrix([0, 0])
    B = a_ * sp.Matrix([sp.cos(th_1), sp.sin(th_1)])
    D = sp.Matrix([d_, 0])
    BD = D - B
    BD_perp = sp.Matrix([-BD[1], BD[0]])
    Rf = sp.Function("R")(th_1)
    diag = sp.sqrt(sp.trigsimp(sp.expand(_dot(BD, BD))))
    to_diag = lambda v: sp.Matrix([sp.trigsimp(sp.expand(_dot(v, BD))) / Rf,  # noqa: E731
                                   sp.trigsimp(sp.expand(_dot(v, BD_perp))) / Rf])
    A_f, B_f, D_f = to_diag(A - B), sp.Matrix([0, 0]), sp.Matrix([Rf, 0])
    x_c = (b**2 - c**2 + Rf**2) / (2 * Rf)
    y_c = sp.sqrt(b**2 - x_c**2)
    C_f = sp.Matrix([x_c, y_c])
    # Interior angles, counter-clockwise from the edge to the previous vertex to
    # the edge to the next one.  At B and D the angle is split by the diagonal
    # BD into two parts in (0, pi) each: the whole can exceed pi (near the low
    # end of the workspace th_2 -> pi + angle(BA, BD)), where one atan2 would wrap.
    fb_R = (_ccw_angle(A_f - B_f, D_f - B_f) + _ccw_angle(D_f - B_f, C_f - B_f),  # th_2
            _ccw_angle(B_f - C_f, D_f - C_f),                                     # th_3
            _ccw_angle(C_f - D_f, B_f - D_f) + _ccw_angle(B_f - D_f, A_f - D_f))  # th_4
    th_1_geo = _ccw_angle(D - A, B - A).xreplace(  # == th_1 on (0, pi): a check
        {a_: sp.sqrt(h**2 + g**2), d_: d_1 + d_2})
    # C back in the four-bar frame (for drawing): B + x_c u + y_c n
    u_bd, n_bd = BD / Rf, BD_perp / Rf
    C = B + x_c * u_bd + y_c * n_bd
    fb_d1_R = tuple(sp.diff(t, th_1) for t in fb_R)
    fb_d2_R = tuple(sp.diff(t, th_1) for t in fb_d1_R)
    R_sym, dR_sym, ddR_sym = _FB[2], _FB[3], _FB[4]
    rep_R = {sp.Derivative(Rf, (th_1, 2)): ddR_sym, sp.Derivative(Rf, th_1): dR_sym,
             Rf: R_sym}
    fb_layer = [t.xreplace(rep_R) for t in fb_R + fb_d1_R + fb_d2_R]
    d_diag = sp.diff(diag, th_1)
    diag_layer = [diag, d_diag, sp.diff(d_diag, th_1)]
    C = C.xreplace({Rf: R_sym})
    # fully explicit closed forms, built on demand by ``symbolic()``
    ad = {a_: sp.sqrt(h**2 + g**2), d_: d_1 + d_2}
    Rd = {R_sym: diag, dR_sym: diag_layer[1], ddR_sym: diag_layer[2]}
    explicit = lambda ex: ex.xreplace(Rd).xreplace(ad)  # noqa: E731
    # workspace: |c - b| <= r <= b + c with r^2 = a^2 + d^2 - 2 a d cos th_1
    cos_lim = lambda rr: (a**2 + d**2 - rr**2) / (2 * a * d)
    th_1_min = sp.acos(cos_lim(sp.Abs(c - b)))
    th_1_max = sp.acos(cos_lim(b + c))

    # --- 2. actuation loop as points (reading R12) -------------------------------
    alpha = sp.atan2(g, e)
    gamma = sp.pi / 2 - sp.atan2(l_x, l_y)
    l = sp.sqrt(l_x**2 + l_y**2)
    m = h + e
    # points in the proximal phalanx's frame (x along O -> distal joint) ...
    pivot_loc = sp.Matrix([e, g])                # vertex A of the four-bar
    distal_loc = sp.Matrix([m, 0])               # vertex B (joint th_q)
    u_a = (distal_loc - pivot_loc) / a           # |(h, -g)| = a
    u_d = _rot(-th_1, u_a)                       # d = a turned clockwise by th_1
    far_loc = pivot_loc + d * u_d                # vertex D
    attach_loc = pivot_loc - d_1 * u_d           # d_1 beyond the pivot
    # ... then turned by th_p into the base frame
    pivot_d, distal, far_d, attach = (_rot(th_p, v) for v in
                                      (pivot_loc, distal_loc, far_loc, attach_loc))
    fixed = l * sp.Matrix([sp.cos(2 * alpha - gamma), sp.sin(2 * alpha - gamma)])
    dr = attach - fixed
    rho = sp.sqrt(_dot(dr, dr))
    # the printed Eq. (14) and Eq. (15), for comparison only
    r_1 = sp.sqrt(e**2 + g**2)
    beta = sp.pi - alpha - sp.atan2(g, h)
    thp_ = th_p - alpha + gamma
    th1_ = th_1 - beta
    rho_eq14 = sp.sqrt(r_1**2 + d_1**2 + l**2 + 2 * d_1 * r_1 * sp.cos(th1_)
                       - 2 * r_1 * l * sp.cos(thp_) - 2 * d_1 * l * sp.cos(thp_ - th1_))
    H_eq15 = [l / rho_eq14 * (r_1 * sp.sin(thp_) + d_1 * sp.sin(thp_ - th1_)),
              -d_1 / rho_eq14 * (r_1 * sp.sin(th1_) + l * sp.sin(thp_ - th1_))]
    # the printed Eq. (12), for comparison only
    r12 = sp.sqrt(a**2 + d**2 - 2 * a * d * sp.cos(th_1))
    eq12 = [sp.acos((r12**2 + a**2 - d**2) / (2 * a * r12))
            + sp.acos((b**2 + r12**2 - c**2) / (2 * b * r12)),
            sp.acos((b**2 + c**2 - r12**2) / (2 * b * c)),
            sp.acos((r12**2 + c**2 - b**2) / (2 * c * r12))
            + sp.acos((d**2 + r12**2 - a**2) / (2 * d * r12))]

    # --- 3. contact points (Eq. 16) and energy -------------------------------
    # th_2..th_4 enter as placeholder functions of th_1 so that SymPy applies the
    # chain rule and the expressions stay small; their values and first and
    # second derivatives come from the closed forms above (``fb_layer``) at
    # evaluation time.  ``symbolic()["V_explicit"]`` is V with them substituted.
    Tf = [sp.Function(f"T{i}")(th_1) for i in (2, 3, 4)]
    l_p = sp.sqrt(P["x_pc"]**2 + P["y_pc"]**2)
    th_q = Tf[0] + phi - sp.pi
    x_p = sp.Matrix([l_p * sp.cos(th_p), l_p * sp.sin(th_p)])
    x_q = sp.Matrix([m * sp.cos(th_p) + l_q * sp.cos(th_p + th_q),
                     m * sp.sin(th_p) + l_q * sp.sin(th_p + th_q)])
    dp = x_p - sp.Matrix([P["x_pc"], P["y_pc"]])
    dq = x_q - sp.Matrix([P["x_qc"], P["y_qc"]])
    half = sp.Rational(1, 2)
    V = (half * P["k_p"] * (th_p - P["th_p0"])**2
         + half * P["k_1"] * (th_1 - P["th_10"])**2
         + half * P["k_2"] * (Tf[0] - P["th_20"])**2
         + half * P["k_3"] * (Tf[1] - P["th_30"])**2
         + half * P["k_4"] * (Tf[2] - P["th_40"])**2
         + half * P["k_rho"] * (rho - rho0)**2
         + s_p * half * P["k_c_p"] * _dot(dp, dp)
         + s_q * half * P["k_c_q"] * _dot(dq, dq))
    # th_qc of reading R4 (relative to the first phalanx) and l_q at th_p
    th_qc = sp.atan2(P["y_qc"] - m * sp.sin(th_p), P["x_qc"] - m * sp.cos(th_p)) - th_p
    l_q_at = sp.sqrt((P["x_qc"] - m * sp.cos(th_p))**2 + (P["y_qc"] - m * sp.sin(th_p))**2)

    # --- 4. gradient, Hessian, actuator Jacobian ------------------------------
    psi = (th_p, th_1)
    S = [sp.diff(V, q) for q in psi]
    K = [[sp.diff(S[i], psi[j]) for j in range(2)] for i in range(2)]
    H = [sp.diff(rho, q) for q in psi]
    d2rho = [[sp.diff(H[i], psi[j]) for j in range(2)] for i in range(2)]
    to_sym = {}
    for f, t, dt, ddt in zip(Tf, _T, _DT, _DDT):
        to_sym[sp.Derivative(f, (th_1, 2))] = ddt
        to_sym[sp.Derivative(f, th_1)] = dt
        to_sym[f] = t
    chain = lambda ex: ex.xreplace(to_sym)  # noqa: E731

    return dict(
        th_1_geo=th_1_geo, four_bar_layer=fb_layer, diag_layer=diag_layer,
        _explicit=explicit, _V_placeholders=(V, Tf),
        workspace=(th_1_min, th_1_max),
        eq12=tuple(eq12), rho=rho, rho_eq14=rho_eq14, H=tuple(H), H_eq15=tuple(H_eq15),
        d2rho=d2rho,
        points=(pivot_d, distal, far_d, attach, fixed, C),
        contacts=chain(sp.Matrix.hstack(x_p, x_q)), V=chain(V),
        S=tuple(chain(s) for s in S), K=[[chain(k) for k in row] for row in K],
        th_qc=th_qc, l_q_at=l_q_at,
        derived=dict(a=a, d=d, l=l, r_1=r_1, alpha=alpha, beta=beta, gamma=gamma,
                     m=m, l_p=l_p, th_pc=sp.atan2(P["y_pc"], P["x_pc"])),
    )


class _Lambdified(dict):
    """Numeric functions, lambdified on first use."""

    def __init__(self, ex):
        super().__init__()
        self.ex = ex

    def __missing__(self, name):
        args = [th_p, th_1, rho0, s_p, s_q, l_q] + _T + _DT + _DDT + _FB + _PSYMS
        ex = self.ex
        if name == "four_bar_layer":
            f = sp.lambdify([th_1] + _FB + _PSYMS, ex[name], modules="numpy", cse=True)
        elif name == "diag_layer":
            f = sp.lambdify([th_1] + _FB[:2], ex[name], modules="numpy", cse=True)
        elif name == "points":
            f = sp.lambdify(args, [list(pt) for pt in ex[name]], modules="numpy", cse=True)
        elif name.startswith("derived:"):
            f = sp.lambdify(args, ex["derived"][name[8:]], modules="numpy")
        else:
            f = sp.lambdify(args, ex[name], modules="numpy", cse=True)
        self[name] = f
        return f


@functools.lru_cache(maxsize=None)
def _built():
    ex = _derive()
    return _Lambdified(ex), ex


@functools.lru_cache(maxsize=None)
def symbolic() -> dict:
    """The SymPy expressions.  four_bar, four_bar_d1, four_bar_d2: th_2..th_4 and
    their first/second th_1-derivatives as explicit closed forms in th_1 and the
    parameters; four_bar_layer: the same 9 in terms of the diagonal R, dR, ddR
    (diag_layer) and a_, d_; rho, H (= drho/dpsi), d2rho; contacts (columns x_p,
    x_q), V, S, K in terms of the symbols T2..T4, dT2..dT4, ddT2..ddT4 standing
    for th_i(th_1) and its derivatives; V_explicit: V in th_p, th_1 only."""
    ex = dict(_built()[1])
    explicit = ex.pop("_explicit")
    V, Tf = ex.pop("_V_placeholders")
    layer = ex["four_bar_layer"]
    ex["four_bar"] = tuple(explicit(t) for t in layer[:3])
    ex["four_bar_d1"] = tuple(explicit(t) for t in layer[3:6])
    ex["four_bar_d2"] = tuple(explicit(t) for t in layer[6:9])
    ex["V_explicit"] = V.xreplace(dict(zip(Tf, ex["four_bar"])))
    ex["points"] = tuple(explicit(pt) for pt in ex["points"])
    return ex


def _pvals(params) -> list:
    if dataclasses.is_dataclass(params):
        params = dataclasses.asdict(params)
    if not isinstance(params, Mapping):
        raise TypeError("params must be a dict (or dataclass) with PARAM_KEYS")
    return [float(params[k]) for k in PARAM_KEYS]


_NEEDS_FOUR_BAR = {"contacts", "V", "S", "K"}


def _four_bar_all(pv, th_1_):
    """th_2..th_4 and their first and second th_1-derivatives (9 values)."""
    fs = _built()[0]
    fb_in = _fb_inputs(pv, th_1_)
    return fs["four_bar_layer"](th_1_, *fb_in, *pv)


def _fb_inputs(pv, th_1_):
    """a, d and the diagonal R(th_1), R', R''."""
    q = dict(zip(PARAM_KEYS, pv))
    a_d = (math.hypot(q["h"], q["g"]), q["d_1"] + q["d_2"])
    return (*a_d, *_built()[0]["diag_layer"](th_1_, *a_d))


def _call(name, params, th_p_=0.0, th_1_=0.0, rho0_=0.0, state=0, l_q_=0.0):
    fs = _built()[0]
    fp, fq = _STATE_FLAGS[int(state)]
    pv = _pvals(params)
    if name in _NEEDS_FOUR_BAR:
        fb_in = _fb_inputs(pv, th_1_)
        fb = fs["four_bar_layer"](th_1_, *fb_in, *pv)
    else:
        fb_in, fb = (0.0, 0.0, 1.0, 0.0, 0.0), [0.0] * 9
        if name in ("points", "th_1_geo"):
            fb_in = _fb_inputs(pv, th_1_)
    return fs[name](th_p_, th_1_, rho0_, fp, fq, l_q_, *fb, *fb_in, *pv)


# ----------------------------------------------------------------------------
# public numeric API
# ----------------------------------------------------------------------------
def derived(params) -> dict:
    """a, d, l, r_1, alpha, beta, gamma, m, l_p, th_pc (Sects. 3.2.1-3.2.3)."""
    return {k: float(_call("derived:" + k, params)) for k in _built()[1]["derived"]}


def four_bar(params, th_1_):
    """(th_2, th_3, th_4) [rad] of the four-bar at th_1 (geometry, not Eq. 12)."""
    return tuple(np.asarray(v, dtype=float)[()] for v in _four_bar_all(_pvals(params), th_1_)[:3])


def four_bar_derivatives(params, th_1_):
    """((dth_2, dth_3, dth_4)/dth_1, (d2th_2, d2th_3, d2th_4)/dth_1^2)."""
    v = [np.asarray(x, dtype=float)[()] for x in _four_bar_all(_pvals(params), th_1_)]
    return tuple(v[3:6]), tuple(v[6:9])


def four_bar_eq12(params, th_1_):
    """The paper's printed Eq. (12), for comparison."""
    return tuple(np.asarray(v, dtype=float)[()] for v in _call("eq12", params, th_1_=th_1_))


def four_bar_workspace(params) -> tuple:
    """th_1 range where the convex four-bar closes: |c - b| <= r <= b + c."""
    lo, hi = _call("workspace", params)
    return float(lo), float(hi)


def eta(params, th_1_):
    """dth_q/dth_1 = dth_2/dth_1."""
    return four_bar_derivatives(params, th_1_)[0][0]


def rho(params, th_p_, th_1_):
    """Actuator length [m] from the note-12 point layout."""
    return np.asarray(_call("rho", params, th_p_, th_1_), dtype=float)[()]


def rho_eq14(params, th_p_, th_1_):
    """The paper's printed Eq. (14), for comparison."""
    return np.asarray(_call("rho_eq14", params, th_p_, th_1_), dtype=float)[()]


def rho_gradient(params, th_p_, th_1_) -> np.ndarray:
    """H^T = drho/dpsi [m/rad] (symbolic derivative of the point layout)."""
    return np.array(_call("H", params, th_p_, th_1_), dtype=float)


def rho_gradient_eq15(params, th_p_, th_1_) -> np.ndarray:
    """The paper's printed Eq. (15), for comparison."""
    return np.array(_call("H_eq15", params, th_p_, th_1_), dtype=float)


def rho_hessian(params, th_p_, th_1_) -> np.ndarray:
    """d2rho/dpsi2 [m/rad^2]."""
    return np.array(_call("d2rho", params, th_p_, th_1_), dtype=float)


def actuation_points(params, th_p_, th_1_) -> dict:
    """Base-frame points [m]: pivot of d (A), distal joint (B), coupler joint (C),
    far end of d (D), actuator attachment, actuator fixed end."""
    pivot, distal, far, attach, fixed, C = (
        np.array(v, dtype=float) for v in _call("points", params, th_p_, th_1_))
    # C was built in the four-bar's own frame (A at origin, d along +x): map it.
    u_d = (far - pivot) / np.linalg.norm(far - pivot)
    n_d = np.array([-u_d[1], u_d[0]])
    C_base = pivot + C[0] * u_d + C[1] * n_d
    return {"O": np.zeros(2), "pivot_d": pivot, "distal_joint": distal,
            "coupler_joint": C_base, "far_end_d": far, "attachment": attach,
            "fixed_end": fixed}


def check_eq14(params=None, n: int = 200, seed: int = 0) -> float:
    """Max |rho(note-12 layout) - rho(Eq. 14)| [m] over n random configurations
    (th_p in [0, pi/2], th_1 in the four-bar workspace); also checks Eq. (15)."""
    params = paper_params("a") if params is None else params
    rng = np.random.default_rng(seed)
    lo, hi = four_bar_workspace(params)
    tp = rng.uniform(0.0, math.pi / 2, n)
    t1 = rng.uniform(lo, hi, n)
    err = np.max(np.abs(rho(params, tp, t1) - rho_eq14(params, tp, t1)))
    errH = np.max(np.abs(rho_gradient(params, tp, t1) - rho_gradient_eq15(params, tp, t1)))
    return float(max(err, errH))


def contact_points(params, th_p_, th_1_, l_q_):
    """(x_p, x_q) of Eq. (16) [m], th_q = th_2 + phi - pi."""
    X = np.array(_call("contacts", params, th_p_, th_1_, l_q_=l_q_), dtype=float)
    return X[:, 0], X[:, 1]


def th_q(params, th_1_):
    """Angle of the second phalanx relative to the first: th_2 + phi - pi."""
    return four_bar(params, th_1_)[0] + _pvals(params)[PARAM_KEYS.index("phi")] - math.pi


def th_qc(params, th_p_):
    """Reading R4: th_q at which the second phalanx reaches q_c, relative to phalanx 1."""
    return np.asarray(_call("th_qc", params, th_p_), dtype=float)[()]


def l_q_at(params, th_p_):
    """|q_c - distal joint| when the first phalanx is at th_p (Eq. 16's l_q)."""
    return np.asarray(_call("l_q_at", params, th_p_), dtype=float)[()]


def energy(params, th_p_, th_1_, rho0_, state, l_q_):
    """Total potential energy V [J]."""
    return np.asarray(_call("V", params, th_p_, th_1_, rho0_, state, l_q_), dtype=float)[()]


def gradient(params, th_p_, th_1_, rho0_, state, l_q_) -> np.ndarray:
    """S = dV/dpsi = (dV/dth_p, dV/dth_1) [N*m]."""
    return np.array(_call("S", params, th_p_, th_1_, rho0_, state, l_q_), dtype=float)


def hessian(params, th_p_, th_1_, rho0_, state, l_q_) -> np.ndarray:
    """K_M = d2V/dpsi2 [N*m/rad], 2x2."""
    return np.array(_call("K", params, th_p_, th_1_, rho0_, state, l_q_), dtype=float)


def transmission(params, th_p_, th_1_, rho0_, state, l_q_) -> np.ndarray:
    """T = K_M^-1 k_rho drho/dpsi = dpsi/drho0 [rad/m]."""
    K = hessian(params, th_p_, th_1_, rho0_, state, l_q_)
    Hv = rho_gradient(params, th_p_, th_1_)
    return np.linalg.solve(K, _pvals(params)[PARAM_KEYS.index("k_rho")] * Hv)
