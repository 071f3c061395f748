"""What the figures show, computed apart from the drawing so that it can be tested.

The drawing code in :mod:`uavtrack.sim.report.figures`, :mod:`.campaign_report` and
:mod:`.animation` only draws what these functions return: the reference angles of the optimal
geometry, wrapped bearings, the confidence ellipse of the estimate, the NEES axis with its band,
the note where the RMSE falls below its Cramer-Rao bound, and the fading of an animation's trail.
"""
from __future__ import annotations

import math

import numpy as np


def wrap_deg(deg: np.ndarray | float) -> np.ndarray:
    """Angles (deg) wrapped into (-180, 180]; NaN stays NaN."""
    d = np.asarray(deg, dtype=float)
    return 180.0 - np.mod(180.0 - d, 360.0)


def optimal_separations_deg(n_uavs: int) -> tuple[float, ...]:
    """Angles at the target (deg) between UAV 1 and the others in one optimal geometry.

    For equal sensors at equal range, the fused position information is isotropic, and its
    determinant the largest for that total information, when ``sum_k exp(2 i theta_k) = 0`` over
    the bearings theta_k. The UAVs evenly spread over 180 degrees satisfy it: ``k * 180 / n`` for
    k = 1 .. n-1, i.e. 90 deg for two UAVs and 60 and 120 deg for three (the paper's Figures 3 and
    5). For four and more UAVs other arrangements are optimal too (two pairs 90 deg apart).
    """
    n = int(n_uavs)
    return tuple(180.0 * k / n for k in range(1, n)) if n >= 2 else ()


def confidence_ellipse(cov: np.ndarray, probability: float = 0.95) -> tuple[float, float, float]:
    """Semi-axes (a >= b, in the units of the standard deviation) and orientation (rad, of the
    major axis from the x axis) of the region holding ``probability`` of a 2-D Gaussian of
    covariance ``cov``: ``x^T cov^-1 x <= -2 ln(1 - probability)`` (the chi-square quantile of
    2 degrees of freedom)."""
    c = np.asarray(cov, dtype=float)
    if c.shape != (2, 2) or not np.all(np.isfinite(c)):
        raise ValueError(f"covariance must be a finite 2 x 2 matrix, got shape {c.shape}")
    if not 0.0 < probability < 1.0:
        raise ValueError(f"probability {probability!r}: must be in (0, 1)")
    r2 = -2.0 * math.log1p(-probability)
    w, v = np.linalg.eigh(0.5 * (c + c.T))
    w = np.clip(w, 0.0, None)
    return (math.sqrt(r2 * w[1]), math.sqrt(r2 * w[0]), math.atan2(v[1, 1], v[0, 1]))


def ellipse_points(center: np.ndarray, cov: np.ndarray, probability: float = 0.95,
                   points: int = 73) -> np.ndarray:
    """(points, 2) closed outline of :func:`confidence_ellipse` around ``center``."""
    a, b, angle = confidence_ellipse(cov, probability)
    s = np.linspace(0.0, 2.0 * np.pi, int(points))
    ca, sa = math.cos(angle), math.sin(angle)
    x, y = a * np.cos(s), b * np.sin(s)
    return np.asarray(center, dtype=float)[:2] + np.stack([ca * x - sa * y, sa * x + ca * y], axis=1)


def end_window(truth_end: np.ndarray, estimate_end: np.ndarray, cov: np.ndarray,
               probability: float = 0.95, margin: float = 1.3,
               floor: float = 5.0) -> tuple[tuple[float, float], tuple[float, float]]:
    """Square axis limits (m, relative to the final true position) that hold the final estimate
    and its whole :func:`confidence_ellipse`: half-width ``margin`` times the estimate's distance
    from the truth plus the ellipse's semi-major axis, at least ``floor`` m."""
    a, _b, _angle = confidence_ellipse(cov, probability)
    d = float(np.hypot(*(np.asarray(estimate_end, dtype=float)[:2] - np.asarray(truth_end, dtype=float)[:2])))
    h = max(margin * (d + a), floor)
    return (-h, h), (-h, h)


def nees_axis_limits(band: tuple[float, float] | None, values: list[np.ndarray]) -> tuple[float, float]:
    """Linear y limits of an average-NEES plot: from 0 to above the band's upper edge and nearly
    every value (its 99.5th percentile), so the band and the curves sit in the middle and single
    spikes are cut rather than squeezing the rest."""
    finite = np.concatenate([np.asarray(v, dtype=float).ravel() for v in values]) if values else np.zeros(0)
    finite = finite[np.isfinite(finite)]
    top = float(np.percentile(finite, 99.5)) if finite.size else 1.0
    if band is not None:
        top = max(top, 1.25 * float(band[1]))
    return 0.0, 1.05 * max(top, 1e-12)


def share_below_bound(rmse: np.ndarray, bound: np.ndarray) -> float:
    """Fraction of the steps (both finite, the first excluded: the prior) at which the RMSE is
    below the bound."""
    r, b = np.asarray(rmse, dtype=float)[1:], np.asarray(bound, dtype=float)[1:]
    ok = np.isfinite(r) & np.isfinite(b)
    return float(np.mean(r[ok] < b[ok])) if np.any(ok) else 0.0


def below_bound_note(share: float, runs: int) -> str | None:
    """The note a figure of RMSE against the Cramer-Rao bound carries when the RMSE falls below
    the bound at some steps (None when it never does).

    The bound limits the mean square error over infinitely many runs. An RMSE over ``runs`` runs
    is itself an estimate: for Gaussian errors its relative spread is between ``1 / (2 sqrt(runs))``
    (an error spread evenly over both coordinates) and ``1 / sqrt(2 runs)`` (an error along one
    axis), so it dips below the bound by chance, most often when few runs are averaged. The note
    quotes the larger figure.
    """
    if share <= 0.0:
        return None
    spread = 100.0 / math.sqrt(2.0 * max(int(runs), 1))
    return (f"RMSE below the bound at {100 * share:.0f} % of the steps: the bound holds for the mean "
            f"over infinitely many runs; an RMSE over {runs} runs scatters by up to about {spread:.0f} %")


def missed_share(recovered: float, floor: float = 1e-7) -> float:
    """The share of the achievable gain ``J_hold - J_ref`` a solver missed, ``1 - recovered``,
    between ``floor`` (so that a converged solver, recovered 1 or a hair above it, still has a
    place on a logarithmic axis) and 1 (a plan no better than holding course, or worse, misses
    all of the gain)."""
    return min(max(1.0 - float(recovered), floor), 1.0)


def pareto_front(costs: np.ndarray, misses: np.ndarray) -> np.ndarray:
    """Indices of the points no other point beats in both cost and missed share (lower is better
    in both), sorted by cost: the optimality-runtime front. Equal points are kept once."""
    c, m = np.asarray(costs, dtype=float), np.asarray(misses, dtype=float)
    order = np.lexsort((m, c))                 # by cost, then by missed share
    front, best = [], math.inf
    for i in order:
        if m[i] < best:
            front.append(int(i))
            best = m[i]
    return np.array(front, dtype=int)


def trail_alphas(length: int, floor: float = 0.08) -> np.ndarray:
    """Opacity of the ``length`` segments of a trail, oldest first: rising linearly from
    ``floor`` to 1 at the newest segment."""
    if length <= 0:
        return np.zeros(0)
    if length == 1:
        return np.ones(1)
    return floor + (1.0 - floor) * np.linspace(0.0, 1.0, int(length))
