"""The rti backend's globalization: Phi never increases, the recorded step size is the one taken,
Armijo's rule picks it, the no-decrease branch keeps the guess, and a step that swings a command
across more than half its range in one iteration lands where the QP put it."""
from __future__ import annotations

import numpy as np
import pytest

from uavtrack.ocp import prediction as pr
from uavtrack.ocp.backends.base import PlanningInstance, WarmStart
from uavtrack.ocp.backends.casadi.rti import RTIBackend
from uavtrack.sim.config.scenario import load_scenario
from uavtrack.sim.planners.nmpc import build_problem

STEPS = (1.0, 0.5, 0.25, 0.125, 0.0625)     # the step sizes the backtracking tries, in order
ARMIJO = 1e-4


class Recording(RTIBackend):
    """The rti backend, recording every QP step it computed (``U``, ``du``, ``g`` and Phi at the
    guess, scaled commands); ``turn`` replaces the QP's step by ``turn(U, du, g)`` before the line search."""

    def __init__(self, problem, options=None, turn=None):
        super().__init__(problem, {"codegen": False, **(options or {})})
        self.turn = turn
        self.steps: list[dict] = []

    def _solve_qps(self):
        error = super()._solve_qps()
        if error is None and self.turn is not None:
            self.du[:] = self.turn(self.U.copy(), self.du.copy(), self.g.copy())
        self.steps.append({"U": self.U.copy(), "du": self.du.copy(), "g": self.g.copy(), "phi0": float(self.phi[0])})
        return error


@pytest.fixture(scope="module")
def problem():
    return build_problem(load_scenario("examples/two_uavs.toml").planner_context("rti"))


@pytest.fixture(scope="module")
def scenario():
    return load_scenario("examples/two_uavs.toml")


def _instance(scenario, rng) -> PlanningInstance:
    x = scenario.initial_uav_state.copy()
    n = len(x)
    x[:, :2] += rng.normal(0, 3000, (n, 2))
    x[:, 2] = rng.uniform(-np.pi, np.pi, n)
    x[:, 3] = rng.uniform(90, 110, n)
    x[:, 4] = rng.uniform(-0.35, 0.35, n)
    m = scenario.target.initial_state + np.concatenate([rng.normal(0, 50, 1), rng.normal(0, 2, 1),
                                                        rng.normal(0, 50, 1), rng.normal(0, 2, 1)])
    A = rng.normal(0, 1, (4, 4))
    return PlanningInstance(x, m, np.linalg.inv(np.diag(rng.uniform(5, 200, 4)) + A @ A.T))


def _guesses(problem, rng):
    """A random plan inside the bounds, every command on its lower bound, every command on its upper."""
    shape = (problem.horizon, problem.n_uavs, 2)
    yield problem.control_lower + rng.random(shape) * problem.control_range
    yield np.broadcast_to(problem.control_lower, shape).copy()
    yield np.broadcast_to(problem.control_upper, shape).copy()


def _cases(problem, scenario, count=5, seed=30):
    rng = np.random.default_rng(seed)
    for _ in range(count):
        inst = _instance(scenario, rng)
        for guess in _guesses(problem, rng):
            yield inst, guess


def _physical(problem, U):
    """Scaled commands (UAV-major, stage, command) -> a plan (N, n, 2); u = c + h u_hat."""
    N, n = problem.horizon, problem.n_uavs
    c = 0.5 * (problem.control_lower + problem.control_upper)
    h = 0.5 * problem.control_range
    return c + h * np.transpose(np.asarray(U).reshape(n, N, 2), (1, 0, 2))


def _phi(problem, inst, norm, plan):
    return pr.normalized_objective(problem, inst.uav_state, plan, inst.target_mean, inst.target_information, norm)


def _phi_tol(phi0):
    """Round-off between the compiled and the numpy Phi (both sums of ~10 stage costs of size ~1e2, divided
    by a sigma of size ~1): far below the O(1) changes a wrong line search makes."""
    return 1e-7 * (1.0 + abs(phi0))


@pytest.mark.parametrize("options", [{}, {"hessian": "gauss-newton"}, {"hessian": "clipped"}, {"qpsol": "daqp"},
                                     {"iterations": 3}])
def test_a_step_never_makes_phi_worse_than_the_guess(problem, scenario, options):
    backend = Recording(problem, options)
    for inst, guess in _cases(problem, scenario):
        norm = pr.normalization(problem, inst.uav_state, inst.target_mean, inst.target_information)
        sol = backend.solve(inst, WarmStart(guess))
        assert sol.success, sol.status
        phi_guess = _phi(problem, inst, norm, guess)
        phi_plan = _phi(problem, inst, norm, sol.plan)
        assert phi_plan <= phi_guess + _phi_tol(phi_guess), (phi_plan, phi_guess, sol.extra["step_size"])
        assert sol.objective == pytest.approx(phi_plan, abs=_phi_tol(phi_plan))


def test_the_recorded_step_size_is_armijos_first_acceptable_one_and_the_plan_is_that_step(problem, scenario):
    backend = Recording(problem, {"hessian": "gauss-newton"})
    taken = set()
    for inst, guess in _cases(problem, scenario, count=8):
        norm = pr.normalization(problem, inst.uav_state, inst.target_mean, inst.target_information)
        backend.steps.clear()
        sol = backend.solve(inst, WarmStart(guess))
        (rec,) = backend.steps
        alpha = sol.extra["step_size"]
        assert alpha in STEPS or alpha == 0.0
        taken.add(alpha)
        U, du = rec["U"], rec["du"]
        np.testing.assert_allclose(sol.plan, _physical(problem, np.clip(U + alpha * du, -1.0, 1.0)),
                                   rtol=0, atol=1e-9 * problem.control_range.max())
        phi0 = rec["phi0"]
        slope = min(float(rec["g"] @ du), 0.0)
        tol = _phi_tol(phi0)
        for a in STEPS:
            phi_a = _phi(problem, inst, norm, _physical(problem, np.clip(U + a * du, -1.0, 1.0)))
            bound = phi0 + ARMIJO * a * slope
            if abs(phi_a - bound) <= tol:
                break                              # too close to the condition to tell which side: stop here
            if a > alpha:                          # a longer step was tried first and refused
                assert phi_a > bound, (a, alpha)
            elif a == alpha:                       # the step taken meets Armijo's condition
                assert phi_a < bound, (a, alpha)
                break
    assert 1.0 in taken and taken - {1.0}, taken   # the cases reach both the full and a shortened step


def test_without_a_decrease_along_the_step_the_guess_is_kept_with_step_size_zero(problem, scenario):
    """The QP's step reversed (an ascent direction): every trial raises Phi, the backtracking ends
    without a decrease, and the plan returned is the guess itself, at its own Phi."""
    for iterations in (1, 3):
        backend = Recording(problem, {"iterations": iterations}, turn=lambda U, du, g: np.clip(U - du, -1, 1) - U)
        rng = np.random.default_rng(7)
        for _ in range(4):
            inst = _instance(scenario, rng)
            guess = problem.control_lower + (0.2 + 0.6 * rng.random((problem.horizon, problem.n_uavs, 2))) \
                * problem.control_range
            norm = pr.normalization(problem, inst.uav_state, inst.target_mean, inst.target_information)
            backend.steps.clear()
            sol = backend.solve(inst, WarmStart(guess))
            rec = backend.steps[0]
            phi0 = _phi(problem, inst, norm, guess)
            for a in STEPS:                    # the constructed instance: no trial decreases Phi
                assert _phi(problem, inst, norm, _physical(problem, np.clip(rec["U"] + a * rec["du"], -1, 1))) \
                    > phi0 + _phi_tol(phi0)
            assert sol.success and sol.extra["step_size"] == 0.0
            np.testing.assert_allclose(sol.plan, guess, rtol=0, atol=1e-9 * problem.control_range.max())
            assert sol.objective == pytest.approx(phi0, abs=_phi_tol(phi0))


def test_a_step_that_decreases_phi_far_less_than_its_slope_promises_is_refused(problem, scenario):
    """Armijo's sufficient decrease, not any decrease: every command on its upper bound, the step a
    hundredth of the QP's plus a push outward on the commands whose gradient points outward (the
    clip of the plan takes the push away again). Phi falls at every trial, but by 1e-5 of what the
    slope g.du predicts: every trial is refused and the guess is kept."""
    def turn(U, du, g):
        inward = 0.01 * (np.clip(U + du, -1.0, 1.0) - U)
        outward = (U >= 1.0) & (g < 0)
        push = 1e5 * abs(g @ inward) / abs(g[outward].sum())
        return inward + np.where(outward, push, 0.0)

    backend = Recording(problem, turn=turn)
    inst = _instance(scenario, np.random.default_rng(5))
    upper = np.broadcast_to(problem.control_upper, (problem.horizon, problem.n_uavs, 2)).copy()
    norm = pr.normalization(problem, inst.uav_state, inst.target_mean, inst.target_information)
    sol = backend.solve(inst, WarmStart(upper))
    (rec,) = backend.steps
    phi0 = _phi(problem, inst, norm, upper)
    for a in STEPS:                           # the constructed step: a decrease at every trial
        assert _phi(problem, inst, norm, _physical(problem, np.clip(rec["U"] + a * rec["du"], -1, 1))) \
            < phi0 - 1e3 * _phi_tol(phi0)
    assert sol.extra["step_size"] == 0.0
    np.testing.assert_allclose(sol.plan, upper, rtol=0, atol=1e-9 * problem.control_range.max())


def test_without_line_search_the_full_step_is_taken_even_when_it_raises_phi(problem, scenario):
    backend = Recording(problem, {"line_search": False}, turn=lambda U, du, g: np.clip(U - du, -1, 1) - U)
    inst = _instance(scenario, np.random.default_rng(7))
    guess = 0.5 * (problem.control_lower + problem.control_upper) + np.zeros((problem.horizon, problem.n_uavs, 2))
    norm = pr.normalization(problem, inst.uav_state, inst.target_mean, inst.target_information)
    sol = backend.solve(inst, WarmStart(guess))
    (rec,) = backend.steps
    assert sol.extra["step_size"] == 1.0
    np.testing.assert_allclose(sol.plan, _physical(problem, np.clip(rec["U"] + rec["du"], -1, 1)), rtol=0, atol=1e-9)
    assert _phi(problem, inst, norm, sol.plan) > _phi(problem, inst, norm, guess)


def test_a_step_across_more_than_half_the_range_lands_on_the_far_bound(problem, scenario):
    """Every command on its lower bound, the step sent to the upper bound (du = 2 in scaled units, the
    whole range): the plan is the upper bound itself. A clip of the step rather than of the plan
    would stop every command at the middle of its range."""
    backend = Recording(problem, {"line_search": False}, turn=lambda U, du, g: 1.0 - U)
    lower = np.broadcast_to(problem.control_lower, (problem.horizon, problem.n_uavs, 2)).copy()
    sol = backend.solve(_instance(scenario, np.random.default_rng(3)), WarmStart(lower))
    assert np.max(backend.steps[0]["du"]) == pytest.approx(2.0)
    np.testing.assert_allclose(sol.plan, np.broadcast_to(problem.control_upper, sol.plan.shape), rtol=0, atol=1e-12)


def test_qp_steps_of_more_than_half_the_range_are_taken_whole(problem, scenario):
    """On the seeded cases, guesses on a bound give QP steps that swing some command across more
    than half its range; where the full step is accepted, the plan moved by exactly that much."""
    backend = Recording(problem)
    swings = 0
    for inst, guess in _cases(problem, scenario):
        backend.steps.clear()
        sol = backend.solve(inst, WarmStart(guess))
        du = backend.steps[0]["du"]
        if sol.extra["step_size"] == 1.0 and np.max(np.abs(du)) > 1.0:
            swings += 1
            moved = np.max(np.abs(sol.plan - guess) / problem.control_range)
            # |du| > 1 in scaled units is more than half the range in physical units
            assert moved == pytest.approx(0.5 * np.max(np.abs(np.clip(backend.steps[0]["U"] + du, -1, 1)
                                                               - backend.steps[0]["U"])), abs=1e-9)
            assert moved > 0.5
    assert swings >= 3, swings


def test_a_step_that_raises_phi_is_refused_however_steep_its_slope(problem, scenario):
    """The slope enters Armijo's condition only when it is a descent slope: a step whose g.du is
    positive (here a small real ascent inward, beside a push outward on the commands whose
    gradient is positive, which the clip of the plan takes away again) may not raise Phi at all."""
    def turn(U, du, g):
        inward = np.where(g < 0, -1e-3, 0.0)          # from the upper bound, down where Phi then rises
        outward = (U >= 1.0) & (g > 0)
        return inward + np.where(outward, 1e5 * abs(g @ inward) / abs(g[outward].sum()), 0.0)

    backend = Recording(problem, turn=turn)
    inst = _instance(scenario, np.random.default_rng(5))
    upper = np.broadcast_to(problem.control_upper, (problem.horizon, problem.n_uavs, 2)).copy()
    norm = pr.normalization(problem, inst.uav_state, inst.target_mean, inst.target_information)
    sol = backend.solve(inst, WarmStart(upper))
    (rec,) = backend.steps
    assert rec["g"] @ rec["du"] > 0
    phi0 = _phi(problem, inst, norm, upper)
    assert _phi(problem, inst, norm, _physical(problem, np.clip(rec["U"] + rec["du"], -1, 1))) > phi0 + _phi_tol(phi0)
    assert sol.extra["step_size"] == 0.0
    np.testing.assert_allclose(sol.plan, upper, rtol=0, atol=1e-9 * problem.control_range.max())


def test_the_prepared_feedback_step_is_clipped_to_the_bounds(problem, scenario):
    """The feedback phase of ``prepare`` takes the prepared QP's full step; a step that leaves the
    bounds (here 1.5 in scaled units, half a range beyond the upper bound) ends on the bound."""
    backend = Recording(problem, {"prepare": True, "line_search": False}, turn=lambda U, du, g: 1.5 - U)
    inst = _instance(scenario, np.random.default_rng(6))
    warm = WarmStart(problem.hold_plan(inst.uav_state))
    backend.prepare(inst, warm)
    sol = backend.solve(inst, warm)
    assert sol.status == "rti (prepared)"
    np.testing.assert_allclose(sol.plan, np.broadcast_to(problem.control_upper, sol.plan.shape), rtol=0, atol=1e-12)
    # and the objective reported is Phi of that plan, not of the step beyond the bounds
    norm = pr.normalization(problem, inst.uav_state, inst.target_mean, inst.target_information)
    phi = _phi(problem, inst, norm, sol.plan)
    assert sol.objective == pytest.approx(phi, abs=_phi_tol(phi))
