"""Small, robust linear algebra for symmetric positive-definite 4x4 matrices."""
from __future__ import annotations

import numpy as np
from scipy.linalg import LinAlgError, cho_factor, cho_solve
from scipy.linalg.lapack import dpotrf, dpotrs

# The fast paths below make the same LAPACK calls as scipy's cho_factor(lower=True) and
# cho_solve (potrf without cleaning, potrs), without their per-call argument checking,
# so their results are bit-identical.


_EYE: dict[int, np.ndarray] = {}


def _eye(n: int) -> np.ndarray:
    """A shared read-only identity (potrs does not overwrite it: overwrite_b=0)."""
    e = _EYE.get(n)
    if e is None:
        e = _EYE[n] = np.eye(n)
        e.setflags(write=False)
    return e


def _cho_lower(A: np.ndarray):
    """The lower Cholesky factor of a finite float64 square matrix as potrf returns it, or None."""
    if A.ndim != 2 or A.dtype != np.float64 or not np.isfinite(A).all():
        return None
    c, info = dpotrf(A, lower=1, overwrite_a=0, clean=0)
    return c if info == 0 else None


def symmetrize(A: np.ndarray) -> np.ndarray:
    """``(A + A^T) / 2`` over the last two axes."""
    A = np.asarray(A)
    return 0.5 * (A + A.swapaxes(-1, -2))


def spd_inverse(A: np.ndarray, floor: float = 1e-300) -> np.ndarray:
    """Inverse of a symmetric positive-definite matrix (n, n).

    Uses a Cholesky factorization. If that fails (the matrix lost
    definiteness to round-off), it falls back to an eigen-decomposition with
    eigenvalues floored at ``floor * max|eig|`` so that the result is finite,
    symmetric and positive definite.
    """
    A = np.asarray(A, dtype=float)
    A = 0.5 * (A + A.swapaxes(-1, -2))
    c = _cho_lower(A)
    if c is not None:
        inv, info = dpotrs(c, _eye(A.shape[0]), lower=1, overwrite_b=0)
        if info == 0:
            return 0.5 * (inv + inv.T)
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
    c = _cho_lower(A)
    if c is not None:
        b1 = np.asarray(b)
        if b1.dtype == np.float64 and np.isfinite(b1).all() and b1.shape[:1] == A.shape[:1]:
            x, info = dpotrs(c, b1, lower=1, overwrite_b=0)
            if info == 0:
                return x
    try:
        return cho_solve(cho_factor(A, lower=True), b)
    except (LinAlgError, ValueError):
        return spd_inverse(A) @ b


def logdet_spd(A: np.ndarray) -> float:
    """log det A for a symmetric positive-definite A (n, n), by Cholesky (never det()).

    A matrix whose Cholesky factorization fails by round-off although its LU determinant is
    positive gets ``numpy.linalg.slogdet``'s value, and so does a non-finite one (inf or NaN, which
    the callers' checks then see); a ``ValueError`` if the determinant is not positive.
    """
    A = symmetrize(np.asarray(A, dtype=float))
    c = _cho_lower(A)                 # the factor np.linalg.cholesky returns, at a fifth of its cost
    if c is not None:
        return float(2.0 * np.sum(np.log(np.diagonal(c))))
    sign, ld = np.linalg.slogdet(A)
    if not sign > 0:
        raise ValueError("matrix is not positive definite; log-determinant undefined")
    return float(ld)


def cholesky_succeeds(A: np.ndarray) -> bool:
    """True if the Cholesky factorization of the finite float64 square matrix A succeeds
    (only its lower triangle is read, as by ``np.linalg.cholesky``)."""
    return _cho_lower(A) is not None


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
