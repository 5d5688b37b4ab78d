"""The finger's design as a flat float64 vector (SI units, radians).

The compiled kernels take one ``float64[N_PARAMS]`` array per design so that a
batch of designs is a 2-D array and nothing in the hot path looks up names.
``FingerDesign`` is the readable Python face of the same numbers; ``as_vector``
packs it and fills the derived constants of Sections 3.2.1-3.2.3.

Glossary (paper symbol -> field): see ``core/model/__init__.py``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace

import numpy as np

# --- primary quantities (what a config states) -------------------------------
I_E, I_H, I_G, I_B, I_C, I_LX, I_LY, I_D1, I_D2, I_PHI = range(10)  # [m], phi [rad]
I_KP, I_K1, I_K2, I_K3, I_K4 = range(10, 15)  # joint stiffnesses [N*m/rad]
I_KRHO = 15  # actuator stiffness [N/m]
I_KCP, I_KCQ = 16, 17  # object stiffness at contact p and q [N/m]
I_THP0, I_TH10, I_TH20, I_TH30, I_TH40 = range(18, 23)  # rest angles [rad]
I_XPC, I_YPC, I_XQC, I_YQC = range(23, 27)  # contact points p_c, q_c [m]
N_PRIMARY = 27
# --- derived constants (filled by ``complete``) ------------------------------
I_A, I_D, I_L, I_R1, I_ALPHA, I_BETA, I_GAMMA, I_M, I_LP, I_THPC = range(27, 37)
# cos and sin of the constant offsets of Eq. (14)'s angles, th'_p = th_p + (gamma - alpha)
# and th'_1 = th_1 - beta: the kernels rotate cos/sin of th_p, th_1 by them
# instead of evaluating four more cos/sin per configuration.
I_COS_GA, I_SIN_GA, I_COS_B, I_SIN_B = range(37, 41)
N_PARAMS = 41


#: Sign conditions of a parameter (``Parameter.bound``).
POSITIVE, NON_NEGATIVE = "positive", "non-negative"


@dataclass(frozen=True)
class Parameter:
    """One primary quantity of the design vector, as ``FingerDesign`` declares it.

    ``unit`` is its SI unit as text ("m", "rad", "N*m/rad", "N/m"; ``core.config``
    reads it), ``bound`` its sign condition (POSITIVE, NON_NEGATIVE or None), and
    ``section``/``key`` where a config states it: ``object`` / ``p_c[0]`` is the
    first coordinate of the point ``p_c``.
    """

    name: str
    unit: str
    bound: str | None
    section: str
    key: str

    @property
    def point(self) -> tuple[str, int] | None:
        """(point key, coordinate index) of a coordinate of a point, else None."""
        key, bracket, index = self.key.partition("[")
        return (key, int(index.rstrip("]"))) if bracket else None


def _parameter(unit: str, section: str, bound: str | None = None, key: str | None = None):
    """A ``FingerDesign`` field with its ``Parameter`` data (the field's name is the key by default)."""
    return field(metadata={"unit": unit, "section": section, "bound": bound, "key": key})


@dataclass(frozen=True)
class FingerDesign:
    """One finger and the object it grasps, in SI units and radians.

    Lengths [m]: e, h, g, b, c, l_x, l_y, d_1, d_2 (Sect. 3.1), the contact
    points (x_pc, y_pc), (x_qc, y_qc) in the base frame (Sect. 3.2.3).
    Angles [rad]: phi (Sect. 3.1) and the rest angles th_p0 .. th_40 (Sect. 3.3.2).
    Torsional stiffnesses [N*m/rad]: k_p (joint th_p), k_1 .. k_4 (four-bar joints).
    Linear stiffnesses [N/m]: k_rho (actuator spring), k_c_p and k_c_q (object at
    contact p and q; the paper uses one k_c for both).

    The fields are the parameter schema, written once: their order is the design
    vector's (the I_* indices), and each carries its unit, sign bound and config
    place (``PARAMETERS``), which ``core.config`` and ``core.design_map`` read.
    """

    e: float = _parameter("m", "geometry", POSITIVE)
    h: float = _parameter("m", "geometry", POSITIVE)
    g: float = _parameter("m", "geometry", POSITIVE)
    b: float = _parameter("m", "geometry", POSITIVE)
    c: float = _parameter("m", "geometry", POSITIVE)
    l_x: float = _parameter("m", "geometry", POSITIVE)
    l_y: float = _parameter("m", "geometry", POSITIVE)
    d_1: float = _parameter("m", "geometry", POSITIVE)
    d_2: float = _parameter("m", "geometry", POSITIVE)
    phi: float = _parameter("rad", "geometry")
    k_p: float = _parameter("N*m/rad", "stiffness", NON_NEGATIVE)
    k_1: float = _parameter("N*m/rad", "stiffness", NON_NEGATIVE)
    k_2: float = _parameter("N*m/rad", "stiffness", NON_NEGATIVE)
    k_3: float = _parameter("N*m/rad", "stiffness", NON_NEGATIVE)
    k_4: float = _parameter("N*m/rad", "stiffness", NON_NEGATIVE)
    k_rho: float = _parameter("N/m", "stiffness", POSITIVE)
    k_c_p: float = _parameter("N/m", "object", NON_NEGATIVE)
    k_c_q: float = _parameter("N/m", "object", NON_NEGATIVE)
    th_p0: float = _parameter("rad", "rest_angles")
    th_10: float = _parameter("rad", "rest_angles")
    th_20: float = _parameter("rad", "rest_angles")
    th_30: float = _parameter("rad", "rest_angles")
    th_40: float = _parameter("rad", "rest_angles")
    x_pc: float = _parameter("m", "object", key="p_c[0]")
    y_pc: float = _parameter("m", "object", key="p_c[1]")
    x_qc: float = _parameter("m", "object", key="q_c[0]")
    y_qc: float = _parameter("m", "object", key="q_c[1]")

    def as_vector(self) -> np.ndarray:
        """Pack into the kernels' ``float64[N_PARAMS]`` layout, derived constants filled."""
        p = np.zeros(N_PARAMS)
        p[:N_PRIMARY] = [getattr(self, f.name) for f in fields(self)]
        complete(p)
        return p

    def replace(self, **changes) -> "FingerDesign":
        return replace(self, **changes)

    @classmethod
    def from_vector(cls, p: np.ndarray) -> "FingerDesign":
        return cls(*(float(x) for x in p[:N_PRIMARY]))


#: The parameter schema: every primary quantity in design-vector order.
PARAMETERS = tuple(Parameter(f.name, f.metadata["unit"], f.metadata["bound"], f.metadata["section"],
                             f.metadata["key"] or f.name) for f in fields(FingerDesign))
PRIMARY_NAMES = tuple(p.name for p in PARAMETERS)
assert len(PRIMARY_NAMES) == N_PRIMARY
# The kernels' indices name the fields in their order: I_KCP is k_c_p's, I_THP0 th_p0's, ...
assert all(globals()["I_" + name.replace("_", "").upper()] == i for i, name in enumerate(PRIMARY_NAMES))


def complete(p: np.ndarray) -> None:
    """Fill the derived constants of ``p`` in place (Sects. 3.2.1-3.2.3).

    a = sqrt(h^2 + g^2), d = d_1 + d_2 (Sect. 3.2.1); l = sqrt(l_x^2 + l_y^2),
    r_1 = sqrt(e^2 + g^2), alpha = atan(g/e), beta = pi - alpha - atan(g/h),
    gamma = pi/2 - atan(l_x/l_y) (Sect. 3.2.2); m = h + e, l_p = |p_c|,
    th_pc = atan2(y_pc, x_pc) (Sect. 3.2.3); cos and sin of gamma - alpha and of
    beta. Lengths [m], angles [rad].
    """
    p[I_A] = math.hypot(p[I_H], p[I_G])
    p[I_D] = p[I_D1] + p[I_D2]
    p[I_L] = math.hypot(p[I_LX], p[I_LY])
    p[I_R1] = math.hypot(p[I_E], p[I_G])
    p[I_ALPHA] = math.atan2(p[I_G], p[I_E])
    p[I_BETA] = math.pi - p[I_ALPHA] - math.atan2(p[I_G], p[I_H])
    p[I_GAMMA] = 0.5 * math.pi - math.atan2(p[I_LX], p[I_LY])
    p[I_M] = p[I_H] + p[I_E]
    p[I_LP] = math.hypot(p[I_XPC], p[I_YPC])
    p[I_THPC] = math.atan2(p[I_YPC], p[I_XPC])
    p[I_COS_GA], p[I_SIN_GA] = math.cos(p[I_GAMMA] - p[I_ALPHA]), math.sin(p[I_GAMMA] - p[I_ALPHA])
    p[I_COS_B], p[I_SIN_B] = math.cos(p[I_BETA]), math.sin(p[I_BETA])


def paper_design(mechanism: str = "a") -> FingerDesign:
    """The paper's finger (Sects. 3.1, 3.3.2) with the stiffnesses of Fig. 5's
    mechanism (a)-(d), read as ``docs/reading.md`` says (R2, R3, R10)
    (torsional stiffnesses in N*mm/rad). For tests and examples; the CLI reads
    the same numbers from ``configs/paper.yaml``."""
    mm, nmm = 1e-3, 1e-3
    stiff = {
        "a": dict(k_p=0.0, k_1=1 * nmm, k_2=0.0, k_3=0.0, k_4=0.0, k_c=1e6),
        "b": dict(k_p=0.0, k_1=1 * nmm, k_2=0.0, k_3=0.0, k_4=0.0, k_c=500.0),
        "c": dict(k_p=1 * nmm, k_1=2 * nmm, k_2=1 * nmm, k_3=1 * nmm, k_4=1 * nmm, k_c=1e6),
        "d": dict(k_p=4 * nmm, k_1=1 * nmm, k_2=0.0, k_3=0.0, k_4=0.0, k_c=1e6),
    }[mechanism]
    k_c = stiff.pop("k_c")
    return FingerDesign(
        e=6 * mm, h=54 * mm, g=10 * mm, b=8 * mm, c=54 * mm,
        l_x=25 * mm, l_y=20 * mm, d_1=10 * mm, d_2=9 * mm,
        phi=math.radians(134.5),
        k_rho=1e3, k_c_p=k_c, k_c_q=k_c,
        th_p0=math.pi / 4, th_10=math.pi / 2, th_20=1.437, th_30=1.819, th_40=1.457,
        x_pc=15 * mm, y_pc=20 * mm, x_qc=15 * mm, y_qc=65 * mm,
        **stiff,
    )
