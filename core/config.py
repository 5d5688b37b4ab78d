"""Study configuration: read a YAML file, parse its quantities, validate them.

A config (``configs/paper.yaml``, documented in ``configs/README.md``) states
every quantity with its unit, as a string ``core.units`` reads: ``"6 mm"``,
``"134.5 deg"``, ``"1 N*mm/rad"``, ``"1e3 N/m"``. ``load_config`` checks each
quantity's dimension and converts it to SI floats: lengths [m], angles [rad],
torsional stiffnesses [N*m/rad], linear stiffnesses [N/m]. Anything wrong is
reported as one ``ConfigError`` naming the file, the dotted key and the value.

Only the values themselves are checked here (units, signs, ordering). Whether
a geometry closes or a configuration is reachable is the model's business.
"""
from __future__ import annotations

import hashlib
import math
import numbers
import os
import re
import reprlib
from dataclasses import dataclass
from fractions import Fraction
from functools import lru_cache
from pathlib import Path
from typing import Any, NoReturn

import numpy as np
import yaml

from core import units
from core.model.design import NON_NEGATIVE, PARAMETERS, POSITIVE, FingerDesign


# --- quantities --------------------------------------------------------------
@dataclass(frozen=True)
class Dimension:
    """A physical dimension: its name, the SI unit values are converted to,
    an example shown in error messages, and the physical bounds of a value:
    ``|value| <= largest`` and, where it must be positive, ``value >= smallest``
    [SI]. Values beyond them are invalid input (a 1e308 m link is a typo, not
    a finger the solver should try)."""

    name: str
    si: str
    example: str
    largest: float = math.inf  # a new dimension without stated bounds: finite only
    smallest: float = 0.0
    shown: str = "finite"  # the bounds as written in messages and docs/cli.md

    def describe(self) -> str:
        """'a length (e.g. '6 mm')', used in error messages."""
        article = "an" if self.name[0] in "aeiou" else "a"
        return f"{article} {self.name} (e.g. '{self.example}')"


#: Sign conditions of a quantity (``parse_quantity``'s ``bound``): POSITIVE, NON_NEGATIVE
#: (``core.model.design``, where the parameter schema states them).

LENGTH = Dimension("length", "m", "6 mm", 10.0, 1e-9, "|x| <= 10 m, >= 1 nm where positive")
ANGLE = Dimension("angle", "rad", "134.5 deg", 2 * math.pi, 0.0, "-360 deg .. 360 deg")
TORSIONAL_STIFFNESS = Dimension("torsional stiffness", "N*m/rad", "1 N*mm/rad", 1e6, 0.0,
                                "at most 1e6 N*m/rad")
LINEAR_STIFFNESS = Dimension("linear stiffness", "N/m", "1e3 N/m", 1e15, 0.0,
                             "at most 1e15 N/m")
DIMENSIONS = {d.name: d for d in (LENGTH, ANGLE, TORSIONAL_STIFFNESS, LINEAR_STIFFNESS)}
#: SI unit text -> dimension: how a parameter of ``core.model.design.PARAMETERS`` is read.
DIMENSION_OF_UNIT = {d.si: d for d in DIMENSIONS.values()}
#: The command of a linkage driven by a torque (``core.linkage_config``).
TORQUE = Dimension("torque", "N*m", "0.05 N*m")


class QuantityError(ValueError):
    """A value that is not a quantity of the expected dimension.

    ``str(err)`` is the reason alone (e.g. "expected a length (e.g. '6 mm')");
    ``value`` is the offending input and ``dimension`` the expected one.
    """

    def __init__(self, reason: str, value: Any, dimension: Dimension):
        super().__init__(reason)
        self.value = value
        self.dimension = dimension


def parse_quantity(text: Any, dimension: Dimension | str,
                   default_unit: str | None = None, bound: str | None = None) -> float:
    """Parse ``text`` as a quantity of ``dimension`` and return it in SI units.

    ``dimension`` is a ``Dimension`` or its name ("length", "angle",
    "torsional stiffness", "linear stiffness"); the result is in [m], [rad],
    [N*m/rad] or [N/m]. A bare number ("0.2" or 0.2) takes ``default_unit``
    (e.g. "mm"); without one, a bare number is an error. Angles must be
    angles ("1 N*m" is not a torsional stiffness, "0.5" not an angle).
    The value must be finite and within the dimension's physical bounds;
    ``bound`` (POSITIVE or NON_NEGATIVE) adds a sign condition.
    Conversions by a decimal factor are rounded to 15 significant digits so
    that "20 um" gives 2e-05, not 1.9999999999999998e-05. Raises QuantityError.
    """
    dim = DIMENSIONS[dimension] if isinstance(dimension, str) else dimension
    if isinstance(text, (str, numbers.Real)) and not isinstance(text, bool):
        return _parse_hashable(text, dim, default_unit, bound)
    return _parse(text, dim, default_unit, bound)  # raises: not a string or number


@lru_cache(maxsize=4096)
def _parse_hashable(text, dim: Dimension, default_unit: str | None, bound: str | None) -> float:
    """``_parse`` remembered: configs repeat their quantities."""
    return _parse(text, dim, default_unit, bound)


def _parse(text: Any, dim: Dimension, default_unit: str | None, bound: str | None) -> float:
    magnitude, unit = _quantity(text, dim)
    if unit is None:
        if default_unit is None:
            raise QuantityError(f"has no unit: expected {dim.describe()}", text, dim)
        unit = units.parse_unit(default_unit)
    si = _si_unit(dim.si)
    if unit.dim != si.dim:
        raise QuantityError(f"expected {dim.describe()}", text, dim)
    value = _si_value(magnitude, unit, si, text, dim)
    if dim is not ANGLE and unit.factor != si.factor:
        value = float(f"{value:.15g}")
    _check_bounds(value, text, dim, bound)
    return value


def _si_value(magnitude, unit: units.Unit, si: units.Unit, text: Any, dim: Dimension) -> float:
    """``magnitude`` [unit] in ``dim``'s SI unit, finite. An angle is the float magnitude
    times the float factor (134.5 deg is 134.5 * (pi / 180)); any other quantity the
    float nearest the exact product."""
    if dim is ANGLE and not isinstance(magnitude, float):
        try:
            value = float(magnitude) * float(unit.factor / si.factor)
        except OverflowError:
            value = math.inf
    else:
        value = units.magnitude_in(magnitude, unit, si)
    if not math.isfinite(value):
        raise QuantityError(f"is not finite: expected {dim.describe()}", text, dim)
    return value


def _check_bounds(value: float, text: Any, dim: Dimension, bound: str | None) -> None:
    if bound == POSITIVE and not value > 0:
        raise QuantityError("must be positive", text, dim)
    if bound == NON_NEGATIVE and value < 0:
        raise QuantityError("must be positive or zero", text, dim)
    if abs(value) > dim.largest or (bound == POSITIVE and value < dim.smallest):
        raise QuantityError(f"is outside the physical bounds of a {dim.name} "
                            f"({dim.shown})", text, dim)


#: Longest quantity text read; a unit expression is a few words.
MAX_QUANTITY_TEXT = 100
#: Exponents a unit expression may use ("m**2", "N*m^-1"): small literal numbers,
#: at most this many of them (powers of exact fractions are exact: "m**10**10"
#: would run for minutes).
MAX_POWERS, MAX_EXPONENT = 3, 12
_POWER = re.compile(r"\*\*|\^")
_EXPONENT = re.compile(r"\s*\(?\s*[-+]?\d+(\.\d*)?\s*\)?")


def _expression_problem(text: str) -> str | None:
    """Why ``text`` is not evaluated (too long, a power chain), or None."""
    if len(text) > MAX_QUANTITY_TEXT:
        return f"is longer than {MAX_QUANTITY_TEXT} characters"
    powers = list(_POWER.finditer(text))
    if len(powers) > MAX_POWERS:
        return f"has more than {MAX_POWERS} powers ('**' or '^')"
    for power in powers:
        exponent = _EXPONENT.match(text, power.end())
        rest = text[exponent.end():].lstrip() if exponent else ""
        if (exponent is None or abs(float(exponent.group().strip(" ()"))) > MAX_EXPONENT
                or _POWER.match(rest)):
            return (f"has an exponent that is not a number within +-{MAX_EXPONENT} "
                    "(no chains such as 10**10**10)")
    return None


def _quantity(text: Any, dim: Dimension) -> tuple[Fraction | float, units.Unit | None]:
    """``text`` (a string or a real number) as (magnitude, unit); the unit is None for a
    bare number."""
    if isinstance(text, bool) or not isinstance(text, (str, numbers.Real)):
        raise QuantityError(f"expected {dim.describe()}", text, dim)
    if not isinstance(text, str):
        value = float(text)
        return (Fraction(value) if math.isfinite(value) else value), None
    if not text.strip():
        raise QuantityError(f"is empty: expected {dim.describe()}", text, dim)
    problem = _expression_problem(text)
    if problem:
        raise QuantityError(f"{problem}: expected {dim.describe()}", text, dim)
    try:
        magnitude, unit, written = units.parse(text)
    except units.UnitError as exc:
        raise QuantityError(f"cannot be read ({exc}): expected {dim.describe()}",
                            text, dim) from None
    return magnitude, (unit if written else None)


@lru_cache(maxsize=None)
def _si_unit(unit: str) -> units.Unit:
    """The unit of an SI unit text ("N*m/rad")."""
    return units.parse_unit(unit)


# --- errors ------------------------------------------------------------------
_UNSET = object()


class ConfigError(Exception):
    """A config file that cannot be used, reported on one line:
    ``<file>: <key> = <value>: <message>``.

    ``file`` is the path as given, ``key`` the dotted path of the offending
    entry (e.g. ``mechanisms.a.stiffness.k_1``; None for file-level errors),
    ``value`` the value found (None if there is none) and ``message`` the reason.
    """

    def __init__(self, file: str, key: str | None, message: str, value: Any = _UNSET):
        self.file = str(file)
        self.key = key
        self.message = message
        self.value = None if value is _UNSET else value
        self._has_value = value is not _UNSET
        super().__init__(self._line())

    def _line(self) -> str:
        if self.key is None:
            return f"{self.file}: {self.message}"
        shown = f" = {_short_repr(self.value)}" if self._has_value else ""
        key = self.key if len(self.key) <= 80 else self.key[:77] + "..."
        return f"{self.file}: {key}{shown}: {self.message}"

    def __reduce__(self):
        value = self.value if self._has_value else _UNSET
        return (ConfigError, (self.file, self.key, self.message, value))


def _short_repr(value: Any, limit: int = 60) -> str:
    """``repr(value)`` cut to ``limit`` characters. The value is cut first
    (a few items per level, a few levels deep), so that a huge or deeply nested
    value (a YAML bomb, a 1 MB string) costs no more than a small one."""
    try:
        text = " ".join(_REPR.repr(value).split())
    except ValueError:  # an integer past Python's digit limit for str()
        text = f"<{type(value).__name__}>"
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _bounded_repr() -> reprlib.Repr:
    shown = reprlib.Repr()
    shown.maxlevel, shown.maxstring, shown.maxother, shown.maxlong = 3, 80, 80, 40
    shown.maxlist = shown.maxtuple = shown.maxdict = shown.maxset = 4
    return shown


_REPR = _bounded_repr()


# --- results -----------------------------------------------------------------
def step_problem(step: float, sweep: "Sweep") -> str | None:
    """Why a QSM step [m] cannot run over ``sweep`` (fewer than 2 or more than
    MAX_POINTS points), or None."""
    n = round((sweep.rho0_stop - sweep.rho0_start) / step) + 1
    span = f"{sweep.rho0_start * 1e3:g}..{sweep.rho0_stop * 1e3:g} mm"
    if n < 2:
        return f"is larger than the sweep {span}"
    if n > MAX_POINTS:
        return f"gives {n} points over the sweep {span}; at most {MAX_POINTS} are allowed"
    return None


@dataclass(frozen=True)
class Sweep:
    """The commanded actuator lengths rho0 [m] of a study: ``points`` values
    from ``rho0_start`` to ``rho0_stop``, both included."""

    rho0_start: float
    rho0_stop: float
    points: int

    def rho0_grid(self) -> np.ndarray:
        """The sweep's rho0 values [m], evenly spaced, ends included."""
        return np.linspace(self.rho0_start, self.rho0_stop, self.points)


@dataclass(frozen=True)
class Drawing:
    """Dimensions used only to draw the finger: n [m] (Fig. 2b, reading R9, docs/reading.md)."""

    n: float


@dataclass(frozen=True)
class Mechanism:
    """One mechanism of the study (Fig. 5): the base finger with its overrides."""

    name: str
    description: str
    design: FingerDesign
    drawing: Drawing


@dataclass(frozen=True)
class StudyConfig:
    """A loaded, validated config. All floats are SI (see the module docstring).

    ``text`` is the file's text and ``sha256`` the hex digest of its bytes.
    ``resolved`` is the whole config after overrides, every quantity written
    in SI as a string ("0.006 m"), every mechanism complete; it dumps with
    ``yaml.safe_dump`` and is itself a valid config giving the same values.
    """

    path: Path
    text: str
    sha256: str
    resolved: dict
    finger: FingerDesign
    mechanisms: dict[str, Mechanism]
    sweep: Sweep
    qsm_steps: tuple[float, ...]
    drawing: Drawing
    qsm_variant: str = "paper"  # QSM algorithm of `finger sweep --model qsm` (qsm.variant)
    report_variants: tuple[str, ...] = ()  # QSM variants the report compares (report.variants)


# --- schema ------------------------------------------------------------------

@dataclass(frozen=True)
class _Field:
    dimension: Dimension
    bound: str | None = None  # POSITIVE, NON_NEGATIVE or None
    point: bool = False  # a pair [x, y]


def _sections() -> dict[str, dict[str, _Field]]:
    """The keys of a finger's sections, read from the parameter schema
    (``core.model.design.PARAMETERS``: unit, bound, section, key), plus the two
    keys a config has beyond it: the drawing's n (Fig. 2b; written after c) and
    ``object.k_c``, one stiffness for both contacts."""
    sections: dict[str, dict[str, _Field]] = {
        "geometry": {}, "rest_angles": {}, "stiffness": {},
        "object": {"k_c": _Field(LINEAR_STIFFNESS, NON_NEGATIVE)},
    }
    for param in PARAMETERS:
        point = param.point
        key = point[0] if point else param.key
        sections[param.section][key] = _Field(DIMENSION_OF_UNIT[param.unit], param.bound, bool(point))
        if key == "c":
            sections["geometry"]["n"] = _Field(LENGTH, POSITIVE)
    return sections


_SECTIONS = _sections()
_TOP_KEYS = ("finger", "mechanisms", "sweep", "qsm", "report")
_REQUIRED_TOP_KEYS = ("finger", "mechanisms", "sweep", "qsm")
_QSM_KEYS = ("steps", "variant")
_REPORT_KEYS = ("variants",)
_SWEEP_KEYS = ("rho0_start", "rho0_stop", "points")
_NAME = re.compile(r"[A-Za-z0-9_.-]+\Z")

# Limits on what a config may ask for; beyond them a file is refused, not tried.
#: Largest config file [bytes]: the paper's is 4 kB; a bigger one is not a config.
MAX_CONFIG_BYTES = 1_000_000
#: Deepest nesting of mappings and lists (a config needs 5: mechanisms.a.object.p_c[0]).
MAX_NESTING = 20
#: Most rho0 points of a run (sweep.points, a QSM step's grid). A run holds two rows of
#: 8 floats a point (its own and its KSM reference's); its table is written in parts
#: (``core.datasets.CHUNK_ROWS``), so 10^7 points are about 1.3 GB.
MAX_POINTS = 10_000_001
#: Longest mechanism name: it becomes part of file names (qsm_<name>_<step>_<variant>.parquet),
#: which a file system limits to 255 bytes.
MAX_NAME = 64

_Values = dict[str, dict[str, Any]]  # section -> key -> SI float or (x, y)


# --- loading -----------------------------------------------------------------
def load_config(path: str | os.PathLike) -> StudyConfig:
    """Read, parse and validate the study config at ``path``. Raises ConfigError."""
    file = str(path)
    data_bytes = _read_bytes(file)
    text = _decode(data_bytes, file)
    data = _parse_yaml(text, file)
    reader = _Reader(file)
    reader.mapping(data, "", _TOP_KEYS, required=_REQUIRED_TOP_KEYS)
    base = reader.finger(data["finger"], "finger", complete=True, extra=())
    mechanisms = reader.mechanisms(data["mechanisms"], base)
    sweep = reader.sweep(data["sweep"])
    steps = reader.qsm_steps(data["qsm"], sweep)
    variant = reader.qsm_variant(data["qsm"])
    report_variants = reader.report_variants(data.get("report", {}))
    return StudyConfig(
        path=Path(path), text=text, sha256=hashlib.sha256(data_bytes).hexdigest(),
        resolved=_resolved(base, mechanisms, sweep, steps, variant, report_variants),
        finger=_design(base), mechanisms={m.name: m for m, _ in mechanisms},
        sweep=sweep, qsm_steps=steps, drawing=Drawing(base["geometry"]["n"]),
        qsm_variant=variant, report_variants=report_variants,
    )


def is_linkage_document(data: Any) -> bool:
    """Whether a parsed YAML document is a linkage description (it has ``linkage:``)."""
    return isinstance(data, dict) and "linkage" in data


def is_linkage_file(path) -> bool:
    """Whether the config file at ``path`` describes a linkage (a top-level ``linkage:``;
    ``core.linkage_config`` reads those).

    Unreadable or malformed files answer False: the paper-config loader then reports them.
    """
    try:
        return is_linkage_document(config_document(path))
    except ConfigError:
        return False


def config_document(path) -> Any:
    """The YAML document of the config file at ``path``, read with the loaders' limits
    (size, aliases, depth), for a look before loading. It is kept for the loader that
    follows, which takes it instead of parsing the file again: do not change it.
    Raises ConfigError."""
    file = str(path)
    text = _decode(_read_bytes(file), file)
    key = (file, text)
    if key not in _PARSED:
        data = _parse_yaml(text, file)
        _PARSED.clear()
        _PARSED[key] = data
    return _PARSED[key]


#: The document ``config_document`` parsed, handed to the next ``_parse_yaml`` of the same
#: file and text (once: loaders may change the document they read).
_PARSED: dict = {}


def _read_bytes(file: str) -> bytes:
    """The file's bytes, at most MAX_CONFIG_BYTES of them (``/dev/zero`` never ends)."""
    try:
        with open(file, "rb") as f:
            data = f.read(MAX_CONFIG_BYTES + 1)
    except FileNotFoundError:
        raise ConfigError(file, None, "no such file") from None
    except IsADirectoryError:
        raise ConfigError(file, None, "is a directory, not a config file") from None
    except OSError as exc:
        raise ConfigError(file, None, f"cannot be read ({exc.strerror})") from None
    if len(data) > MAX_CONFIG_BYTES:
        raise ConfigError(file, None, f"is larger than {MAX_CONFIG_BYTES} bytes, the limit "
                                      "of a config file")
    return data


def _decode(data: bytes, file: str) -> str:
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise ConfigError(file, None, f"is not UTF-8 text (byte {exc.start})") from None


class _YamlRefused(yaml.MarkedYAMLError):
    """YAML the config loader refuses (an alias, too deep); ``key`` is where."""

    def __init__(self, key: str, problem: str, mark):
        super().__init__(problem=problem, problem_mark=mark)
        self.key = key


class _ConfigLoader(yaml.SafeLoader):
    """A safe YAML loader that refuses a key repeated in one mapping, aliases
    (``*name``: nine nested aliases of nine expand to 10^9 values) and nesting
    deeper than MAX_NESTING (the composer recurses once per level)."""

    def __init__(self, stream):
        super().__init__(stream)
        self._path: list[str] = []

    def compose_node(self, parent, index):
        self._path.append(_path_part(index))
        try:
            event = self.peek_event()
            if isinstance(event, yaml.AliasEvent):
                raise _YamlRefused(self._key(), "a YAML alias (*name) is not allowed in a "
                                   "config; write the value out", event.start_mark)
            if len(self._path) > MAX_NESTING:
                raise _YamlRefused(self._key(), f"nested deeper than {MAX_NESTING} levels",
                                   event.start_mark)
            return super().compose_node(parent, index)
        finally:
            self._path.pop()

    def _key(self) -> str:
        return "".join(p for p in self._path if p).lstrip(".")

    def construct_mapping(self, node, deep=False):
        seen = set()
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=deep)
            if isinstance(key, str):
                if key in seen:
                    raise yaml.constructor.ConstructorError(
                        None, None, f"duplicate key {key!r}", key_node.start_mark)
                seen.add(key)
        return super().construct_mapping(node, deep=deep)


def _path_part(index: Any) -> str:
    """One step of a dotted key, from the composer's index: a mapping key's
    node ('.name'), a list position ('[2]'), or nothing (a key, the root)."""
    if isinstance(index, int):
        return f"[{index}]"
    if isinstance(index, yaml.ScalarNode):
        return "." + index.value[:40]
    return ""


def _parse_yaml(text: str, file: str) -> Any:
    """The YAML document in ``text``; syntax errors are reported with their line."""
    handed = _PARSED.pop((file, text), None)
    if handed is not None:
        return handed
    try:
        return yaml.load(text, Loader=_ConfigLoader)
    except _YamlRefused as exc:
        mark = exc.problem_mark
        raise ConfigError(file, exc.key or None, f"line {mark.line + 1}, column "
                                                 f"{mark.column + 1}: {exc.problem}") from None
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        where = f"line {mark.line + 1}, column {mark.column + 1}: " if mark else ""
        problem = exc.problem or exc.context or "malformed YAML"
        raise ConfigError(file, None, f"{where}invalid YAML: {problem}") from None
    except yaml.YAMLError as exc:
        raise ConfigError(file, None, f"invalid YAML: {' '.join(str(exc).split())}") from None
    except ValueError as exc:  # a scalar YAML resolves but Python cannot build (a 5000-digit int)
        raise ConfigError(file, None, f"invalid YAML value: {_short_repr(str(exc), 80)}") from None


def _join(prefix: str, key: Any) -> str:
    return f"{prefix}.{key}" if prefix else str(key)


class _Reader:
    """Walks the YAML tree of one file, raising ConfigError at the first bad entry."""

    def __init__(self, file: str):
        self.file = file

    def fail(self, key: str, message: str, value: Any = _UNSET) -> NoReturn:
        raise ConfigError(self.file, key or None, message, value)

    def mapping(self, data: Any, key: str, allowed, required=()) -> dict:
        """Check ``data`` is a mapping of ``allowed`` keys holding all ``required``."""
        if not isinstance(data, dict):
            where = "must" if key else "the top level must"
            self.fail(key, f"{where} be a mapping with keys: {', '.join(allowed)}", data)
        for name, value in data.items():
            if name not in allowed:
                self.fail(_join(key, name),
                          f"unknown key; allowed here: {', '.join(allowed)}", value)
        missing = [name for name in required if name not in data]
        if missing:
            also = f" (also missing: {', '.join(missing[1:])})" if missing[1:] else ""
            self.fail(_join(key, missing[0]), f"missing{also}")
        return data

    # -- quantities --
    def value(self, raw: Any, key: str, field: _Field) -> Any:
        """One quantity (or [x, y] pair) in SI units, its bound checked."""
        if field.point:
            if not isinstance(raw, list) or len(raw) != 2:
                self.fail(key, "expected a point [x, y] of two lengths (e.g. [15 mm, 20 mm])", raw)
            point = tuple(self.value(item, f"{key}[{i}]", _Field(field.dimension))
                          for i, item in enumerate(raw))
            if math.hypot(*point) < field.dimension.smallest:
                # the contact model measures the contact's distance to the first joint
                # at the origin and divides by it
                self.fail(key, "must not be the origin [0, 0], the first joint", raw)
            return point
        try:
            return parse_quantity(raw, field.dimension, bound=field.bound)
        except QuantityError as exc:
            self.fail(key, str(exc), raw)

    def section(self, data: Any, key: str, name: str, complete: bool) -> dict[str, Any]:
        """The SI values of one section of a finger (geometry, stiffness, ...)."""
        spec = _SECTIONS[name]
        required = ()
        if complete:
            required = ("p_c", "q_c") if name == "object" else tuple(spec)
        self.mapping(data, key, tuple(spec), required)
        values = {k: self.value(data[k], _join(key, k), spec[k]) for k in spec if k in data}
        return self.contact_stiffness(values, data, key, complete) if name == "object" else values

    def contact_stiffness(self, values: dict, data: dict, key: str, complete: bool) -> dict:
        """Replace ``k_c`` by ``k_c_p`` = ``k_c_q`` = k_c; both are then required."""
        if "k_c" in values:
            if "k_c_p" in values or "k_c_q" in values:
                self.fail(_join(key, "k_c"), "give either k_c or k_c_p and k_c_q, not both",
                          data["k_c"])
            values["k_c_p"] = values["k_c_q"] = values.pop("k_c")
        for name in ("k_c_p", "k_c_q"):
            if complete and name not in values:
                self.fail(_join(key, "k_c"), "missing (give k_c, or both k_c_p and k_c_q)")
        return values

    # -- sections --
    def finger(self, data: Any, key: str, complete: bool, extra) -> _Values:
        """A finger's values by section; ``complete`` demands every key."""
        names = tuple(_SECTIONS)
        self.mapping(data, key, (*extra, *names), required=names if complete else ())
        return {name: self.section(data[name], _join(key, name), name, complete)
                for name in names if name in data}

    def mechanisms(self, data: Any, base: _Values) -> list[tuple[Mechanism, _Values]]:
        """Each mechanism, the base finger with its overrides applied."""
        if data is None or data == {}:
            self.fail("mechanisms", "no mechanism given: list at least one", data)
        if not isinstance(data, dict):
            self.fail("mechanisms", "must be a mapping of mechanism name to overrides", data)
        return [self.mechanism(name, over, base) for name, over in data.items()]

    def mechanism(self, name: Any, data: Any, base: _Values) -> tuple[Mechanism, _Values]:
        key = _join("mechanisms", name)
        if not isinstance(name, str) or not _NAME.match(name):
            self.fail(key, "a mechanism name must be a string of letters, digits, "
                           "'_', '-' or '.' (quote it if needed)", name)
        if len(name) > MAX_NAME:
            self.fail(key, f"a mechanism name is part of file names: at most {MAX_NAME} "
                           f"characters, this one has {len(name)}", name)
        overrides = self.finger(data, key, complete=False, extra=("description",))
        description = data.get("description", "")
        if not isinstance(description, str):
            self.fail(_join(key, "description"), "must be a string", description)
        values = {s: {**base[s], **overrides.get(s, {})} for s in _SECTIONS}
        mechanism = Mechanism(name, description, _design(values),
                              Drawing(values["geometry"]["n"]))
        return mechanism, values

    def sweep(self, data: Any) -> Sweep:
        """The rho0 sweep: start < stop [m], points >= 2."""
        self.mapping(data, "sweep", _SWEEP_KEYS, required=_SWEEP_KEYS)
        length = _Field(LENGTH, POSITIVE)
        start = self.value(data["rho0_start"], "sweep.rho0_start", length)
        stop = self.value(data["rho0_stop"], "sweep.rho0_stop", length)
        if not stop > start:
            self.fail("sweep.rho0_stop",
                      f"must be greater than sweep.rho0_start ({data['rho0_start']!r})",
                      data["rho0_stop"])
        points = data["points"]
        if isinstance(points, bool) or not isinstance(points, int):
            self.fail("sweep.points", "expected a whole number of points (e.g. 201)", points)
        if not 2 <= points <= MAX_POINTS:
            self.fail("sweep.points", f"must be at least 2 and at most {MAX_POINTS}", points)
        return Sweep(start, stop, points)

    def qsm_steps(self, data: Any, sweep: Sweep) -> tuple[float, ...]:
        """The QSM increments of rho0 [m], each positive and giving from 2 to
        MAX_POINTS points over ``sweep``."""
        self.mapping(data, "qsm", _QSM_KEYS, required=("steps",))
        steps = data["steps"]
        if not isinstance(steps, list) or not steps:
            self.fail("qsm.steps", "expected a non-empty list of lengths (e.g. [0.2 mm, 20 um])",
                      steps)
        field = _Field(LENGTH, POSITIVE)
        values = []
        for i, raw in enumerate(steps):
            step = self.value(raw, f"qsm.steps[{i}]", field)
            problem = step_problem(step, sweep)
            if problem:
                self.fail(f"qsm.steps[{i}]", problem, raw)
            values.append(step)
        return tuple(values)

    def variant(self, raw: Any, key: str) -> str:
        """A QSM variant name, as its registry key (``core.model.api_variants.VARIANTS``):
        "paper", or "event", "heun", "corrector" joined by "+" in any order."""
        from core.model.variant_names import VARIANTS, canonical_variant

        if not isinstance(raw, str):
            self.fail(key, "expected the name of a QSM variant (e.g. 'event+corrector')", raw)
        try:
            return canonical_variant(raw)
        except ValueError:
            self.fail(key, "unknown QSM variant; known: " + ", ".join(VARIANTS)
                      + " (the parts event, heun, corrector may be joined by '+' in any order)", raw)

    def qsm_variant(self, data: dict) -> str:
        """``qsm.variant``: the QSM algorithm of a QSM sweep (default: the paper's)."""
        return self.variant(data.get("variant", "paper"), "qsm.variant")

    def report_variants(self, data: Any) -> tuple[str, ...]:
        """``report.variants``: the QSM variants the report compares (none by default)."""
        self.mapping(data, "report", _REPORT_KEYS)
        raw = data.get("variants", [])
        if not isinstance(raw, list):
            self.fail("report.variants", "expected a list of QSM variant names "
                                         "(e.g. [paper, event+corrector])", raw)
        names: list[str] = []
        for i, item in enumerate(raw):
            name = self.variant(item, f"report.variants[{i}]")
            if name in names:
                self.fail(f"report.variants[{i}]", f"variant {name!r} is listed twice", item)
            names.append(name)
        return tuple(names)


# --- conversions -------------------------------------------------------------
def _parameter_value(values: _Values, param) -> float:
    """The SI value of one parameter of the schema from a finger's section values."""
    point = param.point
    if point:
        return values[param.section][point[0]][point[1]]
    return values[param.section][param.key]


def _design(values: _Values) -> FingerDesign:
    return FingerDesign(**{param.name: _parameter_value(values, param) for param in PARAMETERS})


def _resolved(base: _Values, mechanisms, sweep: Sweep, steps, variant: str = "paper",
              report_variants=()) -> dict:
    """The whole config in SI, as YAML-ready strings (a valid config itself)."""
    return {
        "finger": _render(base),
        "mechanisms": {m.name: {"description": m.description, **_render(v)}
                       for m, v in mechanisms},
        "sweep": {"rho0_start": _si(sweep.rho0_start, LENGTH),
                  "rho0_stop": _si(sweep.rho0_stop, LENGTH), "points": sweep.points},
        "qsm": {"steps": [_si(s, LENGTH) for s in steps], "variant": variant},
        "report": {"variants": list(report_variants)},
    }


def _render(values: _Values) -> dict:
    out = {}
    for name, spec in _SECTIONS.items():
        section = values[name]
        keys = [k for k in spec if k != "k_c"]
        out[name] = {k: _render_value(section[k], spec[k]) for k in keys}
    return out


def _render_value(value: Any, field: _Field) -> Any:
    if field.point:
        return [_si(v, field.dimension) for v in value]
    return _si(value, field.dimension)


def _si(value: float, dim: Dimension) -> str:
    """``value`` written exactly with its SI unit, e.g. '0.006 m'."""
    return f"{value!r} {dim.si}"
