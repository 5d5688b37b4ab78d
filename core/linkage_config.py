"""A planar linkage-driven finger described in YAML: read, check, and compile to arrays.

A config with a top-level ``linkage:`` section (``docs/linkage.md``;
``configs/paper-linkage.yaml``, ``configs/three-phalanx.yaml``) describes a
finger of any shape: bodies with named points, revolute joints, linear
springs, one actuator and the contacts with the object. ``load_linkage_config``
reads it with the same units and errors as ``core.config`` (one
``ConfigError`` naming the file, key and value), applies each mechanism's
overrides and compiles each mechanism into ``core.model.linkage.Linkage``
arrays for the generic model. Everything is SI inside: [m], [rad], [N*m/rad],
[N/m], [N*m].
"""
from __future__ import annotations

import copy
import hashlib
import math
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from core.config import (
    ANGLE, LENGTH, LINEAR_STIFFNESS, MAX_NAME, NON_NEGATIVE, POSITIVE, TORQUE, TORSIONAL_STIFFNESS,
    ConfigError, Dimension, QuantityError, _NAME, _decode, _parse_yaml, _read_bytes, parse_quantity,
    is_linkage_document, is_linkage_file,  # noqa: F401 (read here, decided in core.config)
)
from core.model.linkage import arrays as la


_TOP_KEYS = ("linkage", "mechanisms", "sweep", "qsm", "report")
_LINKAGE_KEYS = ("bodies", "joints", "springs", "actuator", "contacts", "coordinates", "phalanges")
_JOINT_KEYS = ("connects", "stiffness", "rest", "angle")
_SPRING_KEYS = ("between", "stiffness", "free_length")
_CONTACT_KEYS = ("phalanx", "segment", "side", "object_point", "stiffness", "model")
_ACTUATOR_KEYS = {"prismatic": ("kind", "between", "stiffness"),
                  "rotary": ("kind", "joint", "stiffness"),
                  "torque": ("kind", "joint")}
#: The command of each actuator kind: its name, dimension and column unit.
COMMANDS = {"prismatic": ("rho0", LENGTH), "rotary": ("angle0", ANGLE), "torque": ("torque", TORQUE)}
GROUND = "ground"


@dataclass(frozen=True)
class LinkageNames:
    """What the arrays of a ``Linkage`` are called in the description (for columns and messages)."""

    tree_joints: tuple[str, ...]   # q's entries, in tree order
    cut_joints: tuple[str, ...]
    coordinates: tuple[str, ...]   # psi, as joint names
    bodies: tuple[str, ...]        # body index -> name (0 = ground)
    phalanges: tuple[str, ...]
    contacts: tuple[str, ...]
    springs: tuple[str, ...]       # point-to-point springs (the prismatic actuator's is "actuator")
    actuator: str                  # "prismatic", "rotary" or "torque"

    @property
    def joints(self) -> tuple[str, ...]:
        """Every joint, in the order of the rows of ``Linkage.W``."""
        return self.tree_joints + self.cut_joints


@dataclass(frozen=True)
class CompiledLinkage:
    """One mechanism: its arrays, names, the start of its sweep and what the check found."""

    name: str
    description: str
    linkage: la.Linkage
    names: LinkageNames
    psi_rest: np.ndarray          # rest angles of psi [rad]
    q_closed: np.ndarray          # the closed rest configuration, q [rad]
    mode_sign: float              # assembly mode (sign of det Phi_lambda)
    rest_gap: float               # loop-closure gap of the stated rest angles [m]
    values: dict                  # the description with this mechanism's overrides (raw YAML)
    body_points: dict = field(default_factory=dict)  # body -> point -> (x, y) in its frame [m]


@dataclass(frozen=True)
class CommandSweep:
    start: float
    stop: float
    points: int
    dimension: Dimension

    def grid(self) -> np.ndarray:
        return np.linspace(self.start, self.stop, self.points)


@dataclass(frozen=True)
class LinkageStudyConfig:
    path: Path
    text: str
    sha256: str
    mechanisms: dict[str, CompiledLinkage]
    sweep: CommandSweep
    qsm_steps: tuple[float, ...]
    command: str                  # column name of the command (rho0, angle0, torque)
    resolved: dict = field(default_factory=dict)


class _Head(NamedTuple):
    """What a linkage config says before its linkage is compiled (``_read_head``)."""
    raw: bytes
    text: str
    data: dict            # the whole document
    reader: "_Reader"
    base: dict            # the ``linkage`` mapping
    command: str          # the command's column (rho0, angle0, torque)
    dimension: Any        # the command's dimension
    mechanisms: dict      # name -> overrides
    sweep: "CommandSweep"


def _read_head(file: str, text: str | None) -> _Head:
    """Read the config at ``file`` (or, given, its ``text``) up to its sweep: the parts
    that need no kernels. Raises ConfigError."""
    raw = _read_bytes(file) if text is None else text.encode("utf-8")
    text = _decode(raw, file) if text is None else text
    data = _parse_yaml(text, file)
    r = _Reader(file)
    r.mapping(data, "", _TOP_KEYS, required=("linkage", "sweep"))
    base = data["linkage"]
    r.mapping(base, "linkage", _LINKAGE_KEYS, required=("bodies", "joints", "actuator", "phalanges"))
    kind = r.actuator_kind(base.get("actuator"), "linkage.actuator")
    command, dimension = COMMANDS[kind]
    mechanisms = data.get("mechanisms") or {"default": {}}
    if not isinstance(mechanisms, dict):
        r.fail("mechanisms", "must be a mapping of mechanism name to overrides", mechanisms)
    return _Head(raw, text, data, r, base, command, dimension, mechanisms, r.sweep(data["sweep"], dimension))


def sweep_and_steps(path) -> tuple[CommandSweep, tuple[float, ...], list[str]]:
    """The sweep, the QSM steps (SI, of the command's dimension) and the mechanism names
    of the linkage config at ``path``, read without compiling its linkage: what sizes a
    run before its kernels are imported (``core.linkage_study.run_work``). Raises
    ConfigError."""
    head = _read_head(str(path), None)
    return (head.sweep, head.reader.qsm_steps(head.data.get("qsm", {}), head.dimension),
            list(head.mechanisms))


def unclosed_linkage(path) -> la.Linkage:
    """The base linkage of the config at ``path`` as arrays, its loops not yet closed. No
    kernel runs when the config names its coordinates, and the arrays have the types
    of every linkage's: ``core.warmup`` compiles the statics for them while another
    process compiles the kinematics. Raises ConfigError."""
    head = _read_head(str(path), None)
    return head.reader.builder("linkage", "", head.base, head.sweep).linkage()


def load_linkage_config(path, text: str | None = None) -> LinkageStudyConfig:
    """Read, check and compile the linkage config at ``path`` (or, given, its ``text``, a
    linkage document made from that file). Raises ConfigError."""
    file = str(path)
    raw, text, data, r, base, command, dimension, mechanisms, sweep = _read_head(file, text)
    # The base description first, so that its mistakes are named under ``linkage``;
    # then each mechanism, whose mistakes (from its overrides) are named under its key.
    r.compile("linkage", "", base, sweep)
    compiled = {}
    for name, over in mechanisms.items():
        key = f"mechanisms.{name}"
        if not isinstance(name, str) or not _NAME.match(name):
            r.fail(key, "a mechanism name must be a string of letters, digits, '_', '-' or '.'", name)
        if len(name) > MAX_NAME:
            r.fail(key, f"a mechanism name is part of file names: at most {MAX_NAME} characters", name)
        over = {} if over is None else over
        r.mapping(over, key, ("description", *_LINKAGE_KEYS))
        description = over.get("description", "")
        values = _merge(base, {k: v for k, v in over.items() if k != "description"})
        r.prefixes = {"linkage": key}  # errors in an override name the mechanism's key
        compiled[name] = r.compile(name, description, values, sweep)
        r.prefixes = {}
    steps = r.qsm_steps(data.get("qsm", {}), dimension)
    return LinkageStudyConfig(path=Path(path), text=text, sha256=hashlib.sha256(raw).hexdigest(),
                              mechanisms=compiled, sweep=sweep, qsm_steps=steps, command=command,
                              resolved=copy.deepcopy(data))


def _merge(base: dict, over: dict) -> dict:
    """``base`` with ``over``'s keys replaced, recursively in mappings."""
    out = copy.deepcopy(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def _rot90(v):
    return np.array([-v[1], v[0]])


class _Reader:
    """Reads one description, raising ConfigError at the first bad entry."""

    def __init__(self, file: str):
        self.file = file
        self.prefixes: dict[str, str] = {}

    def fail(self, key: str, message: str, value: Any = None):
        for old, new in self.prefixes.items():
            if key.startswith(old):
                key = new + key[len(old):]
        raise ConfigError(self.file, key or None, message, value)

    def mapping(self, data, key, allowed, required=()):
        if not isinstance(data, dict):
            self.fail(key, f"must be a mapping with keys: {', '.join(allowed)}", data)
        for name, value in data.items():
            if name not in allowed:
                self.fail(f"{key}.{name}" if key else str(name),
                          f"unknown key; allowed here: {', '.join(allowed)}", value)
        for name in required:
            if name not in data:
                self.fail(f"{key}.{name}" if key else name, "missing")
        return data

    def quantity(self, raw, key, dim, bound=None):
        """One quantity in SI, its sign ``bound`` (POSITIVE, NON_NEGATIVE) and physical
        bounds checked by ``core.config.parse_quantity``."""
        try:
            return parse_quantity(raw, dim, bound=bound)
        except QuantityError as exc:
            self.fail(key, str(exc), raw)

    def point(self, raw, key):
        if not isinstance(raw, list) or len(raw) != 2:
            self.fail(key, "expected a point [x, y] of two lengths (e.g. [15 mm, 20 mm])", raw)
        return np.array([self.quantity(v, f"{key}[{i}]", LENGTH) for i, v in enumerate(raw)])

    def actuator_kind(self, data, key):
        if not isinstance(data, dict):
            self.fail(key, "must be a mapping with a 'kind' (prismatic, rotary or torque)", data)
        kind = data.get("kind")
        if kind not in _ACTUATOR_KEYS:
            self.fail(f"{key}.kind", "expected prismatic, rotary or torque", kind)
        return kind

    def sweep(self, data, dim):
        self.mapping(data, "sweep", ("start", "stop", "points"), required=("start", "stop", "points"))
        start = self.quantity(data["start"], "sweep.start", dim)
        stop = self.quantity(data["stop"], "sweep.stop", dim)
        if stop == start:
            self.fail("sweep.stop", "must differ from sweep.start", data["stop"])
        points = data["points"]
        if isinstance(points, bool) or not isinstance(points, int) or points < 2:
            self.fail("sweep.points", "expected a whole number of points, at least 2 (e.g. 201)", points)
        return CommandSweep(start, stop, points, dim)

    def qsm_steps(self, data, dim):
        self.mapping(data, "qsm", ("steps",))
        steps = data.get("steps", [])
        if not isinstance(steps, list):
            self.fail("qsm.steps", f"expected a list of steps, each {dim.describe()}", steps)
        return tuple(self.quantity(s, f"qsm.steps[{i}]", dim, POSITIVE) for i, s in enumerate(steps))

    # -- references --
    def ref(self, raw, key, bodies):
        """'body.point' -> (body name, point [m] in the body's frame)."""
        if not isinstance(raw, str) or raw.count(".") != 1:
            self.fail(key, "expected a point reference 'body.point' (e.g. 'proximal.O')", raw)
        body, point = raw.split(".")
        if body not in bodies:
            self.fail(key, f"unknown body {body!r}; bodies: {', '.join(bodies)}", raw)
        if point not in bodies[body]:
            known = ", ".join(bodies[body]) or "none"
            self.fail(key, f"body {body!r} has no point {point!r}; its points: {known}", raw)
        return body, bodies[body][point]

    def pair(self, raw, key, bodies):
        if not isinstance(raw, list) or len(raw) != 2:
            self.fail(key, "expected two point references [body.point, body.point]", raw)
        return [self.ref(v, f"{key}[{i}]", bodies) for i, v in enumerate(raw)]

    # -- the description --
    def bodies(self, data, key):
        if not isinstance(data, dict) or GROUND not in data:
            self.fail(key, f"must be a mapping of body names, one of them '{GROUND}'", data)
        out = {}
        for name, body in data.items():
            bkey = f"{key}.{name}"
            if not isinstance(name, str) or "." in name or not name:
                self.fail(bkey, "a body name must be a non-empty string without '.'", name)
            self.mapping(body, bkey, ("points",), required=("points",))
            pts = body["points"]
            if not isinstance(pts, dict) or not pts:
                self.fail(f"{bkey}.points", "must map point names to [x, y] lengths", pts)
            out[name] = {str(p): self.point(v, f"{bkey}.points.{p}") for p, v in pts.items()}
        return out

    def compile(self, name, description, d, sweep) -> CompiledLinkage:
        return self.builder(name, description, d, sweep).build()

    def builder(self, name, description, d, sweep) -> "_Builder":
        """The ``_Builder`` of description ``d``, its entries read and checked."""
        bodies = self.bodies(d["bodies"], "linkage.bodies")
        joints = self.joints(d["joints"], "linkage.joints", bodies)
        springs = self.springs(d.get("springs") or {}, "linkage.springs", bodies)
        phalanges = self.phalanges(d["phalanges"], "linkage.phalanges", bodies)
        contacts = self.contacts(d.get("contacts") or {}, "linkage.contacts", bodies, phalanges)
        actuator = self.actuator(d["actuator"], "linkage.actuator", bodies, joints)
        coords = d.get("coordinates")
        if coords is not None:
            if not isinstance(coords, list) or not all(isinstance(c, str) for c in coords):
                self.fail("linkage.coordinates", "expected a list of joint names", coords)
            for i, c in enumerate(coords):
                if c not in joints:
                    self.fail(f"linkage.coordinates[{i}]", f"unknown joint; joints: {', '.join(joints)}", c)
        return _Builder(self, name, description, d, bodies, joints, springs, phalanges, contacts,
                        actuator, coords, sweep)

    def joints(self, data, key, bodies):
        if not isinstance(data, dict) or not data:
            self.fail(key, "must map joint names to joints", data)
        out = {}
        for name, j in data.items():
            jkey = f"{key}.{name}"
            self.mapping(j, jkey, _JOINT_KEYS, required=("connects",))
            (a, pa), (b, pb) = self.pair(j["connects"], f"{jkey}.connects", bodies)
            if a == b:
                self.fail(f"{jkey}.connects", "a joint connects two different bodies", j["connects"])
            angle = None
            if "angle" in j:
                (ra, va), (rb, vb) = self.pair(j["angle"], f"{jkey}.angle", bodies)
                if {ra, rb} != {a, b}:
                    self.fail(f"{jkey}.angle", f"the two rays must be on the joint's bodies {a} and {b}", j["angle"])
                angle = (ra, va - (pa if ra == a else pb), rb, vb - (pb if rb == b else pa))
                if not (np.hypot(*angle[1]) > 0 and np.hypot(*angle[3]) > 0):
                    self.fail(f"{jkey}.angle", "a ray's point must differ from the joint's point", j["angle"])
            k = self.quantity(j.get("stiffness", "0 N*m/rad"), f"{jkey}.stiffness", TORSIONAL_STIFFNESS,
                              NON_NEGATIVE)
            rest = self.quantity(j.get("rest", "0 rad"), f"{jkey}.rest", ANGLE)
            out[name] = dict(a=a, b=b, pa=pa, pb=pb, angle=angle, k=k, rest=rest, key=jkey)
        return out

    def springs(self, data, key, bodies):
        if not isinstance(data, dict):
            self.fail(key, "must map spring names to springs", data)
        out = {}
        for name, s in data.items():
            skey = f"{key}.{name}"
            self.mapping(s, skey, _SPRING_KEYS, required=_SPRING_KEYS)
            ends = self.pair(s["between"], f"{skey}.between", bodies)
            out[name] = dict(ends=ends,
                             k=self.quantity(s["stiffness"], f"{skey}.stiffness", LINEAR_STIFFNESS, NON_NEGATIVE),
                             l0=self.quantity(s["free_length"], f"{skey}.free_length", LENGTH, NON_NEGATIVE))
        return out

    def phalanges(self, data, key, bodies):
        if not isinstance(data, list) or not data:
            self.fail(key, "expected the list of phalanx bodies, from the base out", data)
        for i, b in enumerate(data):
            if b not in bodies or b == GROUND:
                self.fail(f"{key}[{i}]", f"not a moving body; bodies: {', '.join(bodies)}", b)
        if len(set(data)) != len(data):
            self.fail(key, "a phalanx is listed twice", data)
        return list(data)

    def contacts(self, data, key, bodies, phalanges):
        if not isinstance(data, dict):
            self.fail(key, "must map contact names to contacts", data)
        out = {}
        for name, c in data.items():
            ckey = f"{key}.{name}"
            self.mapping(c, ckey, _CONTACT_KEYS, required=("phalanx", "segment", "object_point", "stiffness"))
            body = c["phalanx"]
            if body not in phalanges:
                self.fail(f"{ckey}.phalanx", f"not a phalanx; phalanges: {', '.join(phalanges)}", body)
            (b0, p0), (b1, p1) = self.pair(c["segment"], f"{ckey}.segment", bodies)
            if b0 != body or b1 != body:
                self.fail(f"{ckey}.segment", f"both points must be on the phalanx {body!r}", c["segment"])
            length = float(np.hypot(*(p1 - p0)))
            if not length > 0:
                self.fail(f"{ckey}.segment", "the segment's two points coincide", c["segment"])
            side = c.get("side", "left")
            if side not in ("left", "right"):
                self.fail(f"{ckey}.side", "expected left or right (of the segment, from its first point)", side)
            model = c.get("model", "stick")
            if model not in la.CONTACT_MODELS:
                self.fail(f"{ckey}.model", f"expected one of: {', '.join(la.CONTACT_MODELS)}", model)
            k = self.quantity(c["stiffness"], f"{ckey}.stiffness", LINEAR_STIFFNESS, POSITIVE)
            t = (p1 - p0) / length
            n = _rot90(t) if side == "left" else -_rot90(t)
            out[name] = dict(body=body, o=p0, t=t, n=n, length=length,
                             anchor=self.point(c["object_point"], f"{ckey}.object_point"),
                             k=k, model=la.CONTACT_MODELS[model])
        return out

    def actuator(self, data, key, bodies, joints):
        kind = self.actuator_kind(data, key)
        self.mapping(data, key, _ACTUATOR_KEYS[kind], required=_ACTUATOR_KEYS[kind])
        out = dict(kind=kind)
        if kind == "prismatic":
            out["ends"] = self.pair(data["between"], f"{key}.between", bodies)
            out["k"] = self.quantity(data["stiffness"], f"{key}.stiffness", LINEAR_STIFFNESS, POSITIVE)
        else:
            if data["joint"] not in joints:
                self.fail(f"{key}.joint", f"unknown joint; joints: {', '.join(joints)}", data["joint"])
            out["joint"] = data["joint"]
            out["k"] = (self.quantity(data["stiffness"], f"{key}.stiffness", TORSIONAL_STIFFNESS, POSITIVE)
                        if kind == "rotary" else 0.0)
        return out


class _Builder:
    """Turns one checked description into ``Linkage`` arrays (spanning tree, coordinates, checks)."""

    def __init__(self, reader, name, description, values, bodies, joints, springs, phalanges,
                 contacts, actuator, coords, sweep):
        self.r, self.name, self.description, self.values = reader, name, description, values
        self.bodies, self.joints, self.springs = bodies, joints, springs
        self.phalanges, self.contacts, self.actuator = phalanges, contacts, actuator
        self.coords, self.sweep = coords, sweep

    def build(self) -> CompiledLinkage:
        lk, body_names, tree, cuts = self._unchecked()
        return self._checked(lk, body_names, tree, cuts)

    def linkage(self) -> la.Linkage:
        """The ``Linkage`` before its loops are closed at the rest angles and its
        stiffness checked (``build`` does both)."""
        return self._unchecked()[0]

    def _unchecked(self):
        """(the ``Linkage`` as ``linkage`` gives it, the body names, the tree joints, the
        cut joints)."""
        body_names = [GROUND] + [b for b in self.bodies if b != GROUND]
        index = {b: i for i, b in enumerate(body_names)}
        tree, cuts, parent_of = self._spanning_tree(body_names)
        m, L = len(tree), len(cuts)
        n = m - 2 * L
        if n < 1:
            self.r.fail("linkage.joints", f"the linkage has no mobility: {m} tree joints and "
                                          f"{L} loops leave {n} degrees of freedom", list(self.joints))
        arrays = self._arrays(body_names, index, tree, cuts, parent_of)
        return self._with_coordinates(arrays, tree, n), body_names, tree, cuts

    # -- topology --
    def _spanning_tree(self, body_names):
        """Tree joints in the order bodies are reached from the ground (given coordinates
        first, so that they are tree joints), and the cut joints."""
        order = list(self.coords or []) + [j for j in self.joints if j not in (self.coords or [])]
        reached, tree, parent_of = {GROUND}, [], {}
        grew = True
        while grew:
            grew = False
            for j in order:
                if j in tree:
                    continue
                a, b = self.joints[j]["a"], self.joints[j]["b"]
                if (a in reached) != (b in reached):
                    child = b if a in reached else a
                    tree.append(j)
                    parent_of[j] = a if a in reached else b
                    reached.add(child)
                    grew = True
                    break
        for b in body_names:
            if b not in reached:
                self.r.fail(f"linkage.bodies.{b}", "no chain of joints connects this body to the ground")
        cuts = [j for j in self.joints if j not in tree]
        for i, c in enumerate(self.coords or []):
            if c not in tree:
                self.r.fail(f"linkage.coordinates[{i}]", "this joint closes a loop; choose a joint "
                                                         "of an open chain from the ground", c)
        return tree, cuts, parent_of

    @staticmethod
    def _ray_angle(v):
        return math.atan2(v[1], v[0])

    def _arrays(self, body_names, index, tree, cuts, parent_of):
        m, L, B = len(tree), len(cuts), len(body_names)
        J = m + L
        tj_parent = np.zeros(m, np.int64)
        tj_child = np.zeros(m, np.int64)
        tj_ppt, tj_cpt = np.zeros((m, 2)), np.zeros((m, 2))
        tj_sign, tj_offset = np.ones(m), np.zeros(m)
        measure = []  # (body of ray A, body of ray B, offset) per joint
        for j, name in enumerate(tree + cuts):
            jt = self.joints[name]
            if jt["angle"] is None:
                ra, rb, off = jt["a"], jt["b"], 0.0
            else:
                ra, va, rb, vb = jt["angle"]
                off = self._ray_angle(vb) - self._ray_angle(va)
            measure.append((ra, rb, off))
        on_path = np.zeros((B, m), np.bool_)
        for j, name in enumerate(tree):
            jt = self.joints[name]
            P = parent_of[name]
            C = jt["b"] if P == jt["a"] else jt["a"]
            tj_parent[j], tj_child[j] = index[P], index[C]
            tj_ppt[j] = jt["pa"] if P == jt["a"] else jt["pb"]
            tj_cpt[j] = jt["pb"] if P == jt["a"] else jt["pa"]
            ra, rb, off = measure[j]
            tj_sign[j] = 1.0 if rb == C else -1.0
            tj_offset[j] = off
            on_path[index[C]] = on_path[index[P]]
            on_path[index[C], j] = True
        W, w0 = np.zeros((J, m)), np.zeros(J)
        for j in range(m):
            W[j, j] = 1.0
        cut_a, cut_b = np.zeros(L, np.int64), np.zeros(L, np.int64)
        cut_apt, cut_bpt = np.zeros((L, 2)), np.zeros((L, 2))
        for c, name in enumerate(cuts):
            jt = self.joints[name]
            cut_a[c], cut_b[c] = index[jt["a"]], index[jt["b"]]
            cut_apt[c], cut_bpt[c] = jt["pa"], jt["pb"]
            ra, rb, off = measure[m + c]
            # a = theta_B - theta_A + off, theta_b = sum over its path of sign_j (q_j - offset_j)
            coef = on_path[index[rb]].astype(float) - on_path[index[ra]].astype(float)
            W[m + c] = coef * tj_sign
            w0[m + c] = off - float(np.sum(coef * tj_sign * tj_offset))
        names = tree + cuts
        k_joint = np.array([self.joints[j]["k"] for j in names])
        rest = np.array([self.joints[j]["rest"] for j in names])
        spring_names = list(self.springs)
        ends = [self.springs[s]["ends"] for s in spring_names]
        sp_k = [self.springs[s]["k"] for s in spring_names]
        sp_l0 = [self.springs[s]["l0"] for s in spring_names]
        act = self.actuator
        if act["kind"] == "prismatic":
            ends.append(act["ends"])
            sp_k.append(0.0)
            sp_l0.append(0.0)
            spring_names.append("actuator")
            act_index = len(ends) - 1
        else:
            act_index = names.index(act["joint"])
        P = len(ends)
        sp_body = np.zeros((P, 2), np.int64)
        sp_pt = np.zeros((P, 2, 2))
        for s, ((ba, pa), (bb, pb)) in enumerate(ends):
            sp_body[s] = index[ba], index[bb]
            sp_pt[s, 0], sp_pt[s, 1] = pa, pb
        ct = [self.contacts[c] for c in self.contacts]
        C = len(ct)
        all_points = np.array([p for b in self.bodies.values() for p in b.values()])
        length_scale = max(float(np.max(np.hypot(all_points[:, 0], all_points[:, 1]))), 1e-6)
        if act["kind"] == "prismatic":
            torque_scale = act["k"] * length_scale ** 2
        elif act["kind"] == "rotary":
            torque_scale = act["k"]
        else:
            torque_scale = max(abs(self.sweep.start), abs(self.sweep.stop))
        self.names_partial = dict(tree=tuple(tree), cuts=tuple(cuts), springs=tuple(spring_names))
        return dict(
            tj_parent=tj_parent, tj_child=tj_child, tj_ppt=tj_ppt, tj_cpt=tj_cpt, tj_sign=tj_sign,
            tj_offset=tj_offset, on_path=on_path, cut_a=cut_a, cut_b=cut_b, cut_apt=cut_apt,
            cut_bpt=cut_bpt, W=W, w0=w0, k_joint=k_joint, rest_joint=rest, sp_body=sp_body,
            sp_pt=sp_pt, sp_k=np.array(sp_k, float), sp_len0=np.array(sp_l0, float),
            act_kind=np.array([la.ACTUATOR_KINDS[act["kind"]]], np.int64),
            act_index=np.array([act_index], np.int64), act_k=np.array([act["k"]]),
            ct_body=np.array([index[c["body"]] for c in ct], np.int64).reshape(C),
            ct_o=np.array([c["o"] for c in ct], float).reshape(C, 2),
            ct_t=np.array([c["t"] for c in ct], float).reshape(C, 2),
            ct_n=np.array([c["n"] for c in ct], float).reshape(C, 2),
            ct_len=np.array([c["length"] for c in ct], float).reshape(C),
            ct_anchor=np.array([c["anchor"] for c in ct], float).reshape(C, 2),
            ct_k=np.array([c["k"] for c in ct], float).reshape(C),
            ct_model=np.array([c["model"] for c in ct], np.int64).reshape(C),
            q_rest=rest[:m].copy(),
            phalanx=np.array([index[b] for b in self.phalanges], np.int64),
            scale=np.array([length_scale, max(torque_scale, 1e-300)]),
        )

    def _with_coordinates(self, arrays, tree, n):
        """The Linkage with psi as given, or chosen where Phi_lambda is best conditioned."""
        m = len(tree)
        if self.coords is not None:
            if len(self.coords) != n:
                self.r.fail("linkage.coordinates", f"the linkage has {n} degrees of freedom; "
                                                   f"name {n} joints", self.coords)
            psi = [tree.index(c) for c in self.coords]
        else:
            psi = self._chosen_coordinates(arrays, m, n)
        lam = [j for j in range(m) if j not in psi]
        return la.Linkage(**arrays, psi_idx=np.array(psi, np.int64), lam_idx=np.array(lam, np.int64))

    def _chosen_coordinates(self, arrays, m, n):
        """psi: the tree joints left once QR with column pivoting of Phi_q at the rest
        angles has picked the 2 L best-conditioned columns as lambda."""
        import scipy.linalg

        from core.model.linkage import entry

        L2 = m - n
        if L2 == 0:
            return list(range(m))
        lk = la.Linkage(**arrays, psi_idx=np.arange(n, dtype=np.int64),
                        lam_idx=np.arange(n, m, dtype=np.int64))
        wk = la.new_work(lk)
        wk.q[:] = lk.q_rest
        entry.pose(lk, wk)
        entry.closure_jacobian(lk, wk)
        _, _, piv = scipy.linalg.qr(wk.phi_q.copy(), pivoting=True)
        lam = set(int(j) for j in piv[:L2])
        return [j for j in range(m) if j not in lam]

    def _checked(self, lk, body_names, tree, cuts):
        """Close the loops at the rest angles, check every DOF is held, and name everything."""
        try:
            lk, q_closed, mode, gap = close_at_rest(lk)
        except RestClosureError as exc:
            if exc.free is None:
                self.r.fail("linkage.joints", f"the loops do not close at the rest angles of the "
                                              f"coordinates (gap {exc.gap * 1e3:.3g} mm at the stated rest angles)",
                            [tree[j] for j in lk.psi_idx])
            worst = [tree[lk.psi_idx[i]] for i in exc.free]
            self.r.fail("linkage.joints", "the actuator and springs leave a degree of freedom "
                                          f"undetermined (no stiffness along {', '.join(worst)}): "
                                          "give a joint a stiffness or add a spring", list(self.joints))
        names = LinkageNames(
            tree_joints=tuple(tree), cut_joints=tuple(cuts),
            coordinates=tuple(tree[j] for j in lk.psi_idx), bodies=tuple(body_names),
            phalanges=tuple(self.phalanges), contacts=tuple(self.contacts),
            springs=self.names_partial["springs"], actuator=self.actuator["kind"])
        return CompiledLinkage(self.name, self.description, lk, names, lk.q_rest[lk.psi_idx].copy(),
                               q_closed, mode, gap, self.values, self.bodies)


# --- the rest configuration of compiled arrays ----------------------------------
# Also used on patched arrays (core.linkage_design_map's fast path), so it reads
# nothing but the Linkage.
class RestClosureError(ValueError):
    """The loops do not close at the rest angles (``free`` None; ``gap`` [m] of the stated
    rest angles), or a degree of freedom is held by no stiffness (``free``: the two psi
    indices along which the softest direction points most)."""

    def __init__(self, gap: float, free=None):
        super().__init__("the loops do not close at the rest angles" if free is None
                         else "a degree of freedom is held by no stiffness")
        self.gap, self.free = gap, free


def close_at_rest(lk: la.Linkage) -> tuple[la.Linkage, np.ndarray, float, float]:
    """Close the loops of ``lk`` at its rest angles (``q_rest``, psi held) and check that
    the actuator and springs hold every degree of freedom there. Returns (``lk`` with
    each cut joint's angle offset ``w0`` on the turn nearest its rest angle, the closed
    configuration q [rad], the assembly mode (sign of det Phi_lambda), the loop-closure
    gap of the stated rest angles [m]). Raises RestClosureError."""
    lk, wk, mode, gap = rest_pose(lk)
    check_held(lk, wk, gap)
    return lk, wk.q.copy(), mode, gap


def rest_pose(lk: la.Linkage):
    """The kinematic half of ``close_at_rest``: (``lk`` with its branch offsets, a Work
    posed at the closed rest configuration, the assembly mode, the gap [m]). Depends on
    the geometry and rest angles only, not on any stiffness. Raises RestClosureError."""
    from core.model.linkage import entry, kinematics

    wk = la.new_work(lk)
    wk.q[:] = lk.q_rest
    entry.pose(lk, wk)
    gap = entry.closure_residual(lk, wk) if lk.cut_a.shape[0] else 0.0
    psi_rest = lk.q_rest[lk.psi_idx].copy()
    if not entry.configure(lk, wk, psi_rest, 0.0):
        raise RestClosureError(gap)
    mode = kinematics.assembly_sign(lk, wk)
    entry.configure(lk, wk, psi_rest, mode)
    lk = _cut_branches(lk, wk)
    entry.configure(lk, wk, psi_rest, mode)
    return lk, wk, mode, gap


def check_held(lk: la.Linkage, wk, gap: float = 0.0) -> None:
    """The static half of ``close_at_rest``: raise RestClosureError unless the actuator and
    springs hold every degree of freedom at the configuration ``wk`` is posed at (``wk``'s
    statics arrays are overwritten)."""
    from core.model.linkage import api, entry

    entry.statics_into(lk, wk, api.unloaded_command(lk, wk), True)
    K = 0.5 * (wk.K + wk.K.T)
    eig, vec = np.linalg.eigh(K)
    if not (eig[0] > 1e-9 * max(abs(eig[-1]), 1e-300)):
        raise RestClosureError(gap, [int(i) for i in np.argsort(-np.abs(vec[:, 0]))[:2]])


def _cut_branches(lk, wk):
    """Shift each cut joint's angle by 2 pi k to the turn nearest its rest angle."""
    from core.model.linkage import statics

    m = lk.tj_parent.shape[0]
    w0 = lk.w0.copy()
    for J in range(m, lk.W.shape[0]):
        a = statics.joint_angle(lk, wk, J)
        w0[J] += 2 * math.pi * round((lk.rest_joint[J] - a) / (2 * math.pi))
    return lk._replace(w0=w0)
