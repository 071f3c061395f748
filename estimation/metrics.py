"""Estimation quality metrics: entropy (eq. 17), position RMSE, NEES."""
from __future__ import annotations

import numpy as np

from .linalg import logdet_spd, spd_solve
from .target_model import POSITION_INDEX


def gaussian_entropy(covariance: np.ndarray) -> float:
    """Differential entropy ``0.5 log((2 pi e)^n det P)`` of N(mu, P), eq. (17), in nats.

    Computed from a Cholesky log-determinant, never from a raw determinant.
    """
    P = np.asarray(covariance, dtype=float)
    n = P.shape[-1]
    return 0.5 * (n * np.log(2.0 * np.pi * np.e) + logdet_spd(P))


def gaussian_entropy_from_information(information: np.ndarray) -> float:
    """Entropy of eq. (17) from the information matrix Y = P^-1 (nats)."""
    Y = np.asarray(information, dtype=float)
    n = Y.shape[-1]
    return 0.5 * (n * np.log(2.0 * np.pi * np.e) - logdet_spd(Y))


def position_error(true_state: np.ndarray, estimate: np.ndarray) -> np.ndarray:
    """Euclidean position error (m); inputs (..., 4) -> (...)."""
    d = np.asarray(true_state)[..., POSITION_INDEX] - np.asarray(estimate)[..., POSITION_INDEX]
    return np.sqrt(np.sum(d**2, axis=-1))


def position_rmse(true_state: np.ndarray, estimate: np.ndarray, axis: int = 0) -> np.ndarray:
    """Position RMSE (m) across ``axis`` (e.g. Monte Carlo runs).

    For inputs of shape (runs, K, 4) and ``axis=0`` the result has shape (K,):
    ``sqrt(mean_runs(|p_true - p_est|^2))``.
    """
    e2 = position_error(true_state, estimate) ** 2
    return np.sqrt(np.mean(e2, axis=axis))


def nees(true_state: np.ndarray, estimate: np.ndarray, covariance: np.ndarray) -> np.ndarray:
    """Normalized estimation error squared ``e^T P^-1 e``; (..., d), (..., d, d) -> (...).

    For a consistent filter its mean over runs is the state dimension d (4 for
    the full state). Evaluated for the whole stack at once through Cholesky
    factors (``e^T P^-1 e = |L^-1 e|^2``); a stack with a matrix that does not
    factor falls back to :func:`estimation.linalg.spd_solve` element by element.
    """
    e = np.asarray(true_state, dtype=float) - np.asarray(estimate, dtype=float)
    P = np.asarray(covariance, dtype=float)
    try:
        L = np.linalg.cholesky(0.5 * (P + np.swapaxes(P, -1, -2)))
        z = np.linalg.solve(L, e[..., None])[..., 0]
        return np.sum(z**2, axis=-1)
    except np.linalg.LinAlgError:
        pass
    flat_e = e.reshape(-1, e.shape[-1])
    flat_P = P.reshape(-1, P.shape[-2], P.shape[-1])
    out = np.array([ei @ spd_solve(Pi, ei) for ei, Pi in zip(flat_e, flat_P)])
    return out.reshape(e.shape[:-1])
