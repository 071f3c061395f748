"""Filter consistency over a Monte Carlo campaign: NEES, ANEES with its chi-square band, gate counts.

For a consistent filter the normalized estimation error squared
``e^T P^-1 e`` of a ``d``-dimensional state is chi-square with ``d``
degrees of freedom. Over ``M`` independent runs the average NEES at one
step (ANEES) satisfies ``M * ANEES ~ chi2(M d)``, which gives a two-sided
95 % band per step (Bar-Shalom, Li and Kirubarajan 2001, sec. 5.4).

The innovation gate of the filter rejects a consistent measurement with
probability ``1 - gate_probability``, so over ``N`` gate tests the number
of gated measurements is about ``Binomial(N, 1 - gate_probability)``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np
from scipy.stats import binom, chi2

from .innovations import MeasurementStatus
from .metrics import nees
from .target_model import POSITION_INDEX

BAND_PROBABILITY = 0.95
"""Coverage of the two-sided ANEES and gate-count bands."""

MIN_FRACTION_INSIDE = 0.5
"""Default lowest fraction of steps inside the ANEES band before a campaign
is flagged. For a consistent filter the expected fraction is 0.95 whatever
the time correlation of the NEES, so by Markov's inequality more than half
of the steps fall outside with probability at most 0.05 / 0.5 = 10 %."""


@dataclass(frozen=True)
class NEESSummary:
    """ANEES of a campaign of ``runs`` runs (state dimension ``dim``).

    nees : (M, K+1) NEES of every run at every step.
    anees : (K+1,) average over the runs.
    band : ``(lower, upper)`` 95 % band of the ANEES, ``chi2.ppf(0.025 / 0.975, M dim) / M``;
        None if fewer than 2 runs.
    inside : (K+1,) bool, ANEES inside the band (None without a band).
    fraction_inside : share of the steps inside the band (None without a band).
    time_average : mean of ``anees`` over the steps.
    flagged : True if the campaign looks inconsistent: the time-averaged
        ANEES lies outside the band, or fewer than ``min_fraction_inside``
        of the steps lie inside it. None without a band.
    note : one line saying why there is no band, else "".
    """

    nees: np.ndarray
    anees: np.ndarray
    dim: int
    band: tuple[float, float] | None
    inside: np.ndarray | None
    fraction_inside: float | None
    time_average: float
    flagged: bool | None
    note: str = ""

    @property
    def runs(self) -> int:
        return int(self.nees.shape[0])

    @property
    def band_available(self) -> bool:
        return self.band is not None


@dataclass(frozen=True)
class GateSummary:
    """Gated measurements of a campaign against the count a consistent filter gives.

    gate_tests : measurements that reached the gate (fused or gated).
    gated : measurements the gate rejected.
    expected : ``(1 - gate_probability) * gate_tests``.
    bounds : ``(lower, upper)`` 95 % binomial bounds of ``gated``.
    flagged : ``gated`` outside ``bounds``.

    The binomial treats gate tests as independent; the innovations of the
    UAVs at one step share the prior error, so the bounds are approximate.
    """

    gate_probability: float
    gate_tests: int
    gated: int
    expected: float
    bounds: tuple[int, int]
    flagged: bool


def anees_band(runs: int, dim: int, probability: float = BAND_PROBABILITY) -> tuple[float, float]:
    """Two-sided band of the ANEES of ``runs`` runs of a ``dim``-dimensional state."""
    if runs < 1 or dim < 1:
        raise ValueError(f"an ANEES band needs runs >= 1 and dim >= 1, got runs={runs}, dim={dim}")
    a = 0.5 * (1.0 - probability)
    lo, hi = chi2.ppf([a, 1.0 - a], runs * dim) / runs
    return float(lo), float(hi)


def nees_over_campaign(target_states: np.ndarray, estimates: np.ndarray, covariances: np.ndarray,
                       indices: Sequence[int] | None = None) -> np.ndarray:
    """NEES of every run at every step.

    target_states, estimates : (M, K+1, 4) truth and posterior means.
    covariances : (M, K+1, 4, 4) posterior covariances.
    indices : state components to assess (e.g. ``(0, 2)`` for the position);
        None: the whole state.
    Returns (M, K+1).
    """
    T = np.asarray(target_states, dtype=float)
    E = np.asarray(estimates, dtype=float)
    P = np.asarray(covariances, dtype=float)
    if T.ndim != 3 or T.shape != E.shape or P.shape != T.shape + (T.shape[-1],):
        raise ValueError(f"NEES needs truth and estimates of shape (M, K+1, d) and covariances "
                         f"(M, K+1, d, d); got {T.shape}, {E.shape}, {P.shape}")
    if not np.all(np.isfinite(T)):
        raise ValueError("NEES needs the true target states; these runs have no finite truth")
    if indices is not None:
        idx = list(indices)
        T, E, P = T[..., idx], E[..., idx], P[..., idx, :][..., idx]
    return nees(T, E, P)


def anees_summary(nees_values: np.ndarray, dim: int, *, probability: float = BAND_PROBABILITY,
                  min_fraction_inside: float = MIN_FRACTION_INSIDE) -> NEESSummary:
    """ANEES per step, its band, the fraction of steps inside and a verdict.

    nees_values : (M, K+1) NEES of M runs; dim : their degrees of freedom.
    With fewer than 2 runs the mean is given without a band, ``flagged``
    is None and ``note`` says so.
    """
    N = np.asarray(nees_values, dtype=float)
    if N.ndim != 2 or N.shape[0] < 1 or N.shape[1] < 1:
        raise ValueError(f"NEES values must have shape (runs, steps) with both >= 1, got {N.shape}")
    M = N.shape[0]
    an = np.mean(N, axis=0)
    avg = float(np.mean(an))
    if M < 2:
        return NEESSummary(nees=N, anees=an, dim=dim, band=None, inside=None, fraction_inside=None,
                           time_average=avg, flagged=None,
                           note=f"only {M} run: the ANEES is given without a chi-square band "
                                "(a band needs at least 2 runs)")
    lo, hi = anees_band(M, dim, probability)
    inside = (an >= lo) & (an <= hi)
    frac = float(np.mean(inside))
    flagged = bool(not (lo <= avg <= hi) or frac < min_fraction_inside)
    return NEESSummary(nees=N, anees=an, dim=dim, band=(lo, hi), inside=inside, fraction_inside=frac,
                       time_average=avg, flagged=flagged)


def gate_summary(statuses: np.ndarray, gate_probability: float | None, *,
                 probability: float = BAND_PROBABILITY) -> GateSummary | None:
    """Gated count of a campaign against ``(1 - gate_probability) * gate tests``.

    statuses : (..., n) :class:`MeasurementStatus` codes of all runs and steps.
    gate_probability : the filter's gate (None: no gate, returns None).
    """
    if gate_probability is None:
        return None
    if not 0.0 < gate_probability < 1.0:
        raise ValueError(f"gate_probability = {gate_probability!r}: must lie strictly between 0 and 1")
    st = np.asarray(statuses)
    gated = int(np.sum(st == MeasurementStatus.GATED))
    tests = int(gated + np.sum(st == MeasurementStatus.USED))
    p = 1.0 - gate_probability
    a = 0.5 * (1.0 - probability)
    lo, hi = (int(v) for v in binom.ppf([a, 1.0 - a], tests, p))
    return GateSummary(gate_probability=float(gate_probability), gate_tests=tests, gated=gated,
                       expected=p * tests, bounds=(lo, hi), flagged=not (lo <= gated <= hi))


@dataclass(frozen=True)
class CampaignConsistency:
    """NEES of the full state, of the position alone, and the gate counts of a campaign."""

    state: NEESSummary
    position: NEESSummary
    gate: GateSummary | None

    @property
    def flagged(self) -> bool | None:
        """True if the state NEES or the gate count is flagged; None without an ANEES band."""
        if self.state.flagged is None:
            return None
        return bool(self.state.flagged or (self.gate is not None and self.gate.flagged))


def campaign_consistency(runs: Sequence[Mapping[str, np.ndarray] | object],
                         gate_probability: float | None, *,
                         probability: float = BAND_PROBABILITY,
                         min_fraction_inside: float = MIN_FRACTION_INSIDE) -> CampaignConsistency:
    """Consistency of a campaign from its run records.

    Each run provides the arrays ``target_state`` (K+1, 4), ``target_estimate``
    (K+1, 4), ``target_covariance`` (K+1, 4, 4) and ``measurement_status``
    (K+1, n), all runs of equal length (e.g. ``RunResult`` objects).
    ``gate_probability`` is the filter's gate (None if gating was off).
    """
    if len(runs) == 0:
        raise ValueError("a consistency check needs at least one run")

    def stack(key):
        arrays = []
        for j, run in enumerate(runs):
            try:
                arrays.append(np.asarray(run[key]))
            except (KeyError, TypeError):
                raise ValueError(f"run {j} has no {key}; a consistency check needs simulated runs "
                                 "with truth, estimates and covariances") from None
        if len({a.shape for a in arrays}) != 1:
            raise ValueError(f"runs differ in the shape of {key}; a campaign needs runs of equal duration")
        return np.stack(arrays)

    T, E, P = stack("target_state"), stack("target_estimate"), stack("target_covariance")
    kw = dict(probability=probability, min_fraction_inside=min_fraction_inside)
    state = anees_summary(nees_over_campaign(T, E, P), T.shape[-1], **kw)
    position = anees_summary(nees_over_campaign(T, E, P, indices=POSITION_INDEX), 2, **kw)
    gate = gate_summary(stack("measurement_status"), gate_probability, probability=probability)
    return CampaignConsistency(state=state, position=position, gate=gate)


# ------------------------------------------------- losing the target, during a run
LOST_WINDOW = 20
"""Steps of the window over which the gated share and the NEES are taken (10 s at Ts = 0.5 s)."""
LOST_MIN_TESTS = 10
"""Gate tests (used plus gated measurements) a window needs before its gated share can flag the run."""
LOST_GATED_FRACTION = 0.5
"""A window in which more than this share of the gate tests failed flags the run. The gate is a
test of the normalized innovation ``nu^T S^-1 nu`` against ``chi2.ppf(p, d)``; for a consistent
filter a test fails with probability ``1 - p`` (1e-4 by default), so half of ten or more failing
has a probability below 1e-17: only a filter whose estimate has lost the target gets there."""
LOST_NEES = 1000.0
"""A window whose mean position NEES ``e^T P^-1 e`` (2 degrees of freedom, mean 2 for a consistent
filter) exceeds this flags the run: the error has stayed beyond about 30 of the filter's own
standard deviations for the whole window. This needs the true target (a simulation has it) and
also catches a filter that has lost the target with its gate switched off."""


def position_nees(true_state: np.ndarray, estimate: np.ndarray, covariance: np.ndarray) -> np.ndarray:
    """``e^T P^-1 e`` of the position (2 dof); (..., 4), (..., 4), (..., 4, 4) -> (...); inf where P is singular."""
    e0 = np.asarray(true_state)[..., 0] - np.asarray(estimate)[..., 0]
    e1 = np.asarray(true_state)[..., 2] - np.asarray(estimate)[..., 2]
    P = np.asarray(covariance)
    a, b, c = P[..., 0, 0], 0.5 * (P[..., 0, 2] + P[..., 2, 0]), P[..., 2, 2]
    det = a * c - b * b
    with np.errstate(divide="ignore", invalid="ignore"):
        out = (c * e0 * e0 - 2.0 * b * e0 * e1 + a * e1 * e1) / det
    return np.where(det > 0, out, np.inf)


def lost_target_step(status: np.ndarray, nees_values: np.ndarray | None = None,
                     window: int = LOST_WINDOW) -> tuple[int | None, float, float]:
    """The first step at which the estimate has lost the target, the largest gated share, the largest mean NEES.

    status : (K+1, n) :class:`MeasurementStatus` codes of a run; nees_values : (K+1,) position NEES
    (:func:`position_nees`) or None. A step k is flagged when, over the ``window`` steps ending at k,
    at least :data:`LOST_MIN_TESTS` gate tests were made and more than :data:`LOST_GATED_FRACTION`
    of them failed, or (a full window) the mean NEES exceeds :data:`LOST_NEES`.
    """
    status = np.asarray(status)
    gated = np.sum(status == MeasurementStatus.GATED, axis=1)
    tests = gated + np.sum(status == MeasurementStatus.USED, axis=1)
    cg, ct = np.concatenate([[0], np.cumsum(gated)]), np.concatenate([[0], np.cumsum(tests)])
    k = np.arange(status.shape[0])
    start = np.maximum(0, k - window + 1)
    g, t = cg[k + 1] - cg[start], ct[k + 1] - ct[start]
    enough = t >= LOST_MIN_TESTS
    share = np.where(enough, g / np.maximum(t, 1), 0.0)
    flag = enough & (share > LOST_GATED_FRACTION)
    worst_nees = 0.0
    if nees_values is not None and len(nees_values) >= window:
        x = np.minimum(np.nan_to_num(np.asarray(nees_values, dtype=float), nan=np.inf, posinf=1e300), 1e300)
        mean = np.convolve(x, np.ones(window) / window, mode="valid")        # windows ending at window-1 ..
        full = np.zeros(status.shape[0], dtype=bool)
        full[window - 1:] = mean > LOST_NEES
        flag |= full
        worst_nees = float(np.max(mean))
    flagged = np.nonzero(flag)[0]
    return (int(flagged[0]) if flagged.size else None), float(np.max(share, initial=0.0)), worst_nees


def position_nees_scalar(true_state, estimate, covariance) -> float:
    """:func:`position_nees` of one state, in Python floats (a few hundred ns; the runner calls it every step)."""
    e0 = float(true_state[0]) - float(estimate[0])
    e1 = float(true_state[2]) - float(estimate[2])
    a, c = float(covariance[0, 0]), float(covariance[2, 2])
    b = 0.5 * (float(covariance[0, 2]) + float(covariance[2, 0]))
    det = a * c - b * b
    if not det > 0:
        return math.inf
    return (c * e0 * e0 - 2.0 * b * e0 * e1 + a * e1 * e1) / det


class LostTargetWatch:
    """:func:`lost_target_step` step by step, for a run that may stop when it fires (running sums over
    the window: about 6 us a step, 2 % of a cruise step; docs/reliability.md)."""

    _GATED, _USED = int(MeasurementStatus.GATED), int(MeasurementStatus.USED)

    def __init__(self, window: int = LOST_WINDOW):
        from collections import deque

        self.window = window
        self._rows: deque = deque()
        self._gated = self._tests = 0
        self._nees = 0.0
        self.lost_at: int | None = None

    def observe(self, k: int, status, nees_value: float | None = None) -> bool:
        """Add step ``k``'s statuses and position NEES; True the first time the target counts as lost."""
        codes = status.tolist() if isinstance(status, np.ndarray) else list(status)
        gated = codes.count(self._GATED)
        tests = gated + codes.count(self._USED)
        value = math.inf if nees_value is None or not nees_value == nees_value else min(float(nees_value), 1e300)
        self._rows.append((gated, tests, value))
        self._gated += gated
        self._tests += tests
        if len(self._rows) > self.window:
            g, t, _ = self._rows.popleft()
            self._gated -= g
            self._tests -= t
        if self.lost_at is not None:
            return False
        lost = self._tests >= LOST_MIN_TESTS and self._gated > LOST_GATED_FRACTION * self._tests
        if not lost and len(self._rows) == self.window:
            lost = sum(r[2] for r in self._rows) / self.window > LOST_NEES   # exact, no running float sum
        if lost:
            self.lost_at = k
        return lost
