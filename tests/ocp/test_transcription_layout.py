"""The lifted transcription: its named parameter layout and where its constraint rows sit."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from uavtrack.core.errors import ConfigError
from uavtrack.ocp.backends.casadi.transcription import NP_, LiftedTranscription, ParamLayout
from uavtrack.ocp.problem import NMPCSettings, TrackingProblem
from uavtrack.sim.config.scenario import load_scenario


@pytest.fixture(scope="module")
def two():
    return load_scenario("examples/two_uavs.toml")


@pytest.mark.parametrize("separation,fatrop", [(0.0, False), (300.0, True), (0.5, False)])
def test_the_blocks_tile_the_parameter_vector_in_order(two, separation, fatrop):
    settings = NMPCSettings(min_separation=separation, horizon=4)
    problem = TrackingProblem.build(two.Ts, two.uav_params, two.sensors, two.target_model, settings)
    tr = LiftedTranscription(problem, fatrop_layout=fatrop)
    pl = tr.params
    blocks = [getattr(pl, f.name) for f in dataclasses.fields(ParamLayout) if f.name != "size"]
    assert blocks[0].start == 0 and blocks[-1].stop == pl.size
    assert all(a.stop == b.start for a, b in zip(blocks, blocks[1:]))
    assert tr.nlp["p"].numel() == pl.size
    n, N = problem.n_uavs, problem.horizon
    assert (pl.s0.stop - pl.s0.start, pl.u_prev.stop - pl.u_prev.start, pl.nom.stop - pl.nom.start) == \
        (tr.ns, 2 * n, (N + 1) * NP_)
    assert pl.sep.stop - pl.sep.start == (n * (n - 1) if separation > 0 else 0)


def test_parameters_are_filled_block_by_block(two):
    settings = NMPCSettings(min_separation=300.0, horizon=4)
    problem = TrackingProblem.build(two.Ts, two.uav_params, two.sensors, two.target_model, settings)
    tr = LiftedTranscription(problem)
    pl = tr.params
    x = two.initial_uav_state.copy()
    x[:, 2] = [0.3, -1.2]
    m = np.array([8e4, 8.5, 8e4, 0.0])
    P = np.diag([100.0, 50.0, 120.0, 40.0])
    p = tr.parameters(x, m, np.linalg.inv(P), J_hold=2.5, sigma=0.5)
    np.testing.assert_allclose(p[pl.psi0], x[:, 2])
    np.testing.assert_allclose(p[pl.d], np.sqrt(np.diag(P)))
    assert p[pl.J_hold][0] == 2.5 and p[pl.inv_sigma][0] == 2.0
    np.testing.assert_allclose(p[pl.eps], 1.0)
    np.testing.assert_allclose(p[pl.sep], (x[0, :2] - x[1, :2]))
    rel = p[pl.target_rel].reshape(problem.n_samples, 2, 2)
    np.testing.assert_allclose(rel[0, 1], [m[0] + problem.Ts * m[1] - x[1, 0], m[2] - x[1, 1]])


@pytest.mark.parametrize("horizon,span,fatrop", [(9, 1, False), (9, 2, False), (4, 2, True), (3, 1, True)])
def test_position_constraints_hold_on_samples_3_to_S_and_their_multipliers_shift_by_one_stage(
        two, horizon, span, fatrop):
    """One standoff row per UAV and one separation row per pair at every sample j = 3 .. S
    (S = horizon * stage_span), none at samples 1 and 2; shifting one stage takes a row's multiplier
    from the row stage_span samples later (the last rows keep their own)."""
    settings = NMPCSettings(min_standoff=1000.0, min_separation=100.0, horizon=horizon, stage_span=span)
    problem = TrackingProblem.build(two.Ts, two.uav_params, two.sensors, two.target_model, settings)
    tr = LiftedTranscription(problem, fatrop_layout=fatrop)
    S = horizon * span
    path = [(r, j, i) for r, (kind, j, i) in enumerate(tr.g_keys) if kind == "path"]
    per_sample = {}
    for _, j, _ in path:
        per_sample[j] = per_sample.get(j, 0) + 1
    assert per_sample == {j: 2 + 1 for j in range(3, S + 1)}
    assert len(path) == 3 * (S - 2)
    for r, j, i in path:
        kind, j_src, i_src = tr.g_keys[tr.g_shift_source[r]]
        assert (kind, i_src) == ("path", i)
        assert j_src == (j + span if j + span <= S else j)
    # the gap (continuity) rows: from the same row one stage later, the last stage's its own
    gaps = [(r, k, i) for r, (kind, k, i) in enumerate(tr.g_keys) if kind == "gap"]
    last = max(k for _, k, _ in gaps)
    assert len({k for _, k, _ in gaps}) >= 2
    for r, k, i in gaps:
        assert tr.g_keys[tr.g_shift_source[r]] == ("gap", k + 1 if k < last else k, i)


@pytest.mark.parametrize("horizon,span", [(1, 1), (2, 1), (1, 2)])
def test_a_look_ahead_too_short_for_the_position_constraints_is_refused_in_one_line(two, horizon, span):
    for settings in (NMPCSettings(min_standoff=500.0, horizon=horizon, stage_span=span),
                     NMPCSettings(min_separation=100.0, horizon=horizon, stage_span=span)):
        with pytest.raises(ConfigError, match="too short for min_standoff / min_separation") as err:
            TrackingProblem.build(two.Ts, two.uav_params, two.sensors, two.target_model, settings)
        assert "\n" not in str(err.value) and "horizon * stage_span >= 3" in str(err.value)
    # without them, any look-ahead is fine
    TrackingProblem.build(two.Ts, two.uav_params, two.sensors, two.target_model,
                          NMPCSettings(horizon=horizon, stage_span=span))


@pytest.mark.parametrize("state_bounds", [False, True])
@pytest.mark.parametrize("fatrop", [False, True])
def test_simple_bounds_box_the_scaled_commands_and_only_with_state_bounds_the_speed_and_yaw_rate(
        two, state_bounds, fatrop):
    """Scaled variables: every command in [-1, 1]; with ``state_bounds`` the predicted speed and
    yaw-rate states of stages 1..N as well (eq. 2 on the states), never positions or headings."""
    problem = TrackingProblem.build(two.Ts, two.uav_params, two.sensors, two.target_model,
                                    NMPCSettings(horizon=4, state_bounds=state_bounds))
    tr = LiftedTranscription(problem, fatrop_layout=fatrop)
    lay = tr.layout
    u = lay.u.ravel()
    assert np.all(tr.lbx[u] == -1.0) and np.all(tr.ubx[u] == 1.0)
    vw = lay.uav[1:, :, 3:5].ravel()
    free = np.setdiff1d(np.arange(lay.n_w), np.concatenate([u, vw] if state_bounds else [u]))
    if state_bounds:
        assert np.all(tr.lbx[vw] == -1.0) and np.all(tr.ubx[vw] == 1.0)
    assert np.all(tr.lbx[free] == -np.inf) and np.all(tr.ubx[free] == np.inf)
    assert free.size >= lay.uav[1:, :, :3].size + lay.cov[1:].size


def test_the_initial_guess_of_a_plan_outside_the_bounds_is_the_guess_of_the_clipped_plan(two):
    problem = TrackingProblem.build(two.Ts, two.uav_params, two.sensors, two.target_model, NMPCSettings(horizon=4))
    tr = LiftedTranscription(problem)
    x = two.initial_uav_state.copy()
    p = tr.parameters(x, two.target.initial_state, np.diag([1e-2, 1.0, 1e-2, 1.0]))
    centre = 0.5 * (problem.control_lower + problem.control_upper)
    plan = centre + np.array([2.0, -3.0]) * problem.control_range * np.ones((4, 2, 2))   # far outside
    w = np.asarray(tr.initial_guess(p, plan)).ravel()
    clipped = np.clip(plan, problem.control_lower, problem.control_upper)
    np.testing.assert_array_equal(w, np.asarray(tr.initial_guess(p, clipped)).ravel())
    np.testing.assert_array_equal(w[tr.layout.u.ravel()], np.tile([1.0, -1.0], 8))


def _problem(two, n=2, **settings):
    return TrackingProblem.build(two.Ts, [two.uav_params[0]] * n, [two.sensors[0]] * n, two.target_model,
                                 NMPCSettings(**settings))


def _state(n, rng):
    x = np.zeros((n, 5))
    x[:, 0] = 1000.0 * np.arange(n) + rng.normal(0, 100, n)
    x[:, 1] = rng.normal(0, 100, n)
    x[:, 2] = rng.uniform(-np.pi, np.pi, n)
    x[:, 3] = rng.uniform(92, 108, n)
    x[:, 4] = rng.uniform(-0.3, 0.3, n)
    return x


def test_the_layouts_are_frozen_and_count_every_variable_and_constraint(two):
    tr = LiftedTranscription(_problem(two, horizon=4, min_separation=50.0))
    with pytest.raises(dataclasses.FrozenInstanceError):
        tr.layout.n_w = 0
    with pytest.raises(dataclasses.FrozenInstanceError):
        tr.params.size = 0
    assert tr.layout.n_w == tr.nlp["x"].numel() == tr.lbx.size
    assert tr.layout.n_g == tr.nlp["g"].numel() == tr.lbg.size == len(tr.g_keys)
    assert np.all(tr.layout.s[0] == -1)                       # s_0 is data here, not a variable
    fat = LiftedTranscription(_problem(two, horizon=4), fatrop_layout=True)
    assert np.all(fat.layout.s[0] >= 0) and fat.layout.s[0].size == fat.ns


@pytest.mark.parametrize("n", [1, 3])
@pytest.mark.parametrize("fatrop", [False, True])
def test_teams_of_one_and_three_uavs_roll_out_as_the_numpy_prediction(two, n, fatrop):
    """Sizes that depend on the team (2 n commands per stage, the lifted previous command of the
    interleaved layout) are exercised with n != 2, where 2 n and 2 ** n differ."""
    from uavtrack.ocp import prediction as pr

    problem = _problem(two, n=n, horizon=4, stage_span=2)
    tr = LiftedTranscription(problem, fatrop_layout=fatrop)
    assert tr.layout.u.shape == (4, n, 2)
    assert tr.ns == n * 5 + NP_ + (2 * n if fatrop else 0)
    rng = np.random.default_rng(5 + n)
    x = _state(n, rng)
    m = np.array([3000.0, 5.0, 2000.0, -3.0])
    Y = np.linalg.inv(np.diag([400.0, 4.0, 300.0, 2.0]))
    plan = problem.control_lower + rng.random((4, n, 2)) * problem.control_range
    p = tr.parameters(x, m, Y)
    w = np.asarray(tr.initial_guess(p, plan)).ravel()
    assert w.size == tr.layout.n_w
    g = np.asarray(tr.constraint_fn(w, p)).ravel()
    assert np.max(np.abs(g[tr.equality])) < 1e-9
    pred = pr.predict(problem, x, plan, m, Y)
    assert np.max(np.abs(tr.lifted_uav_states(w, p, x) - pred.uav_state[::2])) < 1e-8


@pytest.mark.parametrize("sep", [40.0, 2500.0])
def test_separation_rows_are_the_squared_distance_over_the_squared_separation(two, sep):
    problem = _problem(two, n=3, horizon=5, min_separation=sep)
    tr = LiftedTranscription(problem)
    rng = np.random.default_rng(21)
    x = _state(3, rng)
    plan = problem.control_lower + rng.random((5, 3, 2)) * problem.control_range
    p = tr.parameters(x, np.array([3000.0, 5.0, 2000.0, -3.0]), np.eye(4) * 1e-2)
    w = np.asarray(tr.initial_guess(p, plan)).ravel()
    g = np.asarray(tr.constraint_fn(w, p)).ravel()
    X = tr.lifted_uav_states(w, p, x)                         # stage ends = samples (stage_span 1)
    pairs = [(0, 1), (0, 2), (1, 2)]
    rows = [(r, j, i) for r, (kind, j, i) in enumerate(tr.g_keys) if kind == "path"]
    assert len(rows) == 3 * (5 - 2)
    for r, j, i in rows:
        a, b = pairs[i]
        d2 = float(np.sum((X[j, a, :2] - X[j, b, :2]) ** 2))
        assert g[r] == pytest.approx(d2 / sep**2, rel=1e-9)
    assert np.all(tr.lbg[[r for r, _, _ in rows]] == 1.0)


def test_base_parameters_carry_no_normalization_and_raw_covariances(two):
    tr = LiftedTranscription(_problem(two, horizon=4))
    pl = tr.params
    base = tr.base_parameters(_state(2, np.random.default_rng(2)), np.array([3000.0, 5.0, 2000.0, -3.0]),
                              np.eye(4) * 1e-2)
    assert base[pl.J_hold][0] == 0.0 and base[pl.inv_sigma][0] == 1.0
    assert np.all(base[pl.eps] == 1.0) and np.all(base[pl.inv_eps] == 1.0)
    assert np.all(base[pl.nom][NP_:] == 0.0)                  # rows k >= 1: no nominal
    np.testing.assert_array_equal(tr.parameters(_state(2, np.random.default_rng(2)), np.array([3000.0, 5.0, 2000.0, -3.0]),
                                                np.eye(4) * 1e-2), base)   # parameters' defaults: the same
    p = tr.with_normalization(base, 3.0, 0.25)
    assert p[pl.J_hold][0] == 3.0 and p[pl.inv_sigma][0] == 4.0
    assert base[pl.inv_sigma][0] == 1.0                       # a copy


@pytest.mark.parametrize("separation", [0.0, 150.0])
def test_base_parameters_of_a_five_uav_team_with_and_without_separation_rows(five_uavs, separation):
    """Five UAVs put the parameter blocks past index 256; without separation rows the block of the
    ten pair offsets is empty and nothing is written into it, with them it holds each pair's offset."""
    sc = five_uavs
    settings = NMPCSettings(min_separation=separation)          # the default look-ahead, 9 stages
    tr = LiftedTranscription(TrackingProblem.build(sc.Ts, sc.uav_params, sc.sensors, sc.target_model, settings))
    pl = tr.params
    x = _state(5, np.random.default_rng(5))
    base = tr.base_parameters(x, np.array([3000.0, 5.0, 2000.0, -3.0]), np.eye(4) * 1e-2)
    assert base.shape == (pl.size,) and pl.sep.start > 256
    if separation:
        ii, jj = np.triu_indices(5, 1)
        np.testing.assert_array_equal(base[pl.sep].reshape(10, 2), x[ii, :2] - x[jj, :2])
    else:
        assert pl.sep.stop == pl.sep.start


def test_deviation_scaling_by_hand(two):
    tr = LiftedTranscription(_problem(two, horizon=3))
    N1 = 4
    covs = np.zeros((5, N1, NP_))
    covs[:, :, :] = 2.0                                       # nominal: every entry 2
    covs[1, 2, 3] = 2.5                                       # row 2 spread 0.5
    covs[3, 3, 0] = -4.0                                      # row 3 spread 6
    nom, eps = tr.deviation_scaling(covs)
    np.testing.assert_array_equal(nom, covs[0])
    # rows 0 and 1 do not move: floored at 1e-3 of the largest spread of rows 1.. (6), which is above
    # 1e-12 of their size (2)
    np.testing.assert_allclose(eps, [6e-3, 6e-3, 0.5, 6.0], rtol=1e-15)
    covs[:] = 2.0                                             # nothing moves: 1e-12 of each row's size
    covs[0, 1] = 5.0
    covs[1:, 1] = 5.0
    _, eps = tr.deviation_scaling(covs)
    np.testing.assert_allclose(eps, [2e-12, 5e-12, 2e-12, 2e-12], rtol=1e-15)
    covs *= 1e-6                                              # entries below 1: the floor follows them down
    _, eps = tr.deviation_scaling(covs)
    np.testing.assert_allclose(eps, [2e-18, 5e-18, 2e-18, 2e-18], rtol=1e-15)


def test_shift_stages_moves_every_block_one_stage_earlier_and_keeps_the_last(two):
    tr = LiftedTranscription(_problem(two, horizon=3))
    v = np.arange(10.0)
    blocks = np.array([[1, 2], [4, 5], [7, 8]])
    out = tr.shift_stages(v, blocks)
    np.testing.assert_array_equal(out, [0, 4, 5, 3, 7, 8, 6, 7, 8, 9])
    np.testing.assert_array_equal(v, np.arange(10.0))        # the input is left alone


@pytest.mark.parametrize("n, fatrop", [(1, True), (3, False)])
def test_the_covariance_kept_as_an_expression_gives_the_lifted_objective(two, n, fatrop):
    """``lift_covariance=False`` (docs/nmpc.md: the condensed-covariance variant) has no covariance
    in its states and, at the same plan, the raw objective J of the lifted transcription and of the
    numpy prediction (eq. 19)."""
    from uavtrack.ocp import prediction as pr

    problem = _problem(two, n=n, horizon=4, stage_span=2)
    lifted = LiftedTranscription(problem, fatrop_layout=fatrop)
    kept = LiftedTranscription(problem, fatrop_layout=fatrop, lift_covariance=False)
    assert kept.ncov == 0 and kept.ns == n * 5 + (2 * n if fatrop else 0)
    rng = np.random.default_rng(11 + n)
    x = _state(n, rng)
    m = np.array([3000.0, 5.0, 2000.0, -3.0])
    Y = np.linalg.inv(np.diag([400.0, 4.0, 300.0, 2.0]))
    plan = problem.control_lower + rng.random((4, n, 2)) * problem.control_range
    J_ref = float(pr.predict(problem, x, plan, m, Y).stage_cost.sum())
    for tr in (lifted, kept):
        p = tr.parameters(x, m, Y)
        w = np.asarray(tr.initial_guess(p, plan)).ravel()
        assert w.size == tr.layout.n_w == tr.nlp["x"].numel()
        assert np.max(np.abs(np.asarray(tr.constraint_fn(w, p)).ravel()[tr.equality])) < 1e-9
        assert float(tr.raw_objective_fn(w, p)) == pytest.approx(J_ref, rel=1e-9)


@pytest.mark.parametrize("standoff", [0.5, 1.0, 250.0])
def test_a_standoff_of_any_positive_size_gets_its_rows_scaled_by_it(two, standoff):
    """One row per UAV and steered sample, the squared distance to the predicted target over the
    squared standoff (bound 1), however small the standoff."""
    problem = _problem(two, n=2, horizon=5, min_standoff=standoff, min_separation=0.0)
    tr = LiftedTranscription(problem)
    rng = np.random.default_rng(23)
    x = _state(2, rng)
    m = np.array([3000.0, 5.0, 2000.0, -3.0])
    plan = problem.control_lower + rng.random((5, 2, 2)) * problem.control_range
    p = tr.parameters(x, m, np.eye(4) * 1e-2)
    w = np.asarray(tr.initial_guess(p, plan)).ravel()
    g = np.asarray(tr.constraint_fn(w, p)).ravel()
    X = tr.lifted_uav_states(w, p, x)
    rows = [(r, j, i) for r, (kind, j, i) in enumerate(tr.g_keys) if kind == "path"]
    assert len(rows) == 2 * (5 - 2)
    F = problem.target_model.F
    for r, j, i in rows:
        target = np.linalg.matrix_power(F, j) @ m
        d2 = float((X[j, i, 0] - target[0]) ** 2 + (X[j, i, 1] - target[2]) ** 2)
        assert g[r] == pytest.approx(d2 / standoff**2, rel=1e-9)
