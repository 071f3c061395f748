"""Estimation metrics (estimation/metrics.py): NEES, position error and RMSE, entropy, by hand."""
from __future__ import annotations

import math

import numpy as np
import pytest

from uavtrack.estimation.metrics import (gaussian_entropy, gaussian_entropy_from_information, nees,
                                         position_error, position_rmse)

EPS = np.finfo(float).eps


def test_nees_of_one_state_by_hand():
    # e = (1, 0, 2, 0), P = diag(4, 1, 1, 1): e^T P^-1 e = 1/4 + 4
    truth = np.array([101.0, 5.0, -48.0, 2.0])
    est = np.array([100.0, 5.0, -50.0, 2.0])
    assert nees(truth, est, np.diag([4.0, 1.0, 1.0, 1.0])) == pytest.approx(4.25, rel=4 * EPS)
    # a correlated covariance: P = [[2, 1], [1, 2]] per axis has P^-1 = [[2, -1], [-1, 2]] / 3
    P = np.kron(np.eye(2), np.array([[2.0, 1.0], [1.0, 2.0]]))
    e = np.array([1.0, 1.0, 1.0, -1.0])          # (1, 1): 2/3;  (1, -1): 6/3
    assert nees(est + e, est, P) == pytest.approx(2.0 / 3.0 + 2.0, rel=16 * EPS)
    # the sign of the error does not matter, its scale enters squared
    assert nees(est - 3 * e, est, P) == pytest.approx(9 * (2.0 / 3.0 + 2.0), rel=16 * EPS)


def test_nees_keeps_the_leading_axes():
    rng = np.random.default_rng(0)
    P = np.diag([4.0, 1.0, 9.0, 1.0])
    e = rng.normal(size=(2, 3, 4))
    out = nees(e, np.zeros((2, 3, 4)), np.broadcast_to(P, (2, 3, 4, 4)))
    assert out.shape == (2, 3)
    by_hand = e[..., 0] ** 2 / 4 + e[..., 1] ** 2 + e[..., 2] ** 2 / 9 + e[..., 3] ** 2
    np.testing.assert_allclose(out, by_hand, rtol=16 * EPS, atol=0)


def test_nees_of_draws_from_the_covariance_averages_the_state_dimension():
    """N draws e ~ N(0, P): the mean NEES is chi2(4 N) / N, mean 4 and standard deviation sqrt(8 / N)."""
    rng = np.random.default_rng(1)
    A = rng.normal(size=(4, 4))
    P = A @ A.T + 0.5 * np.eye(4)
    N = 20000
    e = rng.normal(size=(N, 4)) @ np.linalg.cholesky(P).T
    mean = float(np.mean(nees(e, np.zeros_like(e), np.broadcast_to(P, (N, 4, 4)))))
    assert abs(mean - 4.0) < 5 * math.sqrt(8.0 / N)        # 5 sigma: a false alarm once in 1.7 million
    # a covariance off by 10 % in scale is seen at this sample size (0.4 / 0.02 = 20 sigma)
    wrong = float(np.mean(nees(e, np.zeros_like(e), np.broadcast_to(1.1 * P, (N, 4, 4)))))
    assert abs(wrong - 4.0) > 5 * math.sqrt(8.0 / N)


def test_position_error_and_rmse_by_hand():
    truth = np.array([[0.0, 9.0, 0.0, 9.0], [10.0, 9.0, 0.0, 9.0]])
    est = np.array([[3.0, 0.0, 4.0, 0.0], [10.0, 0.0, -12.0, 0.0]])   # errors 5 m and 12 m; velocities ignored
    np.testing.assert_array_equal(position_error(truth, est), [5.0, 12.0])
    assert position_rmse(truth, est, axis=0) == pytest.approx(math.sqrt((25.0 + 144.0) / 2), rel=EPS)
    runs = np.stack([truth, truth])                                    # (2 runs, 2 steps, 4)
    ests = np.stack([est, truth])                                      # the second run has no error
    np.testing.assert_allclose(position_rmse(runs, ests, axis=0), [math.sqrt(25.0 / 2), math.sqrt(144.0 / 2)],
                               rtol=EPS)


def test_entropy_of_a_diagonal_covariance_by_hand():
    # eq. (17): 0.5 log((2 pi e)^4 det P) with det P = 100 * 50 * 100 * 50
    P = np.diag([100.0, 50.0, 100.0, 50.0])
    h = 0.5 * (4 * math.log(2 * math.pi * math.e) + math.log(100.0 * 50.0 * 100.0 * 50.0))
    assert gaussian_entropy(P) == pytest.approx(h, rel=4 * EPS)
    assert gaussian_entropy_from_information(np.diag([0.01, 0.02, 0.01, 0.02])) == pytest.approx(h, rel=8 * EPS)


def test_nees_uses_the_symmetric_part_of_a_covariance_stored_with_round_off():
    """A covariance whose two triangles differ (as stored after round-off) enters through its
    symmetric part (P + P^T) / 2, not through one triangle: by hand, e^T S^-1 e with
    S = [[4, 1], [1, 2]] and e = (1, 1) is (2 - 2 + 4) / 7 = 4 / 7."""
    P = np.array([[4.0, 1.5], [0.5, 2.0]])               # lower 0.5, upper 1.5: symmetric part 1.0
    assert nees(np.array([1.0, 1.0]), np.zeros(2), P) == pytest.approx(4.0 / 7.0, rel=8 * EPS)


def _diagonal_stack(rng, shape, d):
    """States (shape + (d,)) and diagonal covariances, and their NEES by hand: sum e_i^2 / p_i."""
    e = rng.normal(size=shape + (d,))
    p = rng.uniform(0.5, 4.0, size=shape + (d,))
    P = np.zeros(shape + (d, d))
    idx = np.arange(d)
    P[..., idx, idx] = p
    return e, P, np.sum(e**2 / p, axis=-1)


def test_nees_of_a_stack_with_a_matrix_that_does_not_factor_keeps_the_others_and_the_shape():
    """One indefinite matrix in a (2, 3, 5) stack of 4-state estimates sends the whole stack through
    the element-by-element fallback: the other entries keep their values by hand, the result its
    (2, 3, 5) shape (three stack axes of sizes other than the state's, so no axis stands in for
    another)."""
    e, P, expected = _diagonal_stack(np.random.default_rng(5), (2, 3, 5), 4)
    P[1, 2, 3] = np.diag([1.0, -1.0, 1.0, 1.0])             # indefinite
    out = nees(e, np.zeros_like(e), P)
    assert out.shape == (2, 3, 5)
    mask = np.ones((2, 3, 5), dtype=bool)
    mask[1, 2, 3] = False
    np.testing.assert_allclose(out[mask], expected[mask], rtol=16 * EPS)
    assert np.isfinite(out[1, 2, 3])


def test_nees_of_a_stack_that_factors_is_evaluated_at_once(monkeypatch):
    """A positive-definite stack is evaluated through its Cholesky factors in one call, never
    through the element-by-element fallback (replaced here by one that fails)."""
    import uavtrack.estimation.metrics as metrics

    def fail(*args):
        raise AssertionError("the fallback was used")
    monkeypatch.setattr(metrics, "spd_solve", fail)
    e, P, expected = _diagonal_stack(np.random.default_rng(6), (3, 5), 4)
    P[..., 0, 1] += 1e-3                                     # one triangle off by round-off-like noise
    P[..., 1, 0] -= 1e-3
    np.testing.assert_allclose(metrics.nees(e, np.zeros_like(e), P), expected, rtol=1e-12)


def test_position_rmse_averages_over_the_runs_axis_by_default():
    """(runs, K, 4) -> (K,): run 1 is off by 3 m at k = 0 and 4 m at k = 1, run 2 exact."""
    truth = np.zeros((2, 2, 4))
    est = np.zeros((2, 2, 4))
    est[0, 0, 0], est[0, 1, 2] = 3.0, 4.0
    np.testing.assert_allclose(position_rmse(truth, est), [3.0 / math.sqrt(2.0), 4.0 / math.sqrt(2.0)],
                               rtol=4 * EPS)
