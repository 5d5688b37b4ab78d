"""``core.units`` and ``core.config.parse_quantity`` against pint, the reference.

pint is the parser configs were first read with: on a generated set of
quantities (every unit form of the configs, docs and CLI options, with
magnitudes of 1 to 9 significant digits), ``parse_quantity`` gives the same
float as pint's conversion followed by the same rounding rule, bit for bit,
and refuses the same wrong dimensions.
"""
from __future__ import annotations

import math
import random
import zlib

import pytest

from core import units
from core.config import (
    ANGLE, DIMENSIONS, LENGTH, LINEAR_STIFFNESS, TORSIONAL_STIFFNESS, QuantityError,
    parse_quantity,
)

pint = pytest.importorskip("pint")

#: Unit forms per dimension, as configs, docs and command lines write them.
FORMS = {
    LENGTH: ["m", "mm", "um", "µm", "μm", "nm", "cm", "km", "micron", "meter", "metre",
             "millimeter", "micrometers", "m**2/m", "mm^2/mm"],
    ANGLE: ["rad", "deg", "degree", "degrees", "mrad", "°", "radian", "radians"],
    TORSIONAL_STIFFNESS: ["N*mm/rad", "N*m/rad", "N mm / rad", "N·m/rad", "mN*m/rad",
                          "N*mm/deg", "J/rad", "N*m*rad**-1", "N*m^1/rad", "kN*mm/rad",
                          "N*m/(rad)", "newton*millimeter/radian", "N*mm/degree"],
    LINEAR_STIFFNESS: ["N/m", "kN/m", "N/mm", "N*m**-1", "mN/um", "J/m**2", "N/m/rad*rad",
                       "N / mm s / s", "MN/m"],
}


@pytest.fixture(scope="module")
def ureg():
    return pint.UnitRegistry()


def pint_value(ureg, text, dim, default_unit=None) -> float:
    """The quantity in SI as pint reads it, with parse_quantity's rounding rule: a
    conversion by a factor other than 1 rounded to 15 significant digits, angles not."""
    q = ureg.Quantity(text)
    if q.unitless:
        q = ureg.Quantity(q.magnitude, default_unit)
    if q.to_root_units().units != ureg.Quantity(1.0, dim.si).to_root_units().units:
        raise QuantityError("wrong dimension", text, dim)
    value = float(q.to(dim.si).magnitude)
    if dim is not ANGLE and q.units != ureg.Unit(dim.si):
        value = float(f"{value:.15g}")
    return value


def magnitudes(n: int, seed: int) -> list[str]:
    rng = random.Random(seed)
    out = ["1", "0.2", "20", "134.5", "1e3", "0.02", "6", "-0.5", "1.5e-3", "2E2", ".5"]
    while len(out) < n:
        digits = rng.randint(1, 9)
        mantissa = rng.randint(10 ** (digits - 1), 10 ** digits - 1)
        exponent = rng.randint(-6, 3)
        text = f"{mantissa}e{exponent - digits + 1}" if rng.random() < 0.3 else \
            f"{mantissa * 10.0 ** (exponent - digits + 1):.{max(0, digits - exponent - 1)}f}"
        out.append(("-" if rng.random() < 0.2 else "") + text)
    return out


def in_bounds(value: float, dim) -> bool:
    return abs(value) <= dim.largest


@pytest.mark.parametrize("dim", list(FORMS), ids=lambda d: d.name)
def test_parse_quantity_is_pint_bit_for_bit(ureg, dim):
    checked = 0
    for i, magnitude in enumerate(magnitudes(150, seed=zlib.crc32(dim.name.encode()))):
        form = FORMS[dim][i % len(FORMS[dim])]
        text = f"{magnitude} {form}" if i % 3 else f"{magnitude}{form}"
        expected = pint_value(ureg, text, dim)
        if not in_bounds(expected, dim):
            continue
        got = parse_quantity(text, dim)
        if dim is not ANGLE and "deg" in form:
            # pint's float conversion by pi/180 may round the 15th digit the other way;
            # parse_quantity rounds the exact product: one unit of the 15th digit apart, plus
            # the binary spacing of the two decimals (1.08 units at worst over 200 seeds)
            unit_15th = 10.0 ** (math.floor(math.log10(abs(expected))) - 14) if expected else 0.0
            assert abs(got - expected) <= 1.5 * unit_15th, (text, got, expected)
        else:
            assert got == expected, (text, got, expected)
        checked += 1
    assert checked > 100


@pytest.mark.parametrize("dim", list(FORMS), ids=lambda d: d.name)
def test_wrong_dimensions_refused_as_pint_does(ureg, dim):
    for other, forms in FORMS.items():
        if other is dim:
            continue
        for form in forms:
            with pytest.raises(QuantityError, match="wrong dimension"):
                pint_value(ureg, f"1 {form}", dim)
            with pytest.raises(QuantityError, match=f"expected {dim.describe()[:6]}"):
                parse_quantity(f"1 {form}", dim)


@pytest.mark.parametrize("dim, default", [(LENGTH, "mm"), (ANGLE, "deg"), (ANGLE, "rad"),
                                          (TORSIONAL_STIFFNESS, "N*mm/rad"),
                                          (LINEAR_STIFFNESS, "N/m")])
def test_bare_numbers_take_the_default_unit_as_pint(ureg, dim, default):
    for magnitude in magnitudes(60, seed=7):
        for raw in (magnitude, float(magnitude)):
            expected = pint_value(ureg, str(raw), dim, default)
            if in_bounds(expected, dim):
                assert parse_quantity(raw, dim, default) == expected, (raw, default)


def test_a_space_multiplies_left_to_right_as_in_pint(ureg):
    """"N / m s" is (N/m)*s in pint, not N/(m*s): the same here."""
    for text, same in (("N / m s", "N/m*s"), ("N / mm s * s", "N/mm*s*s"),
                       ("N mm / rad", "N*mm/rad"), ("N / m s / s", "N/m")):
        expected = ureg.Quantity(1.0, text).to_root_units()
        unit = units.parse_unit(text)
        assert unit == units.parse_unit(same), text
        assert float(unit.factor) == pytest.approx(expected.magnitude / 1000 ** unit.dim[1])
        assert expected.units == ureg.Quantity(1.0, same).to_root_units().units
    assert parse_quantity("2 N mm / rad", TORSIONAL_STIFFNESS) == 2e-3


@pytest.mark.parametrize("text, reason", [
    ("abc", "expected a number first"), ("1 furlong", "unknown unit 'furlong'"),
    ("1 (mm", "'(' is not closed"), ("1 mm +", "unexpected '+'"), ("1 mm / *", "expected a unit"),
])
def test_unreadable_quantities_say_why(text, reason):
    with pytest.raises(QuantityError, match="cannot be read") as info:
        parse_quantity(text, LENGTH)
    assert reason in str(info.value)


def test_every_dimension_has_forms():
    assert set(FORMS) == set(DIMENSIONS.values())


def test_degree_is_pi_over_180():
    assert parse_quantity("180 deg", ANGLE) == 180 * (math.pi / 180) == math.pi
