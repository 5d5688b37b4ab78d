"""The KSM's equilibria checked against MuJoCo's statics of the exported model (``core.mjcf``).

At each point of a coarse grid of the command, the mechanism is exported with
the KSM row's contact states and material points, and MuJoCo's own static
equilibrium is found: the generalized force of the model (``qfrc_passive +
qfrc_actuator``: joint and tendon springs, the motor) balanced by the loop
constraints, whose residual and Jacobian are MuJoCo's too (the cut joints'
site positions and ``mj_jacSite``):

    -F(q) + J(q)^T mu = 0,   g(q) = 0 (the x, y gap of each cut joint),

solved by Newton on (q, mu) from the KSM's q perturbed by ``START_SPREAD``
on every hinge (so the loops start open and MuJoCo closes them). The
Jacobian of the first equation is a central difference of MuJoCo's forces;
the root, where MuJoCo's residual vanishes, does not depend on it. The stiffness
K_M = E^T H E (E = dq/dpsi on the constraint manifold from MuJoCo's J, H the
Hessian of the Lagrangian) is compared with the tool's too. Dynamic relaxation
(``mj_step`` with damping) is not used: its soft equality constraints leave
a violation that is set by the solver's impedance, not by the statics.
Frictionless contacts are not exported: grid points where one is established
are left out. ``finger validate CONFIG --engine mujoco`` writes the columns
as ``validate_<mechanism>.parquet`` (``cli/validate.py``).
"""
from __future__ import annotations

import numpy as np

from core.mjcf import export_mjcf, tree_joint_qposadr
from core.model.linkage import ksm
from core.model.linkage.api import ksm_rows, statics_at
from core.model.linkage.arrays import FRICTIONLESS

START_SPREAD = 1e-2   # [rad] standard deviation of the start's offset from the KSM q
FD_STEP = 1e-6        # [rad] central-difference step of the force Jacobian
MAX_NEWTON = 60
MAX_STEP = 0.1        # [rad] largest Newton step on q: a longer one can jump to the other assembly mode


class _Statics:
    """MuJoCo's generalized force and loop constraints of one exported model, in the tool's q order."""

    def __init__(self, mujoco, compiled, xml):
        self.mj = mujoco
        self.model = mujoco.MjModel.from_xml_string(xml)
        self.data = mujoco.MjData(self.model)
        self.adr = tree_joint_qposadr(self.model, compiled)
        self.sites = [(self.model.site(f"cut.{j}.a").id, self.model.site(f"cut.{j}.b").id)
                      for j in compiled.names.cut_joints]
        self.jp = np.zeros((2, 3, self.model.nv))
        if self.model.nu:  # a torque actuator: its ctrl is the command
            self.data.ctrl[:] = self.model.numeric("finger_command").data[0]

    def set(self, q):
        d = self.data
        d.qpos[self.adr] = q
        d.qvel[:] = 0.0
        self.mj.mj_forward(self.model, d)

    def force(self, q) -> np.ndarray:
        self.set(q)
        f = self.data.qfrc_passive + self.data.qfrc_actuator
        return f[self.adr].copy()  # hinge dof order = qpos order (one dof each)

    def constraints(self, q):
        """(g [2L], J [2L, m]) at q."""
        self.set(q)
        d, L = self.data, len(self.sites)
        g, J = np.zeros(2 * L), np.zeros((2 * L, self.adr.size))
        for c, (a, b) in enumerate(self.sites):
            self.mj.mj_jacSite(self.model, d, self.jp[0], None, a)
            self.mj.mj_jacSite(self.model, d, self.jp[1], None, b)
            g[2 * c:2 * c + 2] = (d.site_xpos[a] - d.site_xpos[b])[:2]
            J[2 * c:2 * c + 2] = (self.jp[0] - self.jp[1])[:2][:, self.adr]
        return g, J

    def lagrangian_gradient(self, q, mu):
        g, J = self.constraints(q)
        return -self.force(q) + J.T @ mu, g, J

    def hessian(self, q, mu):
        m = q.size
        H = np.zeros((m, m))
        for k in range(m):
            e = np.zeros(m)
            e[k] = FD_STEP
            H[:, k] = (self.lagrangian_gradient(q + e, mu)[0]
                       - self.lagrangian_gradient(q - e, mu)[0]) / (2 * FD_STEP)
        return 0.5 * (H + H.T)


def equilibrium(st: _Statics, q0, length_scale: float, torque_scale: float):
    """MuJoCo's static equilibrium from q0: (q, mu, iterations, |force residual|, |gap|)."""
    q = np.asarray(q0, float).copy()
    L2 = 2 * len(st.sites)
    mu = np.zeros(L2)
    for it in range(1, MAX_NEWTON + 1):
        r, g, J = st.lagrangian_gradient(q, mu)
        H = st.hessian(q, mu)
        A = np.block([[H, J.T], [J, np.zeros((L2, L2))]])
        step = np.linalg.solve(A, -np.concatenate([r, g]))
        step *= min(1.0, MAX_STEP / max(np.max(np.abs(step[:q.size])), 1e-300))
        q += step[:q.size]
        mu += step[q.size:]
        if np.max(np.abs(step[:q.size])) < 1e-14:
            break
    r, g, J = st.lagrangian_gradient(q, mu)
    return q, mu, it, float(np.max(np.abs(r))) / torque_scale, float(np.max(np.abs(g), initial=0.0)) / length_scale


def reduced_stiffness(st: _Statics, compiled, q, mu) -> np.ndarray:
    """K_M = E^T H E with E = dq/dpsi on MuJoCo's constraint manifold (psi the tool's coordinates)."""
    lk = compiled.linkage
    H = st.hessian(q, mu)
    _, J = st.constraints(q)
    psi, lam = lk.psi_idx, lk.lam_idx
    E = np.zeros((q.size, psi.size))
    E[psi, np.arange(psi.size)] = 1.0
    if lam.size:
        E[lam] = -np.linalg.solve(J[:, lam], J[:, psi])
    return E.T @ H @ E


def validate(mujoco, cfg, name: str, points: int = 11, seed: int = 0) -> dict:
    """Columns (name -> list) of the comparison at ``points`` commands of the config's sweep.

    A grid point where a frictionless contact is established is left out (not exported)."""
    compiled = cfg.mechanisms[name]
    lk, names = compiled.linkage, compiled.names
    m, C = lk.tj_parent.shape[0], lk.ct_body.shape[0]
    grid = np.linspace(cfg.sweep.start, cfg.sweep.stop, points)
    rows = ksm_rows(lk, compiled.q_closed, compiled.mode_sign, grid)
    rows = rows[rows[:, ksm.R_EVENT] == 0]  # the grid's rows (not the event rows)
    rng = np.random.default_rng(seed)
    cols: dict[str, list] = {k: [] for k in (cfg.command, "contact_state", "newton_iterations",
                                              "force_residual", "loop_gap_m", "max_abs_dq_rad",
                                              "max_rel_dK", "same_assembly_mode")}
    for j in names.tree_joints:
        cols[f"ksm_{j}"], cols[f"mujoco_{j}"] = [], []
    for row in rows:
        u, q_ksm = float(row[ksm.R_U]), row[ksm.R_Q:ksm.R_Q + m]
        mask = int(row[ksm.R_STATE])
        state = np.array([(mask >> c) & 1 for c in range(C)], np.int64)
        pts = row[ksm.R_Q + m:].reshape(C, 2)
        if np.any(state.astype(bool) & (lk.ct_model == FRICTIONLESS)):
            continue
        st = _Statics(mujoco, compiled, export_mjcf(compiled, u, contact_state=state, contact_pt=pts))
        start = q_ksm + rng.normal(0.0, START_SPREAD, m)
        q, mu, it, res, gap = equilibrium(st, start, lk.scale[0], lk.scale[1])
        K_tool = statics_at(lk, q_ksm, state, pts, u, compiled.mode_sign)[2]
        K_mj = reduced_stiffness(st, compiled, q, mu)
        cols[cfg.command].append(u)
        cols["contact_state"].append(mask)
        cols["newton_iterations"].append(it)
        cols["force_residual"].append(res)
        cols["loop_gap_m"].append(gap)
        cols["max_abs_dq_rad"].append(float(np.max(np.abs(q - q_ksm))))
        _, J = st.constraints(q)
        det = np.linalg.det(J[:, lk.lam_idx]) if lk.lam_idx.size else 1.0
        cols["same_assembly_mode"].append(bool(compiled.mode_sign == 0 or det * compiled.mode_sign > 0))
        cols["max_rel_dK"].append(float(np.max(np.abs(K_mj - K_tool)) / np.max(np.abs(K_tool))))
        for k, j in enumerate(names.tree_joints):
            cols[f"ksm_{j}"].append(float(q_ksm[k]))
            cols[f"mujoco_{j}"].append(float(q[k]))
    return cols
