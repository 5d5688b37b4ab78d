"""The paper's finger config (``configs/paper.yaml``) as a linkage config, for the linkage tools.

``finger export mjcf`` and ``finger validate`` work on a compiled linkage
(``core.linkage_config``). A paper config (a top-level ``finger:``) describes
the same finger by the dimensions of Sect. 3.1; ``linkage_document`` lays
each mechanism out as ``configs/paper-linkage.yaml`` does (its comments give
the layout, docs/reading.md R12):

* ground: O, an x axis point, the actuator's fixed end at l (cos, sin)(2 alpha - gamma);
* phalanx_1: O, the crank's pivot at (e, g), the second joint at (m, 0), m = h + e;
* phalanx_2: the joint at O, b_c at b (cos, sin)(-atan(g/h) - phi), the contact
  segment's far end at |q_c| + m along x (no shorter than the distance from the
  joint to the object point, whatever the pose);
* crank: pivot, c_d at (d, 0), d = d_1 + d_2, the actuator's attachment at (-d_1, 0);
* coupler: c_d, b_c at (c, 0);

joints th_p, th_1 .. th_4 with the paper's angles, stiffnesses and rest angles;
the prismatic actuator k_rho; stick contacts p (phalanx_1's axis) and q
(phalanx_2's) with k_c at p_c, q_c. Lengths [m], angles [rad].
"""
from __future__ import annotations

import math

import yaml

from core.config import is_linkage_file, load_config
from core.linkage_config import load_linkage_config
from core.model.design import I_ALPHA, I_GAMMA, I_L, FingerDesign


def _m(x: float) -> str:
    return f"{float(x)!r} m"


def _pt(x: float, y: float) -> list[str]:
    return [_m(x), _m(y)]


def linkage_values(d: FingerDesign) -> dict:
    """The ``linkage:`` section of the finger ``d`` (module docstring)."""
    p = d.as_vector()
    base_angle = 2 * p[I_ALPHA] - p[I_GAMMA]
    bc_angle = -math.atan2(d.g, d.h) - d.phi
    tip = math.hypot(d.x_qc, d.y_qc) + d.h + d.e  # >= |q_c - joint_q|: the line reaches q_c

    def joint(connects, angle, k, rest):
        return {"connects": connects, "angle": angle, "stiffness": f"{float(k)!r} N*m/rad",
                "rest": f"{float(rest)!r} rad"}

    def contact(phalanx, segment, xy, k):
        return {"phalanx": phalanx, "segment": segment, "side": "left", "object_point": _pt(*xy),
                "stiffness": f"{float(k)!r} N/m", "model": "stick"}

    return {
        "bodies": {
            "ground": {"points": {"O": _pt(0, 0), "x_axis": _pt(0.01, 0),
                                  "actuator_base": _pt(p[I_L] * math.cos(base_angle),
                                                       p[I_L] * math.sin(base_angle))}},
            "phalanx_1": {"points": {"O": _pt(0, 0), "pivot_d": _pt(d.e, d.g),
                                     "joint_q": _pt(d.h + d.e, 0)}},
            "phalanx_2": {"points": {"joint_q": _pt(0, 0),
                                     "b_c": _pt(d.b * math.cos(bc_angle), d.b * math.sin(bc_angle)),
                                     "tip": _pt(tip, 0)}},
            "crank": {"points": {"pivot": _pt(0, 0), "c_d": _pt(d.d_1 + d.d_2, 0),
                                 "attach": _pt(-d.d_1, 0)}},
            "coupler": {"points": {"c_d": _pt(0, 0), "b_c": _pt(d.c, 0)}},
        },
        "joints": {
            "th_p": joint(["ground.O", "phalanx_1.O"], ["ground.x_axis", "phalanx_1.joint_q"],
                          d.k_p, d.th_p0),
            "th_1": joint(["phalanx_1.pivot_d", "crank.pivot"], ["crank.c_d", "phalanx_1.joint_q"],
                          d.k_1, d.th_10),
            "th_2": joint(["phalanx_1.joint_q", "phalanx_2.joint_q"],
                          ["phalanx_1.pivot_d", "phalanx_2.b_c"], d.k_2, d.th_20),
            "th_3": joint(["phalanx_2.b_c", "coupler.b_c"], ["phalanx_2.joint_q", "coupler.c_d"],
                          d.k_3, d.th_30),
            "th_4": joint(["coupler.c_d", "crank.c_d"], ["coupler.b_c", "crank.pivot"],
                          d.k_4, d.th_40),
        },
        "actuator": {"kind": "prismatic", "between": ["ground.actuator_base", "crank.attach"],
                     "stiffness": f"{float(d.k_rho)!r} N/m"},
        "contacts": {
            "p": contact("phalanx_1", ["phalanx_1.O", "phalanx_1.joint_q"], (d.x_pc, d.y_pc), d.k_c_p),
            "q": contact("phalanx_2", ["phalanx_2.joint_q", "phalanx_2.tip"], (d.x_qc, d.y_qc), d.k_c_q),
        },
        "coordinates": ["th_p", "th_1"],
        "phalanges": ["phalanx_1", "phalanx_2"],
    }


def linkage_document(cfg) -> dict:
    """A linkage config (parsed YAML) of a loaded paper config ``cfg`` (``core.config.StudyConfig``):
    the base finger and each mechanism complete, the sweep of rho0 and the QSM steps."""
    return {
        "linkage": linkage_values(cfg.finger),
        "mechanisms": {name: {"description": mech.description, **linkage_values(mech.design)}
                       for name, mech in cfg.mechanisms.items()},
        "sweep": {"start": _m(cfg.sweep.rho0_start), "stop": _m(cfg.sweep.rho0_stop),
                  "points": cfg.sweep.points},
        "qsm": {"steps": [_m(s) for s in cfg.qsm_steps]},
    }


def load_any_linkage(path):
    """``core.linkage_config.LinkageStudyConfig`` of a linkage config, or of a paper config
    laid out as a linkage (``linkage_document``; its text records the source)."""
    if is_linkage_file(path):
        return load_linkage_config(path)
    cfg = load_config(path)
    text = (f"# The paper finger config {path} laid out as a linkage by core/paper_linkage.py\n"
            + yaml.safe_dump(linkage_document(cfg), sort_keys=False))
    return load_linkage_config(path, text=text)
