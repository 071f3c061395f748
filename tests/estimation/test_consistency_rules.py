"""The consistency checks' own rules on NEES values and status codes chosen by hand: the band's
edges, the two ways a campaign is flagged, the gate count's bounds, and every input check.

The closed-loop campaigns of ``test_consistency.py`` show that the checks pass a consistent filter
and flag mistuned ones; these tests pin each rule where it switches.
"""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.stats import binom, chi2

from uavtrack.estimation.consistency import (CampaignConsistency, anees_band, anees_summary,
                                             campaign_consistency, gate_summary, nees_over_campaign)
from uavtrack.estimation.innovations import MeasurementStatus as MS


def nees_with_steps(values, runs: int = 4) -> np.ndarray:
    """(runs, K) NEES whose ANEES at step k is exactly ``values[k]`` (identical rows; 4 runs keeps the
    mean exact)."""
    return np.tile(np.asarray(values, dtype=float), (runs, 1))


@pytest.mark.parametrize("runs, dim", [(1, 1), (1, 4), (7, 1), (3, 2)])
def test_a_band_exists_for_one_run_and_one_dimension_up(runs, dim):
    lo, hi = anees_band(runs, dim)
    assert (lo, hi) == pytest.approx((chi2.ppf(0.025, runs * dim) / runs, chi2.ppf(0.975, runs * dim) / runs),
                                     rel=1e-12)


@pytest.mark.parametrize("runs, dim", [(0, 2), (-1, 2), (3, 0), (3, -1), (0, 0)])
def test_a_band_for_no_runs_or_no_dimension_is_refused(runs, dim):
    with pytest.raises(ValueError, match=f"runs >= 1 and dim >= 1, got runs={runs}, dim={dim}"):
        anees_band(runs, dim)


def test_the_band_is_inclusive_at_both_edges():
    lo, hi = anees_band(4, 2)
    s = anees_summary(nees_with_steps([lo, hi, 0.5 * (lo + hi), 0.5 * lo]), 2)
    assert s.inside.tolist() == [True, True, True, False]
    for edge in (lo, hi):                                     # every step on one edge: consistent
        s = anees_summary(nees_with_steps([edge] * 8), 2)
        assert s.time_average == edge and s.flagged is False


def test_fewer_than_half_the_steps_inside_flag_a_campaign_whose_average_is_inside():
    lo, hi = anees_band(4, 2)
    mid = 0.5 * (lo + hi)
    below, above = 0.5 * lo, mid + (mid - 0.5 * lo)           # symmetric about mid: the average stays mid
    for n_in, pairs, flagged in ((4, 3, True), (6, 3, False), (6, 2, False)):   # 40 %, exactly 50 %, 60 % inside
        steps = [mid] * n_in + [below, above] * pairs
        s = anees_summary(nees_with_steps(steps), 2)
        assert lo <= s.time_average <= hi
        assert s.fraction_inside == n_in / (n_in + 2 * pairs)
        assert s.flagged is flagged, (n_in, s.fraction_inside)
    s = anees_summary(nees_with_steps(steps), 2, min_fraction_inside=0.7)
    assert s.flagged is True


@pytest.mark.parametrize("side", ["below", "above"])
def test_an_average_outside_the_band_flags_a_campaign_whose_steps_are_mostly_inside(side):
    lo, hi = anees_band(4, 2)
    inside, outside = (lo * 1.001, 0.0) if side == "below" else (hi * 0.999, 100.0)
    s = anees_summary(nees_with_steps([inside] * 6 + [outside] * 4), 2)
    assert s.fraction_inside == 0.6
    assert (s.time_average < lo) if side == "below" else (s.time_average > hi)
    assert s.flagged is True


def test_two_runs_get_a_band_and_one_run_none():
    assert anees_summary(nees_with_steps([2.0, 2.0], runs=2), 2).band == anees_band(2, 2)
    one = anees_summary(nees_with_steps([2.0, 2.0], runs=1), 2)
    assert one.band is None and one.flagged is None and "only 1 run" in one.note


@pytest.mark.parametrize("shape", [(5,), (0, 5), (3, 0), (2, 3, 4), (0, 0)])
def test_nees_values_of_another_shape_are_refused(shape):
    with pytest.raises(ValueError, match=r"shape \(runs, steps\) with both >= 1, got"):
        anees_summary(np.ones(shape), 2)


def test_one_step_of_one_run_is_a_valid_campaign():
    assert anees_summary(np.ones((3, 1)), 2).anees.tolist() == [1.0]


def shapes(M=2, K=3, d=4):
    return np.zeros((M, K, d)), np.zeros((M, K, d)), np.tile(np.eye(d), (M, K, 1, 1))


@pytest.mark.parametrize("which, shape", [
    ("T", (3, 4)), ("T", (1, 2, 3, 4)),                        # truth not 3-D (estimates and P to match)
    ("E", (2, 2, 4)), ("E", (2, 4, 4)), ("E", (3, 3, 4)),      # estimates shorter, longer, more runs
    ("P", (2, 3, 4, 3)), ("P", (2, 3, 4, 5)), ("P", (2, 3, 3, 4)), ("P", (2, 3, 4)),
])
def test_nees_inputs_of_mismatched_shapes_are_refused(which, shape):
    T, E, P = shapes()
    if which == "T":
        T = np.zeros(shape)
        E = np.zeros(shape)
        P = np.tile(np.eye(4), shape[:-1] + (1, 1))
    elif which == "E":
        E = np.zeros(shape)
    else:
        P = np.zeros(shape)
    with pytest.raises(ValueError, match=r"NEES needs truth and estimates of shape \(M, K\+1, d\)"):
        nees_over_campaign(T, E, P)


def test_the_options_are_keyword_only():
    N = nees_with_steps([2.0, 2.0])
    with pytest.raises(TypeError):
        anees_summary(N, 2, 0.9)
    with pytest.raises(TypeError):
        gate_summary(np.zeros((3, 2), dtype=np.int8), 0.99, 0.9)
    with pytest.raises(TypeError):
        campaign_consistency([], 0.99, 0.9)


@pytest.mark.parametrize("p", [0.0, 1.0, -0.5, -1e-9, 1.5])
def test_a_gate_probability_outside_the_open_unit_interval_is_refused(p):
    with pytest.raises(ValueError, match="must lie strictly between 0 and 1"):
        gate_summary(np.zeros((3, 2), dtype=np.int8), p)


def test_only_used_and_gated_measurements_count_as_gate_tests():
    st = np.array([[MS.USED, MS.GATED, MS.MISSING], [MS.NON_FINITE, MS.TOO_CLOSE, MS.BEYOND_HORIZON],
                   [MS.USED, MS.USED, MS.GATED]], dtype=np.int8)
    g = gate_summary(st, 0.9)
    assert (g.gate_tests, g.gated) == (5, 2)
    assert g.expected == pytest.approx(0.5)


def test_a_gated_count_anywhere_inside_its_binomial_bounds_is_not_flagged():
    tests, p = 2000, 0.01
    lo, hi = (int(v) for v in binom.ppf([0.025, 0.975], tests, p))
    assert lo < 20 < hi
    for gated, flagged in ((lo - 1, True), (lo, False), (20, False), (hi, False), (hi + 1, True)):
        st = np.full(tests, MS.USED, dtype=np.int8)
        st[:gated] = MS.GATED
        g = gate_summary(st, 1.0 - p)
        assert g.bounds == (lo, hi) and g.flagged is flagged, gated


def summary(flagged):
    s = anees_summary(nees_with_steps([2.0] * 4), 2)
    return dataclasses.replace(s, flagged=flagged)


def test_a_campaign_is_flagged_by_its_state_nees_or_its_gate_count():
    good_gate = gate_summary(np.full(2000, MS.USED, dtype=np.int8), 0.99999)
    st = np.full(2000, MS.USED, dtype=np.int8)
    st[:200] = MS.GATED
    bad_gate = gate_summary(st, 0.99)
    assert not good_gate.flagged and bad_gate.flagged
    for state, gate, expected in ((False, None, False), (True, None, True), (False, good_gate, False),
                                  (False, bad_gate, True), (True, good_gate, True)):
        c = CampaignConsistency(state=summary(state), position=summary(False), gate=gate)
        assert c.flagged is expected, (state, gate)
    no_band = anees_summary(nees_with_steps([2.0], runs=1), 2)
    assert CampaignConsistency(state=no_band, position=no_band, gate=bad_gate).flagged is None


def test_the_summaries_are_values_that_cannot_be_changed():
    s = summary(False)
    g = gate_summary(np.full(10, MS.USED, dtype=np.int8), 0.99)
    c = CampaignConsistency(state=s, position=s, gate=g)
    for obj, field in ((s, "flagged"), (g, "gated"), (c, "gate")):
        with pytest.raises(dataclasses.FrozenInstanceError):
            setattr(obj, field, None)


def run_record(K=6, seed=0, steps=None):
    rng = np.random.default_rng(seed)
    K = K if steps is None else steps
    return {"target_state": rng.normal(size=(K, 4)), "target_estimate": np.zeros((K, 4)),
            "target_covariance": np.tile(np.eye(4), (K, 1, 1)),
            "measurement_status": np.zeros((K, 2), dtype=np.int8)}


def test_a_campaign_summary_assesses_the_position_with_two_degrees_of_freedom():
    runs = [run_record(seed=j) for j in range(4)]
    c = campaign_consistency(runs, 0.99)
    assert c.position.dim == 2 and c.position.band == anees_band(4, 2)
    assert c.state.dim == 4 and c.state.band == anees_band(4, 4)
    T = np.stack([r["target_state"] for r in runs])
    np.testing.assert_allclose(c.position.nees, T[..., 0] ** 2 + T[..., 2] ** 2, rtol=1e-12)


def test_a_campaign_of_no_runs_or_of_runs_of_different_lengths_is_refused_in_one_line():
    with pytest.raises(ValueError, match="needs at least one run"):
        campaign_consistency([], 0.99)
    with pytest.raises(ValueError, match="runs differ in the shape of target_state"):
        campaign_consistency([run_record(steps=6), run_record(steps=7)], 0.99)
