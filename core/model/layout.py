"""Where every joint of the finger is, at a configuration psi = (th_p, th_1).

The paper gives the finger's geometry as a drawing (Fig. 2b) and the lengths
of Sect. 3.1, not as point positions. This module rebuilds the planar layout
from the equations it must satisfy, as reading R12 of ``docs/reading.md`` says:

* the base joint th_p at the origin O; the proximal phalanx along th_p, with
  its joint to the second phalanx (joint th_q) at m = h + e from O;
* the pivot of link d at (e, +g) in the proximal phalanx's frame (x along the
  phalanx), i.e. at r_1 from O, polar angle th_p + alpha;
* the four-bar a, b, c, d (Sect. 3.2.1): a = sqrt(h^2 + g^2) joins the pivot of
  d to joint th_q; link d is link a turned clockwise by th_1; the interior
  angles at the a-b, b-c and c-d corners are th_2, th_3, th_4 of Eq. (12);
* the second phalanx along th_p + th_q, th_q = th_2 + phi - pi (Sect. 3.2);
* the actuator's fixed end at distance l from O at polar angle 2 alpha - gamma,
  and its attachment on the line of d, at d_1 from d's pivot, on the side away
  from d's far end. With these, |attachment - fixed end| is Eq. (14) exactly.

Pure numpy on SI floats: lengths [m], angles [rad]. ``p`` is the design vector
of ``design.py``. Nothing here draws; ``core/report/figures.py`` does.
"""
from __future__ import annotations

import math

import numpy as np

from .design import (
    I_A, I_ALPHA, I_B, I_C, I_D, I_D1, I_E, I_G, I_GAMMA, I_H, I_L, I_LP, I_M,
    I_PHI, I_THPC, I_XPC, I_XQC, I_YPC, I_YQC,
)
from .qg2011 import second_contact_distance

#: Joint and point names returned by ``joint_positions`` (all [m], base frame).
JOINTS = (
    "O",          # base joint th_p (origin)
    "pivot_d",    # joint th_1: link d on the proximal phalanx, (e, g) in its frame
    "distal",     # joint th_q (= th_2 corner of the four-bar), m from O
    "b_c",        # joint th_3, between links b and c
    "c_d",        # joint th_4, far end of link d
    "attach",     # actuator attachment on d's line, d_1 from pivot_d (joint th_6)
    "ground",     # actuator fixed end (joint th_5), l from O
    "tip",        # end of the second phalanx (drawing only)
    "x_p",        # contact point on the first phalanx, Eq. (16)
    "x_q",        # contact point on the second phalanx, Eq. (16)
    "p_c",        # object point of the first contact (fixed)
    "q_c",        # object point of the second contact (fixed)
)

#: Bars to draw: (label, joint, joint). Lengths are constant except "rho".
LINKS = (
    ("e-g", "O", "pivot_d"),       # r_1 = sqrt(e^2 + g^2), proximal phalanx
    ("m", "O", "distal"),          # m = h + e, proximal phalanx axis
    ("a", "pivot_d", "distal"),    # four-bar, proximal phalanx
    ("b", "distal", "b_c"),        # four-bar, second phalanx
    ("c", "b_c", "c_d"),           # four-bar coupler
    ("d", "pivot_d", "c_d"),       # four-bar crank, d = d_1 + d_2
    ("d_1", "attach", "pivot_d"),  # lever of the actuator on d's line
    ("n", "distal", "tip"),        # second phalanx axis
    ("rho", "ground", "attach"),   # actuator, Eq. (14)
)

#: Rigid bodies to fill: (label, joints of the outline).
BODIES = (
    ("proximal phalanx", ("O", "pivot_d", "distal")),
    ("second phalanx", ("distal", "b_c", "tip")),
)


def _unit(angle: float) -> np.ndarray:
    return np.array([math.cos(angle), math.sin(angle)])


def libm(fn, *arrays: np.ndarray) -> np.ndarray:
    """``fn`` (a function of ``math``) of every element of ``arrays`` (1-D, same size):
    the C library's result, which numba's compiled kernels also get (numpy's own SIMD
    arccos differs from it at round-off), so a value is the same float whichever path
    computes it."""
    return np.fromiter(map(fn, *(a.tolist() for a in arrays)), dtype=float, count=arrays[0].size)


def _acos(u: float) -> float:
    """acos(u), NaN outside [-1, 1] as in the compiled kernels (``core.model.jit``)."""
    return math.acos(u) if -1.0 <= u <= 1.0 else math.nan


def _units(angles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return libm(math.cos, angles), libm(math.sin, angles)


def actuator_ground(p: np.ndarray) -> np.ndarray:
    """Fixed end of the actuator [m]: l (cos(2 alpha - gamma), sin(2 alpha - gamma)).

    Reading 12: the only placement for which the loop reproduces Eq. (14) as
    printed (about (5.88, 31.47) mm for the paper's finger).
    """
    return p[I_L] * _unit(2.0 * p[I_ALPHA] - p[I_GAMMA])


def link_a_angle(th_p: float, p: np.ndarray) -> float:
    """Direction of link a, from d's pivot to joint th_q [rad]: th_p - atan(g/h)."""
    return th_p - math.atan2(p[I_G], p[I_H])


def four_bar_rows(th_1: np.ndarray, p: np.ndarray) -> np.ndarray:
    """th_2 [rad] of Eq. (12) at every th_1 [rad]: ``qg2011.four_bar``'s arithmetic, in
    the same order, on arrays (NaN outside the four-bar workspace)."""
    a, b, c, d = p[I_A], p[I_B], p[I_C], p[I_D]
    r = np.sqrt(a * a + d * d - 2.0 * a * d * libm(math.cos, th_1))
    u_a = (r * r + a * a - d * d) / (2 * a * r)
    u_b = (b * b + r * r - c * c) / (2 * b * r)
    return libm(_acos, u_a) + libm(_acos, u_b)


def joint_paths(th_p, th_1, p: np.ndarray, *, distal_length: float | None = None,
                l_q=None) -> dict[str, np.ndarray]:
    """Every joint of the finger at each configuration psi = (th_p[k], th_1[k]) [rad], as
    ``JOINTS`` -> (n, 2) array of (x, y) [m]: ``joint_positions`` of each row, the same
    floats, computed on whole arrays.

    ``distal_length`` [m] as for ``joint_positions``; ``l_q`` [m], None or one value per
    row, places x_q on the second phalanx where it is > 0, else at the default
    l_q(th_pc) (a row's frozen l_q is 0 before the second contact).
    """
    with np.errstate(invalid="ignore", divide="ignore"):  # NaN outside the workspace
        return _joint_paths(np.atleast_1d(np.asarray(th_p, dtype=float)),
                            np.atleast_1d(np.asarray(th_1, dtype=float)), p, distal_length, l_q)


def _joint_paths(th_p: np.ndarray, th_1: np.ndarray, p: np.ndarray, distal_length, l_q):
    n_rows = th_p.size
    th_2 = four_bar_rows(th_1, p)
    th_q = th_2 + p[I_PHI] - math.pi           # qg2011.distal_angle
    l_q0 = second_contact_distance(p[I_THPC], p)
    n = l_q0 if distal_length is None else distal_length
    lq = np.full(n_rows, l_q0)
    if l_q is not None:
        l_q = np.broadcast_to(np.asarray(l_q, dtype=float), (n_rows,))
        lq = np.where(l_q > 0, l_q, lq)
    cos_p, sin_p = _units(th_p)
    th_a = th_p - math.atan2(p[I_G], p[I_H])   # link_a_angle
    th_d = th_a - th_1                         # d is a turned clockwise by th_1
    th_b = th_a + th_2 + math.pi               # interior angle th_2 at the a-b corner
    cos_n, sin_n = _units(th_p + 0.5 * math.pi)
    cos_d, sin_d = _units(th_d)
    cos_b, sin_b = _units(th_b)
    cos_s, sin_s = _units(th_p + th_q)         # the second phalanx
    pivot = np.column_stack([p[I_E] * cos_p + p[I_G] * cos_n, p[I_E] * sin_p + p[I_G] * sin_n])
    distal = np.column_stack([p[I_M] * cos_p, p[I_M] * sin_p])
    unit_d = np.column_stack([cos_d, sin_d])
    unit_s = np.column_stack([cos_s, sin_s])
    fixed = lambda xy: np.tile(np.asarray(xy, dtype=float), (n_rows, 1))  # noqa: E731
    return {
        "O": np.zeros((n_rows, 2)),
        "pivot_d": pivot,
        "distal": distal,
        "b_c": distal + p[I_B] * np.column_stack([cos_b, sin_b]),
        "c_d": pivot + p[I_D] * unit_d,
        "attach": pivot - p[I_D1] * unit_d,  # away from d's far end
        "ground": fixed(actuator_ground(p)),
        "tip": distal + n * unit_s,
        "x_p": np.column_stack([p[I_LP] * cos_p, p[I_LP] * sin_p]),
        "x_q": distal + lq[:, None] * unit_s,
        "p_c": fixed([p[I_XPC], p[I_YPC]]),
        "q_c": fixed([p[I_XQC], p[I_YQC]]),
    }


def joint_positions(th_p: float, th_1: float, p: np.ndarray, *,
                    distal_length: float | None = None,
                    l_q: float | None = None) -> dict[str, np.ndarray]:
    """Every joint of the finger at psi = (th_p, th_1) [rad], as ``JOINTS`` -> (x, y) [m].

    ``distal_length`` is the drawn length of the second phalanx [m] (the paper's
    drawing dimension n, reading R9); by default it reaches the second object
    point at the first contact, l_q(th_pc). ``l_q`` places x_q on the second
    phalanx [m] (frozen at the second contact, reading R5); by default the same
    l_q(th_pc). NaN positions outside the four-bar workspace (Eq. 12 has no
    solution there).
    """
    paths = joint_paths(th_p, th_1, p, distal_length=distal_length,
                        l_q=None if l_q is None else [l_q])
    return {name: xy[0] for name, xy in paths.items()}


def link_lengths(joints: dict[str, np.ndarray]) -> dict[str, float]:
    """Length of every bar of ``LINKS`` [m] from joint positions."""
    return {name: float(np.hypot(*(joints[j] - joints[i]))) for name, i, j in LINKS}


def design_lengths(p: np.ndarray) -> dict[str, float]:
    """The constant bar lengths the design states [m] (every ``LINKS`` entry but rho, n)."""
    return {"e-g": math.hypot(p[I_E], p[I_G]), "m": p[I_M], "a": p[I_A], "b": p[I_B],
            "c": p[I_C], "d": p[I_D], "d_1": p[I_D1]}


def interior_angle(joints: dict[str, np.ndarray], before: str, corner: str, after: str) -> float:
    """Counter-clockwise angle at ``corner`` from the ray to ``before`` to the ray to
    ``after`` [rad], in [0, 2 pi).

    The four-bar is traversed clockwise (pivot_d, distal, b_c, c_d), so this is
    the interior angle, reflex ones included (th_2 exceeds pi near the edge of
    the workspace where th_3 -> 0).
    """
    u = joints[before] - joints[corner]
    v = joints[after] - joints[corner]
    return math.atan2(u[0] * v[1] - u[1] * v[0], float(u @ v)) % (2.0 * math.pi)


def four_bar_angles(joints: dict[str, np.ndarray]) -> tuple[float, float, float, float]:
    """Interior angles (th_1, th_2, th_3, th_4) [rad] of the quadrilateral d, a, b, c."""
    return (interior_angle(joints, "c_d", "pivot_d", "distal"),
            interior_angle(joints, "pivot_d", "distal", "b_c"),
            interior_angle(joints, "distal", "b_c", "c_d"),
            interior_angle(joints, "b_c", "c_d", "pivot_d"))


def bounding_box(frames: list[dict[str, np.ndarray]], margin: float = 0.0):
    """(x_min, x_max, y_min, y_max) [m] over every finite point of ``frames``, widened by
    ``margin``; a frame is ``joint_positions`` (name -> (x, y)) or ``joint_paths``
    (name -> (n, 2))."""
    pts = np.concatenate([np.reshape(v, (-1, 2)) for f in frames for v in f.values()])
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    lo, hi = pts.min(axis=0) - margin, pts.max(axis=0) + margin
    return lo[0], hi[0], lo[1], hi[1]
