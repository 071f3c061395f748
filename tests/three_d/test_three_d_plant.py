"""The 3-D plant's actuators: climb-rate commands beyond climb_max are saturated in both directions,
commands on the limit pass unchanged, and the altitude follows the saturated command."""
from __future__ import annotations

import numpy as np
import pytest

from uavtrack.ocp.uav_model_3d import altitude_step
from uavtrack.sim.closed_loop.three_d import Plant3D, split_command
from uavtrack.sim.config.scenario import Scenario
from tests.three_d.scenarios import three_d_raw

CLIMB_MAX = 8.0     # m/s


def _plant(n=4):
    raw = three_d_raw([1000.0, 2000.0, 3000.0, 4000.0][:n], climb_max=CLIMB_MAX, tau_h=2.0, duration=5.0)
    return Plant3D(Scenario.from_dict(raw), seed=3)


@pytest.mark.parametrize("command, applied", [
    ([25.0, -25.0, 1e300, -np.inf], [CLIMB_MAX, -CLIMB_MAX, CLIMB_MAX, -CLIMB_MAX]),     # far beyond, both ways
    ([np.nextafter(CLIMB_MAX, np.inf), np.nextafter(-CLIMB_MAX, -np.inf), CLIMB_MAX, -CLIMB_MAX],
     [CLIMB_MAX, -CLIMB_MAX, CLIMB_MAX, -CLIMB_MAX]),                                   # one ulp beyond; on it
    ([np.nextafter(CLIMB_MAX, 0.0), np.nextafter(-CLIMB_MAX, 0.0), 0.0, -0.0],
     [np.nextafter(CLIMB_MAX, 0.0), np.nextafter(-CLIMB_MAX, 0.0), 0.0, 0.0]),          # just inside: unchanged
])
def test_climb_commands_beyond_the_limit_are_saturated_in_both_directions(command, applied):
    plant = _plant()
    before = plant.altitude_state.copy()
    plant.step(np.tile([100.0, 0.0], (4, 1)), np.array(command))
    np.testing.assert_array_equal(plant.last_climb, applied)
    expected = altitude_step(before, np.array(applied), plant.scenario.Ts, 2.0)
    np.testing.assert_array_equal(plant.altitude_state, expected)


def test_the_altitude_rate_settles_at_the_saturated_command_not_at_the_command():
    plant = _plant(2)
    for _ in range(60):                                   # 30 s = 15 climb time constants
        plant.step(np.tile([100.0, 0.0], (2, 1)), np.array([50.0, -50.0]))
    np.testing.assert_allclose(plant.altitude_state[:, 1], [CLIMB_MAX, -CLIMB_MAX], rtol=1e-3)
    assert plant.altitude_state[0, 0] > 1000.0 and plant.altitude_state[1, 0] < 2000.0


def test_planar_commands_beyond_their_bounds_are_saturated_in_both_directions_in_3d_too():
    plant = _plant(2)
    lo, hi = plant._lower, plant._upper
    applied = plant.step(np.array([[hi[0, 0] + 50.0, lo[0, 1] - 1.0], [lo[1, 0] - 50.0, hi[1, 1] + 1.0]]),
                         np.zeros(2))
    np.testing.assert_array_equal(applied, [[hi[0, 0], lo[0, 1]], [lo[1, 0], hi[1, 1]]])


def test_a_controllers_three_column_command_is_split_and_anything_else_climbs_zero():
    u = np.array([[100.0, 0.1, 30.0], [95.0, -0.1, -30.0]])
    planar, climb = split_command(u, 2)
    np.testing.assert_array_equal(planar, u[:, :2])
    np.testing.assert_array_equal(climb, [30.0, -30.0])
    planar, climb = split_command(u[:, :2], 2)
    np.testing.assert_array_equal(planar, u[:, :2])
    np.testing.assert_array_equal(climb, [0.0, 0.0])
