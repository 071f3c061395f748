"""The deadline planner's phases on a small long-range problem (fast): the time to go passed to every
long-range solve, when it re-plans, which leg is flown and how, and each reason for the hand-over."""
from __future__ import annotations

import numpy as np
import pytest

from uavtrack.estimation.geometry import wrap_angle
from uavtrack.ocp.deadline import LongRangeSolution
from uavtrack.sim.closed_loop.runner import build_controller

DEADLINE = 600.0          # s
HOLD = 300.0              # s, the default hold time
ACCURACY = 2.0            # m


def _controller(two_uavs, **deadline):
    """The deadline planner on 3 parts and 2 legs (its NLP builds in well under a second)."""
    changes = {"deadline.parts": 3, "deadline.legs": 2, "deadline.fusions": 1, "deadline.max_iter": 20}
    changes.update({f"deadline.{k}": v for k, v in deadline.items()})
    return build_controller(two_uavs.replace(changes, controller="deadline"), "deadline")


def _estimate(sigma_x=10.0, sigma_y=10.0):
    """A target 80 km away (the paper's start) and an information matrix with P_xx, P_yy = sigma^2."""
    m = np.array([80000.0, 8.5, 80000.0, 0.0])
    return m, np.linalg.inv(np.diag([sigma_x**2, 4.0, sigma_y**2, 4.0]))


class Solves:
    """A spy on the long-range planner: every call's horizon and criterion, the planner's own answer
    returned (or ``answer(call_index, horizon)`` when given)."""

    def __init__(self, controller, answer=None):
        self.calls: list[dict] = []
        real = controller.long_range.solve

        def solve(uav_pos, target_mean, target_cov, horizon, accuracy, terminal, guesses, **options):
            self.calls.append({"horizon": horizon, "accuracy": accuracy, "terminal": terminal,
                               "guesses": [np.array(g) for g in guesses], "cov": np.array(target_cov),
                               **options})
            if answer is not None:
                return answer(len(self.calls) - 1, horizon)
            return real(uav_pos, target_mean, target_cov, horizon, accuracy, terminal, guesses, **options)

        controller.long_range.solve = solve


def _solution(headings, speeds, durations, ok=True):
    L = len(durations)
    return LongRangeSolution(headings=np.array(headings, float), speeds=np.array(speeds, float),
                             durations=np.array(durations, float), cost=1.0, sigma=np.full(L + 1, 3.0),
                             success=ok, status="stub", iterations=1, solve_time=0.0)


def test_every_long_range_solve_plans_over_the_time_left_to_the_end_of_the_hold(two_uavs):
    ctrl = _controller(two_uavs, deadline=DEADLINE, accuracy=ACCURACY, replan_interval=20.0)
    spy = Solves(ctrl)
    x = two_uavs.initial_uav_state
    m, Y = _estimate()
    phases = []
    for t in (0.0, 10.0, 20.0, 45.0, 64.5):
        _, stats = ctrl.compute(t, x, m, Y)
        phases.append((stats.extra["phase"], stats.extra["horizon_left"]))
    # solves at 0, 20 (replan interval) and 45 (the first time past 20 + 20); 64.5 is before 65
    end = DEADLINE + HOLD
    assert [c["horizon"] for c in spy.calls] == [end, end - 20.0, end - 45.0]
    assert all(not c["terminal"] and c["accuracy"] == ACCURACY for c in spy.calls)
    assert phases == [(0.0, end - t) for t in (0.0, 10.0, 20.0, 45.0, 64.5)]
    # parts weigh 0.1 before the deadline and 10 in the hold; at t = 45 s: 3 parts of 285 s, T at 555 s
    np.testing.assert_allclose(spy.calls[2]["part_weights"], [0.1, 0.1 + (10.0 - 0.1) * 15.0 / 285.0, 10.0])
    np.testing.assert_array_equal(spy.calls[2]["min_speed"], [0.0, 0.0])     # legs may stand for circling
    # the covariance handed to the planner is the estimate's
    np.testing.assert_allclose(spy.calls[0]["cov"], np.linalg.inv(Y), rtol=1e-12)
    # legs of the plan span 1 and 2 of the 3 parts of the time left
    np.testing.assert_allclose(ctrl._plan[1].durations, np.array([1.0, 2.0]) * (end - 45.0) / 3)


def test_with_an_accuracy_only_the_horizon_recedes(two_uavs):
    ctrl = _controller(two_uavs, accuracy=2.0, horizon=900.0, replan_interval=5.0)
    spy = Solves(ctrl)
    m, Y = _estimate()
    for t in (0.0, 5.0, 10.0):
        ctrl.compute(t, two_uavs.initial_uav_state, m, Y)
    assert ctrl.deadline is None
    assert [c["horizon"] for c in spy.calls] == [900.0, 900.0, 900.0]
    assert all(not c["terminal"] and c["accuracy"] == 2.0 and "part_weights" not in c for c in spy.calls)


def test_the_first_solve_fans_the_guesses_out_about_the_line_of_sight_and_later_ones_start_from_the_plan(five_uavs):
    """Three starts: the line of sight of every UAV, and the team fanned out across +-spread_deg
    (the outermost UAVs at +-spread_deg, the others evenly between) to either side."""
    ctrl = _controller(five_uavs, deadline=DEADLINE, accuracy=ACCURACY, spread_deg=30.0, replan_interval=5.0)
    spy = Solves(ctrl)
    x = five_uavs.initial_uav_state
    m, Y = _estimate()
    ctrl.compute(0.0, x, m, Y)
    los = np.arctan2(m[2] - x[:, 1], m[0] - x[:, 0])
    fan = np.radians([-30.0, -15.0, 0.0, 15.0, 30.0])
    first = spy.calls[0]["guesses"]
    assert len(first) == 3
    for g, sign in zip(first, (0.0, 1.0, -1.0)):
        np.testing.assert_allclose(g, np.tile(los + sign * fan, (2, 1)), rtol=0, atol=1e-12)
    planned = ctrl._plan[1].headings.copy()
    ctrl.compute(5.0, x, m, Y)
    (second,) = spy.calls[1]["guesses"]
    np.testing.assert_array_equal(second, planned)


def test_two_uavs_fan_out_by_the_full_spread_to_either_side(two_uavs):
    """With two UAVs the fanned starts put them at +-spread_deg from their lines of sight, as the
    setting and docs/deadline.md say (not +-spread_deg / 2)."""
    ctrl = _controller(two_uavs, deadline=DEADLINE, accuracy=ACCURACY, spread_deg=40.0)
    spy = Solves(ctrl)
    x = two_uavs.initial_uav_state
    m, Y = _estimate()
    ctrl.compute(0.0, x, m, Y)
    los = np.arctan2(m[2] - x[:, 1], m[0] - x[:, 0])
    _, plus, minus = spy.calls[0]["guesses"]
    np.testing.assert_allclose(plus[0] - los, np.radians([-40.0, 40.0]), rtol=0, atol=1e-12)
    np.testing.assert_allclose(minus[0] - los, np.radians([40.0, -40.0]), rtol=0, atol=1e-12)


def test_a_leg_slower_than_flight_circles_in_place(two_uavs):
    """A leg whose net speed is below the slowest speed command (a hold leg) is flown as a circle:
    the slowest speed and the yaw-rate bound."""
    plan = _solution(headings=[[0.5, 0.5]], speeds=[[0.0, 105.0]], durations=[60.0])
    ctrl = _controller(two_uavs, deadline=DEADLINE, accuracy=ACCURACY, replan_interval=1000.0)
    Solves(ctrl, answer=lambda k, horizon: plan)
    m, Y = _estimate()
    x = two_uavs.initial_uav_state.copy()
    u, _ = ctrl.compute(0.0, x, m, Y)
    lo, hi = two_uavs.control_lower, two_uavs.control_upper
    np.testing.assert_allclose(u[0], [lo[0, 0], hi[0, 1]])
    np.testing.assert_allclose(u[1], [105.0, min(hi[1, 1], 0.5)])


def test_the_leg_flown_is_the_plans_leg_at_the_time_since_it_was_made(two_uavs):
    """A stub plan of two legs (20 s, then 40 s): speed command the leg's speed, yaw-rate command
    heading_gain * wrap(heading - psi) clipped to the bounds, the leg chosen by the time since the
    plan was made. The second solve fails (non-finite
    headings): the first plan is kept and flown into its second leg."""
    plan = _solution(headings=[[0.1, -3.0], [2.0, 3.1]], speeds=[[95.0, 105.0], [91.0, 109.0]],
                     durations=[20.0, 40.0])
    failed = _solution(headings=[[np.nan, 0.0], [0.0, 0.0]], speeds=[[95.0, 95.0], [95.0, 95.0]],
                       durations=[20.0, 40.0], ok=False)
    ctrl = _controller(two_uavs, deadline=DEADLINE, accuracy=ACCURACY, heading_gain=0.5, replan_interval=1000.0)
    Solves(ctrl, answer=lambda k, horizon: plan if k == 0 else failed)
    m, Y = _estimate()
    x = two_uavs.initial_uav_state.copy()
    x[:, 2] = [0.0, 3.0]
    lo, hi = two_uavs.planner_context("deadline").control_lower, two_uavs.planner_context("deadline").control_upper

    def expected(leg):
        yaw = 0.5 * wrap_angle(plan.headings[leg] - x[:, 2])
        return np.clip(np.stack([plan.speeds[leg], yaw], axis=1), lo, hi)

    u0, s0 = ctrl.compute(100.0, x, m, Y)           # the plan is made at t = 100 s
    np.testing.assert_allclose(u0, expected(0), rtol=0, atol=1e-15)
    # UAV 1: heading -3.0 from psi = 3.0 is 0.283 rad to the left through the wrap, not 6 rad to the right
    assert u0[1, 1] == pytest.approx(0.5 * (2 * np.pi - 6.0))
    assert s0.success and not s0.fallback
    u1, s1 = ctrl.compute(119.5, x, m, Y)            # before the re-plan at the end of the first leg
    np.testing.assert_allclose(u1, expected(0), rtol=0, atol=1e-15)
    assert s1.status == "long range: leg flown"
    u2, s2 = ctrl.compute(120.0, x, m, Y)            # the re-plan fails: the first plan's second leg
    assert not s2.success and s2.fallback
    np.testing.assert_allclose(u2, expected(1), rtol=0, atol=1e-15)
    assert u2[0, 1] == hi[0, 1]                      # 0.5 * (2.0 - 0.0) = 1 rad/s clipped to 0.35
    u3, _ = ctrl.compute(590.0, x, m, Y)             # past the plan's end: its last leg
    np.testing.assert_allclose(u3, expected(1), rtol=0, atol=1e-15)


def test_a_first_solve_without_a_finite_plan_flies_the_cruise_commands(two_uavs):
    failed = _solution(headings=[[np.nan, 0.0], [0.0, 0.0]], speeds=[[95.0, 95.0], [95.0, 95.0]],
                       durations=[20.0, 40.0], ok=False)
    ctrl = _controller(two_uavs, deadline=DEADLINE, accuracy=ACCURACY)
    Solves(ctrl, answer=lambda k, horizon: failed)
    m, Y = _estimate()
    u, stats = ctrl.compute(0.0, two_uavs.initial_uav_state, m, Y)
    np.testing.assert_array_equal(u, two_uavs.planner_context("deadline").cruise_controls)
    assert stats.fallback and not stats.success and stats.extra["phase"] == 0.0


@pytest.mark.parametrize("t, sigma, far, reason", [
    (DEADLINE + HOLD - 1e-10, 10.0, True, "hold time passed"),
    (DEADLINE + HOLD + 5.0, 10.0, True, "hold time passed"),
    (100.0, np.sqrt(2.0), True, "accuracy reached"),       # sqrt(2 + 2) = 2 m: exactly the accuracy
    (100.0, 10.0, False, "within handover range"),
])
def test_each_reason_hands_the_team_over_to_the_nmpc(two_uavs, t, sigma, far, reason):
    ctrl = _controller(two_uavs, deadline=DEADLINE, accuracy=2.0, handover_range=5000.0)
    m, Y = _estimate(sigma, sigma)
    x = two_uavs.initial_uav_state.copy()
    if not far:                                      # both UAVs within 5 km of the estimate, one exactly on it
        x[0, :2] = [m[0] - 4000.0, m[2] - 3000.0]
        x[1, :2] = [m[0] + 1000.0, m[2]]
    assert ctrl._handover(t, x, m, Y) == reason
    _, stats = ctrl.compute(t, x, m, Y)
    assert stats.extra["phase"] == 1.0


@pytest.mark.parametrize("t, sigma, positions, handover_range", [
    (DEADLINE + HOLD - 1e-6, 10.0, None, 5000.0),               # just before the end of the hold
    (DEADLINE + 1.0, 10.0, None, 5000.0),                       # past the deadline, inside the hold
    (100.0, np.sqrt(2.0) * (1 + 1e-9), None, 5000.0),           # just short of the accuracy
    (100.0, 10.0, [[-4000.0, -3000.1], [1000.0, 0.0]], 5000.0),  # one UAV just outside 5 km
    (100.0, 10.0, [[0.0, 0.0], [0.0, 0.0]], 0.0),               # range rule switched off
])
def test_short_of_every_reason_the_long_range_phase_goes_on(two_uavs, t, sigma, positions, handover_range):
    ctrl = _controller(two_uavs, deadline=DEADLINE, accuracy=2.0, handover_range=handover_range)
    m, Y = _estimate(sigma, sigma)
    x = two_uavs.initial_uav_state.copy()
    if positions is not None:
        x[:, :2] = np.array(positions) + m[[0, 2]]
    assert ctrl._handover(t, x, m, Y) is None
    _, stats = ctrl.compute(t, x, m, Y)
    assert stats.extra["phase"] == 0.0


def test_once_handed_over_the_nmpc_keeps_flying_and_reset_returns_to_the_long_range(two_uavs):
    ctrl = _controller(two_uavs, deadline=DEADLINE, accuracy=2.0)
    resets = []
    real_reset = ctrl.nmpc.reset
    ctrl.nmpc.reset = lambda: (resets.append(1), real_reset())
    x = two_uavs.initial_uav_state
    good, bad = _estimate(1.0, 1.0), _estimate(10.0, 10.0)
    assert ctrl.compute(0.0, x, *bad)[1].extra["phase"] == 0.0
    assert ctrl.compute(0.5, x, *good)[1].extra["phase"] == 1.0
    assert ctrl.compute(1.0, x, *bad)[1].extra["phase"] == 1.0     # the accuracy lost again: still the NMPC
    assert len(resets) == 1                                           # reset once, at the hand-over
    ctrl.reset()
    assert ctrl.compute(0.0, x, *bad)[1].extra["phase"] == 0.0


def test_the_long_range_plan_starts_from_the_current_accuracy_fills_the_horizon_and_keeps_the_speed_bounds(two_uavs):
    ctrl = _controller(two_uavs, deadline=DEADLINE, accuracy=ACCURACY)
    planner = ctrl.long_range
    x = two_uavs.initial_uav_state
    m, Y = _estimate(10.0, 20.0)
    P = np.linalg.inv(Y)
    los = np.arctan2(m[2] - x[:, 1], m[0] - x[:, 0])
    away = np.tile(los + np.pi, (planner.L, 1))            # flying away from the target: a poor start
    toward = np.tile(los, (planner.L, 1))
    both = planner.solve(x[:, :2], m, P, 480.0, None, True, [away, toward])
    assert both.sigma.shape == (planner.parts + 1,)
    assert both.sigma[0] == pytest.approx(np.sqrt(100.0 + 400.0), rel=1e-12)      # sqrt(P_xx + P_yy) now
    assert both.durations.sum() == pytest.approx(480.0, rel=1e-12)
    lo, hi = two_uavs.control_lower[:, 0], two_uavs.control_upper[:, 0]
    assert np.all(both.speeds >= lo - 1e-6) and np.all(both.speeds <= hi + 1e-6)
    # the best of the starts is returned
    alone = [planner.solve(x[:, :2], m, P, 480.0, None, True, [g]) for g in (away, toward)]
    assert both.cost == pytest.approx(min(a.cost for a in alone), rel=1e-9)
    assert both.cost <= max(a.cost for a in alone)
