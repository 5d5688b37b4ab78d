"""Export a compiled linkage (``core.linkage_config.CompiledLinkage``) as a MuJoCo MJCF model.

The model is the same compliant linkage, written for an independent engine:

* every moving body is a MuJoCo body nested along the spanning tree (the tree
  joints, in order), placed at the export pose q (default the closed rest
  configuration ``q_closed``), with its frame = the body's frame;
* every tree joint j is a hinge at the joint's point (child frame) about the
  axis (0, 0, sign_j), with ``ref`` = q_j at the export pose. So the hinge's
  qpos **is** the tool's q_j (the child turns by sign_j (q_j - offset_j)
  relative to its parent) — the identity mapping, at any configuration:
  ``qpos[jnt_qposadr[hinge named tree_joints[j]]] = q[j]``. The hinge's
  torsional spring is ``stiffness`` = k_j, ``springref`` = the rest angle;
* every cut joint is an ``<equality><connect>`` between a site on each of its
  bodies at the joint's point; its torsional spring (k != 0) is a fixed tendon
  with the coefficients of its angle a = W q + w0 (``coef`` = the W row,
  ``springlength`` = rest - w0), so its length is a - w0;
* every point-to-point spring is a spatial tendon between two sites
  (``stiffness``, ``springlength`` = free length); the prismatic actuator
  likewise, with ``springlength`` = rho0, the command;
* a rotary actuator is a fixed tendon on the motor joint's angle (its W row)
  with ``stiffness`` = k_a and ``springlength`` = angle0 - w0 (not a MuJoCo
  position actuator: a tendon spring is counted by ``mj_energyPos``); a
  torque actuator is a ``<motor>`` on that fixed tendon (stiffness 0), its
  ctrl = the torque (keyframe ``export``); its energy -torque * a is not in
  ``mj_energyPos``;
* every contact is a zero-length spatial tendon spring ``contact.<name>``
  (stiffness k_c while established, 0 otherwise, so that switching it is a
  change of ``tendon_stiffness``) from a site ``contact.<name>`` to a world site
  ``object.<name>`` at the object point. Stick: the site is the frozen
  material point of the phalanx, so the energy is 1/2 k_c |x - x_c|^2 (Eq. 19).
  Frictionless: the site rides on a slider body ``slider.<name>``, a child of
  the phalanx whose ``slide`` joint ``slide.<name>`` (no spring) runs along the
  phalanx's contact line, qpos = the distance s from the line's origin. The
  energy 1/2 k_c ((s - s_foot)^2 + delta^2) is least over the free slider at
  the foot of the object point, where it is the tool's 1/2 k_c delta^2 (delta
  the depth behind the line) and the force on the phalanx is -k_c delta n,
  normal to the line: exactly the frictionless contact of the statics. Each
  contact's line is also marked by sites ``line.<name>.o`` and ``.end`` (the
  segment's ends) on the phalanx, for an engine-side contact rule.

Everything else is for the engine only (it does not change the statics):
gravity 0, contacts disabled (the model has no geoms), and the dynamics of a
fast, stable relaxation (``relaxation_dynamics``): every joint's
``armature`` = K_jj / w^2 and ``damping`` = 2 zeta K_jj / w, K_jj the
diagonal stiffness of the model's energy at the export pose, so that every
joint's own mode has the rate w (``RELAX_RATE``) and is critically damped,
the bodies' own inertia negligible beside it, and the loop constraints stiff
(``solref`` timeconst 2 timesteps), much faster than that rate, energy computation enabled (``<flag energy="enable"/>``), so that
``mj_energyPos`` gives the tool's V (``core.model.linkage.statics``) less
the torque term. Units: m, rad, kg, s, N, N*m (``<compiler angle="radian"/>``).

The mapping and the command are also stored in ``<custom>``: text
``finger_tree_joints`` (the hinge names in the order of q), numeric
``finger_q_export`` (the export pose), ``finger_command`` (u) and
``finger_actuator_w0`` (w0 of the actuated joint's angle, so a = its tendon's
length + w0).
"""
from __future__ import annotations

import math
import xml.etree.ElementTree as ET

import numpy as np

from core.model.linkage.arrays import FRICTIONLESS, PRISMATIC, ROTARY, TORQUE

BODY_MASS = 1e-9      # [kg] each moving body's mass: positive, negligible beside the armatures
BODY_INERTIA = 1e-12  # [kg*m^2] about each axis, at the body's frame origin
TIMESTEP = 1e-4       # [s]
RELAX_RATE = 200.0    # [rad/s] each joint's own mode: w * TIMESTEP = 0.02, stable and resolved
DAMPING_RATIO = 1.0   # critical damping of each joint's own mode
STIFFNESS_FLOOR = 1e-3  # K_jj below this fraction of the largest is raised to it (a joint with no spring)
FD_STEP = 1e-6        # [rad] or [m]: central-difference step of the diagonal stiffness
LOOP_SOLREF = (2 * TIMESTEP, 1.0)  # [s, 1] the loop constraints' time constant (MuJoCo's smallest) and damping ratio
LOOP_SOLIMP = (0.99, 0.999, 0.001, 0.5, 2.0)  # their impedance: stiff from the start
_KIND = {PRISMATIC: "prismatic", ROTARY: "rotary", TORQUE: "torque"}


def body_poses(lk, q) -> tuple[np.ndarray, np.ndarray]:
    """(theta [B], origin [B, 2]) of every body at the tree-joint angles q [rad] (plain numpy:
    the export needs no compiled kernel)."""
    B = lk.on_path.shape[0]
    theta, origin = np.zeros(B), np.zeros((B, 2))
    for j in range(lk.tj_parent.shape[0]):
        P, C = int(lk.tj_parent[j]), int(lk.tj_child[j])
        x = origin[P] + _rot(theta[P]) @ lk.tj_ppt[j]
        theta[C] = theta[P] + lk.tj_sign[j] * (q[j] - lk.tj_offset[j])
        origin[C] = x - _rot(theta[C]) @ lk.tj_cpt[j]
    return theta, origin


def _rot(th: float) -> np.ndarray:
    c, s = math.cos(th), math.sin(th)
    return np.array([[c, -s], [s, c]])


def joint_angles(lk, q) -> np.ndarray:
    """Every joint's angle a = W q + w0 [rad]."""
    return lk.W @ np.asarray(q, float) + lk.w0


def unloaded_command(lk, q) -> float:
    """The command that leaves the actuator unloaded at q (rho, the motor angle, or 0)."""
    kind, idx = int(lk.act_kind[0]), int(lk.act_index[0])
    if kind == PRISMATIC:
        theta, origin = body_poses(lk, q)
        a, b = (origin[lk.sp_body[idx, e]] + _rot(theta[lk.sp_body[idx, e]]) @ lk.sp_pt[idx, e]
                for e in range(2))
        return float(np.hypot(*(a - b)))
    if kind == ROTARY:
        return float(joint_angles(lk, q)[idx])
    return 0.0


def open_tree_energy(lk, q, u: float, state, pts) -> float:
    """The model's energy [J] at tree angles q [rad] with the loops left open (their joints'
    angles a = W q + w0 still): the terms of ``core.model.linkage.statics`` on the open tree's
    poses, for ``relaxation_dynamics``' diagonal stiffness only. A frictionless contact's term
    is the one at its slider's optimum, 1/2 k_c delta^2."""
    theta, origin = body_poses(lk, q)

    def world(b, xy):
        return origin[b] + _rot(theta[b]) @ xy

    a = joint_angles(lk, q)
    V = 0.5 * float(np.sum(lk.k_joint * (a - lk.rest_joint) ** 2))
    kind, idx = int(lk.act_kind[0]), int(lk.act_index[0])
    if kind == ROTARY:
        V += 0.5 * lk.act_k[0] * (a[idx] - u) ** 2
    for sp in range(lk.sp_k.shape[0]):
        k, l0 = (lk.act_k[0], u) if kind == PRISMATIC and sp == idx else (lk.sp_k[sp], lk.sp_len0[sp])
        ends = [world(lk.sp_body[sp, e], lk.sp_pt[sp, e]) for e in range(2)]
        V += 0.5 * k * (float(np.hypot(*(ends[0] - ends[1]))) - l0) ** 2
    for c in np.flatnonzero(state):
        b = int(lk.ct_body[c])
        if lk.ct_model[c] == FRICTIONLESS:
            n = _rot(theta[b]) @ lk.ct_n[c]
            V += 0.5 * lk.ct_k[c] * float(n @ (world(b, lk.ct_o[c]) - lk.ct_anchor[c])) ** 2
        else:
            V += 0.5 * lk.ct_k[c] * float(np.sum((world(b, pts[c]) - lk.ct_anchor[c]) ** 2))
    return V


def relaxation_dynamics(lk, q, u: float, state, pts) -> tuple[np.ndarray, np.ndarray]:
    """(armature [kg*m^2], damping [N*m*s/rad]) of each tree joint: K_jj / w^2 and
    2 zeta K_jj / w, K_jj = d2V/dq_j2 of ``open_tree_energy`` at q (central difference),
    raised to STIFFNESS_FLOOR of the largest. A slider's are the same with K = k_c."""
    q = np.asarray(q, float)
    V0 = open_tree_energy(lk, q, u, state, pts)
    K = np.zeros(q.size)
    for j in range(q.size):
        e = np.zeros(q.size)
        e[j] = FD_STEP
        K[j] = (open_tree_energy(lk, q + e, u, state, pts) - 2 * V0
                + open_tree_energy(lk, q - e, u, state, pts)) / FD_STEP ** 2
    K = np.maximum(K, STIFFNESS_FLOOR * max(float(np.max(K)), 1e-300))
    return K / RELAX_RATE ** 2, 2 * DAMPING_RATIO * K / RELAX_RATE


def _f(x: float) -> str:
    """A number, written so that it reads back exactly."""
    x = float(x)
    return "0" if x == 0.0 else repr(x)


def _v(*xs) -> str:
    return " ".join(_f(x) for x in xs)


def export_mjcf(compiled, command: float | None = None, *, q=None, contact_state=None,
                contact_pt=None) -> str:
    """The MJCF XML text of ``compiled`` (a ``CompiledLinkage``) for the command u
    (rho0 [m], angle0 [rad] or torque [N*m]; default: the unloaded command at the export pose).

    ``q``: the export pose [rad] (default ``compiled.q_closed``); it only places the
    bodies (qpos = q is the identity mapping at any pose). ``contact_state`` [C]
    (1 = established) and ``contact_pt`` [C, 2] (the frozen material points in
    their phalanx's frame [m], as in a KSM row): the established contacts' springs
    have stiffness k_c, the others 0; default none established.
    """
    lk, names = compiled.linkage, compiled.names
    m, L = lk.tj_parent.shape[0], lk.cut_a.shape[0]
    C = lk.ct_body.shape[0]
    q = np.asarray(compiled.q_closed if q is None else q, float)
    state = np.zeros(C, int) if contact_state is None else np.asarray(contact_state, int)
    pts = np.zeros((C, 2)) if contact_pt is None else np.asarray(contact_pt, float).reshape(C, 2)
    kind, idx = int(lk.act_kind[0]), int(lk.act_index[0])
    u = unloaded_command(lk, q) if command is None else float(command)
    theta, origin = body_poses(lk, q)
    bodies = names.bodies
    armature, damping = relaxation_dynamics(lk, q, u, state, pts)

    root = ET.Element("mujoco", model=f"finger_{compiled.name}")
    root.append(ET.Comment(
        f" finger: mechanism {compiled.name!r} exported by core/mjcf.py. Units: m, rad, kg, s, "
        "N, N*m. Mapping: qpos[jnt_qposadr[hinge tree_joints[j]]] = q[j], the tool's tree-joint "
        "angle (hinge axis (0, 0, sign_j), ref = q_j at the export pose). Tendon lengths: "
        "spatial = the spring's length [m]; fixed = a - w0 [rad] of the joint's angle "
        "a = W q + w0. mj_energyPos = V of the tool (statics.py) except a torque actuator's "
        "-torque * a, with each frictionless contact's slider at its optimum (the foot of the "
        "object point on the contact line). Contact springs: stiffness k_c established, 0 not. "))
    ET.SubElement(root, "compiler", angle="radian", autolimits="true")
    opt = ET.SubElement(root, "option", gravity="0 0 0", timestep=_f(TIMESTEP), integrator="implicitfast")
    ET.SubElement(opt, "flag", energy="enable", contact="disable")
    default = ET.SubElement(root, "default")
    ET.SubElement(default, "site", size="0.001")

    custom = ET.SubElement(root, "custom")
    ET.SubElement(custom, "text", name="finger_tree_joints", data=" ".join(names.tree_joints))
    ET.SubElement(custom, "text", name="finger_actuator", data=_KIND[kind])
    ET.SubElement(custom, "numeric", name="finger_q_export", data=_v(*q))
    ET.SubElement(custom, "numeric", name="finger_command", data=_f(u))
    w0_act = 0.0 if kind == PRISMATIC else float(lk.w0[idx])
    ET.SubElement(custom, "numeric", name="finger_actuator_w0", data=_f(w0_act))

    world = ET.SubElement(root, "worldbody")
    elem = {0: world}
    for j in range(m):
        P, Cb = int(lk.tj_parent[j]), int(lk.tj_child[j])
        rel = theta[Cb] - theta[P]
        pos = _rot(-theta[P]) @ (origin[Cb] - origin[P])
        body = ET.SubElement(elem[P], "body", name=bodies[Cb], pos=_v(pos[0], pos[1], 0.0),
                             quat=_v(math.cos(rel / 2), 0.0, 0.0, math.sin(rel / 2)))
        ET.SubElement(body, "inertial", pos="0 0 0", mass=_f(BODY_MASS),
                      diaginertia=_v(BODY_INERTIA, BODY_INERTIA, BODY_INERTIA))
        hinge = dict(name=names.tree_joints[j], type="hinge",
                     pos=_v(lk.tj_cpt[j, 0], lk.tj_cpt[j, 1], 0.0),
                     axis=_v(0.0, 0.0, lk.tj_sign[j]), ref=_f(q[j]),
                     armature=_f(armature[j]), damping=_f(damping[j]))
        if lk.k_joint[j] != 0.0:
            hinge.update(stiffness=_f(lk.k_joint[j]), springref=_f(lk.rest_joint[j]))
        ET.SubElement(body, "joint", **hinge)
        elem[Cb] = body

    def site(b: int, name: str, xy) -> str:
        ET.SubElement(elem[int(b)], "site", name=name, pos=_v(xy[0], xy[1], 0.0))
        return name

    for b, points in compiled.body_points.items():
        bi = bodies.index(b) if isinstance(b, str) else int(b)
        for p, xy in points.items():
            site(bi, f"{bodies[bi]}.{p}", xy)
    for c in range(C):
        cn, b = names.contacts[c], int(lk.ct_body[c])
        site(0, f"object.{cn}", lk.ct_anchor[c])
        site(b, f"line.{cn}.o", lk.ct_o[c])
        site(b, f"line.{cn}.end", lk.ct_o[c] + lk.ct_len[c] * lk.ct_t[c])
        if lk.ct_model[c] == FRICTIONLESS:
            s_foot = _foot(lk, theta, origin, c)
            slider = ET.SubElement(elem[b], "body", name=f"slider.{cn}",
                                   pos=_v(*(lk.ct_o[c] + s_foot * lk.ct_t[c]), 0.0))
            ET.SubElement(slider, "inertial", pos="0 0 0", mass=_f(BODY_MASS),
                          diaginertia=_v(BODY_INERTIA, BODY_INERTIA, BODY_INERTIA))
            ET.SubElement(slider, "joint", name=f"slide.{cn}", type="slide",
                          axis=_v(lk.ct_t[c, 0], lk.ct_t[c, 1], 0.0), ref=_f(s_foot),
                          armature=_f(lk.ct_k[c] / RELAX_RATE ** 2),
                          damping=_f(2 * DAMPING_RATIO * lk.ct_k[c] / RELAX_RATE))
            ET.SubElement(slider, "site", name=f"contact.{cn}", pos="0 0 0")
        else:
            site(b, f"contact.{cn}", pts[c] if state[c] else lk.ct_o[c])

    tendon = ET.SubElement(root, "tendon")
    equality = ET.SubElement(root, "equality")

    def fixed(name: str, row, stiffness: float, target: float | None):
        coef = np.asarray(row, float)
        if target is not None and target == -1.0:  # -1 exactly means "length at qpos0" to MuJoCo
            coef, target = -coef, 1.0
        attrs = dict(name=name, stiffness=_f(stiffness))
        if target is not None:
            attrs["springlength"] = _f(target)
        t = ET.SubElement(tendon, "fixed", **attrs)
        for k in range(m):
            if coef[k] != 0.0:
                ET.SubElement(t, "joint", joint=names.tree_joints[k], coef=_f(coef[k]))

    def spatial(name: str, ends, stiffness: float, length: float):
        t = ET.SubElement(tendon, "spatial", name=name, stiffness=_f(stiffness),
                          springlength=_f(length), width="0.0005")
        for s in ends:
            ET.SubElement(t, "site", site=s)

    for c in range(L):
        jn = names.cut_joints[c]
        a = site(lk.cut_a[c], f"cut.{jn}.a", lk.cut_apt[c])
        b = site(lk.cut_b[c], f"cut.{jn}.b", lk.cut_bpt[c])
        ET.SubElement(equality, "connect", name=jn, site1=a, site2=b, solref=_v(*LOOP_SOLREF),
                      solimp=_v(*LOOP_SOLIMP))
        J = m + c
        if lk.k_joint[J] != 0.0:
            fixed(f"joint.{jn}", lk.W[J], lk.k_joint[J], lk.rest_joint[J] - lk.w0[J])
    for s in range(lk.sp_k.shape[0]):
        sn = names.springs[s]
        ends = [site(lk.sp_body[s, e], f"spring.{sn}.{e}", lk.sp_pt[s, e]) for e in range(2)]
        if kind == PRISMATIC and s == idx:
            spatial("actuator", ends, lk.act_k[0], u)
        else:
            spatial(f"spring.{sn}", ends, lk.sp_k[s], lk.sp_len0[s])
    if kind == ROTARY:
        fixed("actuator", lk.W[idx], lk.act_k[0], u - lk.w0[idx])
    elif kind == TORQUE:
        fixed("actuator", lk.W[idx], 0.0, None)
    for c in range(C):
        cn = names.contacts[c]
        spatial(f"contact.{cn}", [f"contact.{cn}", f"object.{cn}"],
                lk.ct_k[c] if state[c] else 0.0, 0.0)
    if kind == TORQUE:
        act = ET.SubElement(root, "actuator")
        ET.SubElement(act, "motor", name="actuator", tendon="actuator", gear="1", ctrllimited="false")
        key = ET.SubElement(root, "keyframe")
        # qpos in MuJoCo's order, the joints' document order; each joint's ref is its export value
        qpos0 = [float(jn.get("ref", "0")) for jn in world.iter("joint")]
        ET.SubElement(key, "key", name="export", qpos=_v(*qpos0), ctrl=_f(u))
    if len(equality) == 0:
        root.remove(equality)
    ET.indent(root)
    return ET.tostring(root, encoding="unicode") + "\n"


def _foot(lk, theta, origin, c) -> float:
    """Distance s [m] from contact c's line origin to the foot of its object point on the line."""
    b = int(lk.ct_body[c])
    R = _rot(theta[b])
    o = origin[b] + R @ lk.ct_o[c]
    return float((R @ lk.ct_t[c]) @ (lk.ct_anchor[c] - o))


def tree_joint_qposadr(model, compiled) -> np.ndarray:
    """For a loaded ``mujoco.MjModel`` of ``export_mjcf(compiled)``: qpos index of each q_j."""
    return np.array([model.jnt_qposadr[model.joint(n).id] for n in compiled.names.tree_joints])


def slider_qposadr(model, compiled) -> dict[int, int]:
    """Contact index -> qpos index of its slider, for every frictionless contact."""
    lk, names = compiled.linkage, compiled.names
    return {c: int(model.jnt_qposadr[model.joint(f"slide.{names.contacts[c]}").id])
            for c in range(lk.ct_body.shape[0]) if lk.ct_model[c] == FRICTIONLESS}
