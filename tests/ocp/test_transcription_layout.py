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
