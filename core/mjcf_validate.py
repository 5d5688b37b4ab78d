"""The KSM's equilibria checked against MuJoCo's statics of the exported model (``core.mjcf``).

MuJoCo follows the sweep on its own: one model of the mechanism is exported
with every contact present (springs off), and along a coarse grid of the
command each point is MuJoCo's static equilibrium warm-started from the
previous one. At an equilibrium the generalized force of the model
(``qfrc_passive + qfrc_actuator``: joint, tendon and contact springs, the
motor) is balanced by the loop constraints, whose residual and Jacobian are
MuJoCo's too (the cut joints' site positions and ``mj_jacSite``):

    -F(x) + J(x)^T mu = 0,   g(x) = 0 (the x, y gap of each cut joint),

x the hinges' qpos and the sliders of the established frictionless contacts,
solved by Newton on (x, mu) (``equilibrium``); the Jacobian of the first
equation is a central difference of MuJoCo's forces (the root, where
MuJoCo's residual vanishes, does not depend on it). The first point starts
from the KSM's q perturbed by ``START_SPREAD`` on every hinge (so the loops
start open and MuJoCo closes them), in the KSM's contact state there.

The contact rule is evaluated on MuJoCo's geometry and forces, not copied
from the KSM (``Engine.event_values``): an unestablished contact's event value
is the depth of the object point behind the phalanx's contact line (the line
from sites ``line.<c>.o``, ``.end``, its normal from the phalanx's pose), and
it is established where the depth crosses 0 with the foot on the segment; an
established contact's is its spring's normal force / k_c (the tendon's force
k_c (x_c - x)), and it is released where that force turns tensile. A
crossing between two equilibria is located by Illinois regula falsi on
MuJoCo's equilibria, the contact switched there (its tendon's stiffness, a
stick contact's site placed at the material point of the line at the object
point's distance from the line's origin), and the sweep goes on from there.

Dynamic relaxation (``mj_step`` with damping) is not used: MuJoCo's soft
equality constraints would leave a loop violation set by the solver's
impedance, not by the statics. ``finger validate CONFIG --engine mujoco``
writes the columns as ``validate_<mechanism>.parquet`` (``cli/validate.py``).
"""
from __future__ import annotations

import numpy as np

from core.mjcf import export_mjcf, slider_qposadr, tree_joint_qposadr
from core.model.linkage import ksm
from core.model.linkage import points as lpoints
from core.model.linkage.api import ksm_rows, statics_at
from core.model.linkage.arrays import FRICTIONLESS, PRISMATIC, STICK, TORQUE

START_SPREAD = 1e-2   # [rad] standard deviation of the first start's offset from the KSM q
FD_STEP = 1e-6        # [rad] or [m]: central-difference step of the force Jacobian
MAX_NEWTON = 60
MAX_STEP = 0.1        # [rad] largest Newton step on q: a longer one can jump to the other assembly mode
STEP_TOL = 1e-14      # [rad] or [m]: a Newton step this small is round-off, the point converged
EVENT_TOL = 1e-13     # event bracket width, relative to the sweep's range
EVENT_VALUE_TOL = 1e-15  # |g_c| this small, relative to the length scale, is a located event
MAX_HALVINGS = 12     # a failed step is retried from halfway this many times
ENERGY_FLOOR = 1e-15  # V below this fraction of the sweep's largest is rounding: rel_dV is NaN


#: The unit of each command column (``core.linkage_config.COMMANDS``), SI.
COMMAND_UNIT = {"rho0": "m", "angle0": "rad", "torque": "N*m"}


class EngineNotConverged(RuntimeError):
    """MuJoCo's equilibrium was not found at a command (Newton did not converge)."""


class Engine:
    """MuJoCo's model of one mechanism: its statics at a command and contact state, its
    contact rule evaluated on its own geometry. Coordinates x: the hinges' qpos in the
    tool's q order, then the sliders of the established frictionless contacts."""

    def __init__(self, mujoco, compiled, u: float):
        self.mj, self.compiled = mujoco, compiled
        lk, names = compiled.linkage, compiled.names
        self.lk = lk
        self.model = mujoco.MjModel.from_xml_string(export_mjcf(compiled, u))
        assert self.model.nq == self.model.nv  # hinges and slides: qpos index = dof index
        self.data = mujoco.MjData(self.model)
        md = self.model
        self.hinges = tree_joint_qposadr(md, compiled)
        self.sliders = slider_qposadr(md, compiled)
        self.cuts = [(md.site(f"cut.{j}.a").id, md.site(f"cut.{j}.b").id) for j in names.cut_joints]
        C = lk.ct_body.shape[0]
        cn = names.contacts
        self.line = [(md.site(f"line.{n}.o").id, md.site(f"line.{n}.end").id) for n in cn]
        self.site = [md.site(f"contact.{n}").id for n in cn]
        self.obj = [md.site(f"object.{n}").id for n in cn]
        self.tendon = [md.tendon(f"contact.{n}").id for n in cn]
        self.phalanx = [md.body(names.bodies[int(lk.ct_body[c])]).id for c in range(C)]
        self.state = np.zeros(C, np.int64)
        self.jp = np.zeros((2, 3, md.nv))
        self.set_command(u)

    # --- the model's command and contact state -------------------------------------------
    def set_command(self, u: float):
        lk, md = self.lk, self.model
        self.u = float(u)
        kind = int(lk.act_kind[0])
        if kind == TORQUE:
            self.data.ctrl[:] = u
            return
        t = md.tendon("actuator").id
        md.tendon_lengthspring[t] = u if kind == PRISMATIC else u - lk.w0[int(lk.act_index[0])]

    def active(self) -> np.ndarray:
        """qpos indices of x."""
        extra = [self.sliders[c] for c in sorted(self.sliders) if self.state[c]]
        return np.concatenate([self.hinges, np.array(extra, int)]).astype(int)

    def switch(self, c: int):
        """Establish or release contact c at the configuration ``data`` holds."""
        lk, md, d = self.lk, self.model, self.data
        if self.state[c]:
            self.state[c] = 0
            md.tendon_stiffness[self.tendon[c]] = 0.0
            return
        self.state[c] = 1
        md.tendon_stiffness[self.tendon[c]] = lk.ct_k[c]
        o, t, _ = self.axes(c)
        xc = d.site_xpos[self.obj[c]][:2]
        if lk.ct_model[c] == FRICTIONLESS:
            d.qpos[self.sliders[c]] = t @ (xc - o)  # the slider at the object point's foot
        else:
            dist = float(np.hypot(*(xc - o)))
            self.place_site(c, lk.ct_o[c] + dist * lk.ct_t[c])
        self.mj.mj_forward(md, d)

    def place_site(self, c: int, xy):
        """Contact c's site at the material point xy of its phalanx [m, body frame]."""
        s = self.site[c]
        self.model.site_pos[s, :2] = xy
        self.model.site_sameframe[s] = 0  # a site compiled at the body's origin ignores site_pos

    def contact_points(self) -> np.ndarray:
        """[C, 2] each stick contact's material point in its phalanx's frame [m] (the site's)."""
        return np.array([self.model.site_pos[s, :2] for s in self.site])

    # --- MuJoCo's statics ------------------------------------------------------------------
    def set(self, x):
        d = self.data
        d.qpos[self.active()] = x
        d.qvel[:] = 0.0
        self.mj.mj_forward(self.model, d)

    def x(self) -> np.ndarray:
        return self.data.qpos[self.active()].copy()

    def force(self, x) -> np.ndarray:
        self.set(x)
        return (self.data.qfrc_passive + self.data.qfrc_actuator)[self.active()].copy()

    def constraints(self, x):
        """(g [2L], J [2L, len(x)]) at x: the cut joints' gaps and their Jacobian."""
        self.set(x)
        d, act = self.data, self.active()
        g, J = np.zeros(2 * len(self.cuts)), np.zeros((2 * len(self.cuts), act.size))
        for c, (a, b) in enumerate(self.cuts):
            self.mj.mj_jacSite(self.model, d, self.jp[0], None, a)
            self.mj.mj_jacSite(self.model, d, self.jp[1], None, b)
            g[2 * c:2 * c + 2] = (d.site_xpos[a] - d.site_xpos[b])[:2]
            J[2 * c:2 * c + 2] = (self.jp[0] - self.jp[1])[:2][:, act]
        return g, J

    def lagrangian_gradient(self, x, mu):
        g, J = self.constraints(x)
        return -self.force(x) + J.T @ mu, g, J

    def hessian(self, x, mu):
        n = x.size
        H = np.zeros((n, n))
        for k in range(n):
            e = np.zeros(n)
            e[k] = FD_STEP
            H[:, k] = (self.lagrangian_gradient(x + e, mu)[0]
                       - self.lagrangian_gradient(x - e, mu)[0]) / (2 * FD_STEP)
        return 0.5 * (H + H.T)

    # --- MuJoCo's geometry: the contact rule and forces ------------------------------------
    def axes(self, c: int):
        """(X_o, t, n): contact c's line origin [m], tangent and closing normal, from MuJoCo's
        sites and the phalanx's pose (the configuration ``data`` holds)."""
        d = self.data
        o, end = (d.site_xpos[s][:2] for s in self.line[c])
        t = (end - o) / np.hypot(*(end - o))
        R = d.xmat[self.phalanx[c]].reshape(3, 3)[:2, :2]
        return o.copy(), t, R @ self.lk.ct_n[c]

    def contact_force(self, c: int) -> tuple[float, float]:
        """(f_t, f_n) [N] of contact c's spring on the phalanx (f_n < 0 compressive)."""
        d = self.data
        _, t, n = self.axes(c)
        F = self.model.tendon_stiffness[self.tendon[c]] * (d.site_xpos[self.obj[c]] - d.site_xpos[self.site[c]])[:2]
        return float(t @ F), float(n @ F)

    def event_values(self) -> np.ndarray:
        """g_c per contact [m]: the depth of the object point behind the line (not established)
        or the normal force / k_c (established); a contact switches where g_c crosses 0 upwards."""
        g = np.zeros(len(self.line))
        for c in range(g.size):
            if self.state[c]:
                g[c] = self.contact_force(c)[1] / self.lk.ct_k[c]
            else:
                o, _, n = self.axes(c)
                g[c] = n @ (o - self.data.site_xpos[self.obj[c]][:2])
        return g

    def foot_on_segment(self, c: int) -> bool:
        o, t, _ = self.axes(c)
        s = t @ (self.data.site_xpos[self.obj[c]][:2] - o)
        tol = 1e-12 * self.lk.scale[0]
        return -tol <= s <= self.lk.ct_len[c] + tol


def equilibrium(st: Engine, x0):
    """MuJoCo's static equilibrium at st's command and state from x0:
    (x, mu, iterations, converged); ``st.data`` holds it."""
    x = np.asarray(x0, float).copy()
    L2 = 2 * len(st.cuts)
    mu = np.zeros(L2)
    m = st.hinges.size
    converged = False
    for it in range(1, MAX_NEWTON + 1):
        r, g, J = st.lagrangian_gradient(x, mu)
        H = st.hessian(x, mu)
        A = np.block([[H, J.T], [J, np.zeros((L2, L2))]])
        try:
            step = np.linalg.solve(A, -np.concatenate([r, g]))
        except np.linalg.LinAlgError:
            break
        if not np.all(np.isfinite(step)):
            break
        step *= min(1.0, MAX_STEP / max(np.max(np.abs(step[:m])), 1e-300))
        x += step[:x.size]
        mu += step[x.size:]
        if np.max(np.abs(step[:x.size])) < STEP_TOL:
            converged = True
            break
    st.set(x)
    return x, mu, it, converged


def residuals(st: Engine, x, mu) -> tuple[float, float]:
    """(max |force residual| / the torque scale, max |loop gap| [m])."""
    r, g, _ = st.lagrangian_gradient(x, mu)
    st.set(x)
    return float(np.max(np.abs(r))) / st.lk.scale[1], float(np.max(np.abs(g), initial=0.0))


def reduced_stiffness(st: Engine, x, mu) -> np.ndarray:
    """K_M = E^T H_c E: the sliders condensed out of MuJoCo's Hessian (H_c = H_qq - H_qs
    H_ss^-1 H_sq, exact for the free sliders), E = dq/dpsi on its constraint manifold."""
    lk = st.lk
    m = st.hinges.size
    H = st.hessian(x, mu)
    _, J = st.constraints(x)
    J = J[:, :m]
    Hc = H[:m, :m]
    if x.size > m:
        Hc = Hc - H[:m, m:] @ np.linalg.solve(H[m:, m:], H[m:, :m])
    psi, lam = lk.psi_idx, lk.lam_idx
    E = np.zeros((m, psi.size))
    E[psi, np.arange(psi.size)] = 1.0
    if lam.size:
        E[lam] = -np.linalg.solve(J[:, lam], J[:, psi])
    return E.T @ Hc @ E


def tangent(st: Engine, x, mu, u, du: float):
    """(dx, dmu) per du along MuJoCo's equilibrium path at (x, mu, u): the KKT matrix
    against the central difference of MuJoCo's force in the command (a predictor)."""
    L2 = 2 * len(st.cuts)
    h = 1e-6 * max(abs(du), 1e-300)
    st.set_command(u + h)
    f1 = st.force(x)
    st.set_command(u - h)
    f0 = st.force(x)
    st.set_command(u)
    _, J = st.constraints(x)
    H = st.hessian(x, mu)
    A = np.block([[H, J.T], [J, np.zeros((L2, L2))]])
    d = np.linalg.solve(A, np.concatenate([(f1 - f0) / (2 * h), np.zeros(L2)]))
    return d[:x.size], d[x.size:]


def is_stable(st: Engine, x, mu) -> bool:
    """Whether MuJoCo's equilibrium is a minimum of its energy on the loops (K_M > 0):
    what a damped relaxation would end in."""
    return bool(np.all(np.linalg.eigvalsh(reduced_stiffness(st, x, mu)) > 0.0))


def _solve_at(st: Engine, x0, u, mu0=None, u0=None):
    """MuJoCo's equilibrium at u from x0 (an equilibrium at u0, with multipliers mu0:
    then from the tangent's prediction, and it must be stable)."""
    x0 = np.asarray(x0, float)
    if mu0 is not None:
        st.set_command(u0)
        dx, _ = tangent(st, x0, mu0, u0, u - u0)
        x0 = x0 + dx * (u - u0)
    st.set_command(u)
    x, mu, it, ok = equilibrium(st, x0)
    if not ok or (mu0 is not None and not is_stable(st, x, mu)):
        raise EngineNotConverged(f"MuJoCo's stable equilibrium not found at command {u!r}")
    st.set(x)
    return x, mu, it


def _locate(st: Engine, c, a_end, b_end, tol):
    """The command where g_c crosses 0 on MuJoCo's equilibria between the bracket ends
    (u, x, mu, g_c) (Illinois); returns (u*, x*, mu*), ``st.data`` holding that equilibrium."""
    (a, xa, mua, ga), (b, xb, mub, gb) = a_end, b_end
    g_tol = EVENT_VALUE_TOL * st.lk.scale[0]
    for _ in range(200):
        if abs(b - a) <= tol or abs(gb) <= g_tol:
            break
        u = b - gb * (b - a) / (gb - ga)
        if not (min(a, b) < u < max(a, b)) or not np.isfinite(u):
            u = 0.5 * (a + b)
        near_b = abs(u - b) < abs(u - a)
        x, mu, _ = _solve_at(st, *((xb, u, mub, b) if near_b else (xa, u, mua, a)))
        gx = st.event_values()[c]
        if gx * gb < 0.0:
            a, ga, xa, mua = b, gb, xb, mub
        else:
            ga *= 0.5
        b, gb, xb, mub = u, gx, x, mu
    st.set_command(b)
    st.set(xb)
    return b, xb, mub


def measure(st: Engine, x, mu, iterations: int) -> dict:
    """What MuJoCo says at its equilibrium x: coordinates, residuals, energy (less a torque
    actuator's -u a), contact forces, K_M and the assembly mode's sign."""
    lk, md, d = st.lk, st.model, st.data
    res, gap = residuals(st, x, mu)
    st.mj.mj_energyPos(md, d)
    E = float(d.energy[0])
    if lk.act_kind[0] == TORQUE:
        E -= st.u * (d.ten_length[md.tendon("actuator").id] + lk.w0[int(lk.act_index[0])])
    forces = np.array([st.contact_force(c) for c in range(len(st.site))]).reshape(-1, 2)
    K = reduced_stiffness(st, x, mu)
    _, J = st.constraints(x)
    J = J[:, :st.hinges.size]
    det = np.linalg.det(J[:, lk.lam_idx]) if lk.lam_idx.size else 1.0
    return dict(q=x[:st.hinges.size].copy(), iterations=iterations, mask=_mask(st.state),
                force_residual=res, loop_gap=gap, energy=E, forces=forces, K=K, det=float(det))


def engine_sweep(mujoco, compiled, grid, first_row, seed: int = 0):
    """MuJoCo's own sweep along ``grid`` (module docstring): per grid point ``measure``'s
    dict, and its events [(contact, 'established' | 'released', command)]."""
    lk = compiled.linkage
    m, C = lk.tj_parent.shape[0], lk.ct_body.shape[0]
    tol = EVENT_TOL * abs(grid[-1] - grid[0])
    st = Engine(mujoco, compiled, grid[0])
    mask = int(first_row[ksm.R_STATE])
    pts = first_row[ksm.R_Q + m:].reshape(C, 2)
    st.set(first_row[ksm.R_Q:ksm.R_Q + m] + np.random.default_rng(seed).normal(0.0, START_SPREAD, m))
    for c in range(C):
        if (mask >> c) & 1:  # the KSM's state at the first point; every later switch is MuJoCo's
            st.switch(c)
            if lk.ct_model[c] == STICK:
                st.place_site(c, pts[c])
    x, mu, it = _solve_at(st, st.x(), grid[0])
    g_prev = st.event_values()
    points, events = [measure(st, x, mu, it)], []
    u_prev = grid[0]
    for u in grid[1:]:
        target, halvings = u, 0
        while True:
            try:
                xn, mun, it = _solve_at(st, x, target, mu, u_prev)
            except EngineNotConverged:
                halvings += 1
                if halvings > MAX_HALVINGS:
                    raise
                target = 0.5 * (u_prev + target)
                continue
            g_new = st.event_values()
            first = None
            for c in np.flatnonzero((g_prev < 0.0) & (g_new >= 0.0)):
                ue, xe, _ = _locate(st, c, (u_prev, x, mu, g_prev[c]),
                                    (target, xn, mun, g_new[c]), tol)
                if not st.state[c] and not st.foot_on_segment(c):
                    continue  # the line passed the object point off the segment
                if first is None or abs(ue - u_prev) < abs(first[1] - u_prev):
                    first = (int(c), ue, xe.copy())
            if first is None:
                st.set_command(target)
                st.set(xn)
                x, mu, g_prev, u_prev = xn, mun, g_new, target
                if target == u:
                    break
                target = u
                continue
            c, ue, xe = first
            st.set_command(ue)
            st.set(xe)
            released = bool(st.state[c])
            st.switch(c)
            events.append((c, "released" if released else "established", float(ue)))
            # The new state's equilibrium from the event's configuration (a released stick
            # contact with a tangential force left snaps to it).
            x, mu, _ = _solve_at(st, st.x(), ue)
            g_prev = st.event_values()
            if released:  # reached again only once its line has first left the object point
                g_prev[c] = max(g_prev[c], 0.0)
            u_prev, target = ue, u
        points.append(measure(st, x, mu, it))
    return points, events


def _mask(state) -> int:
    return int(sum(1 << c for c in range(len(state)) if state[c]))


def ksm_events(rows, C):
    """[(contact, 'established' | 'released', command)] of the KSM's event rows."""
    out, prev = [], int(rows[0, ksm.R_STATE])
    for row in rows:
        mask = int(row[ksm.R_STATE])
        if row[ksm.R_EVENT] == 1:
            for c in range(C):
                if ((mask ^ prev) >> c) & 1:
                    out.append((c, "established" if (mask >> c) & 1 else "released", float(row[ksm.R_U])))
        prev = mask
    return out


def paired_events(ksm_ev, engine_ev, names) -> list[dict]:
    """The KSM's and MuJoCo's events paired by contact and change, in order."""
    out, used = [], set()
    for c, change, u in ksm_ev:
        match = next((k for k, (c2, ch2, _) in enumerate(engine_ev)
                      if k not in used and c2 == c and ch2 == change), None)
        if match is not None:
            used.add(match)
        out.append(dict(contact=names[c], change=change, ksm=u,
                        mujoco=None if match is None else engine_ev[match][2]))
    for k, (c, change, u) in enumerate(engine_ev):
        if k not in used:
            out.append(dict(contact=names[c], change=change, ksm=None, mujoco=u))
    return out


def validate(mujoco, cfg, name: str, points: int = 11, seed: int = 0) -> tuple[dict, list[dict]]:
    """(columns name -> list of the comparison at ``points`` commands of the config's sweep,
    the events of the KSM and of MuJoCo paired: contact, change, ksm, mujoco [command unit])."""
    compiled = cfg.mechanisms[name]
    lk, names = compiled.linkage, compiled.names
    m, C = lk.tj_parent.shape[0], lk.ct_body.shape[0]
    grid = np.linspace(cfg.sweep.start, cfg.sweep.stop, points)
    all_rows = ksm_rows(lk, compiled.q_closed, compiled.mode_sign, grid)
    rows = all_rows[all_rows[:, ksm.R_EVENT] == 0]  # the grid's rows (not the event rows)
    derived = lpoints.evaluate(lk, rows, compiled.mode_sign)
    at = np.cumsum([0, *lpoints.layout(lk).values()])
    contact_col = at[list(lpoints.layout(lk)).index("contact")]
    engine_points, engine_ev = engine_sweep(mujoco, compiled, grid, rows[0], seed)
    cols: dict[str, list] = {k: [] for k in (
        cfg.command, "contact_state", "mujoco_contact_state", "newton_iterations",
        "force_residual", "loop_gap_m", "max_abs_dq_rad", "max_abs_df_N", "ksm_V_J",
        "mujoco_V_J", "abs_dV_J", "rel_dV", "max_rel_dK", "same_assembly_mode")}
    for j in names.tree_joints:
        cols[f"ksm_{j}_rad"], cols[f"mujoco_{j}_rad"] = [], []
    for cn in names.contacts:
        for side in ("ksm", "mujoco"):
            cols[f"{side}_f_t_{cn}_N"], cols[f"{side}_f_n_{cn}_N"] = [], []
    # Below this V vanishes to rounding (the finger moves unloaded): no relative difference.
    V_floor = ENERGY_FLOOR * float(np.max(np.abs(derived[:, 0])))
    for k, row in enumerate(rows):
        u, q_ksm = float(row[ksm.R_U]), row[ksm.R_Q:ksm.R_Q + m]
        e = engine_points[k]
        mask = int(row[ksm.R_STATE])
        state = np.array([(mask >> c) & 1 for c in range(C)], np.int64)
        K_tool = statics_at(lk, q_ksm, state, row[ksm.R_Q + m:].reshape(C, 2), u, compiled.mode_sign)[2]
        V = float(derived[k, 0])
        f_tool = derived[k, contact_col:contact_col + 5 * C].reshape(C, 5)[:, 2:4]
        cols[cfg.command].append(u)
        cols["contact_state"].append(mask)
        cols["mujoco_contact_state"].append(e["mask"])
        cols["newton_iterations"].append(e["iterations"])
        cols["force_residual"].append(e["force_residual"])
        cols["loop_gap_m"].append(e["loop_gap"])
        cols["max_abs_dq_rad"].append(float(np.max(np.abs(e["q"] - q_ksm))))
        cols["max_abs_df_N"].append(float(np.max(np.abs(e["forces"] - f_tool), initial=0.0)))
        cols["ksm_V_J"].append(V)
        cols["mujoco_V_J"].append(e["energy"])
        cols["abs_dV_J"].append(abs(e["energy"] - V))
        cols["rel_dV"].append(abs(e["energy"] - V) / abs(V) if abs(V) > V_floor else float("nan"))
        cols["max_rel_dK"].append(float(np.max(np.abs(e["K"] - K_tool)) / np.max(np.abs(K_tool))))
        cols["same_assembly_mode"].append(bool(compiled.mode_sign == 0 or e["det"] * compiled.mode_sign > 0))
        for i, j in enumerate(names.tree_joints):
            cols[f"ksm_{j}_rad"].append(float(q_ksm[i]))
            cols[f"mujoco_{j}_rad"].append(float(e["q"][i]))
        for c, cn in enumerate(names.contacts):
            for side, f in (("ksm", f_tool), ("mujoco", e["forces"])):
                cols[f"{side}_f_t_{cn}_N"].append(float(f[c, 0]))
                cols[f"{side}_f_n_{cn}_N"].append(float(f[c, 1]))
    return cols, paired_events(ksm_events(all_rows, C), engine_ev, names.contacts)


def largest_differences(cols: dict, events: list[dict]) -> dict:
    """The largest MuJoCo - KSM differences of a comparison (``validate``'s output): angles
    [rad], contact forces [N], relative energy, loop gap [m], K_M (relative), events [command
    unit] (NaN: an event one side has and the other not); and whether the states agree."""
    du = [abs(e["mujoco"] - e["ksm"]) if e["mujoco"] is not None and e["ksm"] is not None
          else float("nan") for e in events]
    return dict(
        dq_rad=max(cols["max_abs_dq_rad"]), df_N=max(cols["max_abs_df_N"]),
        dV_rel=float(np.nanmax(np.r_[cols["rel_dV"], 0.0])), dV_J=max(cols["abs_dV_J"]),
        loop_gap_m=max(cols["loop_gap_m"]), dK_rel=max(cols["max_rel_dK"]),
        d_event=max(du, default=0.0) if not np.any(np.isnan(du)) else float("nan"),
        events=len(events),
        same_states=cols["contact_state"] == cols["mujoco_contact_state"])


def summary(cols: dict, events: list[dict]) -> str:
    """One line of ``largest_differences``."""
    d = largest_differences(cols, events)
    return (f"{len(cols['contact_state'])} points: max |dq| {d['dq_rad']:.1e} rad, |df| "
            f"{d['df_N']:.1e} N, |dV|/V {d['dV_rel']:.1e}, loop gap {d['loop_gap_m']:.1e} m, "
            f"|dK_M| {d['dK_rel']:.1e}; {d['events']} events, max |du| {d['d_event']:.1e}; "
            f"contact states {'the same' if d['same_states'] else 'DIFFERENT'}")
