"""The 3-D UAV model, the slant-range sensor and the radar horizon."""
from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest

from uavtrack.estimation.ekf import ExtendedKalmanFilter, MomentEstimate
from uavtrack.estimation.horizon import beyond_horizon, horizon_distance, visibility_weight
from uavtrack.estimation.innovations import MeasurementStatus
from uavtrack.estimation.sensors import SensorModel
from uavtrack.estimation.slant_sensor import SlantSensor
from uavtrack.ocp.uav_model import euler_step
from uavtrack.ocp.uav_model_3d import euler_step_3d
from uavtrack.sim.closed_loop.runner import simulate
from uavtrack.sim.closed_loop.three_d import Plant3D, slant_sensors
from uavtrack.sim.config.scenario import Scenario
from tests.three_d.scenarios import three_d_raw


def test_zero_climb_reproduces_the_planar_model_exactly():
    rng = np.random.default_rng(4)
    x5 = np.column_stack([rng.normal(0, 1e5, (50, 2)), rng.uniform(-4, 4, 50), rng.uniform(90, 110, 50),
                          rng.uniform(-0.3, 0.3, 50)])
    u2 = np.column_stack([rng.uniform(90, 110, 50), rng.uniform(-0.35, 0.35, 50)])
    h = rng.uniform(300, 6000, 50)
    x7 = np.column_stack([x5, h, np.zeros(50)])
    u3 = np.column_stack([u2, np.zeros(50)])
    out = euler_step_3d(x7, u3, 0.5, 0.5, 0.5, 1.0)
    assert np.array_equal(out[:, :5], euler_step(x5, u2, 0.5, 0.5, 0.5))
    assert np.array_equal(out[:, 5], h) and np.array_equal(out[:, 6], np.zeros(50))


def test_3d_model_is_the_same_in_casadi_and_numpy():
    x = np.array([1e4, -2e4, 0.3, 95.0, 0.1, 1200.0, 3.0])
    u = np.array([105.0, -0.2, -7.0])
    sx, su = ca.SX.sym("x", 7), ca.SX.sym("u", 3)
    f = ca.Function("f", [sx, su], [euler_step_3d(sx, su, 0.5, 0.5, 0.5, 1.0)])
    assert np.allclose(np.asarray(f(x, u)).ravel(), euler_step_3d(x, u, 0.5, 0.5, 0.5, 1.0), rtol=1e-15, atol=0)


def test_3d_plant_at_constant_altitude_flies_the_planar_trajectory_bit_for_bit():
    """Same seed, same commands: the planar states and the target track of a 3-D run are the planar run's."""
    raw = three_d_raw([3000.0, 500.0], duration=10.0)
    flat = dict(raw)
    del flat["three_d"]
    a = simulate(Scenario.from_dict(raw), "cruise", seed=5)
    b = simulate(Scenario.from_dict(flat), "cruise", seed=5)
    assert np.array_equal(a["uav_state"], b["uav_state"])
    assert np.array_equal(a["target_state"], b["target_state"])
    assert np.array_equal(a["uav_altitude"][:, :, 0], np.broadcast_to([3000.0, 500.0], (21, 2)))


SENSORS = [SlantSensor(SensorModel()), SlantSensor(SensorModel(), elevation=True, sigma_elevation=0.004),
           SlantSensor(SensorModel(kind="range")), SlantSensor(SensorModel(kind="bearing"), elevation=True)]


@pytest.mark.parametrize("sensor", SENSORS, ids=["range_bearing", "with_elevation", "range", "bearing_elevation"])
def test_slant_jacobians_agree_with_finite_differences(sensor):
    rng = np.random.default_rng(11)
    for _ in range(20):
        tx, ty = rng.normal(0, 5e4, 2)
        ux, uy = rng.normal(0, 5e4, 2)
        uh = rng.uniform(300, 6000)
        J = np.array(sensor.jacobian_rows(tx, ty, ux, uy, uh))
        eps = 1e-2
        fd = np.column_stack([
            (np.array(sensor.predict_components(tx + eps, ty, ux, uy, uh))
             - np.array(sensor.predict_components(tx - eps, ty, ux, uy, uh))) / (2 * eps),
            (np.array(sensor.predict_components(tx, ty + eps, ux, uy, uh))
             - np.array(sensor.predict_components(tx, ty - eps, ux, uy, uh))) / (2 * eps)])
        assert np.allclose(J, fd, rtol=1e-6, atol=1e-12 * np.abs(J).max())


def test_slant_jacobians_are_casadis_derivatives_of_the_same_formulas():
    sensor = SENSORS[1]
    t, u = ca.SX.sym("t", 2), ca.SX.sym("u", 3)
    h = ca.vertcat(*sensor.predict_components(t[0], t[1], u[0], u[1], u[2]))
    jac = ca.Function("j", [t, u], [ca.jacobian(h, t)])
    rows = ca.Function("r", [t, u], [ca.vertcat(*[ca.horzcat(*r) for r in sensor.jacobian_rows(t[0], t[1], u[0], u[1], u[2])])])
    for t0, u0 in (([8e4, 8e4], [0.0, 0.0, 3000.0]), ([-1e3, 5e2], [2e2, 1e2, 400.0])):
        assert np.allclose(np.asarray(jac(t0, u0)), np.asarray(rows(t0, u0)), rtol=1e-12, atol=1e-18)


@pytest.mark.parametrize("sensor", SENSORS, ids=["range_bearing", "with_elevation", "range", "bearing_elevation"])
def test_position_information_is_HtRinvH(sensor):
    target_state = np.array([8e4, 3.0, 7e4, -1.0])
    uav = np.array([1e3, -2e3, 2500.0])
    H = sensor.jacobian_target(target_state, uav)
    I = sensor.information(target_state[[0, 2]], uav)
    assert np.allclose(I, H.T @ np.linalg.inv(sensor.R) @ H, rtol=1e-12, atol=0)


def test_slant_sensor_at_zero_altitude_is_the_planar_sensor():
    """Exactly on the flat Earth. On the curved one the slant range is the chord, shorter than the ground
    arc by rho^3 / (24 R_e^2) (0.07 m at 58 km), and it meets the sea at the angle theta / 2, so its
    information is the planar one times cos^2(theta / 2)."""
    planar = SensorModel()
    t, u = np.array([5e4, 3e4]), np.array([1e3, 2e3])
    slant = SlantSensor(planar, earth="flat")
    assert np.allclose(slant.measure(t, np.append(u, 0.0)), planar.measure(t, u), rtol=1e-15)
    assert np.allclose(slant.information(t, np.append(u, 0.0)), planar.information(t, u), rtol=1e-15)
    curved = SlantSensor(planar)
    rho = float(np.hypot(*(t - u)))
    chord = curved.measure(t, np.append(u, 0.0))[0]
    assert rho - chord == pytest.approx(rho**3 / (24.0 * curved.radius**2), rel=1e-3)
    scale = np.cos(0.5 * rho / curved.radius) ** 2
    info_range = SlantSensor(SensorModel(kind="range")).information(t, np.append(u, 0.0))
    np.testing.assert_allclose(info_range, scale * SensorModel(kind="range").information(t, u), rtol=1e-12)


def test_slant_range_information_about_ground_position_scales_with_ground_over_slant_squared():
    slant = SlantSensor(SensorModel(kind="range"), earth="flat")
    t = np.array([1e4, 0.0])
    low, high = slant.information(t, [0.0, 0.0, 0.0]), slant.information(t, [0.0, 0.0, 5000.0])
    assert high[0, 0] / low[0, 0] == pytest.approx(1e8 / (1e8 + 25e6), rel=1e-12)


def test_horizon_distance_follows_the_four_thirds_earth_rule():
    assert horizon_distance(750.0) == pytest.approx(112_880.0, rel=1e-4)    # 113 km needs about 750 m
    assert horizon_distance(500.0, 25.0) == pytest.approx(4121.8 * (math.sqrt(500) + 5.0), rel=1e-4)
    assert not beyond_horizon(horizon_distance(3000.0), 3000.0)
    assert beyond_horizon(np.nextafter(horizon_distance(3000.0), np.inf), 3000.0)


def test_visibility_weight_is_smooth_and_pulls_a_low_uav_up():
    d = horizon_distance(500.0)
    assert visibility_weight(d, 500.0, 0.0, 2000.0) == pytest.approx(0.5)
    h = ca.SX.sym("h")
    w = visibility_weight(113e3, h, 0.0, 2000.0)
    dw = float(ca.Function("dw", [h], [ca.gradient(w, h)])(500.0))
    assert dw > 0                                # beyond the horizon climbing raises the weight


def _one_uav(target_x: float, h: float, **three_d) -> Scenario:
    raw = three_d_raw([h], duration=1.0, n_uavs=1, target=[target_x, 0.0], **three_d)
    return Scenario.from_dict(raw)


@pytest.mark.parametrize("inside", [True, False])
def test_horizon_rule_stops_measurements_exactly_past_d_max(inside):
    d = float(horizon_distance(500.0))
    x = np.nextafter(d, -np.inf) if inside else np.nextafter(d, np.inf)
    scenario = _one_uav(x, 500.0)
    plant = Plant3D(scenario, 0)
    # the plant's target is exactly where the scenario puts it at t = 0
    assert plant.target_position[0] == x
    z = plant.measure()
    assert np.all(np.isfinite(z[0, :2])) == inside and plant.beyond[0] == (not inside)
    r = simulate(scenario, "cruise", seed=0, duration=0.5)
    expected = MeasurementStatus.USED if inside else MeasurementStatus.BEYOND_HORIZON
    assert r["measurement_status"][0, 0] == expected


def test_horizon_off_measures_beyond_d_max():
    scenario = _one_uav(2e5, 500.0, horizon=False)
    z = Plant3D(scenario, 0).measure()
    assert np.all(np.isfinite(z[0, :2]))


def test_eif_agrees_with_ekf_on_a_seeded_3d_run():
    raw = three_d_raw([3000.0, 1500.0], duration=40.0, elevation=True, sigma_elevation_deg=0.2,
                      target=[2.0e4, 1.0e4])
    scenario = Scenario.from_dict(raw)
    r = simulate(scenario, "lvfg", seed=2)
    assert np.all(np.isfinite(r["measurement_elevation"][:, 0]))
    ekf = ExtendedKalmanFilter(scenario.target_model, slant_sensors(scenario), gate_probability=scenario.gate_probability)
    est = MomentEstimate(mean=r["target_estimate"][0], covariance=r["target_covariance"][0])
    for k in range(1, len(r["t"])):
        est = ekf.predict(est)
        z = np.column_stack([r["measurement"][k], r["measurement_elevation"][k]])
        pos = np.column_stack([r["uav_state"][k, :, :2], r["uav_altitude"][k, :, 0]])
        est, status = ekf.update(est, z, pos)
        assert np.array_equal(status, r["measurement_status"][k])
        assert np.allclose(est.mean, r["target_estimate"][k], rtol=0, atol=1e-6)
        assert np.allclose(est.covariance, r["target_covariance"][k], rtol=1e-7, atol=1e-9)


def test_d_optimality_residual_is_zero_at_right_angles_and_grows_when_aligned():
    from uavtrack.sim.report.three_d_stats import d_optimality_residual
    t = np.array([0.0, 0.0])
    square = np.array([[5e3, 0.0, 1000.0], [0.0, 5e3, 1000.0]])
    aligned = np.array([[5e3, 0.0, 1000.0], [6e3, 0.0, 1000.0]])
    range_only = [SlantSensor(SensorModel(kind="range"))] * 2      # rank-1 information: aligned is singular
    assert d_optimality_residual(t, square, range_only) == pytest.approx(0.0, abs=1e-9)
    assert d_optimality_residual(t, aligned, range_only) == pytest.approx(1.0, abs=1e-9)
    both = [SlantSensor(SensorModel())] * 2
    assert d_optimality_residual(t, square, both) == pytest.approx(0.0, abs=1e-9)
    assert 0.0 < d_optimality_residual(t, aligned, both) < 1.0
