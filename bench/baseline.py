"""Plain scalar-Python baselines: what one would write without compiled kernels.

The paper's finger (Sects. 3.2-3.3) written once more with ``math`` on Python
floats, for the benchmark only: the QSM step (kinematics, K_M, T, contact
rule) and the static residual S for ``scipy.optimize.root``. The product never
imports this module; ``bench.__main__`` checks it against the compiled model
before timing it. Units as in ``core.model``: [m], [rad], [N*m].
"""
from __future__ import annotations

import math

from core.model import design as d


class PlainFinger:
    """The design's constants as Python floats, and the model in scalar Python."""

    def __init__(self, p):
        p = [float(v) for v in p]
        self.a, self.b, self.c, self.d = p[d.I_A], p[d.I_B], p[d.I_C], p[d.I_D]
        self.r1, self.d1, self.l = p[d.I_R1], p[d.I_D1], p[d.I_L]
        self.alpha, self.beta, self.gamma, self.phi = p[d.I_ALPHA], p[d.I_BETA], p[d.I_GAMMA], p[d.I_PHI]
        self.l_p, self.m, self.th_pc = p[d.I_LP], p[d.I_M], p[d.I_THPC]
        self.k_p, self.k_1, self.k_rho = p[d.I_KP], p[d.I_K1], p[d.I_KRHO]
        self.k_lam = (p[d.I_K2], p[d.I_K3], p[d.I_K4])
        self.lam0 = (p[d.I_TH20], p[d.I_TH30], p[d.I_TH40])
        self.psi0 = (p[d.I_THP0], p[d.I_TH10])
        self.k_c = (p[d.I_KCP], p[d.I_KCQ])
        self.anchor = ((p[d.I_XPC], p[d.I_YPC]), (p[d.I_XQC], p[d.I_YQC]))
        a, b, c, dd = self.a, self.b, self.c, self.d
        r_lo, r_hi = max(abs(c - b), abs(a - dd)), min(b + c, a + dd)
        self.th_1_range = tuple(math.acos(min(1.0, max(-1.0, (a * a + dd * dd - r * r) / (2 * a * dd))))
                                for r in (r_lo, r_hi))

    # --- four-bar, Eqs. (12)-(13) ---------------------------------------------
    def four_bar(self, th_1):
        a, b, c, d_ = self.a, self.b, self.c, self.d
        r = math.sqrt(a * a + d_ * d_ - 2 * a * d_ * math.cos(th_1))
        th_2 = math.acos((r * r + a * a - d_ * d_) / (2 * a * r)) + math.acos((b * b + r * r - c * c) / (2 * b * r))
        th_3 = math.acos((b * b + c * c - r * r) / (2 * b * c))
        th_4 = math.acos((r * r + c * c - b * b) / (2 * c * r)) + math.acos((d_ * d_ + r * r - a * a) / (2 * d_ * r))
        return r, th_2, th_3, th_4

    def kinematics(self, th_p, th_1, l_q):
        """Everything Section 2 needs at psi, as nested tuples (None outside the workspace)."""
        lo, hi = self.th_1_range
        if not lo < th_1 < hi:
            return None
        a, b, c, d_ = self.a, self.b, self.c, self.d
        r, th_2, th_3, th_4 = self.four_bar(th_1)
        s1, c1 = math.sin(th_1), math.cos(th_1)
        s12, c12 = math.sin(th_1 + th_2), math.cos(th_1 + th_2)
        s123, c123 = math.sin(th_1 + th_2 + th_3), math.cos(th_1 + th_2 + th_3)
        m11, m12, m21, m22 = b * s12 - c * s123, -c * s123, -b * c12 + c * c123, c * c123
        q1, q2 = -(-a * s1 + b * s12 - c * s123), -(a * c1 - b * c12 + c * c123)
        det = m11 * m22 - m12 * m21
        g2, g3 = (q1 * m22 - m12 * q2) / det, (m11 * q2 - m21 * q1) / det
        g = (g2, g3, -1.0 - g2 - g3)
        # Second derivatives of the closed form through r(th_1).
        dr = a * d_ * s1 / r
        ddr = (a * d_ * c1 - dr * dr) / r

        def ratio(X, K):
            u_r = 1 / (2 * X) - K / (2 * X * r * r)
            return r / (2 * X) + K / (2 * X * r), u_r * dr, K / (X * r ** 3) * dr * dr + u_r * ddr

        def acos_dd(u, du, ddu):
            w = 1.0 - u * u
            return -ddu / math.sqrt(w) - u * du * du / (w * math.sqrt(w))

        uC = ((b * b + c * c - r * r) / (2 * b * c), -r * dr / (b * c), -(dr * dr + r * ddr) / (b * c))
        dg = (acos_dd(*ratio(a, a * a - d_ * d_)) + acos_dd(*ratio(b, b * b - c * c)), acos_dd(*uC),
              acos_dd(*ratio(c, c * c - b * b)) + acos_dd(*ratio(d_, d_ * d_ - a * a)))
        # Actuator, Eqs. (14)-(15), and the Hessian of rho.
        r1, d1, l = self.r1, self.d1, self.l
        tp, t1 = th_p - self.alpha + self.gamma, th_1 - self.beta
        cp, sp, ct, st = math.cos(tp), math.sin(tp), math.cos(t1), math.sin(t1)
        cd, sd = math.cos(tp - t1), math.sin(tp - t1)
        q = r1 * r1 + d1 * d1 + l * l + 2 * d1 * r1 * ct - 2 * r1 * l * cp - 2 * d1 * l * cd
        q_p, q_1 = 2 * r1 * l * sp + 2 * d1 * l * sd, -2 * d1 * r1 * st - 2 * d1 * l * sd
        q_pp, q_p1, q_11 = 2 * r1 * l * cp + 2 * d1 * l * cd, -2 * d1 * l * cd, -2 * d1 * r1 * ct + 2 * d1 * l * cd
        rho = math.sqrt(q)
        H = (l / rho * (r1 * sp + d1 * sd), -d1 / rho * (r1 * st + l * sd))
        hp, h1 = q_p / (2 * rho), q_1 / (2 * rho)
        dH = ((q_pp / (2 * rho) - hp * hp / rho, q_p1 / (2 * rho) - hp * h1 / rho),
              (q_p1 / (2 * rho) - hp * h1 / rho, q_11 / (2 * rho) - h1 * h1 / rho))
        # Contacts, Eqs. (16)-(18): x, J (2x2, columns th_p, th_1), dJ[r][q] (2-vectors), frames.
        th_q = th_2 + self.phi - math.pi
        eta, deta = g[0], dg[0]
        lp, m = self.l_p, self.m
        c0, s0 = math.cos(th_p), math.sin(th_p)
        cs, ss = math.cos(th_p + th_q), math.sin(th_p + th_q)
        x = ((lp * c0, lp * s0), (m * c0 + l_q * cs, m * s0 + l_q * ss))
        J = (((-lp * s0, 0.0), (lp * c0, 0.0)),
             ((-m * s0 - l_q * ss, -l_q * eta * ss), (m * c0 + l_q * cs, l_q * eta * cs)))
        z = (0.0, 0.0)
        cross = (-l_q * eta * cs, -l_q * eta * ss)
        dJ = (((-lp * c0, -lp * s0), z, z, z),
              ((-m * c0 - l_q * cs, -m * s0 - l_q * ss), cross, cross,
               (-l_q * eta * eta * cs - l_q * deta * ss, -l_q * eta * eta * ss + l_q * deta * cs)))
        frames = ((th_p, (1.0, 0.0)), (th_p + th_q, (1.0, eta)))
        return (th_2, th_3, th_4), g, dg, rho, H, dH, x, J, dJ, frames

    # --- statics and stiffness, Eqs. (21)-(25) ----------------------------------
    def residual(self, th_p, th_1, rho0, state, l_q):
        """S(psi, rho0) = tau_psi + G^T tau_lambda + H^T tau_rho - J^T f [N*m] (None outside)."""
        kin = self.kinematics(th_p, th_1, l_q)
        if kin is None:
            return None
        lam, g, _, rho, H, _, x, J, _, _ = kin
        tau_l = sum(k * (v - v0) * gk for k, v, v0, gk in zip(self.k_lam, lam, self.lam0, g))
        tau_rho = self.k_rho * (rho - rho0)
        S0 = self.k_p * (th_p - self.psi0[0]) + H[0] * tau_rho
        S1 = self.k_1 * (th_1 - self.psi0[1]) + tau_l + H[1] * tau_rho
        for i in range(state):
            fx = -self.k_c[i] * (x[i][0] - self.anchor[i][0])
            fy = -self.k_c[i] * (x[i][1] - self.anchor[i][1])
            S0 -= J[i][0][0] * fx + J[i][1][0] * fy
            S1 -= J[i][0][1] * fx + J[i][1][1] * fy
        return S0, S1

    def transmission(self, th_p, th_1, rho0, state, l_q):
        """T = K_M^-1 k_rho H^T [rad/m] (None outside the workspace)."""
        kin = self.kinematics(th_p, th_1, l_q)
        if kin is None:
            return None
        lam, g, dg, rho, H, dH, x, J, dJ, frames = kin
        tau_rho = self.k_rho * (rho - rho0)
        K = [[self.k_p, 0.0], [0.0, self.k_1]]
        for k, v, v0, gk, dgk in zip(self.k_lam, lam, self.lam0, g, dg):
            K[1][1] += k * gk * gk + k * (v - v0) * dgk
        for i in range(2):
            for j in range(2):
                K[i][j] += dH[i][j] * tau_rho + self.k_rho * H[i] * H[j]
        for i in range(state):
            kc = self.k_c[i]
            ang, da = frames[i]
            c, s = math.cos(ang), math.sin(ang)
            fx = -kc * (x[i][0] - self.anchor[i][0])
            fy = -kc * (x[i][1] - self.anchor[i][1])
            ft, fn = c * fx + s * fy, -s * fx + c * fy
            Ji = J[i]
            for r in range(2):
                jt_r, jn_r = c * Ji[0][r] + s * Ji[1][r], -s * Ji[0][r] + c * Ji[1][r]
                for q in range(2):
                    d2 = dJ[i][2 * r + q]
                    djt, djn = c * d2[0] + s * d2[1], -s * d2[0] + c * d2[1]
                    jt_q, jn_q = c * Ji[0][q] + s * Ji[1][q], -s * Ji[0][q] + c * Ji[1][q]
                    K[r][q] += (-(djt + jn_r * da[q]) * ft - jt_r * (fn * da[q] - kc * jt_q)
                                - (djn - jt_r * da[q]) * fn - jn_r * (-ft * da[q] - kc * jn_q))
        b0, b1 = self.k_rho * H[0], self.k_rho * H[1]
        det = K[0][0] * K[1][1] - K[0][1] * K[1][0]
        return (K[1][1] * b0 - K[0][1] * b1) / det, (K[0][0] * b1 - K[1][0] * b0) / det

    # --- contact rule of Sect. 3.3.1 and the QSM step of Sect. 3.3.3 -------------
    def contact_rule(self, th_p, th_1):
        if th_p - self.th_pc < 0.0:
            return 0
        th_q = self.four_bar(th_1)[1] + self.phi - math.pi
        xq, yq = self.anchor[1]
        th_qc = math.atan2(yq - self.m * math.sin(th_p), xq - self.m * math.cos(th_p)) - th_p
        e = th_q - th_qc
        return 1 if math.atan2(math.sin(e), math.cos(e)) < 0.0 else 2

    def qsm_step(self, th_p, th_1, rho0, drho0, state, l_q):
        """One paper QSM step: (th_p, th_1, state, l_q) after psi += T drho0 and the contact test."""
        T = self.transmission(th_p, th_1, rho0, state, l_q)
        if T is None:
            raise ValueError(f"th_1 = {th_1} outside the four-bar workspace")
        th_p, th_1 = th_p + T[0] * drho0, th_1 + T[1] * drho0
        new_state = self.contact_rule(th_p, th_1)
        if new_state != state and new_state == 2:
            xq, yq = self.anchor[1]
            l_q = math.hypot(xq - self.m * math.cos(th_p), yq - self.m * math.sin(th_p))
        return th_p, th_1, new_state, l_q

    def qsm_sweep(self, rho0s, th_p, th_1, state, l_q):
        """The paper's QSM along ``rho0s`` from an equilibrium: list of (th_p, th_1, state, l_q)."""
        out = [(th_p, th_1, state, l_q)]
        for k in range(1, len(rho0s)):
            th_p, th_1, state, l_q = self.qsm_step(th_p, th_1, rho0s[k - 1], rho0s[k] - rho0s[k - 1], state, l_q)
            out.append((th_p, th_1, state, l_q))
        return out


def scipy_ksm(finger: PlainFinger, rows, residual=None, xtol=1e-11):
    """scipy.optimize.root (MINPACK hybr, finite-difference Jacobian) at each grid row.

    Warm-started as the compiled KSM is: from the previous solution plus the
    tangent predictor T drho0. The contact state and l_q of each point are the
    exact KSM's (``rows`` in the ``ksm.C_*`` layout), so both solve the same
    equilibria. ``residual(th_p, th_1, rho0, state, l_q)`` defaults to the
    plain-Python S. Returns the list of solutions (th_p, th_1).
    """
    from scipy.optimize import root

    residual = residual or finger.residual
    prev = (rows[0][1], rows[0][2])
    out = [prev]
    for k in range(1, len(rows)):
        rho_prev, rho0, state, l_q = rows[k - 1][0], rows[k][0], int(rows[k][3]), rows[k][4]
        T = finger.transmission(prev[0], prev[1], rho_prev, state, l_q)
        guess = (prev[0] + T[0] * (rho0 - rho_prev), prev[1] + T[1] * (rho0 - rho_prev))
        sol = root(lambda v: residual(v[0], v[1], rho0, state, l_q), guess, method="hybr",
                   options={"xtol": xtol})
        prev = (float(sol.x[0]), float(sol.x[1]))
        out.append(prev)
    return out
