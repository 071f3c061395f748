"""Time to the geometry against the optimum and the deadline criterion in reports (sim/report/geometry_time.py),
and the geometry_first controller's phases."""
from __future__ import annotations

import numpy as np
import pytest

from uavtrack.core.errors import ConfigError
from uavtrack.sim.report.geometry_time import (deadline_criterion, deadline_row, deadline_statistics,
                                               geometry_key, geometry_row, geometry_statistics)


def _opening_run(K=5):
    """Two UAVs 10 km from a fixed target, UAV 2's bearing 0, 45, 89.2, 90, 95 deg at t = 0..40 s."""
    t = np.arange(K) * 10.0
    ang = np.radians([0.0, 45.0, 89.2, 90.0, 95.0])
    uav = np.zeros((K, 2, 5))
    uav[:, 0, :2] = [1e4, 0.0]
    uav[:, 1, 0], uav[:, 1, 1] = 1e4 * np.cos(ang), 1e4 * np.sin(ang)
    return t, uav, np.zeros((K, 4))


def test_the_time_to_89_and_90_deg_of_a_run_and_its_ratio_to_the_optimum():
    row = geometry_row(*_opening_run())
    assert row == {geometry_key(89.0): 20.0, geometry_key(90.0): 30.0}
    stats = geometry_statistics([row, {geometry_key(89.0): 40.0, geometry_key(90.0): None}],
                                {"89": {"time_s": 16.0}, "90": {"time_s": 25.0}})
    assert stats["89"]["median"] == 30.0 and stats["89"]["median_over_optimum"] == pytest.approx(30.0 / 16.0)
    assert stats["90"]["runs_reached"] == 1 and stats["90"]["optimum_s"] == 25.0


def test_one_uav_has_no_geometry_columns():
    t, uav, target = _opening_run()
    assert geometry_row(t, uav[:, :1], target) == {}


def test_the_deadline_criterion_scores_every_controllers_run(two_uavs):
    scenario = two_uavs.replace({"deadline.deadline": 20.0, "deadline.accuracy": 5.0, "deadline.hold": 20.0,
                                 "duration": 50.0})
    criterion = deadline_criterion(scenario)
    assert criterion == {"accuracy_m": 5.0, "deadline_s": 20.0, "hold_s": 20.0}
    assert deadline_criterion(two_uavs) is None                       # no [deadline] table: no criterion
    t = np.arange(6) * 10.0
    P = np.zeros((6, 4, 4))
    P[:, 0, 0] = P[:, 2, 2] = np.array([50.0, 20.0, 12.5, 12.5, 18.0, 12.5])     # sigma_p^2 / 2
    row = deadline_row(t, P, criterion)
    assert row["time_to_accuracy_eps_s"] == 20.0
    assert row["hold_fraction"] == pytest.approx(2 / 3)                # 20, 30, 40 s: 5, 5, 6 m
    stats = deadline_statistics([row, {"time_to_accuracy_eps_s": None, "hold_fraction": 0.0}], criterion)
    assert stats["hold_fraction"]["mean"] == pytest.approx(1 / 3) and stats["hold_fraction"]["runs_held_fully"] == 0
    assert stats["time_to_accuracy_s"]["runs_reached"] == 1


def test_geometry_first_flies_the_opening_headings_then_hands_over(two_uavs):
    from uavtrack.sim.closed_loop.runner import build_controller
    ctrl = build_controller(two_uavs.replace(controller="geometry_first"), "geometry_first")
    x = two_uavs.initial_uav_state
    m = two_uavs.target.initial_state
    Y = np.linalg.inv(two_uavs.prior_covariance)
    calls = []
    ctrl._plan = lambda t, x, m: (calls.append(t), (np.array([0.0, 1.5]), 1500))[1]
    u, stats = ctrl.compute(0.0, x, m, Y)
    assert stats.extra["phase"] == 0.0 and calls == [0.0]
    np.testing.assert_allclose(u[:, 0], two_uavs.control_upper[:, 0])            # top speed
    assert u[0, 1] == 0.0 and u[1, 1] == two_uavs.control_upper[1, 1]           # UAV 2 turns left at full rate
    ctrl.compute(10.0, x, m, Y)
    assert calls == [0.0]                                                        # no re-plan before 50 s
    ctrl.compute(50.0, x, m, Y)
    assert calls == [0.0, 50.0]
    apart = x.copy()
    apart[1, :2] = [m[0] + 1e5, m[2] - 1e5]                                      # 90 deg from UAV 1's line of sight
    apart[0, :2] = [m[0] - 1e5, m[2] - 1e5]
    _, stats = ctrl.compute(60.0, apart, m, Y)
    assert stats.extra["phase"] == 1.0


def test_geometry_first_needs_two_uavs_and_an_ordered_handover(two_uavs):
    with pytest.raises(ConfigError, match="handover_deg = 89.9 must be <= goal_deg = 89.0"):
        two_uavs.replace({"geometry_first.goal_deg": 89.0, "geometry_first.handover_deg": 89.9})
