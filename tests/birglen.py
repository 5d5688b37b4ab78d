"""Birglen & Gosselin's kinetostatic force model against the KSM, on the three-phalanx finger.

Test code only (``core`` never imports it). With frictionless contacts on a
rigid object the grasp is fixed: every object point lies on its phalanx's
contact line, and the normal contact forces follow from virtual work alone,

    f = J^-T T^-T t,

J the normal velocities of the contact points per phalanx joint rate
(theta_1, theta_2, theta_3), T the transmission theta_dot = T omega_a with
omega_a = (motor rate, theta_2 rate, theta_3 rate) (so T^-1 has the rows
d a_motor / d theta, e_2, e_3), and t = (input torque at the motor net of the
motor joint's spring, torque of return spring 2 on theta_2, of return spring
3 on theta_3). Everything here is numpy on the YAML geometry (read by
``tests.sympy_linkage``), with loop closure and its derivatives in absolute
body angles, not the tool's kinematics or statics.

The KSM runs the same finger with a torque actuator and contacts of finite
stiffness k_c; its normal forces (``statics.contact_force``) tend to the
formula's like 1/k_c (the grasp moves by f / k_c).

A pure torque actuator leaves the open finger with a free degree of freedom
(nothing holds theta_1 before the first contact, and the loader refuses it),
so the variant gives the motor joint a weak return spring ``MOTOR_SPRING``; its
torque is part of the input torque in t.

    python -m tests.birglen        # or python bench/birglen_table.py: prints the table
"""
from __future__ import annotations

import copy
import math
import sys
import tempfile
from pathlib import Path

import numpy as np
import yaml

from tests import sympy_linkage as SL

CONFIG = Path(__file__).resolve().parents[1] / "configs" / "three-phalanx.yaml"
MOTOR_SPRING = "0.01 N*m/rad"
#: Final torque [N*m]: all three contacts are established and compressive between
#: about 0.069 and 0.098 N*m (c_2 turns tensile above; c_3 is not reached below).
TORQUE = 0.085
K_C = (1e4, 3e4, 1e5, 3e5, 1e6, 1e7, 1e8)   # contact stiffnesses [N/m]
CONTACTS = ("c_1", "c_2", "c_3")
GRASP_JOINTS = ("theta_1", "theta_2", "theta_3", "motor")   # ``Finger.formula``'s grasp
R90 = np.array([[0.0, -1.0], [1.0, 0.0]])


def rot(a):
    return np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])


def variant(data: dict, torque: float = TORQUE, k_cs=K_C, points: int = 18) -> dict:
    """The YAML document ``data`` (three-phalanx.yaml) with a torque actuator on the motor,
    the motor joint's return spring, frictionless contacts, one mechanism per k_c and a
    torque sweep from 0 to ``torque``."""
    d = copy.deepcopy(data)
    lk = d["linkage"]
    lk["actuator"] = {"kind": "torque", "joint": "motor"}
    lk["joints"]["motor"]["stiffness"] = MOTOR_SPRING
    for c in lk["contacts"].values():
        c["model"] = "frictionless"
    d["mechanisms"] = {f"k{k:.0e}".replace("+", ""): {"contacts": {c: {"stiffness": f"{k:g} N/m"}
                                                                   for c in lk["contacts"]}}
                       for k in k_cs}
    d["sweep"] = {"start": "0 N*m", "stop": f"{torque!r} N*m", "points": points}
    d["qsm"] = {"steps": ["1e-3 N*m"]}
    return d


# -- the formula, numpy on the YAML geometry --------------------------------------------------
def _floats(f: dict) -> dict:
    """The exact ``sympy_linkage.finger`` numbers as floats (points as numpy vectors)."""
    def num(x):
        return np.array(x, dtype=float).reshape(-1) if hasattr(x, "shape") else float(x)
    out = {"points": {b: {p: num(v) for p, v in pts.items()} for b, pts in f["points"].items()}}
    for key in ("joints", "springs", "contacts"):
        out[key] = {name: {k: (v if k in ("a", "b", "body", "model", "ends") else num(v))
                           for k, v in item.items()} for name, item in f[key].items()}
    for s in out["springs"].values():
        s["ends"] = [(b, num(p)) for b, p in s["ends"]]
    out["actuator"] = {k: (v if k in ("kind", "joint") else float(v)) for k, v in f["actuator"].items()}
    return out


class Finger:
    """The three-phalanx finger in absolute body angles (float), from ``sympy_linkage.finger``."""

    # (loop, body, from point, to point, sign): sum sign R(phi_body)(to - from) = 0 per loop
    LOOPS = ((0, "crank_1", "O_1", "A_1", 1), (0, "coupler_1", "A_1", "B_1", 1),
             (0, "phalanx_1", "O_1", "O_2", -1), (0, "link_2", "O_2", "B_1", -1),
             (1, "link_2", "O_2", "A_2", 1), (1, "coupler_2", "A_2", "B_2", 1),
             (1, "phalanx_2", "O_2", "O_3", -1), (1, "phalanx_3", "O_3", "B_2", -1))
    BODIES = ("phalanx_1", "phalanx_2", "phalanx_3", "crank_1", "coupler_1", "link_2", "coupler_2")
    JOINT_OF = ("O_1", "O_2", "O_3")  # the phalanges' base joints

    def __init__(self, f: dict):
        self.f = _floats(f)
        P = self.f["points"]
        self.terms = []
        for loop, body, a, b, sign in self.LOOPS:
            pa = next(P[x][a] for x in P if a in P[x])
            pb = next(P[x][b] for x in P if b in P[x])
            self.terms.append((loop, self.BODIES.index(body), sign * (pb - pa)))

    def loops(self, phi):
        """The two vector loops [4] and their Jacobian [4, 7] w.r.t. the absolute angles."""
        F, J = np.zeros(4), np.zeros((4, 7))
        for loop, i, v in self.terms:
            w = rot(phi[i]) @ v
            F[2 * loop:2 * loop + 2] += w
            J[2 * loop:2 * loop + 2, i] += R90 @ w
        return F, J

    def close(self, phalanx_angles, steps=24):
        """Absolute angles of all bodies with the phalanges at ``phalanx_angles`` (absolute),
        by continuation from the drawing and Newton to round-off."""
        phi = np.zeros(7)
        free = [3, 4, 5, 6]
        for k in range(1, steps + 1):
            phi[:3] = np.asarray(phalanx_angles) * k / steps
            for _ in range(50):
                F, J = self.loops(phi)
                step = np.linalg.solve(J[:, free], -F)
                phi[free] += step
                if np.abs(step).max() < 1e-15:
                    break
        assert np.abs(self.loops(phi)[0]).max() < 1e-15
        return phi

    def joints_world(self, phi):
        """World positions of O_1, O_2, O_3 for the absolute phalanx angles phi[:3]."""
        P = self.f["points"]
        O = [P["phalanx_1"]["O_1"]]
        O.append(O[0] + rot(phi[0]) @ (P["phalanx_1"]["O_2"] - P["phalanx_1"]["O_1"]))
        O.append(O[1] + rot(phi[1]) @ (P["phalanx_2"]["O_3"] - P["phalanx_2"]["O_2"]))
        return O

    def X(self, phi, body, p):
        i = SL.PHALANGES.index(body)
        O = self.joints_world(phi)
        return O[i] + rot(phi[i]) @ (p - self.f["points"][body][self.JOINT_OF[i]])

    def limiting(self):
        """Absolute phalanx angles [3] with every object point on its phalanx's contact line
        (the foot on the segment), phalanx by phalanx from the base."""
        phi = np.zeros(3)
        for c in CONTACTS:
            ct = self.f["contacts"][c]
            i = SL.PHALANGES.index(ct["body"])
            Oi = self.joints_world(phi)[i]
            pivot = self.f["points"][ct["body"]][self.JOINT_OF[i]]
            # n_w . (X_o - x) = 0 with n_w = R(phi) n, X_o = O_i + R(phi)(o - pivot):
            # n . R(-phi)(x - O_i) = n . (o - pivot), i.e. r cos(beta - phi - nu) = c.
            w = ct["x"] - Oi
            r, beta = math.hypot(*w), math.atan2(w[1], w[0])
            nu = math.atan2(ct["n"][1], ct["n"][0])
            c0 = float(ct["n"] @ (ct["o"] - pivot))
            for s in (1.0, -1.0):
                phi[i] = beta - nu + s * math.acos(c0 / r)
                foot = (rot(phi[i]) @ ct["t"]) @ (ct["x"] - self.X(phi, ct["body"], ct["o"]))
                if 0.0 <= foot <= ct["length"]:
                    break
            else:
                raise AssertionError(f"{c}: the object point is out of its segment's reach")
        return phi

    def formula(self, torque):
        """(f [3] normal forces [N], compressive positive; theta [3] phalanx joint angles and
        the motor angle [rad] of the limiting configuration)."""
        ph = self.limiting()
        phi = self.close(ph)
        C = np.tril(np.ones((3, 3)))          # absolute phalanx angles = C theta
        theta = np.linalg.solve(C, ph)
        F, Jl = self.loops(phi)
        dfree = -np.linalg.solve(Jl[:, 3:], Jl[:, :3]) @ C   # d(crank, couplers, link)/d theta
        grad_motor = dfree[0]                 # the motor angle is crank_1's absolute angle
        T_inv = np.vstack([grad_motor, [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
        T = np.linalg.inv(T_inv)
        O = self.joints_world(ph)
        J = np.zeros((3, 3))
        for row, c in enumerate(CONTACTS):
            ct = self.f["contacts"][c]
            i = SL.PHALANGES.index(ct["body"])
            n_w = rot(ph[i]) @ ct["n"]
            for j in range(i + 1):
                J[row, j] = n_w @ (R90 @ (ct["x"] - O[j]))
        t = np.zeros(3)
        motor = self.f["joints"]["motor"]
        t[0] = torque - motor["k"] * (phi[3] - motor["rest"])
        for name, j in self.f["joints"].items():
            assert name == "motor" or j["k"] == 0.0, "the formula holds joint springs at the motor only"
        for s in self.f["springs"].values():
            (ba, pa), (bb, pb) = s["ends"]
            ia, ib = SL.PHALANGES.index(ba), SL.PHALANGES.index(bb)
            assert ib == ia + 1, "a return spring spans one phalanx joint"
            Xa, Xb = self.X(ph, ba, pa), self.X(ph, bb, pb)
            length = math.hypot(*(Xb - Xa))
            dl = (Xb - Xa) / length @ (R90 @ (Xb - O[ib]))    # d length / d theta_ib
            t[ib] += -s["k"] * (length - s["l0"]) * dl
        f = np.linalg.solve(J.T, np.linalg.solve(T.T, t))
        return f, np.append(theta, phi[3])


# -- the KSM ------------------------------------------------------------------------------------
def ksm_forces(path):
    """{k_c: (normal forces [3], compressive positive [N], final state mask, q by joint name,
    sweep rows)} at the final torque of each mechanism of the variant config at ``path``,
    or {k_c: the exception} where the KSM fails."""
    from core.linkage_config import load_linkage_config
    from core.model.linkage import api as lapi
    from core.model.linkage import ksm as lksm
    from core.model.linkage.kinematics import configure
    from core.model.linkage.statics import contact_force

    from core.model.errors import EquilibriumNotFound, WorkspaceExit

    cfg = load_linkage_config(path)
    out = {}
    for cl in cfg.mechanisms.values():
        lk = cl.linkage
        try:
            rows = lapi.ksm_rows(lk, cl.q_closed, cl.mode_sign, cfg.sweep.grid())
        except (EquilibriumNotFound, WorkspaceExit) as exc:
            out[float(lk.ct_k[0])] = exc
            continue
        r = rows[-1]
        m = lk.tj_parent.shape[0]
        mask = int(r[lksm.R_STATE])
        wk = lapi.start_work(lk, r[lksm.R_Q:lksm.R_Q + m], [(mask >> c) & 1 for c in range(3)])
        assert configure(lk, wk, np.ascontiguousarray(r[lksm.R_Q:lksm.R_Q + m][lk.psi_idx]), cl.mode_sign)
        f = np.array([-contact_force(lk, wk, c)[1] for c in range(3)])
        psi = dict(zip(cl.names.tree_joints, wk.q))
        out[float(lk.ct_k[0])] = (f, mask, psi, rows)
    return out


def table(workdir, torque=TORQUE, k_cs=K_C):
    """Rows (k_c, f_KSM [3], state mask, q by joint name, relative error [3]; or k_c and the
    KSM's exception), the formula's forces and its grasp (theta_1..3, motor [rad])."""
    with open(CONFIG) as fh:
        data = yaml.safe_load(fh)
    d = variant(data, torque, k_cs)
    path = Path(workdir) / "three-phalanx-torque.yaml"
    path.write_text(yaml.safe_dump(d, sort_keys=False))
    f_ref, grasp = Finger(SL.finger(d)).formula(torque)
    rows = []
    for k, got in sorted(ksm_forces(path).items()):
        if isinstance(got, Exception):
            rows.append(dict(k_c=k, failed=got))
            continue
        f, mask, q, _ = got
        rows.append(dict(k_c=k, f=f, mask=mask, q=q, err=np.abs(f - f_ref) / np.abs(f_ref)))
    return rows, f_ref, grasp


def format_table(rows, f_ref, torque=TORQUE) -> str:
    lines = [f"three-phalanx finger, torque actuator {torque} N*m (motor return spring {MOTOR_SPRING}), "
             "frictionless contacts; normal forces [N], compressive positive",
             f"{'k_c [N/m]':>10} {'state':>5} " + " ".join(f"{'f_KSM ' + c:>13}" for c in CONTACTS)
             + " " + " ".join(f"{'rel.err ' + c:>11}" for c in CONTACTS)]
    for r in rows:
        if "failed" in r:
            lines.append(f"{r['k_c']:10.0e}   KSM failed ({type(r['failed']).__name__}: {r['failed']})")
            continue
        lines.append(f"{r['k_c']:10.0e} {r['mask']:5d} " + " ".join(f"{x:13.9f}" for x in r["f"])
                     + " " + " ".join(f"{e:11.2e}" for e in r["err"]))
    ok = [r for r in rows if "failed" not in r]
    if len(ok) >= 2:   # f(k) = f_inf + a / k through the two stiffest that converged
        (k1, f1), (k2, f2) = [(r["k_c"], r["f"]) for r in ok[-2:]]
        ext = (k2 * f2 - k1 * f1) / (k2 - k1)
        lines.append(f"{'1/k extr.':>10} {'':5} " + " ".join(f"{x:13.9f}" for x in ext) + " "
                     + " ".join(f"{e:11.2e}" for e in np.abs(ext - f_ref) / np.abs(f_ref)))
    lines.append(f"{'formula':>10} {'':5} " + " ".join(f"{x:13.9f}" for x in f_ref)
                 + "   (f = J^-T T^-T t at the limiting grasp)")
    return "\n".join(lines)


def main(argv=None) -> int:
    with tempfile.TemporaryDirectory() as tmp:
        rows, f_ref, grasp = table(tmp, k_cs=K_C)
    print(format_table(rows, f_ref))
    print("limiting grasp: theta_1..3, motor [deg] =", " ".join(f"{math.degrees(x):.6f}" for x in grasp))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
