"""The 3-D sensor's rules written out by hand: the slant range check, the horizon, where the azimuth is
defined, the defaults, and the planner's floors."""
from __future__ import annotations

import math

import numpy as np
import pytest

from uavtrack.estimation.horizon import visibility_weight
from uavtrack.estimation.sensors import SensorModel
from uavtrack.estimation.slant_sensor import SlantSensor, SlantSettings

TARGET = np.array([7000.0, -3000.0])


def slant(**kw) -> SlantSensor:
    return SlantSensor(SensorModel(sigma_range=20.0, sigma_bearing_deg=0.3, min_range=kw.pop("min_range", 50.0)), **kw)


def test_the_min_range_is_along_the_slant_for_each_uav_of_a_batch():
    s = slant(earth="flat")
    uavs = np.array([[TARGET[0] - 30.0, TARGET[1] + 40.0, 0.0],       # 50 m on the ground: on the limit
                     [TARGET[0] + 6.0, TARGET[1] - 8.0, 48.0],        # sqrt(100 + 2304) = 49.03 m
                     [TARGET[0] + 6.0, TARGET[1] - 8.0, 49.0],        # sqrt(100 + 2401) = 50.01 m
                     [TARGET[0], TARGET[1], 60.0]])                   # straight above, 60 m
    assert s.in_range(TARGET, uavs).tolist() == [True, False, True, True]


def test_the_horizon_is_measured_over_the_ground_along_both_axes():
    s = slant()
    uav = np.array([20000.0, 15000.0, 100.0])                          # d_max = 41.2 km
    near = uav[:2] + np.array([24000.0, 32000.0])                      # 40 km away
    far = uav[:2] + np.array([27000.0, 36000.0])                       # 45 km away
    assert s.visible(near, uav) and not s.visible(far, uav)
    off = slant(horizon=False)
    assert off.visible(far, uav) and off.visible(far, np.stack([uav] * 3)).tolist() == [True] * 3


def test_the_azimuth_is_defined_unless_the_uav_is_straight_above_the_target():
    s = slant()
    above = np.array([TARGET[0], TARGET[1], 500.0])
    assert not s.ground_range_defined(TARGET, above)
    beside = np.array([[TARGET[0] + 0.6, TARGET[1] - 0.8, 500.0], [TARGET[0], TARGET[1] + 1e-6, 9.0]])
    assert s.ground_range_defined(TARGET, beside).tolist() == [True, True]
    # the floor itself does not count: the ground range must exceed RANGE_FLOOR = 1e-9 m
    origin = np.zeros(2)
    at, past = np.array([-1e-9, 0.0, 300.0]), np.array([-2e-9, 0.0, 300.0])
    assert not s.ground_range_defined(origin, at) and s.ground_range_defined(origin, past)


def test_the_jacobian_has_zero_velocity_columns_for_a_target_at_the_origin():
    """dh/d(vx, vy) = 0 exactly, also where the target's x or y is 0 (a zero built as 0 / x would be NaN)."""
    s = slant(elevation=True, sigma_elevation=0.004)
    uavs = np.array([[1000.0, 2000.0, 300.0], [-500.0, 0.0, 50.0]])
    for target in (np.zeros(4), np.array([0.0, 3.0, 1200.0, -1.0]), np.array([800.0, 3.0, 0.0, -1.0])):
        H = s.jacobian_target(np.broadcast_to(target, (2, 4)), uavs)
        assert np.isfinite(H).all()
        assert (H[..., 1] == 0.0).all() and (H[..., 3] == 0.0).all()


def test_a_uav_position_without_a_height_is_at_sea_level():
    s = slant(elevation=True, sigma_elevation=0.004)
    planar = np.array([[1000.0, 2000.0], [-500.0, 300.0], [4000.0, -100.0], [0.0, 500.0]])   # one at x = 0
    with_height = np.concatenate([planar, np.zeros((4, 1))], axis=1)
    np.testing.assert_array_equal(s.measure(TARGET, planar), s.measure(TARGET, with_height))
    np.testing.assert_array_equal(s.jacobian_target(np.array([TARGET[0], 1.0, TARGET[1], 2.0]), planar[0]),
                                  s.jacobian_target(np.array([TARGET[0], 1.0, TARGET[1], 2.0]), with_height[0]))
    tx, ty = TARGET
    assert s.predict_components(tx, ty, 100.0, 200.0) == s.predict_components(tx, ty, 100.0, 200.0, 0.0)
    assert s.position_information(tx, ty, 100.0, 200.0) == s.position_information(tx, ty, 100.0, 200.0, 0.0)
    assert s.jacobian_rows(tx, ty, 100.0, 200.0) == s.jacobian_rows(tx, ty, 100.0, 200.0, 0.0)


def test_the_planners_information_floors_the_ground_range_at_the_planning_floor():
    """A UAV 2 m over the ground from the target at 300 m height, floor 10 m: range, azimuth and
    elevation information of eq. (9) with rho^2 = 100 m^2 and s^2 = 100 + 300^2, written out (flat
    Earth; 10 m from the target the curved one differs by 1e-10 relative)."""
    s = slant(min_range=10.0, elevation=True, sigma_elevation=0.004, earth="flat")
    dx, dy, h = 1.2, -1.6, 300.0
    rho2, s2 = 100.0, 100.0 + h * h
    sr2, sb2, se2 = 400.0, math.radians(0.3) ** 2, 0.004 ** 2
    a, b, c = 1.0 / (sr2 * s2), 1.0 / (sb2 * rho2 * rho2), h * h / (se2 * s2 * s2 * rho2)
    expected = (a * dx * dx + b * dy * dy + c * dx * dx, a * dx * dy - b * dx * dy + c * dx * dy,
                a * dy * dy + b * dx * dx + c * dy * dy)
    got = s.position_information(TARGET[0] + dx, TARGET[1] + dy, TARGET[0], TARGET[1], h)
    np.testing.assert_allclose(got, expected, rtol=1e-12)
    curved = slant(min_range=10.0, elevation=True, sigma_elevation=0.004)
    np.testing.assert_allclose(curved.position_information(TARGET[0] + dx, TARGET[1] + dy, TARGET[0], TARGET[1], h),
                               expected, rtol=1e-8)


def test_the_visibility_weight_of_the_planner_uses_the_floored_ground_range():
    """From 1e-4 m up the horizon is 41.2 m away; a UAV 1 m from the target under a 100 m planning
    floor is weighted as if it were 100 m away."""
    s = slant(min_range=100.0)
    h, width = 1e-4, 200.0
    info = s.position_information(TARGET[0] + 1.0, TARGET[1], TARGET[0], TARGET[1], h)
    weighted = s.planning_information(TARGET[0] + 1.0, TARGET[1], TARGET[0], TARGET[1], h, width)
    w = visibility_weight(100.0, h, 0.0, width)
    assert 0.3 < w < 0.4
    np.testing.assert_allclose(weighted, [w * v for v in info], rtol=1e-12)


def test_the_settings_defaults_and_ranges():
    d = SlantSettings()
    assert (d.elevation, d.sigma_elevation_deg, d.target_height, d.horizon) == (False, None, 0.0, True)
    assert SlantSettings(elevation=True, sigma_elevation_deg=89.5).sigma_elevation_deg == 89.5
    assert SlantSettings(target_height=0.0).target_height == 0.0
    for bad in (dict(elevation=True, sigma_elevation_deg=90.0), dict(elevation=True, sigma_elevation_deg=0.0),
                dict(target_height=-0.5)):
        with pytest.raises(ValueError):
            SlantSettings(**bad)


def test_a_sensor_built_without_settings_measures_elevation_at_0_3_deg_when_asked():
    """The dataclass's own defaults (used by code that builds a SlantSensor directly): no elevation,
    0.3 deg when elevation is switched on, a target at sea level, the horizon on."""
    d = slant()
    assert (d.elevation, d.target_height, d.horizon, d.dim) == (False, 0.0, True, 2)
    with_elevation = slant(elevation=True)
    assert with_elevation.dim == 3
    np.testing.assert_allclose(with_elevation.R[2, 2], (0.3 * math.pi / 180.0) ** 2, rtol=1e-12)


def test_the_azimuth_residual_wraps_and_the_range_residual_does_not():
    rb = slant()
    np.testing.assert_allclose(rb.residual(np.array([1000.0, 3.1]), np.array([990.0, -3.1])),
                               [10.0, 6.2 - 2.0 * math.pi], rtol=0, atol=1e-12)
    rng = slant(elevation=True, sigma_elevation=0.004)
    np.testing.assert_allclose(rng.residual(np.array([[1000.0, -3.1, 0.2]]), np.array([[990.0, 3.1, 0.1]])),
                               [[10.0, 2.0 * math.pi - 6.2, 0.1]], rtol=0, atol=1e-12)
    range_only = SlantSensor(SensorModel(kind="range"))
    assert range_only.residual(np.array([1000.0]), np.array([990.0])).tolist() == [10.0]


def test_the_horizon_of_a_batch_of_uavs_and_a_uav_position_of_one_coordinate():
    s = slant()
    uavs = np.array([[20000.0, 15000.0, 100.0], [20000.0, 15000.0, 10.0]])    # d_max 41.2 km and 13.0 km
    target = np.array([20000.0 + 24000.0, 15000.0 + 32000.0])                 # 40 km from both
    assert s.visible(target, uavs).tolist() == [True, False]
    with pytest.raises(ValueError, match="length 3"):
        s.measure(TARGET, np.array([5.0]))


def test_a_sensor_is_immutable_and_hashable():
    """Filters and planners share one sensor object and key their caches on it: it cannot change."""
    import dataclasses
    s = slant(elevation=True)
    assert hash(s) == hash(slant(elevation=True))
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.elevation = False

