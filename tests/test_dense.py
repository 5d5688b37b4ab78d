"""The solvers' small dense solve against numpy.linalg and against the 2x2 Cramer
expressions the closed-form finger's solvers evaluate (same bits)."""
import numpy as np
import pytest

from core.model.dense import solve_augmented, solve_small
from core.model.design import paper_design
from core.model.statics import prepared_workspace
from core.model.stiffness import stiffness_from_workspace


def cramer(K, b):
    """Cramer's rule for 2x2, written as the KSM and QSM solvers wrote it inline."""
    det = K[0, 0] * K[1, 1] - K[0, 1] * K[1, 0]
    return (K[1, 1] * b[0] - K[0, 1] * b[1]) / det, (K[0, 0] * b[1] - K[1, 0] * b[0]) / det, det


def test_2x2_is_cramers_rule_to_the_bit_on_random_and_model_matrices():
    rng = np.random.default_rng(3)
    cases = [(rng.normal(size=(2, 2)) * 10.0 ** rng.uniform(-6, 6), rng.normal(size=2))
             for _ in range(200)]
    p = paper_design("c").as_vector()
    for th_p, th_1 in ((0.7, 1.2), (0.9, 1.5), (1.1, 1.0)):
        ws = prepared_workspace(th_p, th_1, p, 2, 0.03)
        cases.append((stiffness_from_workspace(0.025, ws), rng.normal(size=2)))
    for K, b in cases:
        out = np.empty(2)
        det = solve_small(K, b, out)
        x0, x1, det_ref = cramer(K, b)
        assert det == det_ref
        assert out[0] == x0 and out[1] == x1  # exact equality: the same expressions in the same order
        assert np.allclose(out, np.linalg.solve(K, b), rtol=1e-9, atol=0)


@pytest.mark.parametrize("n", [1, 3, 4, 7])
def test_other_sizes_match_numpy_solve_and_det(n):
    rng = np.random.default_rng(n)
    for _ in range(20):
        K = rng.normal(size=(n, n)) + n * np.eye(n)
        b = rng.normal(size=n)
        K_before = K.copy()
        out = np.empty(n)
        det = solve_small(K, b, out)
        np.testing.assert_allclose(out, np.linalg.solve(K, b), rtol=1e-11, atol=1e-13)
        assert det == pytest.approx(np.linalg.det(K), rel=1e-11)
        assert np.array_equal(K, K_before)  # K is not overwritten


@pytest.mark.parametrize("n", [2, 3])
def test_solution_may_overwrite_the_right_hand_side(n):
    rng = np.random.default_rng(11)
    K = rng.normal(size=(n, n)) + 3 * np.eye(n)
    b = rng.normal(size=n)
    expected = np.linalg.solve(K, b)
    solve_small(K, b, b)
    np.testing.assert_allclose(b, expected, rtol=1e-12)


@pytest.mark.parametrize("K", [np.array([[1.0, 2.0], [2.0, 4.0]]),
                               np.array([[1.0, 2.0, 3.0], [2.0, 4.0, 6.0], [0.0, 1.0, 1.0]]),
                               np.zeros((3, 3))])
def test_singular_matrix_returns_zero_and_writes_nothing(K):
    n = K.shape[0]
    out = np.full(n, 7.0)
    assert solve_small(K, np.ones(n), out) == 0.0
    assert np.array_equal(out, np.full(n, 7.0))


def test_augmented_solve_uses_only_the_leading_block_and_pivots():
    # A 3x4 scratch of which only the leading 2x2 block and the last column are the system;
    # the first pivot is 0, so the rows must be exchanged.
    A = np.array([[0.0, 2.0, 99.0, 4.0],
                  [3.0, 1.0, 99.0, 5.0],
                  [99.0, 99.0, 99.0, 99.0]])
    det = solve_augmented(A, 2)
    np.testing.assert_allclose(A[:2, 3], np.linalg.solve([[0.0, 2.0], [3.0, 1.0]], [4.0, 5.0]), rtol=1e-14)
    assert det == pytest.approx(-6.0, rel=1e-15)
