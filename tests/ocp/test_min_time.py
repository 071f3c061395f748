"""The minimum-time geometry OCP (ocp/min_time.py): the measure, a hand-computed one-UAV case, bad input."""
from __future__ import annotations

import math

import numpy as np
import pytest

from uavtrack.core.errors import ConfigError
from uavtrack.estimation.geometry import pairwise_los_angles
from uavtrack.ocp.min_time import (MinTimeGeometry, constant_velocity_track, equivalent_separation_deg,
                                   geometry_resultant, time_to_separation)
from uavtrack.ocp.uav_model import UAVParams, euler_step

PARAMS = UAVParams()          # v0 = 100 m/s, dv_max = 10 m/s, w_max = 0.35 rad/s, tau = 0.5 s
TS = 0.5                      # s


def test_for_two_uavs_the_equivalent_separation_is_the_line_of_sight_angle_folded_into_0_90():
    rng = np.random.default_rng(3)
    uav = rng.uniform(-5e4, 5e4, size=(200, 2, 2))
    target = rng.uniform(-1e3, 1e3, size=(200, 2))
    D = np.degrees(pairwise_los_angles(uav, target)[:, 0])
    np.testing.assert_allclose(equivalent_separation_deg(uav, target), np.minimum(D, 180.0 - D), atol=1e-7)


@pytest.mark.parametrize("bearings_deg", [(0.0, 60.0, 120.0), (10.0, 10.0, 100.0, 100.0),
                                          (0.0, 0.0, 75.4, 75.4, -52.7)])
def test_the_papers_team_geometries_are_near_90_deg(bearings_deg):
    """3 UAVs at 60 / 120 deg, two pairs 90 deg apart, the 2-2-1 pattern of five (docs/reproduction.md)."""
    b = np.radians(bearings_deg)
    uav = 1e5 * np.stack([np.cos(b), np.sin(b)], axis=1)
    assert equivalent_separation_deg(uav, np.zeros(2)) > 89.5
    same_line = 1e5 * np.stack([np.cos(b * 0), np.sin(b * 0)], axis=1)
    assert geometry_resultant(same_line, np.zeros(2)) == pytest.approx(1.0)


def test_time_to_separation_is_the_first_sample_at_the_goal():
    t = np.arange(4) * 10.0
    ang = np.radians([0.0, 45.0, 89.5, 88.0])                  # UAV 2's bearing; UAV 1 stays at 0
    uav = np.stack([np.tile([1e4, 0.0], (4, 1)), 1e4 * np.stack([np.cos(ang), np.sin(ang)], 1)], axis=1)
    assert time_to_separation(t, uav, np.zeros((4, 2)), 89.0) == 20.0
    assert time_to_separation(t, uav, np.zeros((4, 2)), 89.9) is None


def _steps_at_top_speed(distance: float) -> int:
    """Hand count under eq. (3) with Ts = tau_v = 0.5 s: the first step moves Ts v0 = 50 m, the speed
    command 110 m/s is then reached in one step (v_1 = u_0), so every later step moves 55 m."""
    return 1 + math.ceil((distance - TS * PARAMS.v0) / (TS * PARAMS.control_upper[0]))


@pytest.mark.parametrize("goal_deg, psi0_deg, exact", [(89.0, 179.0, True), (45.0, 135.0, True), (89.0, 0.0, False)])
def test_one_uav_against_a_fixed_line_of_sight_matches_the_hand_computed_bound(goal_deg, psi0_deg, exact):
    """One UAV r0 = 5.2 km east of a fixed target, an anchor line of sight along +x (bearing 0).

    ``goal`` deg from the anchor is the wedge of bearings within ``90 - goal`` deg of +-90 deg. Its
    nearest point is the foot of the perpendicular on the ``goal``-deg ray, ``d = r0 sin(goal)``
    away, ``r0 cos(goal)`` from the target. No manoeuvre gets there in fewer steps than the
    top-speed count; headed toward the foot (heading 180 - goal deg) the UAV needs no turn and the
    least time is exactly that count (for 89 deg the last step passes 90 m from the target, and the
    path must bend slightly to land in the 3-m-wide wedge rather than jump it). Headed east, the UAV
    must turn first: more steps. The manoeuvre replayed through eq. (3) reaches the goal."""
    r0 = 5200.0
    bound = _steps_at_top_speed(r0 * math.sin(math.radians(goal_deg)))
    assert bound == {89.0: 95, 45.0: 67}[goal_deg]
    x0 = np.array([[r0, 0.0, math.radians(psi0_deg), PARAMS.v0, 0.0]])
    track = np.zeros((150, 2))
    result = MinTimeGeometry([PARAMS], TS, anchors_rad=[0.0]).solve(x0, track, goal_deg)
    if exact:
        assert result.steps == bound
    else:
        assert bound < result.steps <= bound + 20
    assert result.turn_then_straight_steps >= result.steps        # the search only improves on its start
    X = x0.copy()
    for u in result.controls:
        assert np.all(u >= PARAMS.control_lower - 1e-9) and np.all(u <= PARAMS.control_upper + 1e-9)
        X = euler_step(X, u, TS, PARAMS.tau_v, PARAMS.tau_w)
    np.testing.assert_allclose(X, result.states[-1], rtol=0, atol=1e-9)
    assert equivalent_separation_deg(X[:, :2], track[0], [0.0]) >= goal_deg
    assert result.time_s == result.steps * TS


def test_a_goal_already_met_takes_no_time():
    x0 = np.array([[1e4, 0.0, 0.0, 100.0, 0.0], [0.0, 1e4, 0.0, 100.0, 0.0]])
    r = MinTimeGeometry([PARAMS, PARAMS], TS).solve(x0, np.zeros((10, 2)), 89.0)
    assert r.steps == 0 and r.time_s == 0.0 and r.solves == 0


def test_a_goal_out_of_reach_within_the_track_is_none():
    x0 = np.array([[1e5, 0.0, 0.0, 100.0, 0.0], [1e5, 100.0, 0.0, 100.0, 0.0]])
    r = MinTimeGeometry([PARAMS, PARAMS], TS).solve(x0, np.zeros((21, 2)), 89.0)
    assert r.steps is None and r.time_s is None


@pytest.mark.parametrize("goal", [0.0, -1.0, 90.5, float("nan")])
def test_a_goal_outside_0_90_is_one_line(goal):
    with pytest.raises(ConfigError) as err:
        MinTimeGeometry([PARAMS, PARAMS], TS).solve(np.zeros((2, 5)), np.zeros((3, 2)), goal)
    assert len(err.value.problems) == 1 and "(0, 90] deg" in str(err.value)


def test_one_uav_without_an_anchor_has_no_geometry():
    with pytest.raises(ConfigError, match="one UAV has no geometry"):
        MinTimeGeometry([PARAMS], TS)


def test_the_constant_velocity_track_moves_the_target_at_its_speed():
    track = constant_velocity_track(np.array([1.0, 2.0, 3.0, -4.0]), 0.5, 4)
    np.testing.assert_allclose(track[-1], [1.0 + 2.0 * 2.0, 3.0 - 4.0 * 2.0])
