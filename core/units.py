"""Quantities with units, as configs and command-line options write them.

A quantity is a number and a unit expression: ``"6 mm"``, ``"134.5 deg"``,
``"1 N*mm/rad"``, ``"2 N mm / rad"``, ``"1e3 N/m"``, ``"20um"``, ``"1 N·m/rad"``,
``"3 m**2"``, ``"1 N*m^-1"``. The grammar:

    quantity := number [expression]
    number   := a decimal literal (``2``, ``-0.5``, ``1.5e-3``), ``inf`` or ``nan``
    expression := power (("*" | "·" | "/" | " ") power)*   left to right
    power    := (unit | "1" | "(" expression ")") [("**" | "^") exponent]

where a space between two units multiplies them, as ``*`` does: ``N / m s``
is (N/m)*s, as in pint. A unit is one of ``UNITS`` (short or
long name, plural allowed) with an optional SI prefix of ``PREFIXES``
(``um``, ``µm``, ``micrometer``, ``kN``, ``mrad``). Dimensions are exponents of
(metre, kilogram, second, radian): the radian is kept as a dimension of its own,
so an angle is not a pure number and ``1 N*m`` is not ``1 N*m/rad``.

``parse`` returns the magnitude (a ``Fraction``, or a float for inf and nan)
and the unit (``Unit``: its dimension and its exact factor to SI). The degree's
factor is pi/180 with pi as the float ``math.pi``.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass
from fractions import Fraction

Dim = tuple[Fraction, Fraction, Fraction, Fraction]  # exponents of m, kg, s, rad

_ZERO = (Fraction(0),) * 4


def _dim(m=0, kg=0, s=0, rad=0) -> Dim:
    return (Fraction(m), Fraction(kg), Fraction(s), Fraction(rad))


@dataclass(frozen=True)
class Unit:
    """A unit: its dimension (exponents of m, kg, s, rad) and its factor to the SI unit
    of that dimension (exact, a Fraction)."""

    dim: Dim
    factor: Fraction

    def __mul__(self, other: "Unit") -> "Unit":
        return Unit(tuple(a + b for a, b in zip(self.dim, other.dim)), self.factor * other.factor)

    def __truediv__(self, other: "Unit") -> "Unit":
        return Unit(tuple(a - b for a, b in zip(self.dim, other.dim)), self.factor / other.factor)

    def __pow__(self, exponent: Fraction) -> "Unit":
        if exponent.denominator == 1:
            factor = self.factor ** int(exponent)
        else:  # a root of a factor is not a fraction: the nearest one
            factor = Fraction(float(self.factor) ** float(exponent))
        return Unit(tuple(a * exponent for a in self.dim), factor)


ONE = Unit(_ZERO, Fraction(1))

#: Units by name (short and long; a long name may end in "s"), each with its prefix
#: family: "short" names take short prefixes (mm, kN), "long" names long ones (millimeter).
UNITS: dict[str, tuple[Unit, str | None]] = {}
for _names, _unit in (
    (("m", "meter", "metre"), Unit(_dim(m=1), Fraction(1))),
    (("g", "gram"), Unit(_dim(kg=1), Fraction(1, 1000))),
    (("s", "second"), Unit(_dim(s=1), Fraction(1))),
    (("N", "newton"), Unit(_dim(m=1, kg=1, s=-2), Fraction(1))),
    (("J", "joule"), Unit(_dim(m=2, kg=1, s=-2), Fraction(1))),
    (("rad", "radian"), Unit(_dim(rad=1), Fraction(1))),
    (("deg", "degree"), Unit(_dim(rad=1), Fraction(math.pi) / 180)),
):
    _short, *_long = _names
    UNITS[_short] = (_unit, "short")
    for _name in _long:
        UNITS[_name] = (_unit, "long")
UNITS["°"] = (UNITS["deg"][0], None)
UNITS["micron"] = (Unit(_dim(m=1), Fraction(1, 10**6)), None)

#: SI prefixes: short (mm, um, µm, kN) and long (millimeter).
PREFIXES = {
    "short": {"y": -24, "z": -21, "a": -18, "f": -15, "p": -12, "n": -9, "u": -6, "µ": -6,
              "μ": -6, "m": -3, "c": -2, "d": -1, "da": 1, "h": 2, "k": 3, "M": 6, "G": 9,
              "T": 12, "P": 15, "E": 18},
    "long": {"yocto": -24, "zepto": -21, "atto": -18, "femto": -15, "pico": -12, "nano": -9,
             "micro": -6, "milli": -3, "centi": -2, "deci": -1, "deca": 1, "deka": 1,
             "hecto": 2, "kilo": 3, "mega": 6, "giga": 9, "tera": 12, "peta": 15, "exa": 18},
}


class UnitError(ValueError):
    """Text that is not a quantity of this grammar; ``str`` says what is wrong."""


def unit_named(name: str) -> Unit:
    """The unit called ``name``: a unit of ``UNITS``, a long one plural, with a prefix."""
    for candidate in (name, name[:-1] if name.endswith("s") and len(name) > 2 else None):
        if candidate is None:
            continue
        if candidate in UNITS and (candidate == name or UNITS[candidate][1] == "long"):
            return UNITS[candidate][0]
        for family, prefixes in PREFIXES.items():
            for prefix, power in prefixes.items():
                rest = candidate[len(prefix):]
                if candidate.startswith(prefix) and rest in UNITS and UNITS[rest][1] == family \
                        and (candidate == name or family == "long"):
                    unit = UNITS[rest][0]
                    return Unit(unit.dim, unit.factor * Fraction(10) ** power)
    raise UnitError(f"unknown unit {name!r}")


_TOKEN = re.compile(r"\s*(?:(?P<number>(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)"
                    r"|(?P<name>[A-Za-zµμ°_]+)|(?P<op>\*\*|[*·/^()+-]))")
_NUMBER = re.compile(r"\s*(?P<number>[-+]?(?:(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"
                     r"|inf(?:inity)?|nan))", re.IGNORECASE)


def _tokens(text: str) -> list[tuple[str, str]]:
    """(kind, text) tokens of a unit expression."""
    out, pos = [], 0
    while pos < len(text):
        match = _TOKEN.match(text, pos)
        if match is None or match.end() == pos:
            if text[pos:].strip() == "":
                break
            raise UnitError(f"unexpected {text[pos:].strip()[:20]!r}")
        kind = match.lastgroup
        out.append((kind, match.group(kind)))
        pos = match.end()
    return out


class _Parser:
    """Recursive descent over the tokens of a unit expression (module docstring grammar)."""

    def __init__(self, tokens):
        self.tokens, self.i = tokens, 0

    def peek(self):
        return self.tokens[self.i] if self.i < len(self.tokens) else (None, None)

    def take(self):
        token = self.peek()
        self.i += 1
        return token

    def expression(self) -> Unit:
        unit = self.power()
        while True:
            kind, text = self.peek()
            if text in ("*", "·", "/"):
                self.take()
                unit = unit / self.power() if text == "/" else unit * self.power()
            elif kind == "name" or text == "(":  # juxtaposition
                unit = unit * self.power()
            else:
                return unit

    def power(self) -> Unit:
        kind, text = self.take()
        if kind == "name":
            unit = unit_named(text)
        elif kind == "number" and Fraction(text) == 1:  # "1" (a pure number), "1/m"
            unit = ONE
        elif text == "(":
            unit = self.expression()
            if self.take()[1] != ")":
                raise UnitError("a '(' is not closed")
        else:
            raise UnitError(f"expected a unit, got {text!r}" if text else "expected a unit")
        if self.peek()[1] in ("**", "^"):
            self.take()
            unit = unit ** self.exponent()
        return unit

    def exponent(self) -> Fraction:
        sign, bracket = 1, self.peek()[1] == "("
        if bracket:
            self.take()
        if self.peek()[1] in ("-", "+"):
            sign = -1 if self.take()[1] == "-" else 1
        kind, text = self.take()
        if kind != "number":
            raise UnitError(f"expected a number as exponent, got {text!r}")
        if bracket and self.take()[1] != ")":
            raise UnitError("a '(' is not closed")
        return sign * Fraction(text)


def parse_unit(text: str) -> Unit:
    """The unit of a unit expression (``"N*mm/rad"``); an empty one is ``ONE``."""
    tokens = _tokens(text)
    if not tokens:
        return ONE
    parser = _Parser(tokens)
    unit = parser.expression()
    if parser.i != len(tokens):
        raise UnitError(f"unexpected {parser.peek()[1]!r}")
    return unit


def parse(text: str) -> tuple[Fraction | float, Unit, str]:
    """(magnitude, unit, unit text) of a quantity ``"<number> [unit expression]"``.

    The magnitude is exact (a Fraction of the decimal written) or, for ``inf`` and
    ``nan``, a float. Raises UnitError.
    """
    match = _NUMBER.match(text)
    if match is None:
        raise UnitError("expected a number first")
    number = match.group("number")
    try:
        magnitude: Fraction | float = Fraction(number)
    except ValueError:  # inf, nan
        magnitude = float(number)
    rest = text[match.end():]
    return magnitude, parse_unit(rest), rest.strip()


def magnitude_in(magnitude: Fraction | float, unit: Unit, target: Unit) -> float:
    """``magnitude`` [unit] in ``target``'s unit of the same dimension, as the nearest float
    (inf beyond the float range)."""
    if isinstance(magnitude, float):
        return magnitude
    try:
        return float(magnitude * unit.factor / target.factor)
    except OverflowError:
        return math.inf if magnitude > 0 else -math.inf
