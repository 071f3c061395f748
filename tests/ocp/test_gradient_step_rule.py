"""The gradient backend's step rule, checked try by try: the lowest cost seen is kept and returned,
Delta shrinks by alpha exactly at the tries that do not lower it, the search stops at the first
Delta below epsilon, and every try moves each command by Delta times its range (sign direction)."""
from __future__ import annotations

import math

import numpy as np
import pytest

import uavtrack.ocp.backends.gradient.solver as gradient_module
from uavtrack.ocp.backends import WarmStart
from uavtrack.ocp.backends.gradient.solver import GradientBackend, PenalizedCost
from tests.ocp.test_gradient_backend import make_problem, random_instance


class Tries:
    """Every plan the step rule evaluates, with its cost, in order (a spy on PenalizedCost)."""

    def __init__(self, monkeypatch):
        self.plans: list[np.ndarray] = []
        self.costs: list[float] = []
        cost, costs = PenalizedCost.cost, PenalizedCost.costs

        def spy_cost(ev, plan):
            c, fwd = cost(ev, plan)
            self.plans.append(np.array(plan, dtype=float))
            self.costs.append(float(c))
            return c, fwd

        def spy_costs(ev, plans):
            cs, fwd = costs(ev, plans)
            self.plans.extend(np.array(p, dtype=float) for p in plans)
            self.costs.extend(float(c) for c in cs)
            return cs, fwd

        monkeypatch.setattr(PenalizedCost, "cost", spy_cost)
        monkeypatch.setattr(PenalizedCost, "costs", spy_costs)

    def clear(self):
        self.plans.clear()
        self.costs.clear()


@pytest.fixture()
def tries(monkeypatch):
    monkeypatch.setattr(gradient_module, "_BATCH", 1)      # one try per evaluation: the sequential rule
    return Tries(monkeypatch)


def _check_rule(sol, tries, s, n_counted):
    """The step rule's bookkeeping over the first ``n_counted`` tries: J_min and the failures."""
    costs = tries.costs[:n_counted]
    best, failures = costs[0], 0
    for c in costs[1:]:
        if c < best:
            best = c
        else:
            failures += 1
    assert sol.extra["cost"] == best                                 # J_min kept and reported
    assert sol.extra["final_step"] == pytest.approx(s["step"] * s["alpha"] ** failures, rel=1e-12)
    return best, failures


@pytest.mark.parametrize("options", [{}, {"direction": "scaled"}, {"gradient": "paper"}])
def test_normalized_rule_keeps_the_lowest_cost_and_shrinks_delta_only_on_a_failed_try(two_uavs, tries, options):
    problem = make_problem(two_uavs)
    backend = GradientBackend(problem, options)
    s = backend.settings.model_dump()
    rng = np.random.default_rng(31)
    for _ in range(3):
        inst, plan0 = random_instance(problem, rng)
        plan0 = np.clip(plan0, problem.control_lower, problem.control_upper)
        tries.clear()
        sol = backend.solve(inst, WarmStart(plan0))
        assert sol.status == "step_below_epsilon", sol.status
        assert sol.iterations == len(tries.costs)
        best, failures = _check_rule(sol, tries, s, sol.iterations)
        assert failures >= 1 and best < tries.costs[0]
        # stops at the first Delta below epsilon
        assert sol.extra["final_step"] < s["epsilon"] <= sol.extra["final_step"] / s["alpha"]
        # the plan returned is the one that reached J_min
        k = tries.costs.index(best, 0, sol.iterations)
        np.testing.assert_array_equal(sol.plan, tries.plans[k])
        ev = PenalizedCost(backend, inst)
        assert ev.cost(sol.plan)[0] == pytest.approx(best, rel=1e-12, abs=1e-12)


def test_each_try_moves_every_free_command_by_delta_times_its_range(two_uavs, tries):
    """The sign direction: a try is ``best - Delta * range * sign(g)``; with Delta replayed from the
    failures so far, every command of every try has moved by exactly Delta of its range, or not at
    all (a command on a bound whose descent points outward is frozen)."""
    problem = make_problem(two_uavs)
    backend = GradientBackend(problem)
    s = backend.settings
    inst, plan0 = random_instance(problem, np.random.default_rng(32))
    plan0 = np.clip(plan0, problem.control_lower, problem.control_upper)
    sol = backend.solve(inst, WarmStart(plan0))
    best, best_cost, delta = tries.plans[0], tries.costs[0], s.step
    for plan, c in zip(tries.plans[1:sol.iterations], tries.costs[1:sol.iterations]):
        moved = np.abs(plan - best) / problem.control_range
        assert np.all(np.isclose(moved, delta, rtol=1e-9, atol=0) | (moved == 0)), (delta, moved)
        assert np.any(moved > 0)
        if c < best_cost:
            best, best_cost = plan, c
        else:
            delta *= s.alpha
    assert delta == pytest.approx(sol.extra["final_step"], rel=1e-12)


def test_literal_rule_shrinks_delta_on_every_evaluation_that_does_not_lower_j_min(two_uavs, tries):
    """Table 1 as written, from the hold plan with a step small enough that some tries succeed."""
    problem = make_problem(two_uavs, objective="logdet")
    backend = GradientBackend(problem, {"scaling": "literal", "step": 1e-3, "epsilon": 2e-5})
    s = backend.settings.model_dump()
    inst, _ = random_instance(problem, np.random.default_rng(33))
    sol = backend.solve(inst, WarmStart(problem.hold_plan(inst.uav_state)))
    assert sol.status == "step_below_epsilon"
    assert sol.iterations == len(tries.costs)
    best, failures, successes = math.inf, 0, 0
    for c in tries.costs:                 # the first evaluation always lowers J_min (from inf)
        if c < best:
            best, successes = c, successes + 1
        else:
            failures += 1
    assert successes >= 3 and failures >= 3, (successes, failures)
    assert sol.extra["cost"] == best
    assert sol.extra["final_step"] == pytest.approx(s["step"] * s["alpha"] ** failures, rel=1e-12)
    assert sol.extra["final_step"] < s["epsilon"] <= sol.extra["final_step"] / s["alpha"]
    np.testing.assert_array_equal(sol.plan, tries.plans[tries.costs.index(best)])


def test_with_batched_tries_the_reported_cost_is_the_cost_of_the_plan_returned(two_uavs):
    """Eight step sizes per forward pass after a failure: the first improving one is taken, with its
    own cost (not that of the batch's first try)."""
    problem = make_problem(two_uavs)
    backend = GradientBackend(problem)
    rng = np.random.default_rng(35)
    for _ in range(3):
        inst, plan0 = random_instance(problem, rng)
        sol = backend.solve(inst, WarmStart(plan0))
        ev = PenalizedCost(backend, inst)
        assert sol.extra["cost"] == pytest.approx(ev.cost(sol.plan)[0], rel=1e-12, abs=1e-12)
        assert sol.extra["cost"] < ev.cost(plan0)[0]


def test_a_start_with_an_undefined_cost_is_returned_as_it_is(two_uavs, monkeypatch):
    problem = make_problem(two_uavs)
    backend = GradientBackend(problem)
    inst, plan0 = random_instance(problem, np.random.default_rng(34))
    monkeypatch.setattr(PenalizedCost, "cost", lambda ev, plan: (math.inf, None))
    monkeypatch.setattr(PenalizedCost, "costs", lambda ev, plans: (np.full(len(plans), math.inf), None))
    sol = backend.solve(inst, WarmStart(plan0))
    assert sol.status == "undefined_cost" and not sol.success and sol.iterations == 1
    np.testing.assert_array_equal(sol.plan, plan0)


@pytest.mark.parametrize("options", [{}, {"scaling": "literal"}])
def test_a_vanishing_gradient_ends_the_search_at_once_as_a_success(two_uavs, monkeypatch, options):
    problem = make_problem(two_uavs)
    backend = GradientBackend(problem, options)
    inst, plan0 = random_instance(problem, np.random.default_rng(36))
    plan0 = np.clip(plan0, problem.control_lower, problem.control_upper)
    monkeypatch.setattr(PenalizedCost, "gradient", lambda ev, plan, fwd: np.zeros(plan0.shape))
    sol = backend.solve(inst, WarmStart(plan0))
    assert sol.status == "zero_gradient" and sol.success and sol.iterations == 1
    np.testing.assert_array_equal(sol.plan, plan0)


def test_a_batch_whose_forward_pass_fails_is_costed_plan_by_plan_with_the_same_outcome(two_uavs, monkeypatch):
    problem = make_problem(two_uavs)
    backend = GradientBackend(problem)
    inst, plan0 = random_instance(problem, np.random.default_rng(37))
    want = backend.solve(inst, WarmStart(plan0))
    forward = backend.model.forward

    def batch_fails(ctx, plans):
        if np.ndim(plans) == 4:
            raise np.linalg.LinAlgError("batch")
        return forward(ctx, plans)

    monkeypatch.setattr(backend.model, "forward", batch_fails)
    got = backend.solve(inst, WarmStart(plan0))
    assert got.iterations == want.iterations and got.status == want.status
    np.testing.assert_allclose(got.plan, want.plan, rtol=0, atol=1e-9)


def test_after_an_undefined_cost_the_literal_rule_steps_again_from_the_best_plan(two_uavs, monkeypatch):
    """Table 1 with a cost that cannot be evaluated at the third iterate: Delta shrinks, and the next
    try is the best plan stepped along the best plan's gradient with the smaller Delta."""
    problem = make_problem(two_uavs, objective="logdet")
    backend = GradientBackend(problem, {"scaling": "literal", "step": 1e-3, "epsilon": 2e-5, "max_iterations": 6})
    s = backend.settings
    inst, _ = random_instance(problem, np.random.default_rng(33))
    plans, grads = [], {}
    cost, gradient = PenalizedCost.cost, PenalizedCost.gradient

    def spy_cost(ev, plan):
        plans.append(np.array(plan))
        return (math.inf, None) if len(plans) == 3 else cost(ev, plan)

    def spy_gradient(ev, plan, fwd):
        g = gradient(ev, plan, fwd)
        grads[len(plans)] = g
        return g

    monkeypatch.setattr(PenalizedCost, "cost", spy_cost)
    monkeypatch.setattr(PenalizedCost, "gradient", spy_gradient)
    sol = backend.solve(inst, WarmStart(problem.hold_plan(inst.uav_state)))
    assert sol.status == "max_iterations" and len(plans) == 6
    # tries 1 and 2 lowered J_min (checked: the start's gradient steps from it), try 3 undefined
    np.testing.assert_allclose(plans[1], plans[0] - s.step * grads[1], rtol=0, atol=1e-12)
    np.testing.assert_allclose(plans[3], plans[1] - s.step * s.alpha * grads[2], rtol=0, atol=1e-12)
