"""A planar linkage-driven finger as flat arrays, the form the compiled kernels take.

``core/linkage.py`` builds a ``Linkage`` from a YAML description; everything
here is sized by that description, nothing by a particular finger.

Coordinates. The linkage is a set of rigid bodies (body 0 is the ground)
joined by revolute joints. A spanning tree of the joints from the ground
("tree joints", m of them) fixes every body's pose from the vector q of the
tree joints' angles; each joint outside the tree ("cut joint") closes a loop
and adds two equations, Phi_c(q) = X_A(p_A) - X_B(p_B) = 0 (the joint's point
seen from both bodies). With L loops, n = m - 2 L of the tree angles are the
generalized coordinates psi; the other 2 L, lambda, follow from Phi(psi,
lambda) = 0 (Sect. 2.1.1: lambda = G(psi)).

Joint angles. Every joint's reported angle a (tree or cut) is linear in q:
a = W q + w0. A tree joint's angle is its coordinate itself; the child body
turns by sign * (a - offset) relative to its parent. Angles [rad].

Units: lengths [m], angles [rad], torsional stiffness [N*m/rad], linear
stiffness [N/m], torque [N*m].
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

# Actuator kinds (``Linkage.act_kind``).
PRISMATIC, ROTARY, TORQUE = 0, 1, 2
ACTUATOR_KINDS = {"prismatic": PRISMATIC, "rotary": ROTARY, "torque": TORQUE}
# Contact models (``Linkage.ct_model``).
STICK, FRICTIONLESS = 0, 1
CONTACT_MODELS = {"stick": STICK, "frictionless": FRICTIONLESS}


class Linkage(NamedTuple):
    """A compiled linkage: every array the kernels read (shapes in brackets).

    Tree joints [m]: ``tj_parent``, ``tj_child`` (bodies), ``tj_ppt``, ``tj_cpt``
    [m, 2] (the joint's point in the parent's and the child's frame [m]),
    ``tj_sign``, ``tj_offset`` (child turns by sign * (q_j - offset) [rad]).
    Bodies [B]: ``on_path`` [B, m] (joint j lies between the ground and body b).
    Cut joints [L]: ``cut_a``, ``cut_b`` (bodies), ``cut_apt``, ``cut_bpt`` [L, 2] [m].
    All joints [J = m + L]: angle a = ``W`` [J, m] q + ``w0`` [J] [rad], stiffness
    ``k_joint`` [N*m/rad] (0 = free), rest angle ``rest_joint`` [rad].
    Point-to-point springs [P] (return springs, and the prismatic actuator):
    ``sp_body`` [P, 2], ``sp_pt`` [P, 2, 2] [m], ``sp_k`` [N/m], ``sp_len0`` [m].
    Actuator: ``act_kind`` [1] (PRISMATIC: spring ``act_index``; ROTARY, TORQUE:
    joint ``act_index``), ``act_k`` [1] (N/m or N*m/rad; unused for TORQUE).
    Contacts [C]: ``ct_body``; the contact segment of the phalanx, from
    ``ct_o`` [C, 2] along the unit ``ct_t`` [C, 2] for ``ct_len`` [m], its
    closing side's unit normal ``ct_n`` [C, 2] (all in the body's frame); the
    object point ``ct_anchor`` [C, 2] (base frame) [m]; ``ct_k`` [N/m];
    ``ct_model`` (STICK or FRICTIONLESS).
    ``psi_idx`` [n], ``lam_idx`` [2 L]: positions of psi and lambda in q.
    ``q_rest`` [m]: rest angles of the tree joints, the start of loop closure [rad].
    ``phalanx`` [F]: the phalanx bodies from the base out (reported angles).
    ``scale`` [2]: a length [m] and a torque [N*m] that set tolerances.
    """

    tj_parent: np.ndarray
    tj_child: np.ndarray
    tj_ppt: np.ndarray
    tj_cpt: np.ndarray
    tj_sign: np.ndarray
    tj_offset: np.ndarray
    on_path: np.ndarray
    cut_a: np.ndarray
    cut_b: np.ndarray
    cut_apt: np.ndarray
    cut_bpt: np.ndarray
    W: np.ndarray
    w0: np.ndarray
    k_joint: np.ndarray
    rest_joint: np.ndarray
    sp_body: np.ndarray
    sp_pt: np.ndarray
    sp_k: np.ndarray
    sp_len0: np.ndarray
    act_kind: np.ndarray
    act_index: np.ndarray
    act_k: np.ndarray
    ct_body: np.ndarray
    ct_o: np.ndarray
    ct_t: np.ndarray
    ct_n: np.ndarray
    ct_len: np.ndarray
    ct_anchor: np.ndarray
    ct_k: np.ndarray
    ct_model: np.ndarray
    psi_idx: np.ndarray
    lam_idx: np.ndarray
    q_rest: np.ndarray
    phalanx: np.ndarray
    scale: np.ndarray


# Rows of ``Work.vec``, the n-vectors each kernel owns (so that no callee
# overwrites a caller's): Newton's step and trial point, the continuation guess
# and sub-step point, T and its right-hand side, the psi change of a pose, and
# three for the energy terms.
V_STEP, V_TRIAL, V_GUESS, V_CUR, V_T, V_RHS, V_DPSI, V_TERM_A, V_TERM_B, V_TERM_C = range(10)
N_VEC = 10


class Work(NamedTuple):
    """Per-configuration arrays the kernels fill (one allocation per solver run).

    Pose: ``q`` [m], body angle ``theta`` [B], its cosine and sine ``cs`` [B, 2]
    (every point of a body is rotated by them: computed once per pose) and frame
    origin ``origin`` [B, 2],
    tree-joint positions ``jpos`` [m, 2]. Loop closure: ``phi`` [2L],
    ``phi_q`` [2L, m]. Derivatives w.r.t. psi: ``E`` = dq/dpsi [m, n], ``Q2`` =
    d2q/dpsi2 [m, n, n]; per body, ``om`` = d theta/d psi [B, n] and ``mom`` [B, n, 2]
    (so that dX/dpsi_a = R90 (om_a X - mom_a) for any point X of the body),
    ``om2`` [B, n, n], ``mom2`` [B, n, n, 2] (their psi-derivatives).
    Statics: ``S`` [n], ``K`` [n, n]; ``vec`` [N_VEC, n] (rows ``V_*``) and ``mat`` [4, max(n, 2L), max(n, 2L) + n*n]
    are scratch. ``contact_pt`` [C, 2]: the frozen material point of each
    established stick contact, in its body's frame [m]. ``state`` [C]: 1 where
    the contact is established. ``q_keep`` [5, m]: saved q vectors (a trial that
    leaves the workspace restores lambda from them). ``k_scale`` [C]: factor on
    each contact's stiffness (1; lowered only while a released stick contact is
    let go, ``ksm.let_go``).
    """

    q: np.ndarray
    theta: np.ndarray
    cs: np.ndarray
    origin: np.ndarray
    jpos: np.ndarray
    phi: np.ndarray
    phi_q: np.ndarray
    E: np.ndarray
    Q2: np.ndarray
    om: np.ndarray
    mom: np.ndarray
    om2: np.ndarray
    mom2: np.ndarray
    S: np.ndarray
    K: np.ndarray
    vec: np.ndarray
    mat: np.ndarray
    contact_pt: np.ndarray
    state: np.ndarray
    q_keep: np.ndarray
    k_scale: np.ndarray


def n_coordinates(lk: Linkage) -> int:
    """n, the number of generalized coordinates psi."""
    return lk.psi_idx.shape[0]


def new_work(lk: Linkage) -> Work:
    """Zeroed ``Work`` sized for ``lk``."""
    m, n = lk.tj_parent.shape[0], lk.psi_idx.shape[0]
    B, L2, C = lk.on_path.shape[0], lk.lam_idx.shape[0], lk.ct_body.shape[0]
    side = max(n, L2, 1)
    return Work(
        q=np.zeros(m), theta=np.zeros(B), cs=np.zeros((B, 2)), origin=np.zeros((B, 2)), jpos=np.zeros((m, 2)),
        phi=np.zeros(L2), phi_q=np.zeros((L2, m)), E=np.zeros((m, n)), Q2=np.zeros((m, n, n)),
        om=np.zeros((B, n)), mom=np.zeros((B, n, 2)), om2=np.zeros((B, n, n)),
        mom2=np.zeros((B, n, n, 2)), S=np.zeros(n), K=np.zeros((n, n)),
        vec=np.zeros((N_VEC, n)), mat=np.zeros((4, side, side + n * n)),
        contact_pt=np.zeros((C, 2)), state=np.zeros(C, dtype=np.int64),
        q_keep=np.zeros((5, m)), k_scale=np.ones(C),
    )
