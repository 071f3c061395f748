"""Filter consistency over a campaign: NEES, the ANEES band, gate counts, and a mistuned filter flagged."""
from __future__ import annotations

import math

import numpy as np
import pytest

from uavtrack.estimation.consistency import (anees_band, anees_summary, campaign_consistency,
                                             gate_summary, nees_over_campaign)
from uavtrack.estimation.innovations import MeasurementStatus
from tests.estimation.campaign_data import cruise_campaign, fly_cruise_with_filter, mistuned_campaign


def test_anees_band_matches_the_chi_square_table():
    # chi2 quantiles of 80 degrees of freedom (M = 20 runs of a 4-state): 57.153 and 106.629.
    lo, hi = anees_band(20, 4)
    assert lo == pytest.approx(57.153 / 20, abs=1e-4)
    assert hi == pytest.approx(106.629 / 20, abs=1e-4)
    # 2 degrees of freedom for 50 runs: 74.222 and 129.561.
    lo, hi = anees_band(50, 2)
    assert (lo, hi) == pytest.approx((74.222 / 50, 129.561 / 50), abs=1e-4)


def _synthetic(rng, M, K, scale):
    """Errors drawn from N(0, P); the 'filter' reports scale * P."""
    A = rng.normal(size=(M, K, 4, 4))
    P = A @ np.swapaxes(A, -1, -2) + 0.5 * np.eye(4)
    L = np.linalg.cholesky(P)
    e = np.einsum("mkij,mkj->mki", L, rng.normal(size=(M, K, 4)))
    truth = rng.normal(size=(M, K, 4)) * 1e5
    return truth, truth - e, scale * P, e, P


def test_nees_over_campaign_is_e_p_inv_e():
    rng = np.random.default_rng(1)
    truth, est, P, e, _ = _synthetic(rng, 3, 7, 1.0)
    by_hand = np.array([[ek @ np.linalg.solve(Pk, ek) for ek, Pk in zip(em, Pm)] for em, Pm in zip(e, P)])
    np.testing.assert_allclose(nees_over_campaign(truth, est, P), by_hand, rtol=1e-8)
    pos = np.array([[ek[[0, 2]] @ np.linalg.solve(Pk[np.ix_([0, 2], [0, 2])], ek[[0, 2]])
                     for ek, Pk in zip(em, Pm)] for em, Pm in zip(e, P)])
    np.testing.assert_allclose(nees_over_campaign(truth, est, P, indices=(0, 2)), pos, rtol=1e-8)


@pytest.mark.parametrize("scale, flagged", [(1.0, False), (9.0, True), (1.0 / 9.0, True)])
def test_synthetic_campaign_inside_the_band_and_mistuned_ones_flagged(scale, flagged):
    rng = np.random.default_rng(2)
    M, K = 20, 200
    truth, est, P, _, _ = _synthetic(rng, M, K, scale)
    s = anees_summary(nees_over_campaign(truth, est, P), 4)
    assert s.flagged is flagged and s.band_available and s.runs == M
    if not flagged:
        # Independent steps: the count inside is Binomial(K, 0.95); 3 sigma either way.
        sd = math.sqrt(K * 0.95 * 0.05)
        assert abs(np.sum(s.inside) - 0.95 * K) < 3 * sd
        assert s.band[0] <= s.time_average <= s.band[1]
        assert s.time_average == pytest.approx(4.0, abs=3 * math.sqrt(8.0 / (M * K)))
    else:
        assert s.fraction_inside < 0.05


def test_a_single_run_gets_the_mean_without_a_band():
    rng = np.random.default_rng(3)
    truth, est, P, _, _ = _synthetic(rng, 1, 50, 1.0)
    s = anees_summary(nees_over_campaign(truth, est, P), 4)
    assert not s.band_available and s.band is None and s.inside is None and s.fraction_inside is None
    assert s.flagged is None and "without a chi-square band" in s.note
    assert s.time_average == pytest.approx(np.mean(nees_over_campaign(truth, est, P)))


def _binomial_cdf(k, n, p):
    return sum(math.comb(n, j) * p**j * (1 - p) ** (n - j) for j in range(k + 1))


def test_gate_count_against_its_binomial_bounds():
    rng = np.random.default_rng(4)
    st = np.zeros((4, 2500, 3), dtype=np.int8)               # 30000 measurements
    st[rng.random(st.shape) < 0.1] = MeasurementStatus.MISSING
    st[0, :7, 0] = MeasurementStatus.GATED
    tests = int(np.sum(st == MeasurementStatus.USED) + 7)
    g = gate_summary(st, 0.9999)
    assert (g.gate_tests, g.gated) == (tests, 7)
    assert g.expected == pytest.approx(1e-4 * tests)
    lo, hi = g.bounds
    # Bounds by hand: the 2.5 % and 97.5 % quantiles of Binomial(tests, 1e-4).
    assert _binomial_cdf(lo, tests, 1e-4) >= 0.025 and (lo == 0 or _binomial_cdf(lo - 1, tests, 1e-4) < 0.025)
    assert _binomial_cdf(hi, tests, 1e-4) >= 0.975 and _binomial_cdf(hi - 1, tests, 1e-4) < 0.975
    assert g.flagged is not (lo <= 7 <= hi)
    st[1, :40, 1] = MeasurementStatus.GATED
    assert gate_summary(st, 0.9999).flagged
    assert gate_summary(st, None) is None
    with pytest.raises(ValueError, match="gate_probability"):
        gate_summary(st, 1.5)


def test_a_campaign_without_truth_is_refused_in_one_line():
    run = {"target_estimate": np.zeros((3, 4)), "target_covariance": np.tile(np.eye(4), (3, 1, 1)),
           "measurement_status": np.zeros((3, 1), dtype=np.int8)}
    with pytest.raises(ValueError, match="no target_state") as err:
        campaign_consistency([run, run], 0.9999)
    assert "\n" not in str(err.value)


# ------------------------------------------------------------ closed loop
def test_the_helper_loop_is_the_runner():
    """The helper is the runner's numpy loop, array for array (the runner's compiled step agrees
    with that loop to round-off: tests/sim/test_compiled_step.py)."""
    from uavtrack.sim.closed_loop.runner import build_controller, run_closed_loop

    scenario, _ = cruise_campaign(8, 40.0)
    run = run_closed_loop(scenario, build_controller(scenario, "cruise"), seed=0, compiled_step=False)
    again = fly_cruise_with_filter(scenario, 0, scenario.sensors)
    for key, value in again.items():
        np.testing.assert_array_equal(value, run[key], err_msg=key)


def _assert_consistent(scenario, runs):
    c = campaign_consistency(runs, scenario.gate_probability)
    lo, hi = c.state.band
    assert lo <= c.state.time_average <= hi
    assert c.state.fraction_inside >= 0.75
    assert c.position.band[0] <= c.position.time_average <= c.position.band[1]
    assert c.gate is not None and not c.gate.flagged
    assert c.flagged is False


def test_closed_loop_campaign_is_consistent_fast():
    _assert_consistent(*cruise_campaign(8, 40.0))


@pytest.mark.slow
def test_closed_loop_campaign_of_20_seeds_is_consistent():
    _assert_consistent(*cruise_campaign(20, 300.0))


def _assert_wrong_r_flagged(runs: int, duration: float):
    # Range-only sensors: the filter's R is 9 times the plant's (sigma scaled by 3) ...
    scenario, pessimistic = mistuned_campaign(runs, duration, 3.0)
    c = campaign_consistency(pessimistic, scenario.gate_probability)
    assert c.flagged is True and c.state.time_average < c.state.band[0]
    # ... while the same runs with the right R are not.
    scenario, right = mistuned_campaign(runs, duration, 1.0)
    assert campaign_consistency(right, scenario.gate_probability).flagged is False


def test_a_filter_with_the_wrong_r_is_flagged_fast():
    _assert_wrong_r_flagged(6, 40.0)


@pytest.mark.slow
def test_a_filter_with_the_wrong_r_is_flagged_over_20_seeds():
    _assert_wrong_r_flagged(20, 300.0)


def test_an_overconfident_filter_is_flagged_by_nees_and_gate_count():
    scenario, runs = mistuned_campaign(4, 30.0, 1.0 / 3.0, kind="range_bearing")
    c = campaign_consistency(runs, scenario.gate_probability)
    assert c.state.flagged and c.state.time_average > c.state.band[1]
    assert c.gate.flagged and c.gate.gated > c.gate.bounds[1]
