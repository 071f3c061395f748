"""The look-ahead prediction and objective: by hand, against the paper's equations typed again
(tests/paper.py), and the symbolic (CasADi) prediction against the numpy reference and the EIF code."""
from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest

from uavtrack.estimation.eif import ExtendedInformationFilter, InformationEstimate
from uavtrack.estimation.linalg import spd_inverse
from uavtrack.ocp import prediction as pr
from uavtrack.ocp.problem import NMPCSettings, TrackingProblem
from uavtrack.ocp.backends.casadi.transcription import LiftedTranscription
from uavtrack.estimation.sensors import SensorModel
from uavtrack.estimation.target_model import TargetModel
from uavtrack.ocp.uav_model import UAVParams
from tests import paper

EPS = np.finfo(float).eps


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


@pytest.mark.parametrize("fatrop_layout", [False, True])
def test_a_rollout_on_deviations_from_a_nominal_gives_the_raw_rollouts_covariances(scenario, fatrop_layout):
    """The lifted covariance variables measured from a nominal trajectory and scaled by eps
    (the backends' setting) decode to the covariances of the raw rollout, and the rollout
    closes every gap."""
    problem = _problem(scenario, horizon=4, stage_span=2)
    tr = LiftedTranscription(problem, fatrop_layout=fatrop_layout)
    rng = np.random.default_rng(17)
    x, m, Y = _instance(scenario, rng)
    base = tr.base_parameters(x, m, Y)
    plan = _random_plan(problem, rng)
    P_raw = tr.lifted_covariances(tr.initial_guess(base, plan), base)
    nom = np.asarray(tr.initial_guess(base, problem.hold_plan(x)))[tr.layout.cov]   # (N+1, 10)
    eps = np.linspace(0.5, 3.0, problem.horizon + 1)
    p = tr.with_normalization(base, 1.0, 2.0, nominal=(nom, eps))
    pl = tr.params
    assert p[pl.eps][0] == 1.0 and p[pl.inv_eps][0] == 1.0          # row 0 is the posterior itself
    np.testing.assert_array_equal(p[pl.eps][1:], eps[1:])
    np.testing.assert_allclose(p[pl.inv_eps][1:], 1.0 / eps[1:], rtol=1e-15)
    np.testing.assert_array_equal(p[pl.nom].reshape(-1, 10)[0], base[pl.nom].reshape(-1, 10)[0])
    w = tr.initial_guess(p, plan)
    dev = np.asarray(w)[tr.layout.cov[1:]]
    assert np.max(np.abs(dev)) > 1e-6                               # the plan moves the covariances
    P = tr.lifted_covariances(w, p)
    assert np.max(np.abs(P - P_raw) / np.max(np.abs(P_raw), axis=(1, 2))[:, None, None]) < 1e-10
    g = np.asarray(tr.constraint_fn(w, p)).ravel()
    assert np.max(np.abs(g[tr.equality])) < 1e-10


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
@pytest.mark.parametrize("span", [1, 2])
def test_transcription_objective_is_the_reference_phi(scenario, objective, span):
    """J and Phi of the NLP at the rollout of a random plan; with stage_span = 1 the first stage
    ends on the current sample, whose cost no plan changes and neither side counts."""
    problem = _problem(scenario, objective=objective, stage_span=span, horizon=4)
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


@pytest.mark.parametrize("fatrop_layout", [False, True])
def test_transcription_smoothing_term_is_the_reference_penalty(scenario, fatrop_layout):
    """Phi - (J - J_hold) / sigma of the NLP is rho times the numpy smoothing penalty (command changes
    over the bound range, the first one from the current commands). The comparison above cannot see
    this term at the default rho = 1e-4; here rho = 0.5 and J's part is taken out exactly."""
    rho = 0.5
    problem = _problem(scenario, stage_span=2, horizon=4, smoothing=rho)
    tr = LiftedTranscription(problem, fatrop_layout=fatrop_layout)
    rng = np.random.default_rng(13)
    x, m, Y = _instance(scenario, rng)
    norm = pr.normalization(problem, x, m, Y)
    p = tr.parameters(x, m, Y, norm.J_hold, norm.sigma)
    for _ in range(3):
        plan = _random_plan(problem, rng)
        w = tr.initial_guess(p, plan)
        J = float(tr.raw_objective_fn(w, p))
        term = float(tr.objective_fn(w, p)) - (J - norm.J_hold) / norm.sigma
        expected = rho * pr.smoothing_penalty(problem, x, plan)
        assert expected > 0.1
        # round-off of the subtraction: a few eps of |(J - J_hold) / sigma| and of the term itself
        tol = 64 * EPS * (abs(J - norm.J_hold) / norm.sigma + abs(J) / norm.sigma + expected)
        assert term == pytest.approx(expected, rel=0, abs=tol)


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


def _paper_J(scenario, problem, x, plan, m, Y):
    """J of eq. (19) and its round-off bound from tests/paper.py (the scenario's numbers, not its code)."""
    Ys, _ = paper.problem_lookahead(problem, x, plan, m, Y)
    return paper.raw_objective(problem.objective, Ys), paper.raw_objective_error(problem.objective, Ys)


def test_normalization_scale_follows_the_achievable_change_not_J(scenario):
    """sigma = objective_scale * max_r |J_r - J_hold| over the four probe plans of ocp/problem.py
    (yaw rate at its upper, lower bound, speed at its upper, lower bound, the other command held),
    J_hold = J of holding the current commands: all five built and evaluated here."""
    problem = _problem(scenario)
    rng = np.random.default_rng(9)
    x, m, Y = _instance(scenario, rng)
    hold = np.broadcast_to(x[:, 3:5], (problem.horizon, 2, 2)).copy()       # inside the bounds here
    assert np.all(np.abs(x[:, 3] - 100.0) < 10.0) and np.all(np.abs(x[:, 4]) < 0.35)
    probes = []
    for component, value in ((1, 0.35), (1, -0.35), (0, 110.0), (0, 90.0)):
        plan = hold.copy()
        plan[:, :, component] = value
        probes.append(plan)
    J_hold, err_hold = _paper_J(scenario, problem, x, hold, m, Y)
    J, err = zip(*[_paper_J(scenario, problem, x, plan, m, Y) for plan in probes])
    spread = max(abs(v - J_hold) for v in J)
    norm = pr.normalization(problem, x, m, Y)
    assert norm.J_hold == pytest.approx(J_hold, rel=0, abs=2 * err_hold)
    tol_sigma = problem.settings.objective_scale * 2 * (err_hold + max(err))
    assert norm.sigma == pytest.approx(problem.settings.objective_scale * spread, rel=0, abs=tol_sigma)
    assert tol_sigma < 1e-4 * norm.sigma                 # a wrong probe changes sigma by O(1), this by 1e-4
    assert norm.sigma < 1e-3 * abs(norm.J_hold)          # J's value would be a poor scale here


def test_probe_plans_are_the_hold_plan_and_each_command_at_each_of_its_bounds(scenario):
    """The five plans of the normalization, written out: hold the current commands (clipped to eq. 2;
    UAV 1 here flies faster than its speed bound), then yaw rate at +w_max, at -w_max, speed at
    v0 + dv_max, at v0 - dv_max for every UAV and stage, the other command held."""
    problem = _problem(scenario)
    x = scenario.initial_uav_state.copy()
    x[:, 3:5] = [[112.0, 0.1], [95.0, -0.2]]
    N = problem.horizon
    hold = np.empty((N, 2, 2))
    hold[:] = [[110.0, 0.1], [95.0, -0.2]]
    expected = np.stack([hold.copy() for _ in range(5)])
    expected[1, :, :, 1] = 0.35
    expected[2, :, :, 1] = -0.35
    expected[3, :, :, 0] = 110.0
    expected[4, :, :, 0] = 90.0
    np.testing.assert_array_equal(pr.probe_plans(problem, x), expected)


def test_one_sample_of_the_prediction_by_hand():
    """One UAV at the origin flying east at 100 m/s, a stationary target estimate 3050 m east,
    P = diag(100, 50, 100, 50), Ts = 0.5 s, q = 0.01: after one sample the UAV is at (50, 0), the
    target 3000 m due east of it, and eq. (7) + (9) give per axis
    Y1 = [[100 + 12.5 + 1.5625e-4, 25.000625], [25.000625, 50.0025]]^-1 + diag(info, 0)
    with info = 1 / sigma_r^2 on the x axis, 1 / (3000 sigma_b)^2 on the y axis."""
    problem = TrackingProblem.build(0.5, [UAVParams()], [SensorModel(sigma_range=20.0, sigma_bearing_deg=0.3)],
                                    TargetModel(Ts=0.5, q=0.01), NMPCSettings(horizon=1))
    x = np.array([[0.0, 0.0, 0.0, 100.0, 0.0]])
    m = np.array([3050.0, 0.0, 0.0, 0.0])
    Y0 = np.diag([0.01, 0.02, 0.01, 0.02])
    pred = pr.predict(problem, x, np.array([[[100.0, 0.0]]]), m, Y0)
    a, b, d = 112.50015625, 25.000625, 50.0025
    det = a * d - b * b
    block = np.array([[d, -b], [-b, a]]) / det
    Y1 = np.zeros((4, 4))
    Y1[:2, :2] = block + np.diag([1.0 / 400.0, 0.0])
    Y1[2:, 2:] = block + np.diag([1.0 / (3000.0 * math.radians(0.3)) ** 2, 0.0])
    np.testing.assert_allclose(pred.uav_state[1], [[50.0, 0.0, 0.0, 100.0, 0.0]], rtol=0, atol=0)
    np.testing.assert_array_equal(pred.target_mean[1], m)
    tol = 32 * EPS * np.linalg.cond(Y1)                 # two inversions of 2x2 blocks of cond ~10
    np.testing.assert_allclose(pred.information[1], Y1, rtol=0, atol=tol * np.max(Y1))
    # the stage cost -log det Y1 = -(log det of the x block + log det of the y block)
    logdet = sum(math.log(B[0, 0] * B[1, 1] - B[0, 1] * B[1, 0]) for B in (Y1[:2, :2], Y1[2:, 2:]))
    assert pred.stage_cost[0] == pytest.approx(-logdet, rel=0, abs=4 * tol)


@pytest.mark.parametrize("objective", ["logdet", "det", "trace"])
@pytest.mark.parametrize("span", [1, 3])
def test_numpy_prediction_is_the_papers(scenario, objective, span):
    problem = _problem(scenario, stage_span=span, horizon=4, objective=objective)
    rng = np.random.default_rng(21 + span)
    for _ in range(2):
        x, m, Y = _instance(scenario, rng)
        plan = _random_plan(problem, rng)
        pred = pr.predict(problem, x, plan, m, Y)
        Ys, xs = paper.problem_lookahead(problem, x, plan, m, Y)
        # UAV positions of ~1e4 m after S samples of additions: S eps |x| each
        np.testing.assert_allclose(pred.uav_state[1:], np.array(xs), rtol=0,
                                   atol=problem.n_samples * 16 * EPS * np.max(np.abs(xs)))
        for j, (Yl, Yp) in enumerate(zip(pred.information[1:], Ys), start=1):
            tol = 64 * EPS * np.linalg.cond(Yp) * j
            np.testing.assert_allclose(Yl, Yp, rtol=0, atol=tol * np.max(np.abs(Yp)))
            assert pred.stage_cost[j - 1] == pytest.approx(paper.stage_cost(objective, Yp), rel=0,
                                                           abs=2 * paper.stage_cost_error(objective, Yp, j))
        J, err = paper.raw_objective(objective, Ys), paper.raw_objective_error(objective, Ys)
        assert pr.raw_objective(problem, x, plan, m, Y) == pytest.approx(J, rel=0, abs=2 * err)


# ------------------------------------------------- the module's small pieces, by hand
def test_expand_plan_repeats_each_stage_stage_span_times_and_refuses_any_other_shape(scenario):
    problem = _problem(scenario, horizon=3, stage_span=2)
    plan = np.arange(12.0).reshape(3, 2, 2)
    out = pr.expand_plan(problem, plan)
    assert out.shape == (6, 2, 2)
    for j in range(6):
        np.testing.assert_array_equal(out[j], plan[j // 2])
    for shape in [(2, 2, 2), (4, 2, 2), (3, 1, 2), (3, 3, 2), (3, 2, 1), (3, 2, 3), (6, 2), (3, 2, 2, 1)]:
        with pytest.raises(ValueError, match=r"plan must have shape \(3, 2, 2\)"):
            pr.expand_plan(problem, np.zeros(shape))


def test_stage_cost_of_each_objective_by_hand_and_an_unknown_name_refused():
    Y = np.diag([1.0, 2.0, 4.0, 8.0])
    assert pr.stage_cost("logdet", Y) == pytest.approx(-math.log(64.0), rel=1e-15)
    assert pr.stage_cost("det", Y) == pytest.approx(-64.0, rel=1e-15)
    assert pr.stage_cost("trace", Y) == pytest.approx(1.875, rel=1e-15)        # 1 + 1/2 + 1/4 + 1/8
    for name, value in (("logdet", -math.log(64.0)), ("det", -64.0), ("trace", 1.875)):
        built = "".join(list(name))                                            # equal, not the same object
        assert built is not name and pr.stage_cost(built, Y) == pytest.approx(value, rel=1e-15)
    for bad in ("entropy", "a", "zzz", "Trace", ""):
        with pytest.raises(ValueError, match="unknown objective"):
            pr.stage_cost(bad, Y)


def test_the_normalization_of_given_probe_values_by_hand(scenario):
    problem = _problem(scenario, objective_scale=0.01)
    norm = pr.normalization_from_values(problem, [10.0, 10.5, 9.0, 10.0, 12.0])
    assert norm.J_hold == 10.0 and norm.sigma == pytest.approx(0.01 * 2.0, rel=1e-15)
    # no probe changes J: sigma is the floor 1e-12 * max(1, |J_hold|), times the scale
    assert pr.normalization_from_values(problem, [1e6] * 5).sigma == pytest.approx(0.01 * 1e-6, rel=1e-12, abs=0)
    assert pr.normalization_from_values(problem, [-1e6] * 5).sigma == pytest.approx(0.01 * 1e-6, rel=1e-12, abs=0)
    assert pr.normalization_from_values(problem, [0.5] * 5).sigma == pytest.approx(0.01 * 1e-12, rel=1e-12, abs=0)
    for bad in ([1.0] * 4, [1.0] * 6, [[1.0] * 5], [1.0, 2.0, np.nan, 1.0, 1.0], [1.0, np.inf, 1.0, 1.0, 1.0]):
        with pytest.raises(ValueError, match="need the 5 finite probe objectives"):
            pr.normalization_from_values(problem, bad)


def test_normalized_objective_is_the_scaled_change_plus_rho_times_the_smoothing_penalty(scenario):
    problem = _problem(scenario, horizon=3, smoothing=0.5)
    rng = np.random.default_rng(4)
    x, m, Y = _instance(scenario, rng)
    plan = _random_plan(problem, rng)
    norm = pr.Normalization(J_hold=1.25, sigma=0.125)
    J = pr.raw_objective(problem, x, plan, m, Y)
    pen = pr.smoothing_penalty(problem, x, plan)
    assert pen > 0.05
    assert pr.normalized_objective(problem, x, plan, m, Y, norm) == pytest.approx(
        (J - 1.25) / 0.125 + 0.5 * pen, rel=1e-14)


def test_a_prediction_has_one_row_per_sample_and_the_current_one(scenario):
    problem = _problem(scenario, horizon=3, stage_span=2)
    rng = np.random.default_rng(6)
    x, m, Y = _instance(scenario, rng)
    pred = pr.predict(problem, x, _random_plan(problem, rng), m, Y)
    assert pred.uav_state.shape == (7, 2, 5) and pred.target_mean.shape == (7, 4)
    assert pred.information.shape == (7, 4, 4) and pred.stage_cost.shape == (6,)
    np.testing.assert_array_equal(pred.target_mean[0], m)
    F = problem.target_model.F
    np.testing.assert_allclose(pred.target_mean[6], np.linalg.matrix_power(F, 6) @ m, rtol=1e-14)


def test_predictions_and_normalizations_are_values_that_cannot_be_changed(scenario):
    import dataclasses

    problem = _problem(scenario, horizon=2)
    rng = np.random.default_rng(8)
    x, m, Y = _instance(scenario, rng)
    pred = pr.predict(problem, x, _random_plan(problem, rng), m, Y)
    norm = pr.normalization_from_values(problem, [1.0, 2.0, 3.0, 4.0, 5.0])
    with pytest.raises(dataclasses.FrozenInstanceError):
        pred.stage_cost = None
    with pytest.raises(dataclasses.FrozenInstanceError):
        norm.sigma = 1.0
