"""The radar horizon of the k R sphere, written out: the grazing distances of both heights."""
from __future__ import annotations

import math

import numpy as np
import pytest

from uavtrack.estimation.earth import EARTH_RADIUS_M, effective_radius, line_of_sight
from uavtrack.estimation.horizon import (STANDARD_RADIUS_M, beyond_horizon, horizon_distance, horizon_height,
                                         visibility_weight)


def test_the_horizon_distance_is_about_4_12_km_per_square_root_metre_of_each_height():
    # sqrt(2 k R) = sqrt(2 * 4/3 * 6371 km) = 4121.81 m per sqrt(m); the arc is shorter by h / (3 R_e) relative
    per_root = math.sqrt(2.0 * STANDARD_RADIUS_M)
    assert per_root == pytest.approx(4121.81, abs=0.01)
    assert horizon_distance(100.0) == pytest.approx(per_root * 10.0, rel=1e-5)
    assert horizon_distance(100.0, 25.0) == pytest.approx(per_root * 15.0, rel=1e-5)
    assert horizon_distance(0.0) == 0.0
    np.testing.assert_allclose(horizon_distance(np.array([4.0, 9.0]), 16.0), [per_root * 6, per_root * 7], rtol=1e-5)


def test_on_the_horizon_the_line_of_sight_grazes_the_sea_at_the_target():
    """The horizon and the slant geometry are one sphere: at d_max the ray is tangent at the target,
    so the grazing angle there is 0 and the slant range is the tangent length sqrt(h (2 R_e + h))."""
    R = STANDARD_RADIUS_M
    for h in (100.0, 900.0, 3000.0):
        d = float(horizon_distance(h))
        theta = d / R
        assert (R + h) * math.cos(theta) == pytest.approx(R, rel=1e-14)
        s = float(line_of_sight(d * d, h, R)[0])
        assert s == pytest.approx(math.sqrt(h * (2.0 * R + h)), rel=1e-12)
        assert horizon_height(d) == pytest.approx(h, rel=1e-9)


def test_the_refraction_factor_sets_the_sphere():
    assert horizon_distance(900.0, 0.0, effective_radius(1.0)) == pytest.approx(
        math.sqrt(2.0 * EARTH_RADIUS_M * 900.0), rel=1e-4)
    assert horizon_distance(900.0) / horizon_distance(900.0, 0.0, EARTH_RADIUS_M) == pytest.approx(
        math.sqrt(4.0 / 3.0), rel=1e-4)


@pytest.mark.parametrize("low", [-1.0, -0.25, -50.0])
def test_a_negative_height_counts_as_zero(low):
    assert horizon_distance(low) == 0.0
    assert horizon_distance(100.0, low) == horizon_distance(100.0)
    assert horizon_distance(low, 100.0) == horizon_distance(0.0, 100.0) == horizon_distance(100.0)


def test_a_target_on_the_horizon_is_still_seen_and_the_default_target_height_is_zero():
    d = horizon_distance(100.0)
    assert not beyond_horizon(d, 100.0) and beyond_horizon(np.nextafter(d, np.inf), 100.0)
    assert beyond_horizon(30_000.0, 25.0)                                       # 20.6 km for a sea-level target
    assert not beyond_horizon(30_000.0, 25.0, 25.0)                            # 41.2 km for a 25 m high one


def test_the_visibility_weight_is_one_half_on_the_horizon_and_falls_off_beyond_it():
    d = horizon_distance(100.0)
    assert visibility_weight(d, 100.0, 0.0, 500.0) == 0.5
    assert visibility_weight(d - 5000.0, 100.0, 0.0, 500.0) == pytest.approx(1.0, abs=1e-8)
    beyond = visibility_weight(d + 1000.0, 100.0, 0.0, 500.0)
    assert beyond == pytest.approx(0.5 * (1.0 - np.tanh(2.0)), rel=1e-12)
