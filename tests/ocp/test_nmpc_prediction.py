"""The symbolic (CasADi) prediction and objective agree with the numpy reference and the EIF code."""
from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from uavtrack.estimation.eif import ExtendedInformationFilter, InformationEstimate
from uavtrack.estimation.linalg import spd_inverse
from uavtrack.ocp import prediction as pr
from uavtrack.ocp.problem import NMPCSettings, TrackingProblem
from uavtrack.ocp.backends.casadi.transcription import LiftedTranscription


@pytest.fixture(scope="module")
def scenario(two_uavs):
    return two_uavs


def _problem(scenario, **settings):
    return TrackingProblem.build(scenario.Ts, scenario.uav_params, scenario.sensors, scenario.target_model,
                                 NMPCSettings(**settings))


def _instance(scenario, rng):
    """A random but plausible instance: UAVs near their start, an estimate with correlations."""
    x = scenario.initial_uav_state.copy()
    x[:, :2] += rng.normal(0, 500, (len(x), 2))
    x[:, 2] = rng.uniform(-np.pi, np.pi, len(x))
    x[:, 3] = rng.uniform(92, 108, len(x))
    x[:, 4] = rng.uniform(-0.3, 0.3, len(x))
    m = scenario.target.initial_state + rng.normal(0, 10, 4)
    A = rng.normal(0, 1, (4, 4))
    P = np.diag([60.0, 2.0, 80.0, 3.0]) + 0.5 * A @ A.T
    return x, m, spd_inverse(P)


def _random_plan(problem, rng):
    return problem.control_lower + rng.random((problem.horizon, problem.n_uavs, 2)) * problem.control_range


@pytest.mark.parametrize("span", [1, 3])
@pytest.mark.parametrize("fatrop_layout", [False, True])
def test_lifted_rollout_reproduces_numpy_prediction_to_1e10(scenario, span, fatrop_layout):
    problem = _problem(scenario, stage_span=span, horizon=5)
    tr = LiftedTranscription(problem, fatrop_layout=fatrop_layout)
    rng = np.random.default_rng(7)
    for _ in range(3):
        x, m, Y = _instance(scenario, rng)
        plan = _random_plan(problem, rng)
        pred = pr.predict(problem, x, plan, m, Y)
        p = tr.parameters(x, m, Y)
        w = tr.initial_guess(p, plan)
        idx = [0] + [k * span - 1 for k in range(1, problem.horizon + 1)]
        P_ref = np.array([spd_inverse(pred.information[j]) for j in idx])
        P_sym = tr.lifted_covariances(w, p)
        scale = np.max(np.abs(P_ref), axis=(1, 2))[:, None, None]
        assert np.max(np.abs(P_sym - P_ref) / scale) < 1e-10
        X = tr.lifted_uav_states(w, p, x)
        assert np.max(np.abs(X - pred.uav_state[::span])) < 1e-8     # metres at 1e5 m
        g = np.asarray(tr.constraint_fn(w, p)).ravel()
        assert np.max(np.abs(g[tr.equality])) < 1e-10                 # the rollout closes every gap


def test_symbolic_prediction_agrees_with_the_estimation_eif(scenario):
    """The EIF of :mod:`estimation` (predict, then add H^T R^-1 H at the predicted positions)."""
    problem = _problem(scenario, horizon=6)
    tr = LiftedTranscription(problem)
    rng = np.random.default_rng(3)
    x, m, Y = _instance(scenario, rng)
    plan = _random_plan(problem, rng)
    eif = ExtendedInformationFilter(scenario.target_model, scenario.sensors)
    est = InformationEstimate(y=Y @ m, Y=Y)
    pred = pr.predict(problem, x, plan, m, Y)
    Ys = [Y]
    mean = m.copy()
    for j in range(1, problem.n_samples + 1):
        est = eif.predict(est)                                   # eq. (7)
        mean = problem.target_model.F @ mean                     # the planner's noise-free mean
        gain = sum(s.information(mean[[0, 2]], pred.uav_state[j, i, :2])
                   for i, s in enumerate(scenario.sensors))      # eq. (9), (12)
        Y_post = est.Y + gain
        est = InformationEstimate(y=Y_post @ mean, Y=Y_post)
        Ys.append(est.Y)
    p = tr.parameters(x, m, Y)
    w = tr.initial_guess(p, plan)
    P_sym = tr.lifted_covariances(w, p)
    for k in range(1, problem.horizon + 1):
        P_eif = spd_inverse(Ys[k - 1])
        assert np.max(np.abs(P_sym[k] - P_eif)) / np.max(np.abs(P_eif)) < 1e-10


@pytest.mark.parametrize("objective", ["logdet", "det", "trace"])
def test_transcription_objective_is_the_reference_phi(scenario, objective):
    problem = _problem(scenario, objective=objective, stage_span=2, horizon=4)
    tr = LiftedTranscription(problem)
    rng = np.random.default_rng(11)
    x, m, Y = _instance(scenario, rng)
    norm = pr.normalization(problem, x, m, Y)
    p = tr.parameters(x, m, Y, norm.J_hold, norm.sigma)
    for _ in range(3):
        plan = _random_plan(problem, rng)
        w = tr.initial_guess(p, plan)
        J = float(tr.raw_objective_fn(w, p))
        J_ref = pr.raw_objective(problem, x, plan, m, Y)
        assert J == pytest.approx(J_ref, rel=1e-11, abs=1e-14 * max(1.0, abs(J_ref)))
        phi = float(tr.objective_fn(w, p))
        phi_ref = pr.normalized_objective(problem, x, plan, m, Y, norm)
        # Phi magnifies J - J_hold by 1/sigma: compare at J's own precision
        assert abs(phi - phi_ref) <= 1e-9 * max(1.0, abs(J_ref)) / norm.sigma


def test_symbolic_gradient_matches_finite_differences_of_numpy_phi(scenario):
    problem = _problem(scenario, horizon=5)
    tr = LiftedTranscription(problem)
    rng = np.random.default_rng(5)
    x, m, Y = _instance(scenario, rng)
    norm = pr.normalization(problem, x, m, Y)
    p = tr.parameters(x, m, Y, norm.J_hold, norm.sigma)
    U = ca.SX.sym("U", problem.horizon * problem.n_uavs * 2)
    phi_of_u = ca.substitute(tr.nlp["f"], tr.nlp["x"], tr.rollout(tr.nlp["p"], U))
    grad = ca.Function("grad", [tr.nlp["p"], U], [ca.gradient(phi_of_u, U)])
    plan = problem.control_lower + (0.2 + 0.6 * rng.random((problem.horizon, problem.n_uavs, 2))) \
        * problem.control_range
    g_sym = np.asarray(grad(p, tr.scale_plan(plan))).ravel() / tr.u_half[None].repeat(problem.horizon, 0).ravel()
    h = 1e-3 * problem.control_range
    g_fd = np.empty(plan.size)
    for k in range(plan.size):
        e = np.zeros(plan.size)
        idx = np.unravel_index(k, plan.shape)
        e[k] = h[idx[1], idx[2]]
        e = e.reshape(plan.shape)
        fp = pr.normalized_objective(problem, x, plan + e, m, Y, norm)
        fm = pr.normalized_objective(problem, x, plan - e, m, Y, norm)
        g_fd[k] = (fp - fm) / (2 * e[idx])
    scale = np.max(np.abs(g_fd))
    assert scale > 0
    assert np.max(np.abs(g_sym - g_fd)) < 1e-4 * scale


def test_trailing_controls_do_not_affect_J_with_one_step_lags(scenario):
    """Ts = tau: the last control and the last yaw-rate command do not reach any predicted position."""
    problem = _problem(scenario, horizon=6)
    rng = np.random.default_rng(2)
    x, m, Y = _instance(scenario, rng)
    plan = _random_plan(problem, rng)
    J = pr.raw_objective(problem, x, plan, m, Y)
    other = plan.copy()
    other[-1] = problem.control_upper
    other[-2, :, 1] = problem.control_lower[:, 1]
    assert pr.raw_objective(problem, x, other, m, Y) == pytest.approx(J, rel=1e-14)
    changed = plan.copy()
    changed[-2, :, 0] = problem.control_upper[:, 0]
    assert pr.raw_objective(problem, x, changed, m, Y) != pytest.approx(J, rel=1e-14)


def test_normalization_scale_follows_the_achievable_change_not_J(scenario):
    """sigma is objective_scale times the probe spread; J_hold is the hold plan's J."""
    problem = _problem(scenario)
    rng = np.random.default_rng(9)
    x, m, Y = _instance(scenario, rng)
    norm = pr.normalization(problem, x, m, Y)
    J = [pr.raw_objective(problem, x, plan, m, Y) for plan in pr.probe_plans(problem, x)]
    assert norm.J_hold == J[0] == pr.raw_objective(problem, x, problem.hold_plan(x), m, Y)
    assert norm.sigma == pytest.approx(problem.settings.objective_scale * max(abs(v - J[0]) for v in J[1:]))
    assert norm.sigma < 1e-3 * abs(norm.J_hold)       # J's value would be a poor scale here
