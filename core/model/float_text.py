"""Floats as JSON text: Python's ``repr`` of each finite float (its shortest decimal
that reads back to the same float), ``null`` for NaN and infinities.

``json_literals`` is what the MCAP recordings' messages are written with: formatting
their floats was most of a recording's cost, as CPython's ``repr`` finds the shortest
digits in big-integer arithmetic (``dtoa``; the measurement is in docs/performance.md).
Compiled, the digits come from the Ryu algorithm (U. Adams, "Ryu: fast float-to-string
conversion", PLDI 2018): the shortest digit string in the float's rounding interval,
the one nearest the float when several are, which is exactly what ``repr`` prints,
written in ``repr``'s notation (``_write``); ``tests/test_float_text.py`` compares the
two on floats of every kind. In the python kernel mode (``core.model.jit``) ``repr``
itself is used: compiling would cost more than it saves.

The arithmetic is on unsigned 64-bit integers only; products of 64 by 128 bits are
built from 32-bit halves (``_mul_shift``). Units: none (text of any float).
"""
from __future__ import annotations

import math

import numpy as np

from .jit import njit

_M64 = (1 << 64) - 1
#: Bits kept of 5^i and of 5^-i in Ryu's tables.
_POW5_BITS = 125


def _pow5_tables() -> tuple[np.ndarray, np.ndarray]:
    """Ryu's tables of doubles, as (low, high) 64-bit words: 5^i for i < 326 to its
    leading 125 bits, and 2^(bits(5^i) - 1 + 125) / 5^i rounded up for i < 342."""
    pow5 = np.empty((326, 2), dtype=np.uint64)
    inverse = np.empty((342, 2), dtype=np.uint64)
    for i in range(342):
        p = 5 ** i
        if i < 326:
            shift = p.bit_length() - _POW5_BITS
            v = p >> shift if shift >= 0 else p << -shift
            pow5[i] = (v & _M64, v >> 64)
        v = (1 << (p.bit_length() - 1 + _POW5_BITS)) // p + 1
        inverse[i] = (v & _M64, v >> 64)
    return pow5, inverse


POW5, POW5_INVERSE = _pow5_tables()
_U0, _U1, _U2, _U4, _U5, _U10 = (np.uint64(v) for v in (0, 1, 2, 4, 5, 10))
_U32, _LOW32, _U64 = np.uint64(32), np.uint64(0xFFFFFFFF), np.uint64(64)
_MANTISSA = np.uint64((1 << 52) - 1)
_EXPONENT_SHIFT, _EXPONENT_MASK = np.uint64(52), np.uint64(0x7FF)
_SIGN_SHIFT, _MAGNITUDE = np.uint64(63), np.uint64((1 << 63) - 1)
#: Longest literal written, "-2.2250738585072014e-308", and its separator.
LITERAL_BYTES = 25
_COMMA, _MINUS, _PLUS, _DOT, _ZERO, _E = 44, 45, 43, 46, 48, 101
_NULL = (110, 117, 108, 108)  # "null"
_DIGIT_ZERO = np.uint64(48)


@njit(cache=True)
def _product128(a, b):
    """(low, high) 64-bit words of the 128-bit product a * b."""
    a_lo, a_hi = a & _LOW32, a >> _U32
    b_lo, b_hi = b & _LOW32, b >> _U32
    lo_lo = a_lo * b_lo
    middle1 = a_hi * b_lo + (lo_lo >> _U32)
    middle2 = a_lo * b_hi + (middle1 & _LOW32)
    high = a_hi * b_hi + (middle1 >> _U32) + (middle2 >> _U32)
    return (middle2 << _U32) | (lo_lo & _LOW32), high


@njit(cache=True)
def _mul_shift(m, table, i, shift):
    """(m * table[i]) >> shift for a 128-bit table entry (low, high), 64 < shift < 128."""
    _, low_high = _product128(m, table[i, 0])
    lo, hi = _product128(m, table[i, 1])
    lo += low_high
    if lo < low_high:
        hi += _U1
    s = np.uint64(shift - 64)
    return (hi << (_U64 - s)) | (lo >> s)


@njit(cache=True)
def _fives(v):
    """How many times 5 divides v (v > 0)."""
    count = 0
    while v % _U5 == _U0:
        v //= _U5
        count += 1
    return count


@njit(cache=True)
def shortest_digits(magnitude):
    """(digits, exponent) of the positive finite float whose bits are ``magnitude``:
    its shortest round-trip decimal is digits * 10^exponent (Ryu, d2s, general case)."""
    mantissa = magnitude & _MANTISSA
    biased = np.int64((magnitude >> _EXPONENT_SHIFT) & _EXPONENT_MASK)
    if biased == 0:
        e2, m2 = 1 - 1023 - 52 - 2, mantissa
    else:
        e2, m2 = biased - 1023 - 52 - 2, (_U1 << _EXPONENT_SHIFT) | mantissa
    accept_bounds = (m2 & _U1) == _U0  # round half to even when read back
    mv = _U4 * m2
    mm_shift = _U1 if (mantissa != _U0 or biased <= 1) else _U0
    vm_zeros = vr_zeros = False
    if e2 >= 0:
        q = ((e2 * 78913) >> 18) - (1 if e2 > 3 else 0)  # floor(log10 2^e2), less 1 above 3
        e10 = q
        shift = -e2 + q + _POW5_BITS + ((q * 1217359) >> 19)
        vr = _mul_shift(mv, POW5_INVERSE, q, shift)
        vp = _mul_shift(mv + _U2, POW5_INVERSE, q, shift)
        vm = _mul_shift(mv - _U1 - mm_shift, POW5_INVERSE, q, shift)
        if q <= 21:
            if mv % _U5 == _U0:
                vr_zeros = _fives(mv) >= q
            elif accept_bounds:
                vm_zeros = _fives(mv - _U1 - mm_shift) >= q
            elif _fives(mv + _U2) >= q:
                vp -= _U1
    else:
        q = ((-e2 * 732923) >> 20) - (1 if -e2 > 1 else 0)  # floor(log10 5^-e2), less 1 above 1
        e10 = q + e2
        i = -e2 - q
        shift = q - (((i * 1217359) >> 19) + 1 - _POW5_BITS)
        vr = _mul_shift(mv, POW5, i, shift)
        vp = _mul_shift(mv + _U2, POW5, i, shift)
        vm = _mul_shift(mv - _U1 - mm_shift, POW5, i, shift)
        if q <= 1:
            vr_zeros = True
            if accept_bounds:
                vm_zeros = mm_shift == _U1
            else:
                vp -= _U1
        elif q < 63:
            vr_zeros = (mv & ((_U1 << np.uint64(q)) - _U1)) == _U0
    removed, last = 0, _U0
    if vm_zeros or vr_zeros:
        while vp // _U10 > vm // _U10:
            vm_zeros = vm_zeros and vm % _U10 == _U0
            vr_zeros = vr_zeros and last == _U0
            last = vr % _U10
            vr, vp, vm = vr // _U10, vp // _U10, vm // _U10
            removed += 1
        if vm_zeros:
            while vm % _U10 == _U0:
                vr_zeros = vr_zeros and last == _U0
                last = vr % _U10
                vr, vp, vm = vr // _U10, vp // _U10, vm // _U10
                removed += 1
        if vr_zeros and last == _U5 and vr % _U2 == _U0:
            last = np.uint64(4)  # exactly half way: to the even digit
        up = (vr == vm and (not accept_bounds or not vm_zeros)) or last >= _U5
    else:
        up = False
        while vp // _U10 > vm // _U10:
            up = vr % _U10 >= _U5
            vr, vp, vm = vr // _U10, vp // _U10, vm // _U10
            removed += 1
        up = up or vr == vm
    return vr + (_U1 if up else _U0), e10 + removed


@njit(cache=True)
def _write(digits, exponent, out, at, scratch):
    """Write digits * 10^exponent (digits > 0) at out[at:] as ``repr`` does; returns the
    end. ``repr`` writes d.ddde-XX (two exponent digits at least) when the decimal
    point falls more than 4 places before the first digit or more than 16 after it,
    else the digits with the point among them and ".0" after a whole number."""
    n = 0
    while digits > _U0:
        scratch[n] = _DIGIT_ZERO + digits % _U10  # the last digit first
        digits //= _U10
        n += 1
    point = exponent + n  # the value is 0.<digits> * 10^point
    if point <= -4 or point > 16:
        out[at] = scratch[n - 1]
        at += 1
        if n > 1:
            out[at] = _DOT
            at += 1
            for k in range(n - 2, -1, -1):
                out[at] = scratch[k]
                at += 1
        e = point - 1
        out[at] = _E
        out[at + 1] = _MINUS if e < 0 else _PLUS
        at += 2
        e = abs(e)
        if e >= 100:
            out[at] = _ZERO + e // 100
            at += 1
        out[at] = _ZERO + (e // 10) % 10
        out[at + 1] = _ZERO + e % 10
        return at + 2
    if point <= 0:
        out[at], out[at + 1] = _ZERO, _DOT
        at += 2
        for k in range(-point):
            out[at + k] = _ZERO
        at += -point
        for k in range(n - 1, -1, -1):
            out[at] = scratch[k]
            at += 1
        return at
    for k in range(n - 1, max(n - point, 0) - 1, -1):
        out[at] = scratch[k]
        at += 1
    if point >= n:
        for k in range(point - n):
            out[at + k] = _ZERO
        at += point - n
        out[at], out[at + 1] = _DOT, _ZERO
        return at + 2
    out[at] = _DOT
    at += 1
    for k in range(n - point - 1, -1, -1):
        out[at] = scratch[k]
        at += 1
    return at


@njit(cache=True)
def write_literals(values, out):
    """Each of ``values`` (float64) as its JSON literal followed by a comma, into
    ``out`` (uint8, ``LITERAL_BYTES`` per value); returns the bytes written."""
    bits = values.view(np.uint64)
    scratch = np.empty(20, dtype=np.uint8)
    at = 0
    for v in range(values.size):
        if not np.isfinite(values[v]):
            for k in range(4):
                out[at + k] = _NULL[k]
            at += 4
        else:
            if bits[v] >> _SIGN_SHIFT != _U0:
                out[at] = _MINUS
                at += 1
            magnitude = bits[v] & _MAGNITUDE
            if magnitude == _U0:
                out[at], out[at + 1], out[at + 2] = _ZERO, _DOT, _ZERO
                at += 3
            else:
                digits, exponent = shortest_digits(magnitude)
                at = _write(digits, exponent, out, at, scratch)
        out[at] = _COMMA
        at += 1
    return at


def json_literals(values: np.ndarray) -> list[str]:
    """The JSON literal of each float of ``values``: ``repr`` of a finite one (0.0 and
    -0.0 apart), "null" for NaN and infinities."""
    from .jit import COMPILED, mode

    values = np.ascontiguousarray(values, dtype=np.float64).ravel()
    if mode() != COMPILED:
        return [repr(v) if math.isfinite(v) else "null" for v in values.tolist()]
    if values.size == 0:
        return []
    out = np.empty(values.size * LITERAL_BYTES, dtype=np.uint8)
    end = write_literals(values, out)
    return out[:end - 1].tobytes().decode("ascii").split(",")
