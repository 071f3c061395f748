"""The small SPD linear algebra of the filters, against results written out by hand."""
from __future__ import annotations

import numpy as np
import pytest

from uavtrack.estimation.linalg import (cholesky_succeeds, is_spd, logdet_spd, spd_inverse, spd_solve,
                                        symmetrize)

A_SPD = np.array([[4.0, 1.0, 0.5, 0.0],
                  [1.0, 3.0, 0.2, 0.1],
                  [0.5, 0.2, 2.0, 0.3],
                  [0.0, 0.1, 0.3, 1.0]])


def test_symmetrize_is_the_mean_of_a_matrix_and_its_transpose_for_one_and_for_a_stack():
    M = np.arange(16.0).reshape(4, 4)
    np.testing.assert_array_equal(symmetrize(M), 0.5 * (M + M.T))
    S = np.arange(2 * 3 * 4 * 4, dtype=float).reshape(2, 3, 4, 4) ** 1.5
    out = symmetrize(S)
    for i in range(2):
        for j in range(3):
            np.testing.assert_array_equal(out[i, j], 0.5 * (S[i, j] + S[i, j].T))


def test_the_inverse_is_that_of_the_symmetric_part():
    lower_heavy = A_SPD.copy()
    lower_heavy[2, 0] += 0.2                                     # triangles differ by 0.2
    expected = np.linalg.inv(0.5 * (lower_heavy + lower_heavy.T))
    np.testing.assert_allclose(spd_inverse(lower_heavy), expected, rtol=1e-12)
    inv = spd_inverse(A_SPD)
    assert np.array_equal(inv, inv.T)


@pytest.mark.parametrize("scale", [1.0, 1e-3])
def test_an_indefinite_matrix_is_inverted_with_its_eigenvalues_floored(scale):
    """Eigenvalues below 1e-15 of the largest |eigenvalue| are raised to it: diag(1, 1e-20, -1e-3, 2)
    becomes diag(1, 2e-15, 2e-15, 2) (times ``scale``) before the inversion."""
    A = scale * np.diag([1.0, 1e-20, -1e-3, 2.0])
    floor = 2e-15 * scale
    np.testing.assert_allclose(spd_inverse(A), np.diag([1.0 / scale, 1.0 / floor, 1.0 / floor, 0.5 / scale]),
                               rtol=1e-12)
    assert np.all(np.linalg.eigvalsh(spd_inverse(A)) > 0)


def test_solve_is_the_inverse_applied_for_every_kind_of_right_hand_side():
    b = np.array([1.0, -2.0, 0.5, 3.0])
    x = np.linalg.solve(A_SPD, b)
    np.testing.assert_allclose(spd_solve(A_SPD, b), x, rtol=1e-12)
    # integer, matrix and non-finite right-hand sides go through scipy: the same bits for the same system
    assert np.array_equal(spd_solve(A_SPD, np.array([1, -2, 0, 3])), spd_solve(A_SPD, np.array([1.0, -2.0, 0.0, 3.0])))
    B = np.stack([b, 2 * b], axis=1)
    np.testing.assert_allclose(spd_solve(A_SPD, B), np.linalg.solve(A_SPD, B), rtol=1e-12)
    assert np.array_equal(spd_solve(A_SPD, B)[:, 0], spd_solve(A_SPD, b))


def test_logdet_is_the_log_of_the_determinant_and_refuses_singular_and_indefinite_matrices():
    assert logdet_spd(A_SPD) == pytest.approx(np.log(np.linalg.det(A_SPD)), rel=1e-13)
    assert logdet_spd(np.diag([2.0, 3.0, 0.5, 1.0])) == pytest.approx(np.log(3.0), rel=1e-14)
    for bad in (np.zeros((4, 4)), np.diag([1.0, 1.0, 0.0, 1.0]), np.diag([1.0, -1.0, 1.0, 1.0])):
        with pytest.raises(ValueError, match="not positive definite"):
            logdet_spd(bad)
    with np.errstate(invalid="ignore"):                       # non-finite: inf or NaN, as slogdet gives them
        assert logdet_spd(np.diag([1.0, np.inf, 1.0, 1.0])) == np.inf
        assert np.isnan(logdet_spd(np.diag([1.0, np.nan, 1.0, 1.0])))


@pytest.mark.parametrize("A, expected", [
    (A_SPD, True),
    (np.ones((4, 5)), False), (np.ones((5, 4)), False),                   # not square either way
    (np.tile(np.eye(4), (4, 1, 1)), False), (np.ones((4, 4, 5)), False), (np.ones(4), False),   # not a matrix
    (np.diag([1.0, 1.0, -1.0, 1.0]), False), (np.zeros((4, 4)), False),
    (np.diag([1.0, np.nan, 1.0, 1.0]), False), (np.diag([1.0, np.inf, 1.0, 1.0]), False),
])
def test_is_spd(A, expected):
    assert is_spd(A) is expected


def test_is_spd_allows_an_asymmetry_of_1e_9_of_the_largest_entry_and_no_more():
    for big in (1e-6, 1.0, 1e6):
        A = big * A_SPD
        near = A.copy()
        near[0, 1] += 0.5e-9 * 4.0 * big
        far = A.copy()
        far[0, 1] += 2e-9 * 4.0 * big
        assert is_spd(near) and not is_spd(far)


def test_cholesky_succeeds_reads_the_lower_triangle_only():
    upper_garbage = A_SPD.copy()
    upper_garbage[0, 3] = 1e6                                     # not read
    assert cholesky_succeeds(upper_garbage)
    assert not cholesky_succeeds(np.diag([1.0, -1.0, 1.0, 1.0]))
    assert not cholesky_succeeds(np.diag([1.0, np.nan, 1.0, 1.0]))
    assert not cholesky_succeeds(np.ones(4)) and not cholesky_succeeds(np.tile(np.eye(4), (2, 1, 1)))
    assert not cholesky_succeeds(np.eye(4, dtype=np.float32))          # float64 only


def test_no_function_writes_into_its_argument_whatever_its_memory_order():
    """LAPACK may factor a Fortran-ordered array in place if asked to: none of these asks."""
    for order in ("C", "F"):
        A = np.array(A_SPD, order=order)
        b = np.array([1.0, -2.0, 0.5, 3.0])
        before = A.copy()
        cholesky_succeeds(A)
        spd_inverse(A)
        spd_solve(A, b)
        logdet_spd(A)
        is_spd(A)
        np.testing.assert_array_equal(A, before)
        np.testing.assert_array_equal(b, [1.0, -2.0, 0.5, 3.0])
