"""Angle helpers: wrapping and line-of-sight angles against geometry worked out by hand."""
from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from uavtrack.estimation.geometry import (line_of_sight_bearings, los_angle, los_angles_to_first,
                                          pairwise_los_angles, unsigned_angle, wrap_angle)


@pytest.mark.parametrize("angle, wrapped", [(0.0, 0.0), (np.pi, -np.pi), (-np.pi, -np.pi), (3 * np.pi / 2, -np.pi / 2),
                                            (-3 * np.pi / 2, np.pi / 2), (7.0, 7.0 - 2 * np.pi), (np.nan, np.nan)])
def test_wrap_angle_maps_into_minus_pi_to_pi(angle, wrapped):
    np.testing.assert_allclose(wrap_angle(angle), wrapped, atol=1e-15)


def test_wrap_angle_on_casadi_symbols_agrees_with_numpy():
    x = ca.SX.sym("x")
    f = ca.Function("f", [x], [wrap_angle(x)])
    for a in (0.3, 3.0, -3.0, 5.0, -5.0, 10.0):
        assert float(f(a)) == pytest.approx(float(wrap_angle(a)), abs=1e-14)


def test_pairwise_los_angles_of_a_known_geometry():
    target = np.array([10.0, -5.0])
    uavs = target + np.array([[3.0, 0.0], [0.0, 2.0], [-1.0, 0.0], [1.0, 1.0]])
    # pairs (1,2) (1,3) (1,4) (2,3) (2,4) (3,4)
    np.testing.assert_allclose(np.degrees(pairwise_los_angles(uavs, target)), [90, 180, 45, 90, 45, 135], atol=1e-12)


def test_angles_to_the_first_uav_and_bearings_of_a_known_geometry():
    target = np.array([[10.0, 20.0]])
    offsets = np.array([[5.0, 0.0], [0.0, 3.0], [-7.0, 0.0], [2.0, -2.0], [4.0, 4.0 * np.sqrt(3.0)]])
    np.testing.assert_allclose(np.degrees(los_angles_to_first((target + offsets)[None], target)),
                               [[90.0, 180.0, 45.0, 60.0]], atol=1e-12)
    np.testing.assert_allclose(np.degrees(line_of_sight_bearings((target + offsets)[None], target)),
                               [[0.0, 90.0, 180.0, -45.0, 60.0]], atol=1e-12)


def test_los_angle_of_two_uavs_is_symmetric_and_unsigned():
    t = np.array([0.0, 0.0])
    a, b = np.array([1.0, 0.0]), np.array([-1.0, 1.0])
    assert np.degrees(los_angle(a, b, t)) == pytest.approx(135.0)
    assert np.degrees(los_angle(b, a, t)) == pytest.approx(135.0)
    assert np.degrees(unsigned_angle(np.array([0.0, 1.0]), np.array([0.0, -1.0]))) == pytest.approx(180.0)


def test_angles_of_skew_vectors_about_a_target_away_from_the_origin():
    """Expectations by hand: (1, 2) and (3, 1) enclose 45 deg (cos = 5 / sqrt(5 * 10)); lines of
    sight along +x and +y from a target at (1000, 2000) enclose 90 deg; in a batch of 3 instants
    of 2 UAVs (3 != 2) each instant has its own single pair."""
    assert np.degrees(unsigned_angle(np.array([1.0, 2.0]), np.array([3.0, 1.0]))) == pytest.approx(45.0, abs=1e-12)
    target = np.array([1000.0, 2000.0])
    assert np.degrees(los_angle(target + [100.0, 0.0], target + [0.0, 50.0], target)) == pytest.approx(90.0, abs=1e-12)
    uavs = np.array([[[1100.0, 2000.0], [1000.0, 2050.0]],      # 90 deg
                     [[1100.0, 2000.0], [900.0, 2000.0]],       # 180 deg
                     [[1100.0, 2000.0], [1100.0, 2100.0]]])     # 45 deg
    angles = np.degrees(pairwise_los_angles(uavs, np.tile(target, (3, 1))))
    assert angles.shape == (3, 1)
    np.testing.assert_allclose(angles[:, 0], [90.0, 180.0, 45.0], atol=1e-9)
