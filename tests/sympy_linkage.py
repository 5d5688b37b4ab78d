"""Independent SymPy reference for the three-phalanx finger (configs/three-phalanx.yaml).

Test code only: nothing in ``core`` may import this module, and it imports
nothing from ``core``. The finger is rebuilt from the YAML numbers (units
parsed here, to exact rationals) in a formulation of its own, unlike the
tool's (relative tree-joint angles, Newton on the cut joints):

* every body b has an absolute angle phi_b, its rotation from the drawing
  (all body frames are the base frame in the drawing), so a point p of body
  b is at X_b(p) = X_b(j) + R(phi_b) (p - j) for any joint point j of b;
* the two loops are vector loops between the base pivot O_1 and the cut
  points B_1, B_2, written from the drawing's vectors:

      R(phi_crank_1)(A_1 - O_1) + R(phi_coupler_1)(B_1 - A_1)
          = R(phi_phalanx_1)(O_2 - O_1) + R(phi_link_2)(B_1 - O_2)
      R(phi_link_2)(A_2 - O_2) + R(phi_coupler_2)(B_2 - A_2)
          = R(phi_phalanx_2)(O_3 - O_2) + R(phi_phalanx_3)(B_2 - O_3)

  four equations in the four unknown absolute angles of coupler_1, link_2,
  coupler_2 and phalanx_3 once psi = (motor, theta_1, theta_2) fixes
  phi_crank_1 = motor, phi_phalanx_1 = theta_1, phi_phalanx_2 = theta_1 + theta_2;
* a joint joining [a.p, b.p] has the angle phi_b - phi_a (its body's rotation
  from the drawing, as the YAML's comment says);
* V = sum 1/2 k_j (a_j - a_j0)^2 over joints + sum 1/2 k_s (|X_A - X_B| - l_0)^2
  over the return springs + 1/2 k_a (a_motor - u)^2 (rotary actuator) or
  -u a_motor (torque) + the established contacts: stick 1/2 k_c |X_b(p_c) - x_c|^2
  (p_c the frozen material point in b's frame), frictionless 1/2 k_c delta^2,
  delta = n_w . (X_b(o) - x_c), n_w = R(phi_b) n the segment's closing normal.

The loops are solved by ``sympy.nsolve`` (mpmath, ``DPS`` digits) by
continuation from the drawing (psi = 0, every angle 0) or the nearest psi
solved before, in steps of at most ``MAX_STEP``.
Units: SI inside ([m], [rad], [N/m], [N*m/rad], [N*m]).
"""
from __future__ import annotations

import math
import re

import mpmath
import sympy as sp
import yaml

DPS = 30          # working digits of nsolve
MAX_STEP = 0.35   # [rad] largest continuation step in any psi component

#: Exact factor of each unit to SI.
UNITS = {
    "m": sp.Integer(1), "mm": sp.Rational(1, 1000), "um": sp.Rational(1, 10**6),
    "rad": sp.Integer(1), "deg": sp.pi / 180,
    "N/m": sp.Integer(1), "N/mm": sp.Integer(1000),
    "N*m/rad": sp.Integer(1), "N*mm/rad": sp.Rational(1, 1000), "N*m": sp.Integer(1),
}
_QUANTITY = re.compile(r"^\s*([-+0-9.eE]+)\s*(\S+)\s*$")

PHALANGES = ("phalanx_1", "phalanx_2", "phalanx_3")
PSI = ("motor", "theta_1", "theta_2")
UNKNOWN = ("coupler_1", "link_2", "coupler_2", "phalanx_3")  # bodies whose angles close the loops


def quantity(text) -> sp.Expr:
    """'87.7362 mm' -> the exact SI value (a SymPy number)."""
    m = _QUANTITY.match(str(text))
    if not m or m.group(2) not in UNITS:
        raise ValueError(f"cannot read the quantity {text!r}")
    return sp.Rational(m.group(1)) * UNITS[m.group(2)]


def point(raw):
    return sp.Matrix([quantity(raw[0]), quantity(raw[1])])


def rot(a):
    return sp.Matrix([[sp.cos(a), -sp.sin(a)], [sp.sin(a), sp.cos(a)]])


def finger(data: dict) -> dict:
    """The three-phalanx finger's numbers from the parsed YAML document ``data`` (exact)."""
    lk = data["linkage"]
    P = {b: {p: point(v) for p, v in body["points"].items()} for b, body in lk["bodies"].items()}
    joints = {}
    for name, j in lk["joints"].items():
        (a, pa), (b, pb) = (r.split(".") for r in j["connects"])
        joints[name] = dict(a=a, b=b, p=P[a][pa], k=quantity(j.get("stiffness", "0 N*m/rad")),
                            rest=quantity(j.get("rest", "0 rad")))
    springs = {}
    for name, s in (lk.get("springs") or {}).items():
        ends = [r.split(".") for r in s["between"]]
        springs[name] = dict(ends=[(b, P[b][p]) for b, p in ends], k=quantity(s["stiffness"]),
                             l0=quantity(s["free_length"]))
    act = lk["actuator"]
    actuator = dict(kind=act["kind"], joint=act["joint"],
                    k=quantity(act["stiffness"]) if act["kind"] == "rotary" else sp.Integer(0))
    contacts = {}
    for name, c in (lk.get("contacts") or {}).items():
        (b0, p0), (b1, p1) = (r.split(".") for r in c["segment"])
        o, e = P[b0][p0], P[b1][p1] - P[b0][p0]
        t = e / sp.sqrt(e.dot(e))
        n = sp.Matrix([-t[1], t[0]]) if c.get("side", "left") == "left" else sp.Matrix([t[1], -t[0]])
        contacts[name] = dict(body=c["phalanx"], o=o, t=t, n=n, length=sp.sqrt(e.dot(e)),
                              x=point(c["object_point"]),
                              k=quantity(c["stiffness"]), model=c.get("model", "stick"))
    return dict(points=P, joints=joints, springs=springs, actuator=actuator, contacts=contacts)


def read(path) -> dict:
    """``finger`` of the YAML file at ``path`` with each mechanism's contact overrides applied:
    {mechanism: finger dict} (only contact overrides are needed for three-phalanx.yaml)."""
    with open(path) as fh:
        data = yaml.safe_load(fh)
    out = {}
    for mech, over in (data.get("mechanisms") or {"default": {}}).items():
        d = yaml.safe_load(yaml.safe_dump(data))  # deep copy
        for c, vals in ((over or {}).get("contacts") or {}).items():
            d["linkage"]["contacts"][c].update(vals)
        out[mech] = finger(d)
    return out


class Model:
    """Symbolic loop closure and energy of one mechanism (``finger`` dict)."""

    def __init__(self, f: dict):
        self.f = f
        P = f["points"]
        self.psi = sp.symbols("motor theta_1 theta_2", real=True)
        self.unknown = sp.symbols("phi_k1 phi_l2 phi_k2 phi_p3", real=True)
        motor, th1, th2 = self.psi
        k1, l2, k2, p3 = self.unknown
        self.phi = {"ground": sp.Integer(0), "crank_1": motor, "phalanx_1": th1,
                    "phalanx_2": th1 + th2, "coupler_1": k1, "link_2": l2, "coupler_2": k2,
                    "phalanx_3": p3}
        R = {b: rot(a) for b, a in self.phi.items()}
        O1, O2, O3 = P["phalanx_1"]["O_1"], P["phalanx_1"]["O_2"], P["phalanx_2"]["O_3"]
        A1, B1 = P["crank_1"]["A_1"], P["coupler_1"]["B_1"]
        A2, B2 = P["link_2"]["A_2"], P["coupler_2"]["B_2"]
        loop_1 = (R["crank_1"] * (A1 - O1) + R["coupler_1"] * (B1 - A1)
                  - R["phalanx_1"] * (O2 - O1) - R["link_2"] * (B1 - O2))
        loop_2 = (R["link_2"] * (A2 - O2) + R["coupler_2"] * (B2 - A2)
                  - R["phalanx_2"] * (O3 - O2) - R["phalanx_3"] * (B2 - O3))
        self.loops = list(loop_1) + list(loop_2)
        # World position of each body's reference joint point, along the chains.
        X_O2 = O1 + R["phalanx_1"] * (O2 - O1)
        X_O3 = X_O2 + R["phalanx_2"] * (O3 - O2)
        X_A1 = O1 + R["crank_1"] * (A1 - O1)
        X_A2 = X_O2 + R["link_2"] * (A2 - O2)
        self._ref = {"ground": (sp.zeros(2, 1), sp.zeros(2, 1)), "phalanx_1": (O1, O1),
                     "crank_1": (O1, O1), "phalanx_2": (X_O2, O2), "link_2": (X_O2, O2),
                     "phalanx_3": (X_O3, O3), "coupler_1": (X_A1, A1), "coupler_2": (X_A2, A2)}
        self._R = R
        self.angle = {name: self.phi[j["b"]] - self.phi[j["a"]] for name, j in f["joints"].items()}
        self._loops_f = sp.lambdify((*self.psi, *self.unknown), self.loops, "mpmath")
        self._closed = {(0.0, 0.0, 0.0): {x: mpmath.mpf(0) for x in self.unknown}}
        self._energies = {}

    def X(self, body, p):
        """World position of the point p (drawing coordinates) of ``body``."""
        world, local = self._ref[body]
        return world + self._R[body] * (p - local)

    def energy(self, u, states, points):
        """V as an expression of psi and the unknown angles, for the command ``u``,
        the established contacts ``states`` (0/1 per contact) and the frozen material
        points ``points`` (per contact, body frame = drawing, [m])."""
        f = self.f
        V = sp.Integer(0)
        for name, j in f["joints"].items():
            if j["k"] != 0:
                V += j["k"] / 2 * (self.angle[name] - j["rest"]) ** 2
        for s in f["springs"].values():
            (ba, pa), (bb, pb) = s["ends"]
            d = self.X(ba, pa) - self.X(bb, pb)
            V += s["k"] / 2 * (sp.sqrt(d.dot(d)) - s["l0"]) ** 2
        a_m = self.angle[f["actuator"]["joint"]]
        if f["actuator"]["kind"] == "rotary":
            V += f["actuator"]["k"] / 2 * (a_m - u) ** 2
        else:
            V += -u * a_m
        for (name, c), on, pt in zip(f["contacts"].items(), states, points):
            if not on:
                continue
            if c["model"] == "stick":
                e = self.X(c["body"], sp.Matrix(pt)) - c["x"]
                V += c["k"] / 2 * e.dot(e)
            else:
                delta = (self._R[c["body"]] * c["n"]).dot(self.X(c["body"], c["o"]) - c["x"])
                V += c["k"] / 2 * delta ** 2
        return V

    def closed(self, psi: tuple) -> dict:
        """{unknown symbol: mpf} closing the loops at ``psi`` (floats, rad): continuation from
        the nearest psi solved so far (at first the drawing, psi = 0, where every angle is 0)
        in steps of at most MAX_STEP, each solved by nsolve; cached per psi."""
        psi = tuple(float(x) for x in psi)
        if psi in self._closed:
            return self._closed[psi]
        start = min(self._closed, key=lambda p: max(abs(a - b) for a, b in zip(p, psi)))
        x0 = list(self._closed[start].values())
        start_mp = [mpmath.mpf(x) for x in start]
        psi_mp = [mpmath.mpf(x) for x in psi]
        steps = max(1, int(math.ceil(max(abs(a - b) for a, b in zip(start, psi)) / MAX_STEP)))
        with mpmath.workdps(DPS):
            for k in range(1, steps + 1):
                at = [a + (b - a) * k / steps for a, b in zip(start_mp, psi_mp)]
                eqs = [e.subs(dict(zip(self.psi, at))) for e in self.loops]
                sol = sp.nsolve(eqs, self.unknown, x0, prec=DPS, tol=mpmath.mpf(10) ** (-DPS + 4))
                x0 = [mpmath.mpf(str(v)) for v in sol]
            resid = max(abs(v) for v in self._loops_f(*psi_mp, *x0))
            assert resid < mpmath.mpf(10) ** (-DPS + 6), resid
        self._closed[psi] = dict(zip(self.unknown, x0))
        return self._closed[psi]

    def joint_angles(self, psi) -> dict:
        """Every joint's angle [rad] (mpf) at psi, by name."""
        sub = {**dict(zip(self.psi, [mpmath.mpf(float(x)) for x in psi])), **self.closed(tuple(psi))}
        return {name: sp.N(a.subs(sub), DPS) for name, a in self.angle.items()}

    def _energy_f(self, states):
        """V lambdified (mpmath) for the contact states ``states``, of (psi, unknown, u, points)."""
        states = tuple(int(s) for s in states)
        if states not in self._energies:
            u = sp.Symbol("u", real=True)
            pts = [sp.symbols(f"p_{c}_x p_{c}_y", real=True) for c in range(len(states))]
            V = self.energy(u, states, pts)
            args = (*self.psi, *self.unknown, u, *[x for p in pts for x in p])
            self._energies[states] = sp.lambdify(args, V, "mpmath")
        return self._energies[states]

    def V(self, psi, u, states, points):
        """V [J] (mpf) at psi for the command ``u``, the contact ``states`` and the frozen
        material points ``points`` [C, 2] (floats, taken as exact)."""
        f = self._energy_f(states)
        closed = list(self.closed(tuple(psi)).values())
        with mpmath.workdps(DPS):
            return f(*[mpmath.mpf(float(x)) for x in psi], *closed, mpmath.mpf(float(u)),
                     *[mpmath.mpf(float(x)) for p in points for x in p])
