"""core.model.float_text: the JSON literal of a float is Python's ``repr`` of it (its
shortest round-trip decimal, in repr's notation), compiled, on every kind of double:
special values, the notation's boundaries, each power of two and its neighbours,
subnormals, random bit patterns and decimals with few digits."""
from __future__ import annotations

import math

import numpy as np

from core.model import jit
from core.model.float_text import json_literals, shortest_digits


def _repr(values: np.ndarray) -> list[str]:
    return [repr(v) if math.isfinite(v) else "null" for v in values.tolist()]


def test_the_kernels_are_the_compiled_ones():
    assert jit.mode() == jit.COMPILED  # tests/conftest.py: otherwise this file tests repr with repr


def test_special_values_and_the_notation_boundaries():
    values = np.array([0.0, -0.0, 1.0, -1.0, 0.1, 0.2, 0.3, 1 / 3, 4.35, 5e-324, -5e-324,
                       2.2250738585072014e-308, 2.225073858507201e-308, 1.7976931348623157e308,
                       9007199254740993.0, 123456789012345678.0, 1e22, 1e23, math.nan, math.inf,
                       -math.inf, 1e-4, 1e-5, 0.00012345, 1.2345e-05, 1e15, 1e16, 9999999999999998.0,
                       1e16 + 2, 1.5e300, 1e100, 1e-100, 2.5e-7])
    assert json_literals(values) == _repr(values)
    assert json_literals(values[:6]) == ["0.0", "-0.0", "1.0", "-1.0", "0.1", "0.2"]
    assert json_literals(np.array([math.nan, -math.inf])) == ["null", "null"]
    assert json_literals(np.array([])) == []


def test_powers_of_ten_and_two_and_their_neighbours():
    powers = np.array([10.0 ** k for k in range(-30, 31)] + [2.0 ** k for k in range(-1074, 1024)])
    values = np.concatenate([powers, np.nextafter(powers, 0.0), np.nextafter(powers, math.inf)])
    values = values[np.isfinite(values)]
    assert json_literals(values) == _repr(values)


def test_random_doubles_of_every_magnitude():
    rng = np.random.default_rng(7)
    bits = rng.integers(0, 0x7FF0000000000000, 200_000, dtype=np.int64)  # every exponent
    subnormal = rng.integers(1, 1 << 52, 20_000, dtype=np.int64)
    scaled = rng.standard_normal(200_000) * 10.0 ** rng.integers(-12, 18, 200_000)
    for values in (bits.view(np.float64), -subnormal.view(np.float64), scaled):
        assert json_literals(values) == _repr(values)


def test_decimals_with_few_digits_and_binary_fractions():
    """The shortest-digit search's rare branches: floats whose interval holds a decimal
    with trailing zeros (rounded decimals, integers, k / 2^n)."""
    rng = np.random.default_rng(8)
    rounded = np.concatenate([np.round(rng.standard_normal(10_000) * 100, d) for d in range(17)])
    fractions = rng.integers(-10**9, 10**9, 50_000) / 2.0 ** rng.integers(0, 40, 50_000)
    for values in (rounded, fractions, np.arange(-1000.0, 1000.0)):
        assert json_literals(values) == _repr(values)


def test_shortest_digits_read_back_to_the_float():
    for value in (0.1, 1e-300, 6.02214076e23, 2.0 ** -1074):
        digits, exponent = shortest_digits(np.float64(value).view(np.uint64))
        assert float(f"{int(digits)}e{exponent}") == value
