"""The radar horizon of the 4/3-Earth model, written out: d_max = 4.12 km (sqrt(h_uav) + sqrt(h_target))."""
from __future__ import annotations

import numpy as np
import pytest

from uavtrack.estimation.horizon import beyond_horizon, horizon_distance, visibility_weight


def test_the_horizon_distance_is_4_12_km_per_square_root_metre_of_each_height():
    assert horizon_distance(100.0) == 41_200.0                                  # 4.12 km * 10
    assert horizon_distance(100.0, 25.0) == 41_200.0 + 20_600.0
    assert horizon_distance(0.0) == 0.0 and horizon_distance(1.0) == 4120.0
    np.testing.assert_allclose(horizon_distance(np.array([4.0, 9.0]), 16.0), [4120.0 * 6, 4120.0 * 7], rtol=1e-15)


@pytest.mark.parametrize("low", [-1.0, -0.25, -50.0])
def test_a_negative_height_counts_as_zero(low):
    assert horizon_distance(low) == 0.0
    assert horizon_distance(100.0, low) == horizon_distance(100.0)
    assert horizon_distance(low, 100.0) == horizon_distance(0.0, 100.0) == 41_200.0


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
