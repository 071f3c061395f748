"""The rti backend checks every QP step against the QP's own bounds ``-1 - U <= du <= 1 - U``
(scaled commands): a solver that returns without an error but outside them is a failed step, not
a success whose plan the clip quietly repairs, and the excess is reported in the step's stats."""
from __future__ import annotations

import numpy as np
import pytest

from uavtrack.ocp.backends import make_backend
from uavtrack.ocp.backends.base import PlanningInstance, WarmStart
from uavtrack.ocp.backends.casadi.rti import QP_BOX_TOL, RTIBackend
from uavtrack.ocp.nmpc_controller import NMPCController
from uavtrack.sim.config.scenario import load_scenario
from uavtrack.sim.planners.nmpc import build_problem


@pytest.fixture(scope="module")
def scenario():
    return load_scenario("examples/two_uavs.toml")


@pytest.fixture(scope="module")
def problem(scenario):
    return build_problem(scenario.planner_context("rti"))


def _instance(scenario, rng) -> PlanningInstance:
    x = scenario.initial_uav_state.copy()
    x[:, :2] += rng.normal(0, 3000, (len(x), 2))
    x[:, 2] = rng.uniform(-np.pi, np.pi, len(x))
    m = scenario.target.initial_state + rng.normal(0, 20, 4)
    A = rng.normal(0, 1, (4, 4))
    return PlanningInstance(x, m, np.linalg.inv(np.diag(rng.uniform(5, 200, 4)) + A @ A.T))


class Pushed(RTIBackend):
    """The rti backend whose QP solver, after solving, moves the first command of the step
    ``excess`` beyond its upper bound ``1 - U`` (a solver returning an infeasible point without
    an error)."""

    def __init__(self, problem, excess, options=None):
        super().__init__(problem, {"codegen": False, **(options or {})})
        self.excess = excess
        solve = self._qps[0]

        def pushed() -> int:
            status = solve()
            self.du[0] = 1.0 - self.U[0] + self.excess
            return status
        self._qps[0] = pushed


def test_a_qp_step_beyond_its_bounds_is_a_failure_named_in_the_status(problem, scenario):
    inst = _instance(scenario, np.random.default_rng(1))
    sol = Pushed(problem, 0.25).solve(inst, WarmStart(problem.hold_plan(inst.uav_state)))
    assert not sol.success
    assert "outside its bounds" in sol.status and "0.25" in sol.status and "qrqp" in sol.status
    assert np.isnan(sol.plan).all()


def test_the_controller_flies_its_fallback_and_records_the_failed_step(problem, scenario):
    inst = _instance(scenario, np.random.default_rng(2))
    ctrl = NMPCController(problem, Pushed(problem, 1.0))
    u, stats = ctrl.compute(0.0, inst.uav_state, inst.target_mean, inst.target_information)
    assert stats.fallback and not stats.success and "outside its bounds" in stats.status
    assert np.all(u >= problem.control_lower) and np.all(u <= problem.control_upper)


@pytest.mark.parametrize("excess", [0.0, 0.5 * QP_BOX_TOL])
def test_an_excess_within_the_round_off_tolerance_is_reported_and_clipped_away(problem, scenario, excess):
    inst = _instance(scenario, np.random.default_rng(3))
    sol = Pushed(problem, excess).solve(inst, WarmStart(problem.hold_plan(inst.uav_state)))
    assert sol.success, sol.status
    assert sol.extra["qp_bound_violation"] == pytest.approx(excess, abs=1e-13)
    assert np.all(sol.plan >= problem.control_lower) and np.all(sol.plan <= problem.control_upper)


def test_just_beyond_the_tolerance_is_refused(problem, scenario):
    inst = _instance(scenario, np.random.default_rng(3))
    sol = Pushed(problem, 2 * QP_BOX_TOL).solve(inst, WarmStart(problem.hold_plan(inst.uav_state)))
    assert not sol.success and "outside its bounds" in sol.status


def test_the_prepared_feedback_step_is_checked_too(problem, scenario):
    inst = _instance(scenario, np.random.default_rng(4))
    warm = WarmStart(problem.hold_plan(inst.uav_state))
    backend = Pushed(problem, 0.5, {"prepare": True})
    backend.prepare(inst, warm)
    sol = backend.solve(inst, warm)
    assert not sol.success and "outside its bounds" in sol.status


@pytest.mark.parametrize("qpsol", ["qrqp", "daqp", "osqp", "hpipm"])
def test_every_qp_solver_keeps_its_steps_inside_their_bounds_over_a_sequence_of_instances(problem, scenario,
                                                                                          qpsol):
    """One backend solving several different instances in turn, as in a closed loop: every step is a
    success inside its bounds and, to the solvers' tolerances, the step of a fresh default backend.
    (hpipm, called again through the same CasADi buffer on a QP with other data, returned steps up
    to a whole range outside their bounds, which the plan's clip hid.)"""
    rng = np.random.default_rng(30)
    backend = make_backend("rti", problem, {"codegen": False, "qpsol": qpsol})
    for k in range(4):
        inst = _instance(scenario, rng)
        guess = WarmStart(problem.control_lower + rng.random((problem.horizon, 2, 2)) * problem.control_range)
        sol = backend.solve(inst, guess)
        ref = make_backend("rti", problem, {"codegen": False}).solve(inst, guess)
        assert sol.success and ref.success, (k, sol.status, ref.status)
        assert sol.extra["qp_bound_violation"] <= QP_BOX_TOL
        assert np.max(np.abs(sol.plan - ref.plan) / problem.control_range) < 5e-3, k
