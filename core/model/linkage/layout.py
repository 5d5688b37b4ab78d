"""Where everything of a linkage is, at a configuration q: the generic ``core/model/layout.py``.

From the ``Linkage`` arrays and the tree-joint angles q, ``kinematics.pose``
gives every body's angle and origin; a point (x, y) of body b's frame is then
at origin_b + R(theta_b) (x, y). The body points the description names are not
in the arrays (the kernels need only the joints'): the caller passes them in
as ``body_points`` {body index: {point name: (x, y) [m] in the body's frame}}
(``core.linkage_points.body_points`` reads them from a compiled description),
so this module stays free of YAML and units.

A KSM row (``ksm.R_*``: command, event flag, contact-state mask, q, the frozen
material points) holds all a drawing needs: ``row_frame`` turns one into a
``Frame``. Pure numpy on SI floats: lengths [m], angles [rad]. Nothing here
draws; ``core/report/linkage_figures.py`` does.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from . import ksm
from .arrays import FRICTIONLESS, Linkage, new_work
from .entry import pose


class Frame(NamedTuple):
    """Everything drawable of a linkage at one configuration, base frame [m].

    ``points``: (body index, point name) -> (x, y) for every body point given.
    ``joints`` [J, 2]: tree joints then cut joints (``LinkageNames.joints``
    order), each cut joint at its first body's point. ``springs`` [P, 2, 2]:
    both ends of every point-to-point spring (the prismatic actuator's
    included, ``Linkage.act_index``). ``segments`` [C, 2, 2]: each contact's
    segment on its phalanx; ``anchors`` [C, 2]: the object points; ``contact``
    [C, 2]: where each established contact acts on its phalanx (the frozen
    material point, stick; the foot of the object point, frictionless), NaN
    where not established; ``established`` [C] bool. ``theta`` [B] [rad],
    ``origin`` [B, 2]: each body's frame.
    """

    points: dict
    joints: np.ndarray
    springs: np.ndarray
    segments: np.ndarray
    anchors: np.ndarray
    contact: np.ndarray
    established: np.ndarray
    theta: np.ndarray
    origin: np.ndarray


def _posed(lk: Linkage, q) -> tuple[np.ndarray, np.ndarray]:
    """(theta [B], origin [B, 2]) of every body at the tree-joint angles q [rad]."""
    wk = new_work(lk)
    wk.q[:] = np.asarray(q, dtype=float)
    pose(lk, wk)
    return wk.theta.copy(), wk.origin.copy()


def to_base(theta: np.ndarray, origin: np.ndarray, b: int, pts) -> np.ndarray:
    """Base-frame positions [..., 2] [m] of the points ``pts`` [..., 2] of body b's frame."""
    c, s = np.cos(theta[b]), np.sin(theta[b])
    pts = np.asarray(pts, dtype=float)
    return origin[b] + np.stack([c * pts[..., 0] - s * pts[..., 1], s * pts[..., 0] + c * pts[..., 1]], axis=-1)


def point_positions(lk: Linkage, q, body_points: dict) -> dict:
    """(body, point name) -> (x, y) [m], base frame, of every point of ``body_points``
    ({body index: {name: (x, y) in the body's frame [m]}}) at q [rad]."""
    theta, origin = _posed(lk, q)
    return _points(theta, origin, body_points)


def _points(theta, origin, body_points) -> dict:
    out = {}
    for b, pts in body_points.items():
        names = list(pts)
        xy = to_base(theta, origin, b, np.array([pts[n] for n in names], dtype=float).reshape(-1, 2))
        out.update({(b, n): xy[i] for i, n in enumerate(names)})
    return out


def _joints(lk, theta, origin) -> np.ndarray:
    tree = [to_base(theta, origin, lk.tj_parent[j], lk.tj_ppt[j]) for j in range(lk.tj_parent.shape[0])]
    cuts = [to_base(theta, origin, lk.cut_a[c], lk.cut_apt[c]) for c in range(lk.cut_a.shape[0])]
    return np.array(tree + cuts, dtype=float).reshape(-1, 2)


def joint_positions(lk: Linkage, q) -> np.ndarray:
    """[J, 2] [m]: every joint at q, tree joints then cut joints (each cut joint at its
    first body's point; where the loops close both bodies' points coincide)."""
    return _joints(lk, *_posed(lk, q))


def closure_gaps(lk: Linkage, q) -> np.ndarray:
    """[L] [m]: distance between each cut joint's two points at q (0 where the loops close)."""
    theta, origin = _posed(lk, q)
    return np.array([np.hypot(*(to_base(theta, origin, lk.cut_a[c], lk.cut_apt[c])
                                - to_base(theta, origin, lk.cut_b[c], lk.cut_bpt[c])))
                     for c in range(lk.cut_a.shape[0])])


def _springs(lk, theta, origin) -> np.ndarray:
    return np.array([[to_base(theta, origin, lk.sp_body[s, e], lk.sp_pt[s, e]) for e in (0, 1)]
                     for s in range(lk.sp_body.shape[0])], dtype=float).reshape(-1, 2, 2)


def spring_ends(lk: Linkage, q) -> np.ndarray:
    """[P, 2, 2] [m]: both ends of every spring at q (the prismatic actuator's too)."""
    return _springs(lk, *_posed(lk, q))


def _contacts(lk, theta, origin, mask: int, contact_pt):
    C = lk.ct_body.shape[0]
    seg = np.zeros((C, 2, 2))
    hit = np.full((C, 2), np.nan)
    established = np.array([bool((int(mask) >> c) & 1) for c in range(C)], dtype=bool)
    for c in range(C):
        b = lk.ct_body[c]
        ends = np.array([lk.ct_o[c], lk.ct_o[c] + lk.ct_len[c] * lk.ct_t[c]])
        seg[c] = to_base(theta, origin, b, ends)
        if not established[c]:
            continue
        if lk.ct_model[c] == FRICTIONLESS:
            o, t = seg[c, 0], (seg[c, 1] - seg[c, 0]) / lk.ct_len[c]
            hit[c] = o + float(t @ (lk.ct_anchor[c] - o)) * t
        else:
            hit[c] = to_base(theta, origin, b, contact_pt[c])
    return seg, hit, established


def contact_points(lk: Linkage, q, state_mask: int, contact_pt) -> np.ndarray:
    """[C, 2] [m]: where each established contact (bit c of ``state_mask``) acts on its
    phalanx at q: the frozen material point ``contact_pt`` [C, 2] (body frame, as the KSM
    rows hold it) for a stick contact, the object point's foot on the contact line for a
    frictionless one. NaN where not established."""
    theta, origin = _posed(lk, q)
    return _contacts(lk, theta, origin, state_mask, np.asarray(contact_pt, float).reshape(-1, 2))[1]


def frame(lk: Linkage, q, body_points: dict, state_mask: int = 0, contact_pt=None) -> Frame:
    """The ``Frame`` at q [rad] with the contacts of ``state_mask`` established."""
    theta, origin = _posed(lk, q)
    C = lk.ct_body.shape[0]
    cpt = np.zeros((C, 2)) if contact_pt is None else np.asarray(contact_pt, float).reshape(C, 2)
    seg, hit, established = _contacts(lk, theta, origin, state_mask, cpt)
    return Frame(points=_points(theta, origin, body_points), joints=_joints(lk, theta, origin),
                 springs=_springs(lk, theta, origin), segments=seg, anchors=lk.ct_anchor.copy(),
                 contact=hit, established=established, theta=theta, origin=origin)


class Rows(NamedTuple):
    """The columns of KSM rows (``ksm.R_*``) a drawing uses: command u, event flag,
    contact-state mask [N], q [N, m] [rad], frozen material points [N, C, 2] [m]."""

    u: np.ndarray
    event: np.ndarray
    state: np.ndarray
    q: np.ndarray
    contact_pt: np.ndarray


def split_rows(lk: Linkage, rows) -> Rows:
    """``Rows`` of the KSM rows ``rows`` [N, ksm.row_width(lk)]."""
    rows = np.asarray(rows, dtype=float).reshape(-1, ksm.row_width(lk))
    m, C = lk.tj_parent.shape[0], lk.ct_body.shape[0]
    return Rows(u=rows[:, ksm.R_U].copy(), event=rows[:, ksm.R_EVENT].astype(bool),
                state=rows[:, ksm.R_STATE].astype(np.int64), q=rows[:, ksm.R_Q:ksm.R_Q + m].copy(),
                contact_pt=rows[:, ksm.R_Q + m:ksm.R_Q + m + 2 * C].reshape(-1, C, 2).copy())


def row_frame(lk: Linkage, rows: Rows, k: int, body_points: dict) -> Frame:
    """The ``Frame`` of row k of ``rows`` (``split_rows``)."""
    return frame(lk, rows.q[k], body_points, int(rows.state[k]), rows.contact_pt[k])


def phalanx_angles(lk: Linkage, q) -> np.ndarray:
    """[F] [rad]: each phalanx's rotation relative to the previous one (the first: to the
    ground), from the x axes of their frames, wrapped to [-pi, pi); for the paper's
    finger (th_p, th_q)."""
    theta, _ = _posed(lk, q)
    t = theta[lk.phalanx]
    return (np.concatenate([t[:1], np.diff(t)]) + np.pi) % (2.0 * np.pi) - np.pi


def hull_order(points) -> np.ndarray:
    """Indices of the convex hull of ``points`` [N, 2], counter-clockwise (Andrew's monotone
    chain); all of them, in order, for N <= 2. A rigid motion keeps the order, so one
    body's hull is found once and follows the body."""
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    if len(pts) <= 2:
        return np.arange(len(pts))
    order = sorted(range(len(pts)), key=lambda i: (pts[i, 0], pts[i, 1]))

    def cross(o, a, b):
        return (pts[a, 0] - pts[o, 0]) * (pts[b, 1] - pts[o, 1]) - (pts[a, 1] - pts[o, 1]) * (pts[b, 0] - pts[o, 0])

    def chain(seq):
        out = []
        for i in seq:
            while len(out) >= 2 and cross(out[-2], out[-1], i) <= 0:
                out.pop()
            out.append(i)
        return out

    lower, upper = chain(order), chain(order[::-1])
    return np.array(lower[:-1] + upper[:-1], dtype=np.int64)


def frame_extent(f: Frame) -> np.ndarray:
    """[N, 2] [m]: every finite point of a frame (for limits)."""
    pts = np.concatenate([np.array(list(f.points.values())).reshape(-1, 2), f.joints,
                          f.springs.reshape(-1, 2), f.segments.reshape(-1, 2), f.anchors, f.contact])
    return pts[np.all(np.isfinite(pts), axis=1)]


def bounding_box(frames, margin: float = 0.0):
    """(x_min, x_max, y_min, y_max) [m] over every finite point of ``frames``, widened by ``margin``."""
    pts = np.concatenate([frame_extent(f) for f in frames])
    lo, hi = pts.min(axis=0) - margin, pts.max(axis=0) + margin
    return lo[0], hi[0], lo[1], hi[1]
