"""Small dense linear solves of the solvers: K_M d = -S (Newton), K_M T = k_rho H^T
(Eqs. 7, 11) and the normal forces of Eq. (22), for any number n of unknowns.

``solve_small`` is what the hot loops call. For n == 2 it is Cramer's rule,
written as the closed-form finger's solvers always evaluated it (the same
expressions in the same order, so their results do not change by a bit); any
other n goes to Gaussian elimination with partial pivoting (``solve_augmented``).
Units are the caller's; nothing here allocates for n == 2.
"""
from __future__ import annotations

import numpy as np

from .jit import njit


@njit(cache=True, inline='always')
def solve_small(K, b, out):
    """x = K^-1 b into ``out`` [n] for a dense K [n, n]; returns det K.

    When det K is 0 nothing is written (and nothing is divided by it); the
    caller tests the returned value (0, or not finite, is a singular K).
    ``out`` may be ``b``; K is left as it is. Inlined: the hot loops pay no
    call for n == 2.
    """
    if K.shape[0] == 2:
        det = K[0, 0] * K[1, 1] - K[0, 1] * K[1, 0]
        if det != 0.0:
            x0 = (K[1, 1] * b[0] - K[0, 1] * b[1]) / det
            x1 = (K[0, 0] * b[1] - K[1, 0] * b[0]) / det
            out[0], out[1] = x0, x1
        return det
    return _solve_general(K, b, out)


@njit(cache=True)
def _solve_general(K, b, out):
    """``solve_small`` for n != 2: elimination on a copy [K | b]; returns det K."""
    n = K.shape[0]
    A = np.empty((n, n + 1))
    for i in range(n):
        for j in range(n):
            A[i, j] = K[i, j]
        A[i, n] = b[i]
    det = solve_augmented(A, n)
    if det != 0.0:
        for i in range(n):
            out[i] = A[i, n]
    return det


@njit(cache=True)
def solve_augmented(A, n):
    """Solve the leading n x n block of ``A`` against its last column, in place;
    returns the block's determinant.

    Gaussian elimination with partial pivoting; the solution replaces the first
    n entries of the last column. At a zero pivot (a singular block) it stops
    and returns 0, the last column then holds no solution.
    """
    m = A.shape[1] - 1
    det = 1.0
    for k in range(n):
        piv = k
        for r in range(k + 1, n):
            if abs(A[r, k]) > abs(A[piv, k]):
                piv = r
        if A[piv, k] == 0.0:
            return 0.0
        if piv != k:
            det = -det
            for c in range(k, n):
                A[k, c], A[piv, c] = A[piv, c], A[k, c]
            A[k, m], A[piv, m] = A[piv, m], A[k, m]
        det *= A[k, k]
        for r in range(k + 1, n):
            f = A[r, k] / A[k, k]
            for c in range(k + 1, n):
                A[r, c] -= f * A[k, c]
            A[r, m] -= f * A[k, m]
    for k in range(n - 1, -1, -1):
        v = A[k, m]
        for c in range(k + 1, n):
            v -= A[k, c] * A[c, m]
        A[k, m] = v / A[k, k]
    return det
