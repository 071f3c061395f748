"""Small, robust linear algebra for symmetric positive-definite 4x4 matrices."""
from __future__ import annotations

import numpy as np
from scipy.linalg import LinAlgError, cho_factor, cho_solve


def symmetrize(A: np.ndarray) -> np.ndarray:
    """``(A + A^T) / 2`` over the last two axes."""
    return 0.5 * (A + np.swapaxes(A, -1, -2))


def spd_inverse(A: np.ndarray, floor: float = 1e-300) -> np.ndarray:
    """Inverse of a symmetric positive-definite matrix (n, n).

    Uses a Cholesky factorization. If that fails (the matrix lost
    definiteness to round-off), it falls back to an eigen-decomposition with
    eigenvalues floored at ``floor * max|eig|`` so that the result is finite,
    symmetric and positive definite.
    """
    A = symmetrize(np.asarray(A, dtype=float))
    try:
        c = cho_factor(A, lower=True, check_finite=True)
        inv = cho_solve(c, np.eye(A.shape[0]))
    except (LinAlgError, ValueError):
        w, V = np.linalg.eigh(A)
        w = np.maximum(w, max(floor, 1e-15) * max(np.max(np.abs(w)), 1e-300))
        inv = (V / w) @ V.T
    return symmetrize(inv)


def spd_solve(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Solve ``A x = b`` for symmetric positive-definite ``A``."""
    A = symmetrize(np.asarray(A, dtype=float))
    try:
        return cho_solve(cho_factor(A, lower=True), b)
    except (LinAlgError, ValueError):
        return spd_inverse(A) @ b


def logdet_spd(A: np.ndarray) -> float:
    """log det A for symmetric positive-definite A, by Cholesky (never det()).

    Returns ``-inf``/``nan`` semantics of :func:`numpy.linalg.slogdet` if A is
    not positive definite: the sign is checked and a ``ValueError`` raised.
    """
    A = symmetrize(np.asarray(A, dtype=float))
    try:
        L = np.linalg.cholesky(A)
        return float(2.0 * np.sum(np.log(np.diagonal(L, axis1=-2, axis2=-1)), axis=-1))
    except np.linalg.LinAlgError:
        sign, ld = np.linalg.slogdet(A)
        if sign <= 0:
            raise ValueError("matrix is not positive definite; log-determinant undefined") from None
        return float(ld)


def is_spd(A: np.ndarray) -> bool:
    """True if A is finite, symmetric (to 1e-9 relative) and positive definite."""
    A = np.asarray(A, dtype=float)
    if A.ndim != 2 or A.shape[0] != A.shape[1] or not np.all(np.isfinite(A)):
        return False
    scale = max(np.max(np.abs(A)), 1e-300)
    if np.max(np.abs(A - A.T)) > 1e-9 * scale:
        return False
    try:
        np.linalg.cholesky(symmetrize(A))
        return True
    except np.linalg.LinAlgError:
        return False
