"""The PCRB's input checks, its messages, which measurements it counts, and its stacked inverse's
fallback, on small hand-made cases."""
from __future__ import annotations

import numpy as np
import pytest

from uavtrack.estimation.innovations import MeasurementStatus as MS
from uavtrack.estimation.pcrb import (_spd_inverse_batched, measurement_information, pcrb_along_run, pcrb_for_run,
                                      pcrb_for_runs, pcrb_monte_carlo, pcrb_recursion, position_sigma)
from uavtrack.estimation.sensors import SensorModel
from uavtrack.estimation.target_model import TargetModel

SENSORS = [SensorModel(), SensorModel()]
MODEL = TargetModel(Ts=0.5, q=0.01)
P0 = np.diag([100.0, 50.0, 100.0, 50.0])


def track(K: int = 6, seed: int = 0):
    rng = np.random.default_rng(seed)
    ts = np.zeros((K, 4))
    ts[:, 0] = 5000.0 + 4.0 * np.arange(K)
    ts[:, 2] = 3000.0 - 2.0 * np.arange(K)
    us = np.zeros((K, 2, 5))
    us[:, 0, :2] = [0.0, 0.0]
    us[:, 1, :2] = [9000.0, 8000.0] + rng.normal(0, 10, (K, 2))
    return ts, us


def test_the_stacked_inverse_floors_each_matrix_at_its_own_largest_eigenvalue():
    """R diag(1, 1e-20, -1e-3, 2) R^T (R a rotation) at three scales in one stack: each inverse is
    R diag(1, 1 / 2e-15, 1 / 2e-15, 1 / 2) R^T over its scale."""
    R, _ = np.linalg.qr(np.random.default_rng(3).normal(size=(4, 4)))
    scales = (1e-3, 1.0, 1e3)
    A = np.stack([s * R @ np.diag([1.0, 1e-20, -1e-3, 2.0]) @ R.T for s in scales])
    out = _spd_inverse_batched(A)
    for s, got in zip(scales, out):
        expected = R @ np.diag([1.0, 1.0 / 2e-15, 1.0 / 2e-15, 0.5]) @ R.T / s
        np.testing.assert_allclose(got, expected, rtol=1e-6, atol=1e-6 * np.max(np.abs(expected)))


def test_a_stack_of_runs_and_steps_floors_each_matrix_at_its_own_largest_eigenvalue():
    """The same rule on a (runs, steps, 4, 4) stack, as position_sigma gets from a campaign: the
    scales differ along both leading axes, so a floor taken over the wrong axis is off by 1e3."""
    R, _ = np.linalg.qr(np.random.default_rng(4).normal(size=(4, 4)))
    scales = np.array([[1e-3, 1.0, 1e3], [1e3, 1e-3, 1.0]])
    A = scales[..., None, None] * (R @ np.diag([1.0, 1e-20, -1e-3, 2.0]) @ R.T)
    out = _spd_inverse_batched(A)
    assert out.shape == A.shape
    for idx in np.ndindex(scales.shape):
        expected = R @ np.diag([1.0, 1.0 / 2e-15, 1.0 / 2e-15, 0.5]) @ R.T / scales[idx]
        np.testing.assert_allclose(out[idx], expected, rtol=1e-6, atol=1e-6 * np.max(np.abs(expected)))


def test_the_campaign_bound_is_frozen():
    from dataclasses import FrozenInstanceError

    ts, us = track()
    bound = pcrb_monte_carlo(np.stack([ts, ts]), np.stack([us, us]), SENSORS, MODEL, P0)
    with pytest.raises(FrozenInstanceError):
        bound.position_sigma = np.zeros(1)


def test_the_one_matrix_inverse_falls_back_for_a_matrix_whose_first_pivot_fails():
    """potrf stops at the first entry (info = 1) for a negative A[0, 0]: the fallback's floored
    inverse, not a solve with the unfinished factor."""
    from uavtrack.estimation.linalg import spd_inverse
    from uavtrack.estimation.pcrb import _inverse_4

    bad = np.diag([-1.0, 2.0, 3.0, 4.0]) + 0.1
    np.testing.assert_array_equal(_inverse_4(bad), spd_inverse(bad))


def test_the_one_matrix_inverse_falls_back_for_an_indefinite_matrix():
    from uavtrack.estimation.linalg import spd_inverse
    from uavtrack.estimation.pcrb import _inverse_4

    bad = np.diag([1.0, -2.0, 3.0, 4.0]) + 0.1
    np.testing.assert_array_equal(_inverse_4(bad), spd_inverse(bad))
    good = np.diag([1.0, 2.0, 3.0, 4.0]) + 0.1
    np.testing.assert_allclose(_inverse_4(good), np.linalg.inv(good), rtol=1e-12)


@pytest.mark.parametrize("ts", [np.zeros((5, 5)), np.zeros((5, 3)), np.zeros((0, 4)), np.zeros(4)])
def test_a_truth_of_another_shape_or_empty_is_refused(ts):
    us = np.zeros(ts.shape[:-1] + (2, 5)) if ts.ndim == 2 else np.zeros((2, 5))
    with pytest.raises(ValueError, match="target_state must have shape|has no truth"):
        pcrb_along_run(ts, us, SENSORS, MODEL, P0)


def test_uav_states_that_do_not_match_the_truth_are_refused_with_the_expected_shape():
    ts, us = track()
    with pytest.raises(ValueError, match=r"uav_state must have shape \(6, 2\) \+ \(>=2,\) to match"):
        measurement_information(ts, us[:-1], SENSORS)                         # one step short, 3-D
    with pytest.raises(ValueError, match=r"uav_state must have shape \(3, 6, 2\) \+ \(>=2,\)"):
        measurement_information(np.stack([ts] * 3), np.stack([us] * 2), SENSORS)
    with pytest.raises(ValueError, match=r"uav_state must have shape \(2,\) \+ \(>=2,\)"):
        measurement_information(ts[0], us[0], SENSORS)                         # one state, not a track
    with pytest.raises(ValueError, match=r"measurement status must have shape \(6, 2\) \(steps, UAVs\)"):
        measurement_information(ts, us, SENSORS, np.zeros((6, 3), dtype=np.int8))


def test_uav_states_of_another_team_size_length_or_width_are_refused_and_positions_alone_suffice():
    ts, us = track()
    for bad in (us[:, :1], np.concatenate([us, us[:1]]), us[..., :1]):   # 1 UAV for 2 sensors, a step more, x only
        with pytest.raises(ValueError, match=r"uav_state must have shape \(6, 2\) \+ \(>=2,\)"):
            measurement_information(ts, bad, SENSORS)
    np.testing.assert_array_equal(measurement_information(ts, us[..., :2], SENSORS),
                                  measurement_information(ts, us, SENSORS))


def test_without_a_status_the_minimum_range_is_the_distance_in_the_plane():
    """UAV 1 sits 50 m north of the target (inside a 100 m minimum range: nothing counts), UAV 2
    300 m east of it (counted): each distance uses both coordinates of the UAV."""
    sensors = [SensorModel(min_range=100.0), SensorModel(min_range=100.0)]
    ts = np.array([[5000.0, 0.0, 3000.0, 0.0]] * 3)
    us = np.zeros((3, 2, 5))
    us[:, 0, :2] = [5000.0, 3050.0]
    us[:, 1, :2] = [5300.0, 3000.0]
    info = measurement_information(ts, us, sensors)
    np.testing.assert_allclose(info, np.broadcast_to(sensors[1].information(ts[0, [0, 2]], us[0, 1, :2]), (3, 4, 4)),
                               rtol=1e-12)


def test_only_fused_measurements_count():
    ts, us = track()
    st = np.full((6, 2), MS.USED, dtype=np.int8)
    st[1, 0], st[2, 1], st[3, 0], st[4, :] = MS.GATED, MS.MISSING, MS.TOO_CLOSE, MS.NON_FINITE
    info = measurement_information(ts, us, SENSORS, st)
    for k in range(6):
        expected = sum(s.information(ts[k, [0, 2]], us[k, i, :2]) for i, s in enumerate(SENSORS) if st[k, i] == MS.USED)
        np.testing.assert_allclose(info[k], expected if np.ndim(expected) else np.zeros((4, 4)), rtol=1e-12)


@pytest.mark.parametrize("shape", [(6, 3, 3), (6, 5, 5), (6, 4, 5), (4, 4)])
def test_measurement_information_of_another_shape_is_refused(shape):
    with pytest.raises(ValueError, match=r"shape \(\.\.\., K\+1, 4, 4\)"):
        pcrb_recursion(np.zeros(shape), MODEL, P0)


@pytest.mark.parametrize("shape", [(3, 3), (5, 5), (4,)])
def test_a_prior_of_another_shape_is_refused(shape):
    with pytest.raises(ValueError, match=r"P0 must have shape \(4, 4\)"):
        pcrb_recursion(np.zeros((6, 4, 4)), MODEL, np.eye(*shape) if len(shape) == 2 else np.ones(4))


def test_one_run_and_a_campaign_want_two_and_three_dimensional_truth():
    ts, us = track()
    with pytest.raises(ValueError, match="of one run must have shape"):
        pcrb_along_run(np.stack([ts] * 2), np.stack([us] * 2), SENSORS, MODEL, P0)
    with pytest.raises(ValueError, match="of a campaign must have shape"):
        pcrb_monte_carlo(ts, us, SENSORS, MODEL, P0)
    with pytest.raises(ValueError, match="of a campaign must have shape"):
        pcrb_monte_carlo(np.stack([[ts]] * 2), np.stack([[us]] * 2), SENSORS, MODEL, P0)


def records(K=6, seeds=(0, 1), gated=False):
    out = []
    for s in seeds:
        ts, us = track(K, s)
        st = np.full((K, 2), MS.GATED if gated else MS.USED, dtype=np.int8)
        out.append({"target_state": ts, "uav_state": us, "measurement_status": st})
    return out


def test_the_recorded_status_is_used_by_default_for_a_run_and_a_campaign():
    """With every measurement gated, the bound is the prior propagated through the model alone."""
    gated = records(gated=True)
    alone = pcrb_recursion(np.zeros((6, 4, 4)), MODEL, P0)
    np.testing.assert_allclose(pcrb_for_run(gated[0], SENSORS, MODEL, P0).information, alone, rtol=1e-12)
    np.testing.assert_allclose(pcrb_for_runs(gated, SENSORS, MODEL, P0).information, alone, rtol=1e-12)
    counted = pcrb_for_runs(gated, SENSORS, MODEL, P0, use_status=False)
    assert np.all(counted.position_sigma[1:] < position_sigma(alone)[1:])


def test_a_campaign_of_no_runs_or_of_runs_of_different_lengths_is_refused_in_one_line():
    with pytest.raises(ValueError, match="needs at least one run"):
        pcrb_for_runs([], SENSORS, MODEL, P0)
    with pytest.raises(ValueError, match=r"runs differ in length \(\[6, 7\] steps\)"):
        pcrb_for_runs(records(6, (0,)) + records(7, (1,)), SENSORS, MODEL, P0)


def test_the_campaign_rms_of_the_conditional_bounds_is_the_root_mean_square_over_runs():
    runs = records(seeds=(0, 1, 2))
    bound = pcrb_for_runs(runs, SENSORS, MODEL, P0)
    each = np.array([pcrb_for_run(r, SENSORS, MODEL, P0).position_sigma for r in runs])
    np.testing.assert_allclose(bound.conditional_position_sigma, each, rtol=1e-9)
    by_hand = np.sqrt((each[0] ** 2 + each[1] ** 2 + each[2] ** 2) / 3.0)
    np.testing.assert_allclose(bound.conditional_rms_sigma, by_hand, rtol=1e-9)
    assert bound.runs == 3


def test_the_run_records_are_named_or_positional_and_use_status_only_by_name():
    run = records()[0]
    by_name = pcrb_for_run(run=run, sensors=SENSORS, target_model=MODEL, P0=P0).information
    np.testing.assert_array_equal(by_name, pcrb_for_run(run, SENSORS, MODEL, P0).information)
    np.testing.assert_array_equal(pcrb_for_runs(runs=[run], sensors=SENSORS, target_model=MODEL, P0=P0).information,
                                  pcrb_for_runs([run], SENSORS, MODEL, P0).information)
    with pytest.raises(TypeError):
        pcrb_for_run(run, SENSORS, MODEL, P0, False)
    with pytest.raises(TypeError):
        pcrb_for_runs([run], SENSORS, MODEL, P0, False)
