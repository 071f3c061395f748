"""The extended information filter, eq. (7)-(14): equivalence with the EKF, bearing wrap, bad data, entropy."""
from __future__ import annotations

import numpy as np
import pytest

from uavtrack.estimation.eif import ExtendedInformationFilter, InformationEstimate
from uavtrack.estimation.ekf import ExtendedKalmanFilter, MomentEstimate
from uavtrack.estimation.innovations import MeasurementStatus
from uavtrack.estimation.metrics import gaussian_entropy, gaussian_entropy_from_information
from uavtrack.estimation.sensors import SensorModel
from uavtrack.estimation.target_model import TargetModel
from uavtrack.sim.closed_loop.plant import Plant
from uavtrack.sim.config.scenario import Scenario
from tests.scenario_data import close_range_raw

P0 = np.diag([100.0, 50.0, 100.0, 50.0])


def _rel(a, b):
    return np.max(np.abs(a - b)) / np.max(np.abs(b))


def _weave(k: int, n: int) -> np.ndarray:
    """Commands that turn the UAVs around, so geometry and statuses change during the run."""
    i = np.arange(n)
    return np.column_stack([100.0 + 12.0 * np.sin(0.05 * k + i), 0.4 * np.sin(0.03 * k + 2.0 * i)])


def test_eif_matches_ekf_on_seeded_multi_uav_run():
    raw = close_range_raw(4, seed=11)
    raw["uav"][3]["sensor"] = {"kind": "bearing"}
    raw["uav"][2]["sensor"] = {"kind": "range"}
    raw["fleet"]["dropout_probability"] = 0.1
    scenario = Scenario.from_dict(raw)
    plant = Plant(scenario, seed=11)
    eif = ExtendedInformationFilter(scenario.target_model, scenario.sensors, gate_probability=0.9999)
    ekf = ExtendedKalmanFilter(scenario.target_model, scenario.sensors, gate_probability=0.9999)
    info = InformationEstimate.from_moments(plant.initial_estimate, scenario.prior_covariance)
    mom = MomentEstimate(plant.initial_estimate.copy(), scenario.prior_covariance.copy())
    used = 0
    for k in range(200):
        if k:
            plant.step(_weave(k, scenario.n_uavs))
            info, mom = eif.predict(info), ekf.predict(mom)
            assert _rel(info.mean, mom.mean) < 1e-9 and _rel(info.covariance, mom.covariance) < 1e-9
        z = plant.measure()
        info, st_i = eif.update(info, z, plant.uav_positions)
        mom, st_k = ekf.update(mom, z, plant.uav_positions)
        np.testing.assert_array_equal(st_i, st_k)
        used += int(np.sum(st_i == MeasurementStatus.USED))
        assert _rel(info.mean, mom.mean) < 1e-9, f"step {k}: means differ"
        assert _rel(info.covariance, mom.covariance) < 1e-9, f"step {k}: covariances differ"
    # The run really exercised the update (most measurements fused, some dropped).
    assert used > 0.8 * 200 * 4 and used < 200 * 4
    # ... and it tracked: the estimate ends near the truth.
    assert np.hypot(*(info.mean - plant.target_state)[[0, 2]]) < 100.0


def _west_setup():
    """One range-bearing UAV at the origin, target 3 km due west, prior just below the branch cut."""
    sensor = SensorModel(kind="range_bearing", sigma_range=20.0, sigma_bearing_deg=0.3)
    model = TargetModel(Ts=0.5, q=0.01)
    prior_mean = np.array([-3000.0, 0.0, -0.5, 0.0])   # predicted bearing = -pi + 1.7e-4
    z = np.array([[3002.0, np.pi - 3e-4]])             # measured bearing = +pi - 3e-4
    return sensor, model, prior_mean, z


@pytest.mark.parametrize("gate", [None, 0.9999])
def test_bearing_near_pi_gives_a_small_innovation_in_the_update(gate):
    sensor, model, prior_mean, z = _west_setup()
    uav = np.zeros((1, 2))
    nu = sensor.residual(z[0], sensor.measure(prior_mean[[0, 2]], uav[0]))
    assert abs(nu[1]) < 1e-3, "residual must wrap the bearing"
    # The posterior equals a linear update with the wrapped innovation (about -4.7e-4 rad).
    H = sensor.jacobian_target(prior_mean, uav[0])
    Ppost = np.linalg.inv(np.linalg.inv(P0) + H.T @ np.linalg.inv(sensor.R) @ H)
    expected = prior_mean + Ppost @ H.T @ np.linalg.inv(sensor.R) @ nu
    for filt, est in ((ExtendedInformationFilter(model, [sensor], gate),
                       InformationEstimate.from_moments(prior_mean, P0)),
                      (ExtendedKalmanFilter(model, [sensor], gate), MomentEstimate(prior_mean, P0))):
        post, status = filt.update(est, z, uav)
        assert status[0] == MeasurementStatus.USED
        np.testing.assert_allclose(post.mean, expected, rtol=1e-9, atol=1e-9)
        # A 2 pi innovation would have thrown the target thousands of metres sideways.
        assert abs(post.mean[2] - prior_mean[2]) < 5.0


def _two_uav_filter():
    sensors = [SensorModel(), SensorModel()]
    return ExtendedInformationFilter(TargetModel(Ts=0.5, q=0.01), sensors, gate_probability=None)


@pytest.mark.parametrize("bad_row", [[np.nan, 0.3], [5000.0, np.nan], [np.inf, 0.3], [5000.0, -np.inf]])
def test_non_finite_measurement_is_skipped_not_fused(bad_row):
    eif = _two_uav_filter()
    prior = InformationEstimate.from_moments(np.array([3000.0, 5.0, 4000.0, -2.0]), P0)
    uavs = np.array([[0.0, 0.0], [6000.0, 0.0]])
    good = np.array([5000.0, np.arctan2(4000.0, 3000.0) + 1e-3])
    post, status = eif.update(prior, np.array([bad_row, good]), uavs)
    assert status.tolist() == [MeasurementStatus.NON_FINITE, MeasurementStatus.USED]
    assert np.all(np.isfinite(post.y)) and np.all(np.isfinite(post.Y))
    # Identical to fusing the good UAV alone.
    alone, st = eif.update(prior, np.array([[np.nan, np.nan], good]), uavs)
    assert st[0] == MeasurementStatus.MISSING
    np.testing.assert_array_equal(post.y, alone.y)
    np.testing.assert_array_equal(post.Y, alone.Y)
    # With only the bad measurement, the estimate is left exactly as it was.
    only_bad, st = eif.update(prior, np.array([bad_row, [np.nan, np.nan]]), uavs)
    assert st.tolist() == [MeasurementStatus.NON_FINITE, MeasurementStatus.MISSING]
    np.testing.assert_array_equal(only_bad.y, prior.y)
    np.testing.assert_array_equal(only_bad.Y, prior.Y)


def test_gate_rejects_an_outlier():
    eif = ExtendedInformationFilter(TargetModel(Ts=0.5, q=0.01), [SensorModel()], gate_probability=0.9999)
    prior = InformationEstimate.from_moments(np.array([3000.0, 0.0, 0.0, 0.0]), P0)
    _, st = eif.update(prior, np.array([[3000.0 + 2000.0, 0.0]]), np.zeros((1, 2)))
    assert st[0] == MeasurementStatus.GATED
    _, st = eif.update(prior, np.array([[3010.0, 0.0]]), np.zeros((1, 2)))
    assert st[0] == MeasurementStatus.USED


def test_predict_matches_covariance_form():
    model = TargetModel(Ts=0.5, q=0.01)
    mean = np.array([1.0, 2.0, 3.0, 4.0])
    pred = ExtendedInformationFilter(model, [SensorModel()]).predict(InformationEstimate.from_moments(mean, P0))
    np.testing.assert_allclose(pred.mean, model.F @ mean, rtol=1e-12)
    np.testing.assert_allclose(pred.covariance, model.F @ P0 @ model.F.T + model.Q, rtol=1e-12)


def _random_spd(rng, n, scale):
    A = rng.normal(size=(n, n))
    return scale * (A @ A.T + n * np.eye(n))


def test_entropy_by_cholesky_matches_the_closed_form():
    rng = np.random.default_rng(0)
    for scale in (1e-3, 1.0, 1e3):
        P = _random_spd(rng, 4, scale)
        closed = 0.5 * np.log((2 * np.pi * np.e) ** 4 * np.linalg.det(P))   # eq. (17)
        assert gaussian_entropy(P) == pytest.approx(closed, rel=1e-12)
        assert gaussian_entropy_from_information(np.linalg.inv(P)) == pytest.approx(closed, rel=1e-10)
    # Where det() underflows to 0 the Cholesky form still gives the right, finite value.
    tiny = np.diag([1e-90, 1e-90, 1e-90, 1e-90])
    assert np.linalg.det(tiny) == 0.0
    assert gaussian_entropy(tiny) == pytest.approx(0.5 * (4 * np.log(2 * np.pi * np.e) + 4 * np.log(1e-90)),
                                                   rel=1e-12)


def test_entropy_refuses_an_indefinite_matrix():
    with pytest.raises(ValueError):
        gaussian_entropy(np.diag([1.0, -1.0, 1.0, 1.0]))
