"""The paper's penalty-gradient backend: costate gradients, step rule, options, optimality, closed loop."""
from __future__ import annotations

from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from uavtrack.estimation.sensors import SensorModel
from uavtrack.ocp import prediction
from uavtrack.ocp.backends import PlanningInstance, WarmStart, available_backends, make_backend
from uavtrack.ocp.backends.gradient.solver import GradientBackend, PenalizedCost, bound_violation
from uavtrack.ocp.backends.gradient.costate import CostateModel
from uavtrack.ocp.backends.gradient.information_gradient import position_information_gradient
from uavtrack.ocp.problem import NMPCSettings, TrackingProblem
from uavtrack.ocp.reference import lbfgsb_reference
from uavtrack.ocp.uav_model import euler_step
from uavtrack.core.errors import ConfigError
from uavtrack.sim.closed_loop.runner import build_controller
from uavtrack.sim.closed_loop.runner import run_closed_loop
from tests import paper

BENCH_TIMES = (0.0, 50.0, 120.0, 200.0)        # s: instances taken from a cruise closed loop
EXAMPLES = Path(__file__).resolve().parents[2] / "examples"


# ------------------------------------------------------------------ helpers
def make_problem(scenario, **settings) -> TrackingProblem:
    return TrackingProblem.build(scenario.Ts, scenario.uav_params, scenario.sensors, scenario.target_model,
                                 NMPCSettings(**settings))


def instance_at(result, scenario, t: float) -> PlanningInstance:
    k = int(round(t / scenario.Ts))
    return PlanningInstance(result["uav_state"][k], result["target_estimate"][k],
                            result["target_information"][k])


@pytest.fixture(scope="module")
def scenario(two_uavs):
    return two_uavs


@pytest.fixture(scope="module")
def cruise_run(scenario):
    return run_closed_loop(scenario, build_controller(scenario, "cruise"), duration=max(BENCH_TIMES) + 1.0)


@pytest.fixture(scope="module")
def instances(scenario, cruise_run):
    return [instance_at(cruise_run, scenario, t) for t in BENCH_TIMES]


def random_instance(problem: TrackingProblem, rng: np.random.Generator) -> tuple[PlanningInstance, np.ndarray]:
    """UAVs a few km from the target in random poses, a random SPD information matrix and a random plan
    (partly outside the bounds), so that every term of the gradient is exercised."""
    n = problem.n_uavs
    target = np.array([5000.0, 8.0, 3000.0, -2.0])
    x = np.empty((n, 5))
    x[:, :2] = target[[0, 2]] + rng.uniform(-4000, 4000, size=(n, 2))
    x[:, 2] = rng.uniform(-np.pi, np.pi, n)
    x[:, 3] = rng.uniform(92, 108, n)
    x[:, 4] = rng.uniform(-0.3, 0.3, n)
    A = rng.normal(size=(4, 4))
    Y = A @ A.T * 1e-3 + np.diag([1e-2, 1e-1, 1e-2, 1e-1])
    lo, hi = problem.control_lower, problem.control_upper
    plan = rng.uniform(lo - 0.2 * (hi - lo), hi + 0.2 * (hi - lo), size=(problem.horizon, n, 2))
    return PlanningInstance(x, target, Y), plan


def casadi_objective(problem: TrackingProblem, inst: PlanningInstance, fixed_predicted=None):
    """The raw objective J(U) as a CasADi SX function built from the same model functions (eq. 3, 7, 9, 12).

    ``fixed_predicted``: (S, 4, 4) numbers to use for Ypred_j instead of eq. (7) (the paper's
    stage-wise view, in which Y_j depends on stage j's UAV positions only).
    Returns a Function U (N*n*2, plan.ravel() order) -> (J, dJ/dU).
    """
    N, n, S, span = problem.horizon, problem.n_uavs, problem.n_samples, problem.stage_span
    U = ca.SX.sym("U", N * n * 2)
    F, Q = problem.target_model.F, problem.target_model.Q
    xs = [ca.DM(x) for x in inst.uav_state]
    m = np.asarray(inst.target_mean, dtype=float)
    Y = ca.DM(inst.target_information)
    J = 0
    for j in range(S):
        stage = j // span
        for i in range(n):
            k = (stage * n + i) * 2
            xs[i] = euler_step(xs[i], U[k:k + 2], problem.Ts, problem.tau_v[i], problem.tau_w[i])
        m = F @ m
        Yp = ca.inv(ca.DM(F) @ ca.inv(Y) @ ca.DM(F.T) + ca.DM(Q)) if fixed_predicted is None \
            else ca.DM(fixed_predicted[j])
        G = ca.SX.zeros(4, 4)
        for i, sensor in enumerate(problem.sensors):
            ixx, ixy, iyy = sensor.position_information(m[0], m[2], xs[i][0], xs[i][1])
            G[0, 0] += ixx
            G[0, 2] += ixy
            G[2, 0] += ixy
            G[2, 2] += iyy
        Y = Yp + G
        if problem.objective == "logdet":
            J += -ca.log(ca.det(Y))
        elif problem.objective == "det":
            J += -ca.det(Y)
        else:
            J += ca.trace(ca.inv(Y))
    return ca.Function("J", [U], [J, ca.gradient(J, U)])


def rel_err(a, b) -> float:
    return float(np.linalg.norm(np.ravel(a) - np.ravel(b)) / np.linalg.norm(np.ravel(b)))


def reference_optimum(problem, inst, starts) -> float:
    """Phi at the best bound-constrained L-BFGS-B solution from several starts (independent of the
    backend's iteration; it shares only the checked costate gradient)."""
    return lbfgsb_reference(problem, inst, starts)[0]


# ------------------------------------------------------- hand derivatives
@pytest.mark.parametrize("kind", ["range_bearing", "range", "bearing"])
def test_position_information_gradient_matches_casadi_ad(kind):
    sensor = SensorModel(kind=kind, sigma_range=20.0, sigma_bearing_deg=0.3, min_range=50.0)
    tx, ty, ux, uy = (ca.SX.sym(s) for s in ("tx", "ty", "ux", "uy"))
    info = ca.vertcat(*sensor.position_information(tx, ty, ux, uy))
    jac = ca.Function("info_jacobian", [tx, ty, ux, uy], [ca.jacobian(info, ca.vertcat(ux, uy))])
    rng = np.random.default_rng(1)
    pts = [(rng.uniform(-1e5, 1e5, 2), rng.uniform(-1e5, 1e5, 2)) for _ in range(20)]
    pts += [(np.array([10.0, -20.0]), np.array([40.0, 0.0]))]     # inside the min_range floor: derivative 0
    for t, u in pts:
        hand = position_information_gradient(sensor, t[0], t[1], u[0], u[1])
        ad = np.array(jac(t[0], t[1], u[0], u[1]))
        assert hand.shape == (3, 2)
        scale = max(np.max(np.abs(ad)), 1e-300)
        assert np.max(np.abs(hand - ad)) <= 1e-10 * scale
    # broadcasting: a (3, 4) grid in one call equals the pointwise values
    T = rng.uniform(-1e4, 1e4, size=(3, 4, 2))
    P = rng.uniform(-1e4, 1e4, size=(3, 4, 2))
    grid = position_information_gradient(sensor, T[..., 0], T[..., 1], P[..., 0], P[..., 1])
    assert grid.shape == (3, 4, 3, 2)
    assert np.allclose(grid[2, 1], position_information_gradient(sensor, *T[2, 1], *P[2, 1]), rtol=1e-14)


@pytest.mark.parametrize("objective", ["logdet", "det", "trace"])
@pytest.mark.parametrize("stage_span", [1, 2])
def test_vectorized_forward_matches_reference_prediction(scenario, objective, stage_span):
    problem = make_problem(scenario, objective=objective, stage_span=stage_span)
    rng = np.random.default_rng(2)
    inst, plan = random_instance(problem, rng)
    model = CostateModel(problem)
    ctx = model.prepare(inst.uav_state, inst.target_mean, inst.target_information)
    fwd = model.forward(ctx, plan)
    ref = prediction.predict(problem, inst.uav_state, plan, inst.target_mean, inst.target_information)
    assert np.allclose(fwd.uav_state, ref.uav_state, rtol=0, atol=1e-9)
    assert np.max(np.abs(fwd.information - ref.information[1:])) <= 1e-10 * np.max(np.abs(ref.information))
    assert np.allclose(fwd.stage_cost, ref.stage_cost, rtol=1e-10, atol=1e-300)
    # a batch of plans equals the plans one by one
    plans = np.stack([plan, problem.cruise_plan(), problem.hold_plan(inst.uav_state)])
    batch = model.forward(ctx, plans)
    for b in range(3):
        assert np.allclose(batch.J[b], model.forward(ctx, plans[b]).J, rtol=1e-13)


@pytest.mark.parametrize("objective", ["logdet", "det", "trace"])
@pytest.mark.parametrize("stage_span", [1, 2])
def test_exact_costate_gradient_matches_casadi_ad(scenario, objective, stage_span):
    problem = make_problem(scenario, objective=objective, stage_span=stage_span)
    model = CostateModel(problem)
    rng = np.random.default_rng(3)
    for _ in range(3):
        inst, plan = random_instance(problem, rng)
        ctx = model.prepare(inst.uav_state, inst.target_mean, inst.target_information)
        fwd = model.forward(ctx, plan)
        J_ad, g_ad = casadi_objective(problem, inst)(plan.ravel())
        assert float(fwd.J) == pytest.approx(float(J_ad), rel=1e-9)
        g = model.gradient(ctx, fwd, "exact")
        assert rel_err(g, np.array(g_ad).ravel()) < 1e-6


def test_costate_gradient_matches_casadi_ad_with_lags_other_than_the_sample_time(scenario):
    """With Table 2's lags (tau_v = tau_w = Ts = 0.5 s) the control entries of df/du, Ts / tau, are 1,
    so a missing factor there cannot show above; here every UAV has its own lags."""
    uavs = [p.model_copy(update={"tau_v": 0.8 + 0.3 * i, "tau_w": 1.5 - 0.4 * i})
            for i, p in enumerate(scenario.uav_params)]
    problem = TrackingProblem.build(scenario.Ts, uavs, scenario.sensors, scenario.target_model, NMPCSettings())
    assert not np.allclose(problem.Ts / problem.tau_v, 1.0) and not np.allclose(problem.Ts / problem.tau_w, 1.0)
    model = CostateModel(problem)
    rng = np.random.default_rng(5)
    for _ in range(2):
        inst, plan = random_instance(problem, rng)
        ctx = model.prepare(inst.uav_state, inst.target_mean, inst.target_information)
        fwd = model.forward(ctx, plan)
        J_ad, g_ad = casadi_objective(problem, inst)(plan.ravel())
        assert float(fwd.J) == pytest.approx(float(J_ad), rel=1e-9)
        assert rel_err(model.gradient(ctx, fwd, "exact"), np.array(g_ad).ravel()) < 1e-6


def test_paper_gradient_is_the_derivative_with_earlier_information_held_fixed(scenario):
    problem = make_problem(scenario, objective="logdet")
    model = CostateModel(problem)
    rng = np.random.default_rng(4)
    for _ in range(3):
        inst, plan = random_instance(problem, rng)
        ctx = model.prepare(inst.uav_state, inst.target_mean, inst.target_information)
        fwd = model.forward(ctx, plan)
        g_paper = model.gradient(ctx, fwd, "paper")
        _, g_fixed = casadi_objective(problem, inst, fixed_predicted=fwd.predicted)(plan.ravel())
        assert rel_err(g_paper, np.array(g_fixed).ravel()) < 1e-6
        # ... which is not the total derivative: the propagated information is ignored
        _, g_total = casadi_objective(problem, inst)(plan.ravel())
        assert rel_err(g_paper, np.array(g_total).ravel()) > 0.05


def test_paper_and_exact_gradients_coincide_for_a_one_sample_lookahead(scenario):
    problem = make_problem(scenario, horizon=1)
    model = CostateModel(problem)
    inst, plan = random_instance(problem, np.random.default_rng(5))
    ctx = model.prepare(inst.uav_state, inst.target_mean, inst.target_information)
    fwd = model.forward(ctx, plan)
    assert np.allclose(model.gradient(ctx, fwd, "paper"), model.gradient(ctx, fwd, "exact"), rtol=1e-14, atol=0)


@pytest.mark.parametrize("scaling", ["normalized", "literal"])
def test_penalized_cost_gradient_matches_central_differences(scenario, scaling):
    """The full cost the iteration minimizes (objective + smoothing + penalty of eq. 21)."""
    problem = make_problem(scenario)
    inst, plan = random_instance(problem, np.random.default_rng(6))
    ev = PenalizedCost(GradientBackend(problem, {"scaling": scaling}), inst)
    S = bound_violation(problem, plan)
    assert np.any(S > 0) and np.any(S < 0)                   # both penalty branches exercised
    assert np.min(np.abs(S)) > 1e-3                          # away from the kink
    c, fwd = ev.cost(plan)
    g = ev.gradient(plan, fwd)
    h = 1e-6 * problem.control_range
    fd = np.empty_like(plan)
    for idx in np.ndindex(plan.shape):
        e = np.zeros_like(plan)
        e[idx] = h[idx[1:]]
        fd[idx] = (ev.cost(plan + e)[0] - ev.cost(plan - e)[0]) / (2 * h[idx[1:]])
    assert rel_err(g, fd) < 1e-5


# ---------------------------------------------------------------- backend
def test_reported_objective_is_the_reference_phi_and_violation_is_eq2(scenario, instances):
    problem = make_problem(scenario)
    backend = make_backend("gradient", problem)
    for inst in instances[:2]:
        sol = backend.solve(inst, WarmStart(problem.cruise_plan()))
        norm = prediction.normalization(problem, inst.uav_state, inst.target_mean, inst.target_information)
        ref = prediction.normalized_objective(problem, inst.uav_state, sol.plan, inst.target_mean,
                                              inst.target_information, norm)
        # Phi = (J - J_hold) / sigma magnifies the round-off of J by 1/sigma: the bound from the
        # conditioning of the predicted information matrices (tests/paper.py)
        assert abs(sol.objective - ref) <= paper.phi_error(problem, inst, sol.plan, norm.sigma)
        lo, hi = problem.control_lower, problem.control_upper
        half = (hi - lo) / 2
        viol = max(0.0, float(np.max(np.maximum((lo - sol.plan) / half, (sol.plan - hi) / half))))
        assert sol.extra["bound_violation"] == pytest.approx(viol, abs=1e-12)
        assert sol.objective < 0                                # better than holding the current commands


def test_step_rule_terminates_on_every_benchmark_instance(scenario, instances):
    problem = make_problem(scenario)
    # the step only shrinks on a failed try: ceil(log(eps/step)/log(alpha)) = 38 failures end the search
    for opts in ({}, {"gradient": "paper"}, {"direction": "scaled"}, {"active_bounds": "penalize"}):
        backend = make_backend("gradient", problem, opts)
        for inst in instances:
            sol = backend.solve(inst, WarmStart(problem.cruise_plan()))
            assert sol.status == "step_below_epsilon" and sol.success, (opts, sol.status)
            assert sol.extra["final_step"] < 0.001
            assert 38 < sol.iterations <= 300          # measured 49-130
            assert sol.extra["max_iterations_reached"] == 0.0


def test_batched_tries_give_the_sequential_step_rule(scenario, instances, monkeypatch):
    """Evaluating eight step sizes per forward pass must not change the iteration's outcome."""
    import uavtrack.ocp.backends.gradient.solver as gradient_module

    problem = make_problem(scenario)
    backend = make_backend("gradient", problem)
    batched = [backend.solve(inst, WarmStart(problem.cruise_plan())) for inst in instances[:3]]
    monkeypatch.setattr(gradient_module, "_BATCH", 1)
    sequential = [backend.solve(inst, WarmStart(problem.cruise_plan())) for inst in instances[:3]]
    for b, s in zip(batched, sequential):
        assert b.iterations == s.iterations
        assert np.allclose(b.plan, s.plan, rtol=0, atol=1e-9)
        assert b.objective == pytest.approx(s.objective, rel=1e-12, abs=1e-12)


def test_time_limit_is_honoured(scenario, instances):
    problem = make_problem(scenario, time_limit=1e-9)
    # the backend's own check (in a solver process the step would end before it begins)
    sol = make_backend("gradient", problem, {"solver_process": False}).solve(instances[1],
                                                                            WarmStart(problem.cruise_plan()))
    assert sol.status == "time_limit" and not sol.success and sol.iterations == 1


def test_max_iterations_cap_is_reported(scenario, instances):
    problem = make_problem(scenario)
    sol = make_backend("gradient", problem, {"max_iterations": 10}).solve(instances[1], WarmStart(problem.cruise_plan()))
    assert sol.status == "max_iterations" and not sol.success
    assert sol.iterations == 10 and sol.extra["max_iterations_reached"] == 1.0


def test_literal_method_stays_at_the_initial_guess_on_the_papers_first_instance(scenario, instances):
    """Measured: with the paper's det objective at t = 0 (det Y ~ 6e-8) the raw gradient is ~1e-10,
    a step of 0.05 * gradient changes nothing the cost can resolve, every try 'fails' and Delta
    shrinks to epsilon: the plan stays at U0 to ~1e-10. With logdet the gradient is ~1e-4: the cost
    falls on every try, Delta never shrinks, and the step rule never ends (the cap binds)."""
    inst = instances[0]
    problem = make_problem(scenario, objective="det")
    U0 = problem.cruise_plan()
    lit = make_backend("gradient", problem, {"scaling": "literal"}).solve(inst, WarmStart(U0))
    assert lit.status == "step_below_epsilon" and lit.extra["final_step"] < 0.001
    assert np.max(np.abs(lit.plan - U0)) < 1e-6
    assert abs(lit.objective) < 1e-6
    fixed = make_backend("gradient", problem).solve(inst, WarmStart(U0))
    assert fixed.objective < -0.1                             # the normalized variant does improve

    problem = make_problem(scenario, objective="logdet")
    lit = make_backend("gradient", problem, {"scaling": "literal", "max_iterations": 150}).solve(inst, WarmStart(U0))
    assert lit.status == "max_iterations" and lit.extra["final_step"] == 0.05
    assert np.max(np.abs(lit.plan - U0)) < 0.01
    fixed = make_backend("gradient", problem).solve(inst, WarmStart(U0))
    assert fixed.objective < 20 * lit.objective < 0


def test_literal_penalty_step_overshoots_from_a_slightly_infeasible_start(scenario, instances):
    """Measured: one yaw-rate command 0.01 rad/s over its bound makes the literal step
    Delta * mu / w_max ~ 1.4e4 rad/s; the iterates oscillate far outside the bounds until Delta < eps
    and the start plan (still infeasible) is returned. The normalized variant steps back inside."""
    problem = make_problem(scenario, objective="det")
    U = problem.cruise_plan()
    U[:, 0, 1] = 0.36                                   # w_max = 0.35
    lit = make_backend("gradient", problem, {"scaling": "literal"}).solve(instances[0], WarmStart(U))
    assert lit.status == "step_below_epsilon"
    assert np.array_equal(lit.plan, U)
    assert lit.extra["bound_violation"] == pytest.approx(0.01 / 0.35)
    ev = PenalizedCost(GradientBackend(problem, {"scaling": "literal"}), instances[0])
    c, fwd = ev.cost(U)
    first = U - 0.05 * ev.gradient(U, fwd)
    assert np.max(np.abs(first[..., 1])) > 1e4          # the first literal step
    fixed = make_backend("gradient", problem).solve(instances[0], WarmStart(U))
    assert fixed.extra["bound_violation"] == 0.0 and fixed.objective < 0


def test_pure_penalty_steps_are_stuck_once_a_command_sits_on_its_bound(scenario, instances):
    """Measured: from a plan with every speed on its upper bound (yaw rates 0), every sign step
    also pushes the speeds out, the penalty rejects all 38 tries and the start is returned
    ('penalize'); leaving commands on a bound alone when descent points outward ('freeze', the
    default) reaches the optimum (-0.385, the L-BFGS-B value at this instance)."""
    problem = make_problem(scenario)
    inst = instances[1]
    U = problem.cruise_plan()
    U[..., 0] = problem.control_upper[:, 0]
    phi0 = prediction.normalized_objective(problem, inst.uav_state, U, inst.target_mean, inst.target_information)
    stuck = make_backend("gradient", problem, {"active_bounds": "penalize"}).solve(inst, WarmStart(U))
    assert np.array_equal(stuck.plan, U) and stuck.iterations == 39
    free = make_backend("gradient", problem).solve(inst, WarmStart(U))
    assert free.objective < phi0 - 0.2 and free.extra["bound_violation"] == 0.0


def test_move_blocking_is_honoured(scenario, instances):
    """The backend's Phi of its plan is the reference Phi of that plan held stage_span samples per stage.
    Phi = (J - J_hold) / sigma magnifies the round-off of J (cond(Y) ~ 1e5 here) by 1 / sigma ~ 3e4:
    the tolerance is that bound (tests/paper.py), not a number tuned on one machine (an earlier fixed
    1e-13 |J| / sigma failed on a CPU whose BLAS rounds differently)."""
    problem = make_problem(scenario, stage_span=3, horizon=4)
    sol = make_backend("gradient", problem).solve(instances[1], WarmStart(problem.cruise_plan()))
    assert sol.plan.shape == (4, 2, 2) and sol.success
    inst = instances[1]
    norm = prediction.normalization(problem, inst.uav_state, inst.target_mean, inst.target_information)
    ref = prediction.normalized_objective(problem, inst.uav_state, sol.plan, inst.target_mean,
                                          inst.target_information, norm)
    tol = paper.phi_error(problem, inst, sol.plan, norm.sigma)
    assert abs(sol.objective - ref) <= tol
    assert tol < 1e-4 * abs(ref)              # still far below what ignoring the blocking would change
    # the plan held 1 sample per stage is another plan with another Phi
    unblocked = make_problem(scenario, stage_span=1, horizon=4)
    other = prediction.normalized_objective(unblocked, inst.uav_state, sol.plan, inst.target_mean,
                                            inst.target_information)
    assert abs(other - ref) > 100 * tol
    assert sol.objective < 0


@pytest.mark.parametrize("options, fragment", [
    ({"stepsize": 0.1}, "unknown key 'stepsize'"),
    ({"gradient": "adjoint"}, "gradient = 'adjoint': unknown; allowed: exact, paper"),
    ({"scaling": "raw"}, "scaling = 'raw': unknown; allowed: normalized, literal"),
    ({"direction": "newton"}, "direction = 'newton': unknown"),
    ({"alpha": 1.0}, "alpha = 1.0: must be a finite number > 0 and < 1"),
    ({"step": -0.05}, "step = -0.05: must be a finite number > 0"),
    ({"epsilon": 0.1}, "epsilon = 0.1: must be smaller than step"),
    ({"penalty": float("nan")}, "penalty = nan"),
    ({"max_iterations": 2.5}, "max_iterations = 2.5: must be an integer"),
    ({"scaling": "literal", "direction": "sign"}, "only applies to scaling = 'normalized'"),
    ({"active_bounds": "project"}, "active_bounds = 'project': unknown; allowed: freeze, penalize"),
    ({"scaling": "literal", "active_bounds": "freeze"}, "active_bounds = 'freeze': only applies to"),
])
def test_bad_options_are_refused_in_one_line(scenario, options, fragment):
    with pytest.raises(ConfigError) as err:
        make_backend("gradient", make_problem(scenario), options)
    assert fragment in str(err.value) and "\n" not in str(err.value)


@pytest.mark.parametrize("settings, name", [({"min_standoff": 500.0}, "min_standoff"),
                                            ({"min_separation": 100.0}, "min_separation"),
                                            ({"state_bounds": True}, "state_bounds")])
def test_unsupported_constraints_are_refused_at_construction(scenario, settings, name):
    with pytest.raises(ConfigError, match=f"backend 'gradient' cannot impose {name} exactly"):
        make_backend("gradient", make_problem(scenario, **settings))


def test_backend_is_registered_and_soft_bounded():
    assert "gradient" in available_backends()
    assert GradientBackend.hard_bounds is False and GradientBackend.supported_constraints == frozenset()


def test_bad_warm_start_is_refused(scenario, instances):
    problem = make_problem(scenario)
    with pytest.raises(ConfigError, match="warm-start plan must be a finite"):
        make_backend("gradient", problem).solve(instances[0], WarmStart(np.zeros((3, 2, 2))))


# ------------------------------------------------------------- optimality
def test_never_better_than_the_bounded_lbfgsb_reference(scenario, instances, record_property):
    """The penalty method may not beat the bound-constrained optimum (L-BFGS-B from the same initial
    guess, ftol 1e-15) by more than the round-off of evaluating Phi, and it recovers nearly all of the
    achievable improvement Phi_hold = 0 -> Phi_ref (measured 0.99996-1.0000001)."""
    problem = make_problem(scenario)
    backend = make_backend("gradient", problem)
    fractions = []
    for inst in instances:
        sol = backend.solve(inst, WarmStart(problem.cruise_plan()))
        clipped = np.clip(sol.plan, problem.control_lower, problem.control_upper)
        norm = prediction.normalization(problem, inst.uav_state, inst.target_mean, inst.target_information)
        phi_clipped = prediction.normalized_objective(problem, inst.uav_state, clipped, inst.target_mean,
                                                      inst.target_information, norm)
        ref = reference_optimum(problem, inst, [problem.cruise_plan()])     # independent of the backend
        assert ref < 0
        tol = paper.phi_error(problem, inst, clipped, norm.sigma)
        assert tol < 1e-3 * abs(ref)
        assert phi_clipped >= ref - tol
        fractions.append(phi_clipped / ref)
    record_property("recovered_fraction", fractions)
    assert min(fractions) > 0.999


def test_never_better_than_ipopt_and_recovers_its_improvement(scenario, instances, record_property):
    """Both plans evaluated by the numpy reference with one normalization: the gradient method's Phi lies
    between ipopt's (less the evaluation round-off) and 99.9 % of ipopt's improvement over holding the
    commands (measured 0.99996-0.9999997). Returning the hold plan (Phi = 0) or anything better than the
    optimum fails."""
    problem = make_problem(scenario)
    ipopt = make_backend("ipopt", problem, problem.settings.backend_options("ipopt"))
    grad = make_backend("gradient", problem)
    fractions = []
    for inst in instances:
        norm = prediction.normalization(problem, inst.uav_state, inst.target_mean, inst.target_information)
        s_ip = ipopt.solve(inst, WarmStart(problem.cruise_plan()))
        s_gr = grad.solve(inst, WarmStart(problem.cruise_plan()))
        assert s_ip.success and s_gr.success
        clipped = np.clip(s_gr.plan, problem.control_lower, problem.control_upper)
        args = (inst.target_mean, inst.target_information, norm)
        phi = prediction.normalized_objective(problem, inst.uav_state, clipped, *args)
        phi_ip = prediction.normalized_objective(problem, inst.uav_state, s_ip.plan, *args)
        tol = paper.phi_error(problem, inst, clipped, norm.sigma) + paper.phi_error(problem, inst, s_ip.plan,
                                                                                    norm.sigma)
        assert phi_ip < 0
        fraction = phi / phi_ip
        assert 0.999 <= fraction <= 1.0 + tol / abs(phi_ip), (inst, fraction)
        fractions.append(fraction)
    record_property("recovered_fraction_vs_ipopt", fractions)


# ------------------------------------------------------------ closed loop
def los_separation_deg(result) -> np.ndarray:
    """Angle (deg) between the two UAVs' lines of sight to the true target, per sample."""
    d = result["target_state"][:, None, [0, 2]] - result["uav_state"][:, :, :2]
    a = np.arctan2(d[..., 1], d[..., 0])
    return np.degrees(np.abs((a[:, 0] - a[:, 1] + np.pi) % (2 * np.pi) - np.pi))


@pytest.mark.slow   # about 25 s; the golden close_gradient run flies the same controller in the default suite
def test_closed_loop_200s_two_uavs_separates_the_lines_of_sight(scenario, cruise_run):
    """The gradient backend flown by the NMPC controller (warm starts, clipping, fallbacks included)."""
    sc = scenario.replace(controller="gradient")
    ctrl = build_controller(sc)
    assert ctrl.name == "gradient" and ctrl.describe()["backend"]["backend"] == "gradient"
    res = run_closed_loop(sc, ctrl, duration=200.0, progress=False)
    sep = los_separation_deg(res)
    sep_cruise = los_separation_deg(cruise_run)[: sep.size]
    # measured (seed 0): 0.36 deg at t = 0, 4.5 at 40 s, 22.2 at 200 s (both UAVs at 110 m/s,
    # flying perpendicular to their lines of sight in opposite senses); cruise stays below 0.5 deg
    assert sep[-1] > 15.0                         # the UAVs spread their bearings to the target
    assert np.all(np.diff(sep[::40]) > 0)         # ... steadily
    assert sep[-1] > 20 * sep_cruise[-1]          # cruise keeps them almost parallel
    assert np.all(res["solver_success"]) and not np.any(res["fallback"])
    # entropy (eq. 17): measured 6.72 nats at 200 s vs 8.26 under cruise
    assert res["entropy"][-1] < run_entropy_at(cruise_run, res["entropy"].size - 1) - 1.0
    # the raw plans stay (almost) within eq. (2); the controller clipped what was outside
    assert np.nanmax(res["stat_bound_violation"]) < 0.01 * 0.35
    assert np.all(res["control_cmd"] >= sc.control_lower) and np.all(res["control_cmd"] <= sc.control_upper)


def run_entropy_at(result, k: int) -> float:
    return float(result["entropy"][k])
