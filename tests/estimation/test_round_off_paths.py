"""Paths that agree with an alternative only to round-off, pinned bit for bit.

A change that swaps such a path for its alternative (a guard of a closed form that sends every
case to the general solve, a Cholesky diagonal recomputed as ``d / sqrt(d)``) gives results a few
ulps away, which can fall on the other side of a gate threshold; comparisons with a tolerance
cannot see it, so these tests compare exactly."""
from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest

from uavtrack.estimation import innovations
from uavtrack.estimation.eif_graph import cholesky
from uavtrack.estimation.innovations import _mahalanobis2

SPD_2 = [np.array([[a, b], [b, d]]) for a, b, d in
         [(0.3, 0.1, 0.7), (1e-6, 3e-7, 2e-6), (4.0e6, -1.5e6, 9.0e5), (2.0, 1.9, 2.0), (1e-3, 0.0, 5e2)]]
NUS = [np.array([0.7, -1.3]), np.array([1e-4, 3e-4]), np.array([2.5e3, 1.0])]


@pytest.fixture
def no_solve(monkeypatch):
    """numpy.linalg.solve as the innovations module sees it, refusing to be called."""
    def refuse(*args, **kwargs):
        raise AssertionError("the closed form should have been used")
    monkeypatch.setattr(innovations.np.linalg, "solve", refuse)


@pytest.mark.parametrize("S", SPD_2, ids=range(len(SPD_2)))
def test_every_positive_definite_2x2_innovation_covariance_takes_the_closed_form(S, no_solve):
    a, b, c, d = S.ravel().tolist()
    for nu in NUS:
        n0, n1 = nu.tolist()
        assert _mahalanobis2(S, nu) == (d * n0 * n0 - (b + c) * n0 * n1 + a * n1 * n1) / (a * d - b * c)


@pytest.mark.parametrize("s", [1e-9, 0.3, 1.0, 7e5])
def test_every_positive_1x1_innovation_variance_takes_the_closed_form(s, no_solve):
    for nu in (0.7, -1e-4, 2.5e3):
        assert _mahalanobis2(np.array([[s]]), np.array([nu])) == nu ** 2 / s


@pytest.mark.parametrize("S", [np.array([[1.0, 2.0], [2.0, 1.0]]), np.array([[-1.0, 0.2], [0.2, 3.0]]),
                               np.array([[0.0, 0.0], [0.0, 1.0]])], ids=["indefinite", "negative_a", "zero_a"])
def test_a_2x2_covariance_that_is_not_positive_definite_goes_to_the_general_solve(S, monkeypatch):
    calls = []
    real = np.linalg.solve

    def spy(A, x):
        calls.append(1)
        return real(A, x)
    monkeypatch.setattr(innovations.np.linalg, "solve", spy)
    nu = np.array([0.7, -1.3])
    try:
        value = _mahalanobis2(S, nu)
    except np.linalg.LinAlgError:
        value = None
    assert calls == [1]
    if value is not None:
        assert value == float(nu @ real(S, nu))


@pytest.mark.parametrize("s", [0.0, -2.0, math.inf, math.nan])
def test_a_1x1_variance_that_is_not_positive_and_finite_goes_to_the_general_solve(s, monkeypatch):
    calls = []
    real = np.linalg.solve

    def spy(A, x):
        calls.append(1)
        return real(A, x)
    monkeypatch.setattr(innovations.np.linalg, "solve", spy)
    try:
        _mahalanobis2(np.array([[s]]), np.array([0.5]))
    except np.linalg.LinAlgError:
        pass
    assert calls == [1]


def test_the_compiled_cholesky_diagonal_is_the_square_root_of_its_pivot_exactly():
    """Pivots 2, 3, 7 and 0.3, whose ``d / sqrt(d)`` differs from ``sqrt(d)`` in the last bit; and a
    full matrix whose factor is compared entry by entry with the same operations in Python."""
    for d in (2.0, 3.0, 7.0, 0.3):
        assert d / math.sqrt(d) != math.sqrt(d)            # the pivots tell the two apart
    A = ca.SX.sym("A", 4, 4)
    L, ok = cholesky(A)
    f = ca.Function("chol", [A], [ca.vertcat(*[L[i][j] for i in range(4) for j in range(i + 1)]), ok])
    diag = np.diag([2.0, 3.0, 7.0, 0.3])
    flat, flag = f(diag)
    rows = np.array(flat).ravel()
    assert float(flag) == 1.0
    assert [rows[k] for k in (0, 2, 5, 9)] == [math.sqrt(2.0), math.sqrt(3.0), math.sqrt(7.0), math.sqrt(0.3)]
    M = np.array([[4.0, 1.0, 0.5, 0.2], [1.0, 3.0, 0.3, 0.1], [0.5, 0.3, 2.0, 0.4], [0.2, 0.1, 0.4, 1.5]])
    ref = [[0.0] * 4 for _ in range(4)]
    for j in range(4):
        s = M[j, j]
        for k in range(j):
            s = s - ref[j][k] * ref[j][k]
        ref[j][j] = math.sqrt(s)
        for i in range(j + 1, 4):
            t = M[i, j]
            for k in range(j):
                t = t - ref[i][k] * ref[j][k]
            ref[i][j] = t / ref[j][j]
    flat, flag = f(M)
    assert np.array(flat).ravel().tolist() == [ref[i][j] for i in range(4) for j in range(i + 1)]
    assert float(f(-M)[1]) == 0.0                         # a negative pivot clears the flag
