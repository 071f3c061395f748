"""The costate model's pieces on their own: shapes, the forward pass's matrices, the information
adjoint against finite differences of the objective, and batches of plans.

The gradient as a whole is checked against CasADi's AD in ``test_gradient_backend.py``; these tests
look at what that comparison cannot see: the parts of the forward pass the gradient does not read,
the adjoint of every sample's information matrix (the gradient reads only some of it), and batched
plans, which the backend's line search evaluates.
"""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from uavtrack.ocp.backends.gradient.costate import CostateModel
from uavtrack.ocp.problem import NMPCSettings, TrackingProblem


@pytest.fixture(scope="module")
def scenario(two_uavs):
    return two_uavs


def make_problem(scenario, **settings) -> TrackingProblem:
    return TrackingProblem.build(scenario.Ts, scenario.uav_params, scenario.sensors, scenario.target_model,
                                 NMPCSettings(**settings))


def instance(problem: TrackingProblem, seed: int):
    """UAVs 2-6 km from a target at (5000, 3000) m, a random SPD information matrix, a random plan."""
    rng = np.random.default_rng(seed)
    n = problem.n_uavs
    target = np.array([5000.0, 8.0, 3000.0, -2.0])
    x = np.empty((n, 5))
    x[:, :2] = target[[0, 2]] + rng.uniform(2000, 6000, size=(n, 2)) * rng.choice([-1, 1], size=(n, 2))
    x[:, 2] = rng.uniform(-np.pi, np.pi, n)
    x[:, 3] = rng.uniform(92, 108, n)
    x[:, 4] = rng.uniform(-0.3, 0.3, n)
    A = rng.normal(size=(4, 4))
    Y = A @ A.T * 1e-3 + np.diag([1e-2, 1e-1, 1e-2, 1e-1])
    lo, hi = problem.control_lower, problem.control_upper
    plan = rng.uniform(lo, hi, size=(problem.horizon, n, 2))
    return x, target, Y, plan


def stage_cost(objective: str, Y: np.ndarray) -> float:
    """L(Y) written out: -log det Y, -det Y or tr(Y^-1) (eq. 17-19)."""
    if objective == "logdet":
        return -float(np.log(np.linalg.det(Y)))
    if objective == "det":
        return -float(np.linalg.det(Y))
    return float(np.trace(np.linalg.inv(Y)))


def objective_from(problem: TrackingProblem, Y: np.ndarray, gains: np.ndarray, j: int) -> float:
    """J with Y_j replaced by ``Y`` and the later samples predicted from it (eq. 7 and 12, the
    measurement gains G_k of the later samples held as they are: they depend on the UAVs only)."""
    F, Q = problem.target_model.F, problem.target_model.Q
    J, Yk = stage_cost(problem.objective, Y), Y
    for k in range(j + 1, len(gains)):
        Yk = np.linalg.inv(F @ np.linalg.inv(Yk) @ F.T + Q) + gains[k]
        J += stage_cost(problem.objective, Yk)
    return J


def forward_at(scenario, seed: int, **settings):
    """(problem, model, context, forward pass) of :func:`instance` ``seed``."""
    problem = make_problem(scenario, **settings)
    model = CostateModel(problem)
    x, m, Y, plan = instance(problem, seed)
    ctx = model.prepare(x, m, Y)
    return problem, model, ctx, model.forward(ctx, plan)


def assert_exactly_symmetric(fwd) -> None:
    for name in ("information", "predicted", "covariance"):
        A = getattr(fwd, name)
        assert np.array_equal(A, np.swapaxes(A, -1, -2)), name


def test_the_forward_pass_is_a_value_that_cannot_be_changed(scenario):
    problem, model, ctx, fwd = forward_at(scenario, 1)
    with pytest.raises(dataclasses.FrozenInstanceError):
        fwd.J = 0.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        ctx.P0 = np.eye(4)


@pytest.mark.parametrize("change", [(1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1)])
def test_a_plan_of_any_other_shape_is_refused(scenario, change):
    problem = make_problem(scenario)
    model = CostateModel(problem)
    x, m, Y, _ = instance(problem, 1)
    shape = tuple(a + b for a, b in zip((problem.horizon, problem.n_uavs, 2), change))
    with pytest.raises(ValueError, match=r"plan must have shape \(\.\.\., 9, 2, 2\)"):
        model.forward(model.prepare(x, m, Y), np.full(shape, 95.0))


def test_the_forward_pass_starts_from_the_prior_covariance_and_its_matrices_are_exactly_symmetric(scenario):
    problem = make_problem(scenario)
    model = CostateModel(problem)
    x, m, Y, plan = instance(problem, 2)
    fwd = model.forward(model.prepare(x, m, Y), plan)
    P0 = np.linalg.inv(Y)
    np.testing.assert_allclose(fwd.covariance[0], P0, rtol=1e-12, atol=0)
    assert_exactly_symmetric(fwd)
    # each covariance is the inverse of its information matrix, each prediction eq. (7) of the one before
    F, Q = problem.target_model.F, problem.target_model.Q
    for j in range(problem.n_samples):
        np.testing.assert_allclose(fwd.covariance[j + 1] @ fwd.information[j], np.eye(4), rtol=0, atol=1e-9)
        Yp = np.linalg.inv(F @ fwd.covariance[j] @ F.T + Q)
        np.testing.assert_allclose(fwd.predicted[j], Yp, rtol=1e-9, atol=0)


@pytest.mark.parametrize("objective", ["logdet", "det", "trace"])
def test_the_information_adjoint_is_the_total_derivative_of_the_objective_for_every_sample(scenario, objective):
    """<Lambda_j, E> = dJ/deps of J(Y_j + eps E) by central differences, for j = 1..S and random
    symmetric directions E; the later samples are predicted from the perturbed Y_j."""
    problem, model, _, fwd = forward_at(scenario, 3, objective=objective)
    lam = model.information_adjoint(fwd, "exact")
    gains = fwd.information - fwd.predicted
    rng = np.random.default_rng(4)
    for j in range(problem.n_samples):
        E = rng.normal(size=(4, 4))
        E = 0.5 * (E + E.T) * np.sqrt(np.outer(np.diag(fwd.information[j]), np.diag(fwd.information[j])))
        h = 1e-5
        fd = (objective_from(problem, fwd.information[j] + h * E, gains, j)
              - objective_from(problem, fwd.information[j] - h * E, gains, j)) / (2 * h)
        assert float(np.sum(lam[j] * E)) == pytest.approx(fd, rel=1e-5), j
    # the stage-wise ("paper") adjoint is each stage's own derivative: no later sample's share
    np.testing.assert_array_equal(model.information_adjoint(fwd, "paper"), fwd.stage_derivative)


@pytest.mark.parametrize("mode", ["exact", "paper"])
@pytest.mark.parametrize("stage_span", [1, 3])
def test_a_batch_of_plans_gives_each_plans_adjoint_and_gradient(scenario, mode, stage_span):
    problem = make_problem(scenario, stage_span=stage_span, horizon=9 // stage_span)
    model = CostateModel(problem)
    x, m, Y, _ = instance(problem, 5)
    ctx = model.prepare(x, m, Y)
    plans = np.stack([instance(problem, 6 + b)[3] for b in range(3)])       # a batch of 3 (not 2, 4 or S)
    batch = model.forward(ctx, plans)
    lam = model.information_adjoint(batch, mode)
    grad = model.gradient(ctx, batch, mode)
    assert lam.shape == (3, problem.n_samples, 4, 4) and grad.shape == plans.shape
    assert_exactly_symmetric(batch)
    for b in range(3):
        single = model.forward(ctx, plans[b])
        np.testing.assert_allclose(lam[b], model.information_adjoint(single, mode), rtol=1e-12, atol=0)
        np.testing.assert_allclose(grad[b], model.gradient(ctx, single, mode), rtol=1e-10,
                                   atol=1e-12 * np.max(np.abs(grad[b])))
        np.testing.assert_allclose(batch.select(b).J, single.J, rtol=1e-13)


@pytest.mark.parametrize("mode", ["adjoint", "total", "Exact", ""])
def test_an_unknown_gradient_mode_is_refused_naming_the_allowed_ones(scenario, mode):
    """Modes that sort before and after both known ones, and a case variant."""
    problem, model, ctx, fwd = forward_at(scenario, 7)
    with pytest.raises(ValueError, match=f"gradient mode '{mode}' is unknown; allowed: paper, exact"):
        model.gradient(ctx, fwd, mode)


def test_a_mode_spelled_in_a_string_built_at_run_time_is_the_same_mode(scenario):
    """Modes are compared by value: a string read from a file is not the literal's object."""
    problem, model, ctx, fwd = forward_at(scenario, 8)
    for mode in ("exact", "paper"):
        built = "".join(list(mode))
        assert built == mode and built is not mode
        np.testing.assert_array_equal(model.gradient(ctx, fwd, built), model.gradient(ctx, fwd, mode))


def test_an_information_matrix_that_is_not_positive_definite_stops_the_logdet_objective(scenario):
    """-log det Y is defined only for positive-definite Y: a prediction from an indefinite prior
    raises instead of returning the log of |det Y|."""
    problem = make_problem(scenario, objective="logdet")
    model = CostateModel(problem)
    x, m, _, plan = instance(problem, 9)
    Y = np.diag([1e-2, 1e-1, -1e-2, 1e-1])                       # det < 0
    with pytest.raises(FloatingPointError, match="lost positive definiteness"):
        model.forward(model.prepare(x, m, Y), plan)
