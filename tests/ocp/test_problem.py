"""The frozen problem description (ocp.problem): its settings' ranges, the close-range rule,
its own checks and the sizes and plans it derives, with every expected value written out."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from pydantic import ValidationError

from uavtrack.core.errors import ConfigError
from uavtrack.estimation.sensors import SensorModel
from uavtrack.estimation.target_model import TargetModel
from uavtrack.ocp.problem import NMPCSettings, TrackingProblem, close_range_standoff
from uavtrack.ocp.uav_model import UAVParams

TS = 0.5
RB, BEARING, RANGE = SensorModel(), SensorModel(kind="bearing"), SensorModel(kind="range")


def problem(n=2, Ts=TS, sensors=None, target_Ts=None, **settings) -> TrackingProblem:
    sensors = sensors or [RB] * n
    return TrackingProblem.build(Ts, [UAVParams()] * n, sensors, TargetModel(Ts=target_Ts or Ts, q=0.01),
                                 NMPCSettings(**settings))


# ------------------------------------------------------------------ settings
def test_the_settings_defaults_are_the_papers_problem():
    s = NMPCSettings()
    assert (s.horizon, s.stage_span, s.span, s.objective) == (9, None, 1, "logdet")     # unset: the sensors' rule
    assert (s.objective_scale, s.smoothing) == (1e-2, 1e-4)
    assert (s.min_standoff, s.min_separation, s.state_bounds, s.time_limit) == (None, 0.0, False, 0.0)
    assert s.options == {} and s.backend_options("ipopt") == {}


@pytest.mark.parametrize("key, allowed, refused", [
    ("horizon", (1, 200), (0, 201)),
    ("stage_span", (1, 100), (0, 101)),
    ("objective_scale", (1e-8, 5.0), (0.0, -1e-3, 1e-300, 1e-9)),
    ("smoothing", (0.0, 1.0), (-1e-12, -0.5)),
    ("min_standoff", (0.0, 1e4), (-1e-9, -0.5)),
    ("min_separation", (0.0, 1e4), (-1e-9, -0.5)),
    ("time_limit", (0.0, 0.25), (-1e-9, -0.5)),
])
def test_each_setting_takes_its_declared_range_and_refuses_what_lies_outside(key, allowed, refused):
    for value in allowed:
        assert getattr(NMPCSettings(**{key: value}), key) == value
    for value in refused:
        with pytest.raises(ValidationError):
            NMPCSettings(**{key: value})


def test_backend_options_are_a_copy_of_that_backends_table():
    s = NMPCSettings(options={"ipopt": {"ipopt.max_iter": 7}})
    table = s.backend_options("ipopt")
    assert table == {"ipopt.max_iter": 7} and s.backend_options("fatrop") == {}
    table["ipopt.max_iter"] = 99
    assert s.backend_options("ipopt") == {"ipopt.max_iter": 7}


# ---------------------------------------------------------- close-range rule
def test_the_default_standoff_of_a_bearing_only_fleet_is_its_full_speed_circle_on_a_third_of_the_turn_rate():
    # paper UAVs: v0 = 100 m/s, dv_max = 10 m/s, w_max = 0.35 rad/s -> 110 / (0.35 / 3) = 942.857 m
    assert close_range_standoff([UAVParams()] * 2, [BEARING] * 2) == pytest.approx(942.857142857, rel=1e-12)
    slow = UAVParams(v0=50.0, dv_max=5.0, w_max=0.5)             # 55 / (0.5 / 3) = 330 m
    assert close_range_standoff([slow], [BEARING]) == pytest.approx(330.0, rel=1e-12)
    # the fleet takes its largest bearing-only value; other kinds do not count
    assert close_range_standoff([slow, UAVParams()], [BEARING, RB]) == pytest.approx(330.0, rel=1e-12)
    assert close_range_standoff([UAVParams(), slow], [BEARING, BEARING]) == pytest.approx(942.857142857, rel=1e-12)


def test_range_sensors_and_an_empty_fleet_get_no_default_standoff():
    assert close_range_standoff([UAVParams()] * 2, [RB, RANGE]) == 0.0
    assert close_range_standoff([], []) == 0.0


def test_build_fills_only_an_unset_standoff():
    assert problem(sensors=[BEARING, BEARING]).settings.min_standoff == pytest.approx(942.857142857, rel=1e-12)
    assert problem(sensors=[BEARING, BEARING], min_standoff=0.0).settings.min_standoff == 0.0
    assert problem(min_standoff=250.0).settings.min_standoff == 250.0
    assert problem().settings.min_standoff == 0.0


# -------------------------------------------------------------- own checks
def test_the_problem_is_frozen():
    p = problem()
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.Ts = 1.0


def test_an_unset_standoff_is_refused_by_the_constructor():
    with pytest.raises(ConfigError, match="min_standoff or stage_span is unset"):
        TrackingProblem(Ts=TS, uavs=(UAVParams(),), sensors=(RB,), target_model=TargetModel(Ts=TS, q=0.01),
                        settings=NMPCSettings())
    with pytest.raises(ConfigError, match="min_standoff or stage_span is unset"):
        TrackingProblem(Ts=TS, uavs=(UAVParams(),), sensors=(RB,), target_model=TargetModel(Ts=TS, q=0.01),
                        settings=NMPCSettings(min_standoff=0.0))
    built = TrackingProblem.build(TS, (UAVParams(),), (RB,), TargetModel(Ts=TS, q=0.01))
    assert (built.settings.min_standoff, built.settings.stage_span) == (0.0, 1)


@pytest.mark.parametrize("Ts", [0.0, -0.5, float("inf"), float("nan")])
def test_a_sample_time_that_is_not_a_finite_positive_number_is_refused(Ts):
    with pytest.raises(ConfigError, match="must be a finite number > 0"):
        problem(Ts=Ts, target_Ts=0.5)


def test_a_fleet_without_uavs_or_with_unequal_sensor_count_is_refused():
    with pytest.raises(ConfigError, match="at least one UAV; got 0 UAVs and 0 sensors"):
        TrackingProblem.build(TS, [], [], TargetModel(Ts=TS, q=0.01))
    with pytest.raises(ConfigError, match="got 2 UAVs and 1 sensors"):
        TrackingProblem.build(TS, [UAVParams()] * 2, [RB], TargetModel(Ts=TS, q=0.01))
    with pytest.raises(ConfigError, match="got 1 UAVs and 2 sensors"):
        TrackingProblem.build(TS, [UAVParams()], [RB, RB], TargetModel(Ts=TS, q=0.01))


def test_a_target_model_on_another_sample_time_is_refused():
    with pytest.raises(ConfigError, match="differs from the problem's Ts"):
        problem(target_Ts=0.25)
    problem(target_Ts=TS + 1e-13)                                 # round-off is not a difference


@pytest.mark.parametrize("horizon, span", [(1, 1), (2, 1), (1, 2)])
def test_a_look_ahead_under_three_samples_with_a_position_constraint_is_refused(horizon, span):
    for key, value in (("min_standoff", 100.0), ("min_separation", 100.0), ("min_standoff", 0.5),
                       ("min_separation", 0.5)):
        with pytest.raises(ConfigError, match=rf"horizon \* stage_span = {horizon * span} sample\(s\)"):
            problem(horizon=horizon, stage_span=span, **{key: value})
    problem(horizon=horizon, stage_span=span)                     # without one it is a valid problem


@pytest.mark.parametrize("horizon, span", [(3, 1), (1, 3), (2, 2)])
def test_three_samples_are_enough_for_the_position_constraints(horizon, span):
    p = problem(horizon=horizon, stage_span=span, min_standoff=100.0, min_separation=50.0)
    assert p.n_samples == horizon * span


@pytest.mark.parametrize("dv_max, w_max", [(-5.0, 0.35), (0.0, 0.35), (10.0, 0.0)])
def test_params_without_a_positive_command_range_are_refused(dv_max, w_max):
    # a validated UAVParams has dv_max > 0 and w_max > 0; one built without validation is caught here
    bad = UAVParams.model_construct(v0=100.0, dv_max=dv_max, w_max=w_max, tau_v=0.5, tau_w=0.5)
    with pytest.raises(ConfigError, match="control bounds must have lower < upper"):
        TrackingProblem.build(TS, [UAVParams(), bad], [RB, RB], TargetModel(Ts=TS, q=0.01))


# --------------------------------------------------------- sizes and plans
def test_sizes_and_look_ahead_of_a_move_blocked_problem():
    p = problem(n=3, horizon=9, stage_span=2)
    assert (p.n_uavs, p.horizon, p.stage_span, p.n_samples) == (3, 9, 2, 18)
    assert p.lookahead == 9.0                                     # 18 samples of 0.5 s
    assert problem(horizon=4, Ts=0.25).lookahead == 1.0
    assert p.objective == "logdet" and problem(objective="trace").objective == "trace"


def test_bounds_time_constants_and_plans_of_the_paper_fleet():
    p = problem(n=2)
    np.testing.assert_array_equal(p.control_lower, [[90.0, -0.35]] * 2)
    np.testing.assert_array_equal(p.control_upper, [[110.0, 0.35]] * 2)
    np.testing.assert_array_equal(p.control_range, [[20.0, 0.7]] * 2)
    np.testing.assert_array_equal(p.tau_v, [0.5, 0.5])
    np.testing.assert_array_equal(p.tau_w, [0.5, 0.5])
    state = np.array([[0.0, 0.0, 0.0, 120.0, 0.1], [0.0, 0.0, 0.0, 95.0, -1.0]])
    hold = p.hold_plan(state)
    assert hold.shape == (9, 2, 2)
    np.testing.assert_array_equal(hold, np.broadcast_to([[110.0, 0.1], [95.0, -0.35]], (9, 2, 2)))
    hold[0, 0, 0] = 0.0                                           # its own array
    assert p.hold_plan(state)[0, 0, 0] == 110.0
    np.testing.assert_array_equal(p.cruise_plan(), np.broadcast_to([[100.0, 0.0]] * 2, (9, 2, 2)))


def test_plan_in_bounds_admits_the_bounds_and_round_off_and_nothing_more():
    p = problem(n=2)
    lo, hi = p.control_lower, p.control_upper
    assert p.plan_in_bounds(np.broadcast_to(lo, (9, 2, 2)))
    assert p.plan_in_bounds(np.broadcast_to(hi, (9, 2, 2)))
    assert p.plan_in_bounds(np.broadcast_to(hi + 5e-10, (9, 2, 2)))
    for side, sign in ((hi, 1.0), (lo, -1.0)):
        for excess in (1e-6, 0.001 * 20.0, 2.0):
            plan = np.broadcast_to(0.5 * (lo + hi), (9, 2, 2)).copy()
            plan[4, 1, 0] = side[1, 0] + sign * excess
            assert not p.plan_in_bounds(plan)
    assert p.plan_in_bounds(np.broadcast_to(hi + 1e-3, (9, 2, 2)), tol=2e-3)


# ----------------------------------------------------------- instance check
Y_OK = np.diag([1e-2, 1.0, 1e-2, 1.0])
STATE = np.zeros((2, 5)) + [0.0, 0.0, 0.0, 100.0, 0.0]
MEAN = np.array([3000.0, 1.0, 0.0, 1.0])


def test_a_valid_instance_passes_the_check():
    problem().check_instance(STATE, MEAN, Y_OK)
    problem().check_instance(STATE.tolist(), MEAN.tolist(), Y_OK.tolist())


@pytest.mark.parametrize("state, message", [
    (np.zeros((2, 6)), r"uav_state must be a finite \(2, 5\) array; got shape \(2, 6\)$"),
    (np.zeros((2, 4)), r"got shape \(2, 4\)$"),
    (np.zeros((1, 5)), r"got shape \(1, 5\)$"),
    (np.zeros((3, 5)), r"got shape \(3, 5\)$"),
    (np.where(np.eye(2, 5) > 0, np.nan, STATE), r"got shape \(2, 5\) with non-finite entries$"),
    (np.where(np.eye(2, 5) > 0, np.inf, STATE), r"with non-finite entries$"),
])
def test_a_uav_state_of_the_wrong_shape_or_with_non_finite_entries_is_refused(state, message):
    with pytest.raises(ConfigError, match=message):
        problem().check_instance(state, MEAN, Y_OK)


@pytest.mark.parametrize("mean", [np.zeros(3), np.zeros(5), np.zeros((4, 1)), np.array([0.0, np.nan, 0.0, 0.0])])
def test_a_target_mean_that_is_not_a_finite_4_vector_is_refused(mean):
    with pytest.raises(ConfigError, match="target_mean must be a finite"):
        problem().check_instance(STATE, mean, Y_OK)


@pytest.mark.parametrize("Y", [np.eye(5), np.eye(3), np.eye(4)[:, :3], -np.eye(4), np.diag([1.0, 1.0, 1.0, 0.0]),
                               np.eye(4) + np.triu(np.ones((4, 4)), 1), np.full((4, 4), np.nan)])
def test_an_information_matrix_that_is_not_a_4x4_spd_matrix_is_refused(Y):
    with pytest.raises(ConfigError, match=r"symmetric positive-definite \(4, 4\)"):
        problem().check_instance(STATE, MEAN, Y)
