"""Sensor models, eq. (6)/(9): Jacobians, information and the numpy/CasADi single definition."""
from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from uavtrack.estimation.sensors import SENSOR_KINDS, SensorModel
from uavtrack.estimation.target_model import POSITION_INDEX

SENSORS = [SensorModel(kind=k, sigma_range=20.0, sigma_bearing_deg=0.3) for k in SENSOR_KINDS]
H_STEP = 1e-4   # m; central differences have O(h^2) error


def _geometries(seed: int = 3, count: int = 25):
    """Random target states (4,) and UAV positions (2,) 50 m to 120 km apart, plus bearings near +-pi."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(count):
        uav = rng.uniform(-5e4, 5e4, 2)
        rng_m = 10.0 ** rng.uniform(np.log10(50.0), np.log10(1.2e5))
        ang = rng.uniform(-np.pi, np.pi)
        target = np.array([uav[0] + rng_m * np.cos(ang), rng.normal(0, 8),
                           uav[1] + rng_m * np.sin(ang), rng.normal(0, 8)])
        out.append((target, uav))
    # Target straight west of the UAV (bearing = +-pi), just above and just below the branch cut.
    for dy in (0.0, 1e-3, -1e-3, 0.5, -0.5):
        out.append((np.array([-3000.0, 1.0, dy, -2.0]), np.array([0.0, 0.0])))
    return out


def _fd(sensor, f, x0):
    """Central finite differences of ``f`` (returns measurements) at ``x0``, wrapping bearing differences."""
    cols = []
    for j in range(len(x0)):
        e = np.zeros_like(x0)
        e[j] = H_STEP
        cols.append(sensor.residual(f(x0 + e), f(x0 - e)) / (2 * H_STEP))
    return np.stack(cols, axis=-1)


def _assert_close_jacobian(analytic, numeric):
    scale = np.max(np.abs(analytic)) + 1e-300
    np.testing.assert_allclose(analytic, numeric, rtol=0, atol=1e-6 * scale)


@pytest.mark.parametrize("sensor", SENSORS, ids=SENSOR_KINDS)
def test_jacobian_target_matches_central_differences(sensor):
    for target, uav in _geometries():
        H = sensor.jacobian_target(target, uav)
        assert H.shape == (sensor.dim, 4)
        num = _fd(sensor, lambda x: sensor.measure(x[list(POSITION_INDEX)], uav), target)
        _assert_close_jacobian(H, num)
        assert np.all(H[:, [1, 3]] == 0.0), "measurements do not depend on the target velocity"


@pytest.mark.parametrize("sensor", SENSORS, ids=SENSOR_KINDS)
def test_jacobian_uav_matches_central_differences(sensor):
    for target, uav in _geometries(seed=4):
        tp = target[list(POSITION_INDEX)]
        J = sensor.jacobian_uav(tp, uav)
        assert J.shape == (sensor.dim, 2)
        _assert_close_jacobian(J, _fd(sensor, lambda p: sensor.measure(tp, p), uav))


def test_bearing_jacobian_is_smooth_across_the_branch_cut():
    s = SensorModel(kind="bearing")
    uav = np.zeros(2)
    above = s.jacobian_target(np.array([-3000.0, 0.0, 1e-6, 0.0]), uav)
    below = s.jacobian_target(np.array([-3000.0, 0.0, -1e-6, 0.0]), uav)
    np.testing.assert_allclose(above, below, rtol=0, atol=1e-9 * np.max(np.abs(above)))
    # d(bearing)/d(ty) = dx / r^2 = -1/3000 for a target due west.
    assert above[0, 2] == pytest.approx(-1.0 / 3000.0, rel=1e-9)


@pytest.mark.parametrize("sensor", SENSORS, ids=SENSOR_KINDS)
def test_position_information_equals_HT_Rinv_H(sensor):
    for target, uav in _geometries(seed=5):
        H = sensor.jacobian_target(target, uav)
        full = H.T @ np.linalg.inv(sensor.R) @ H
        tp = target[list(POSITION_INDEX)]
        ixx, ixy, iyy = sensor.position_information(tp[0], tp[1], uav[0], uav[1])
        block = full[np.ix_(POSITION_INDEX, POSITION_INDEX)]
        np.testing.assert_allclose([[ixx, ixy], [ixy, iyy]], block, rtol=1e-10, atol=0)
        np.testing.assert_allclose(sensor.information(tp, uav), full, rtol=1e-10, atol=1e-300)


def test_measure_broadcasts_over_leading_axes():
    s = SensorModel()
    rng = np.random.default_rng(0)
    tp = rng.uniform(-1e4, 1e4, (3, 4, 2))
    up = rng.uniform(-1e4, 1e4, (3, 4, 2))
    z = s.measure(tp, up)
    assert z.shape == (3, 4, 2)
    np.testing.assert_allclose(z[1, 2], s.measure(tp[1, 2], up[1, 2]), rtol=0, atol=0)
    d = tp - up
    np.testing.assert_allclose(z[..., 0], np.hypot(d[..., 0], d[..., 1]), rtol=1e-14)
    np.testing.assert_allclose(z[..., 1], np.arctan2(d[..., 1], d[..., 0]), rtol=1e-14)


def test_residual_wraps_bearing_but_not_range():
    s = SensorModel()
    d = s.residual([1000.0, np.pi - 0.001], [990.0, -np.pi + 0.002])
    np.testing.assert_allclose(d, [10.0, -0.003], atol=1e-12)
    assert SensorModel(kind="range").residual([7.0], [1.0]) == pytest.approx([6.0])


@pytest.mark.parametrize("sensor", SENSORS, ids=SENSOR_KINDS)
def test_casadi_evaluation_equals_numpy(sensor):
    t = ca.SX.sym("t", 4)
    u = ca.SX.sym("u", 2)
    tp = ca.vertcat(t[0], t[2])
    ixx, ixy, iyy = sensor.position_information(t[0], t[2], u[0], u[1])
    f = ca.Function("f", [t, u], [sensor.measure(tp, u), sensor.jacobian_target(t, u),
                                  sensor.jacobian_uav(tp, u), ca.vertcat(ixx, ixy, iyy),
                                  ca.jacobian(sensor.measure(tp, u), t)])
    for target, uav in _geometries(seed=6):
        z, H, J, info, H_ad = (np.array(v) for v in f(target, uav))
        tpn = target[list(POSITION_INDEX)]
        np.testing.assert_allclose(z.ravel(), sensor.measure(tpn, uav), rtol=1e-14, atol=0)
        np.testing.assert_allclose(H, sensor.jacobian_target(target, uav), rtol=1e-13, atol=0)
        np.testing.assert_allclose(J, sensor.jacobian_uav(tpn, uav), rtol=1e-13, atol=0)
        np.testing.assert_allclose(info.ravel(), sensor.position_information(*tpn, *uav),
                                   rtol=1e-13, atol=0)
        # CasADi's own derivative of h agrees with the hand-written Jacobian.
        np.testing.assert_allclose(H_ad, H, rtol=1e-12, atol=1e-300)


def test_R_has_the_noise_variances():
    s = SensorModel(sigma_range=20.0, sigma_bearing_deg=float(np.degrees(0.01)))
    np.testing.assert_allclose(s.R, np.diag([400.0, 1e-4]), rtol=1e-14)
    assert SensorModel(kind="bearing", sigma_bearing_deg=float(np.degrees(0.01))).R.shape == (1, 1)
    assert SensorModel(kind="range", sigma_range=3.0).R[0, 0] == 9.0


@pytest.mark.parametrize("kwargs", [dict(kind="lidar"), dict(sigma_range=0.0),
                                    dict(sigma_bearing_deg=-1.0), dict(sigma_range=np.nan),
                                    dict(min_range=-1.0)])
def test_invalid_sensor_settings_are_refused(kwargs):
    with pytest.raises(ValueError):
        SensorModel(**kwargs)


def test_in_range_respects_min_range():
    s = SensorModel(min_range=50.0)
    assert not s.in_range(np.array([10.0, 0.0]), np.zeros(2))
    assert s.in_range(np.array([60.0, 0.0]), np.zeros(2))


def test_the_defaults_are_the_documented_sensor():
    s = SensorModel()
    assert (s.kind, s.sigma_range, s.sigma_bearing_deg, s.min_range) == ("range_bearing", 20.0, 0.3, 1.0)


@pytest.mark.parametrize("kwargs", [dict(sigma_range=0.5), dict(sigma_bearing_deg=179.5), dict(sigma_bearing_deg=1e-6),
                                    dict(min_range=0.0)])
def test_settings_just_inside_their_ranges_are_accepted(kwargs):
    s = SensorModel(**kwargs)
    assert all(getattr(s, k) == v for k, v in kwargs.items())


@pytest.mark.parametrize("kwargs", [dict(sigma_bearing_deg=0.0), dict(sigma_bearing_deg=180.0),
                                    dict(sigma_bearing_deg=-0.5), dict(sigma_range=-0.5)])
def test_settings_on_or_past_the_ends_of_their_ranges_are_refused(kwargs):
    with pytest.raises(ValueError):
        SensorModel(**kwargs)


@pytest.mark.parametrize("min_range, measured_from, planned_from", [(0.0, 1e-9, 1.0), (0.3, 0.3, 1.0), (5.0, 5.0, 5.0)])
def test_the_range_floors_of_measuring_and_planning(min_range, measured_from, planned_from):
    """Nothing is measured closer than max(min_range, 1e-9 m), and the planner never predicts
    information from closer than max(min_range, 1 m)."""
    s = SensorModel(min_range=min_range)
    assert s.effective_min_range == measured_from and s.planning_min_range == planned_from
    assert not s.in_range(np.array([7.0, -3.0]), np.array([7.0, -3.0]))       # on the target: never


def test_the_planners_information_is_capped_at_its_value_on_the_planning_floor():
    """A UAV 2 m from the target with a 10 m floor: (Ixx, Ixy, Iyy) of eq. (9) with r^2 = 100 m^2 in
    the denominators, written out for range and bearing."""
    s = SensorModel(sigma_range=20.0, sigma_bearing_deg=0.3, min_range=10.0)
    dx, dy = 1.2, -1.6                                                        # r = 2 m
    r2 = 100.0
    sr2, sb2 = 400.0, np.radians(0.3) ** 2
    expected = (dx * dx / (sr2 * r2) + dy * dy / (sb2 * r2 * r2),
                dx * dy / (sr2 * r2) - dx * dy / (sb2 * r2 * r2),
                dy * dy / (sr2 * r2) + dx * dx / (sb2 * r2 * r2))
    got = s.position_information(3.0 + dx, 4.0 + dy, 3.0, 4.0)
    np.testing.assert_allclose(got, expected, rtol=1e-12)
    far = s.position_information(3.0 + 30.0, 4.0 - 40.0, 3.0, 4.0)          # beyond the floor: r^2 = 2500
    np.testing.assert_allclose(far[0], 900.0 / (sr2 * 2500.0) + 1600.0 / (sb2 * 2500.0 ** 2), rtol=1e-12)


def test_the_jacobian_of_a_target_on_the_y_axis_has_zero_velocity_columns():
    for s in SENSORS:
        H = s.jacobian_target(np.array([0.0, 3.0, 2000.0, -1.0]), np.array([500.0, -700.0]))
        assert np.all(np.isfinite(H)) and np.all(H[:, [1, 3]] == 0.0)
        I4 = s.information(np.array([0.0, 2000.0]), np.array([500.0, -700.0]))
        assert np.all(np.isfinite(I4)) and np.all(I4[[1, 3]] == 0.0) and np.all(I4[:, [1, 3]] == 0.0)


def test_in_range_measures_the_distance_in_both_axes_and_broadcasts():
    s = SensorModel(min_range=50.0)
    targets = np.array([[1030.0, -2040.0], [1030.0, -2060.0], [970.0, -1960.0]])
    uav = np.array([1000.0, -2000.0])                                      # 50 m, 67.1 m, 50 m away
    assert s.in_range(targets, uav).tolist() == [True, True, True]
    near = np.array([[1020.0, -2030.0], [1000.0, -1951.0]])                # 36 m, 49 m
    assert s.in_range(near, uav).tolist() == [False, False]
