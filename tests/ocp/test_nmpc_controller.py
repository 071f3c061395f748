"""The receding-horizon logic of NMPCController, tested through its public behaviour.

A recording backend (a real :class:`Backend` subclass defined here) returns scripted plans
whose stages, UAVs and components all differ, and keeps every WarmStart and instance it
receives. The tests look only at what ``compute`` returns (commands, ControlStats), what the
backend receives, and ``reset``: warm-start shifting, move blocking, the bound checks, the
fallbacks and their clipping. Every expected value is written out from the documented rules.
"""
from __future__ import annotations

import math
import time

import numpy as np
import pytest

from uavtrack.ocp.backends import make_backend
from uavtrack.ocp.backends.base import Backend, BackendSolution, WarmStart
from uavtrack.ocp.nmpc_controller import NMPCController
from uavtrack.ocp.problem import NMPCSettings, TrackingProblem

# Probe objectives J of the five probe plans (hold, w up, w down, v up, v down): the spread
# max |J_r - J_hold| is 1.5 (the v-down probe), so sigma = objective_scale * 1.5.
PROBES = np.array([10.0, 10.5, 9.0, 10.25, 11.5])
V_LO, V_HI, W_MAX = 90.0, 110.0, 0.35          # Table 2: v0 = 100, dv_max = 10, w_max = 0.35


def distinct_plan(problem: TrackingProblem, call: int) -> np.ndarray:
    """A plan inside the bounds whose every stage, UAV and component differs (and differs per call)."""
    N, n = problem.horizon, problem.n_uavs
    s = np.arange(N)[:, None]
    i = np.arange(n)[None, :]
    frac = (s + 1 + 0.25 * i + 0.05 * call) / (N + 2)                  # in (0, 1)
    plan = np.empty((N, n, 2))
    plan[..., 0] = V_LO + frac * (V_HI - V_LO)
    plan[..., 1] = -W_MAX + (1 - frac) * 2 * W_MAX
    return plan


class Recorder(Backend):
    """Scripted backend: ``script[k]`` describes call k (a dict of BackendSolution fields to change,
    or an exception to raise); by default it returns :func:`distinct_plan` with success."""

    name = "recorder"
    supported_constraints = frozenset({"min_standoff", "min_separation", "state_bounds"})

    def __init__(self, problem, script=(), hard_bounds=True, probes=PROBES):
        super().__init__(problem)
        self.script = list(script)
        self.hard_bounds = hard_bounds
        self.probes = np.asarray(probes, dtype=float)
        self.warm_starts: list[WarmStart] = []
        self.instances = []
        self.plans: list[np.ndarray] = []

    def probe_objectives(self, instance):
        return self.probes.copy()

    def shift_warm(self, data):
        return None if data is None else ("shifted", data)

    def solve(self, instance, warm):
        k = len(self.warm_starts)
        self.warm_starts.append(WarmStart(plan=np.array(warm.plan, dtype=float), data=warm.data))
        self.instances.append(instance)
        change = self.script[k] if k < len(self.script) else {}
        if isinstance(change, Exception):
            raise change
        plan = distinct_plan(self.problem, k)
        sol = dict(plan=plan, objective=-0.5 - k, success=True, status=f"ok {k}", iterations=7 + k,
                   solve_time=0.001 * (k + 1), warm=("warm", k), extra={"custom": float(k)})
        sol.update(change(plan) if callable(change) else change)
        self.plans.append(np.array(sol["plan"], dtype=float))
        return BackendSolution(**sol)


@pytest.fixture(scope="module")
def scenario(two_uavs):
    return two_uavs


def make_problem(scenario, **settings) -> TrackingProblem:
    return TrackingProblem.build(scenario.Ts, scenario.uav_params, scenario.sensors, scenario.target_model,
                                 NMPCSettings(**settings))


def instance(scenario):
    x = scenario.initial_uav_state.copy()
    x[0, 3:5] = [115.0, 0.1]                        # UAV 1 faster than the speed bound: hold plan clips it
    x[1, 3:5] = [95.0, -0.5]                        # UAV 2 turning faster than the yaw-rate bound
    return x, scenario.target.initial_state.copy(), np.linalg.inv(scenario.prior_covariance)


def run(ctrl, scenario, steps):
    x, m, Y = instance(scenario)
    return [ctrl.compute(0.5 * k, x, m, Y) for k in range(steps)]


def shifted(plan: np.ndarray, stages: int) -> np.ndarray:
    """Stage s of the result is stage min(s + stages, N - 1) of ``plan`` (the last one repeated)."""
    N = plan.shape[0]
    return np.stack([plan[min(s + stages, N - 1)] for s in range(N)])


# ------------------------------------------------------------------ success
def test_the_first_solve_is_warm_started_from_the_hold_plan_clipped_to_the_bounds(scenario):
    problem = make_problem(scenario)
    backend = Recorder(problem)
    run(NMPCController(problem, backend), scenario, 1)
    warm = backend.warm_starts[0]
    assert warm.data is None
    expected = np.broadcast_to(np.array([[V_HI, 0.1], [95.0, -W_MAX]]), (problem.horizon, 2, 2))
    np.testing.assert_array_equal(warm.plan, expected)


def test_a_successful_solve_applies_its_first_stage_and_reports_the_backends_figures(scenario):
    problem = make_problem(scenario, objective_scale=0.02)
    backend = Recorder(problem)
    (u, stats), = run(NMPCController(problem, backend), scenario, 1)
    np.testing.assert_array_equal(u, backend.plans[0][0])
    assert stats.success and not stats.fallback
    assert (stats.status, stats.iterations, stats.objective, stats.solve_time) == ("ok 0", 7, -0.5, 0.001)
    assert stats.extra["custom"] == 0.0 and stats.extra["bound_violation"] == 0.0
    # the normalization from the probe objectives: J_hold = J of the hold plan, sigma = scale * spread
    assert stats.extra["J_hold"] == 10.0 and stats.extra["sigma"] == pytest.approx(0.02 * 1.5, rel=1e-15)
    inst = backend.instances[0]
    assert inst.normalization.J_hold == 10.0 and inst.normalization.sigma == pytest.approx(0.03, rel=1e-15)
    x, m, Y = instance(scenario)
    np.testing.assert_array_equal(inst.uav_state, x)
    np.testing.assert_array_equal(inst.target_mean, m)
    np.testing.assert_array_equal(inst.target_information, Y)


def test_the_warm_start_is_the_previous_plan_shifted_one_stage_with_its_data(scenario):
    problem = make_problem(scenario)
    backend = Recorder(problem)
    out = run(NMPCController(problem, backend), scenario, 3)
    for k in (1, 2):
        np.testing.assert_array_equal(backend.warm_starts[k].plan, shifted(backend.plans[k - 1], 1))
        assert backend.warm_starts[k].data == ("shifted", ("warm", k - 1))
        np.testing.assert_array_equal(out[k][0], backend.plans[k][0])
    # the shift is not the identity on these plans
    assert not np.array_equal(backend.warm_starts[1].plan, backend.plans[0])


def test_reset_forgets_the_previous_plan(scenario):
    problem = make_problem(scenario)
    backend = Recorder(problem)
    ctrl = NMPCController(problem, backend)
    run(ctrl, scenario, 2)
    ctrl.reset()
    run(ctrl, scenario, 1)
    np.testing.assert_array_equal(backend.warm_starts[2].plan, backend.warm_starts[0].plan)
    assert backend.warm_starts[2].data is None


def test_a_backend_built_for_another_problem_is_refused(scenario):
    with pytest.raises(ValueError, match="different problem"):
        NMPCController(make_problem(scenario), Recorder(make_problem(scenario)))


# ------------------------------------------------------------- move blocking
def test_with_move_blocking_the_controller_replans_every_sample_from_the_unshifted_plan(scenario):
    """stage_span = 3: a stage lasts three samples, so one sample after a plan was made its first
    stage is still the current one; the controller re-plans at every sample time."""
    problem = make_problem(scenario, horizon=4, stage_span=3)
    backend = Recorder(problem)
    out = run(NMPCController(problem, backend), scenario, 4)
    assert len(backend.warm_starts) == 4
    for k in range(1, 4):
        np.testing.assert_array_equal(backend.warm_starts[k].plan, backend.plans[k - 1])
        assert backend.warm_starts[k].data == ("warm", k - 1)
        np.testing.assert_array_equal(out[k][0], backend.plans[k][0])


def test_with_move_blocking_consecutive_fallbacks_advance_one_stage_every_stage_span_samples(scenario):
    problem = make_problem(scenario, horizon=4, stage_span=3)
    backend = Recorder(problem, script=[{}] + [{"success": False, "status": "failed"}] * 7)
    out = run(NMPCController(problem, backend), scenario, 8)
    A = backend.plans[0]
    # samples 1-2 still fly stage 0 of the plan made at sample 0, samples 3-5 stage 1, 6-7 stage 2
    for k, stage in zip(range(1, 8), (0, 0, 1, 1, 1, 2, 2)):
        np.testing.assert_array_equal(out[k][0], A[stage], err_msg=f"sample {k}")


def test_with_one_sample_per_stage_consecutive_fallbacks_advance_one_stage_per_sample(scenario):
    problem = make_problem(scenario, horizon=4)
    backend = Recorder(problem, script=[{}] + [{"success": False, "status": "failed"}] * 5)
    out = run(NMPCController(problem, backend), scenario, 6)
    A = backend.plans[0]
    for k, stage in zip(range(1, 6), (1, 2, 3, 3, 3)):          # the last stage is held
        np.testing.assert_array_equal(out[k][0], A[stage], err_msg=f"sample {k}")
        assert out[k][1].fallback and not out[k][1].success
    # the backend kept being asked, warm started from the plan being flown, without warm data
    for k in range(2, 6):
        np.testing.assert_array_equal(backend.warm_starts[k].plan, shifted(A, k))
        assert backend.warm_starts[k].data is None


# -------------------------------------------------------------- the bounds
@pytest.mark.parametrize("where, value, excess", [
    ((1, 0, 0), V_HI * 1.001, V_HI * 0.001),            # speed 0.1 % above its upper bound
    ((2, 1, 1), -2 * W_MAX, W_MAX),                     # yaw rate twice its lower bound
    ((0, 1, 0), V_LO - 1e-6, 1e-6),                     # a micro-violation, far above round-off
])
def test_a_hard_bound_backend_violating_the_bounds_falls_back(scenario, where, value, excess):
    problem = make_problem(scenario)

    def violate(plan):
        plan = plan.copy()
        plan[where] = value
        return {"plan": plan}

    backend = Recorder(problem, script=[{}, violate])
    out = run(NMPCController(problem, backend), scenario, 2)
    u, stats = out[1]
    assert stats.fallback and not stats.success and stats.status.startswith("plan violates the bounds by")
    assert stats.extra["bound_violation"] == pytest.approx(excess, rel=1e-6)
    np.testing.assert_array_equal(u, backend.plans[0][1])         # the shifted previous plan
    assert math.isnan(stats.objective)


def test_a_violation_within_round_off_is_accepted_unchanged(scenario):
    problem = make_problem(scenario)

    def touch(plan):
        plan = plan.copy()
        plan[0, 0, 0] = V_HI + 5e-10                                # below the documented 1e-9
        return {"plan": plan}

    backend = Recorder(problem, script=[touch])
    (u, stats), = run(NMPCController(problem, backend), scenario, 1)
    assert stats.success and not stats.fallback
    assert u[0, 0] == V_HI + 5e-10
    assert stats.extra["bound_violation"] == pytest.approx(5e-10, rel=1e-5)


@pytest.mark.parametrize("value, clipped", [(V_HI * 1.001, V_HI), (2 * W_MAX, W_MAX)])
def test_a_soft_bound_backends_plan_is_clipped_and_counted(scenario, value, clipped):
    problem = make_problem(scenario)
    component = 0 if clipped == V_HI else 1

    def violate(plan):
        plan = plan.copy()
        plan[:, 1, component] = value
        return {"plan": plan}

    backend = Recorder(problem, script=[violate, {"success": False, "status": "failed"}], hard_bounds=False)
    out = run(NMPCController(problem, backend), scenario, 2)
    u, stats = out[0]
    assert stats.success and not stats.fallback
    assert stats.extra["bound_violation"] == pytest.approx(value - clipped, rel=1e-12)
    expected = backend.plans[0][0].copy()
    expected[1, component] = clipped
    np.testing.assert_array_equal(u, expected)
    # what the controller stored is the clipped plan: the fallback flies its next stage
    expected = backend.plans[0][1].copy()
    expected[1, component] = clipped
    np.testing.assert_array_equal(out[1][0], expected)


def test_the_fallback_clips_a_stored_plan_that_touches_the_bounds(scenario):
    """A plan accepted with a round-off violation (5e-10 above the speed bound in stage 1) is stored as
    it is; when the next solve fails, the fallback flies stage 1 clipped exactly onto the bound."""
    problem = make_problem(scenario)

    def touch(plan):
        plan = plan.copy()
        plan[1, 0, 0] = V_HI + 5e-10
        plan[1, 1, 1] = -W_MAX - 5e-10
        return {"plan": plan}

    backend = Recorder(problem, script=[touch, {"success": False, "status": "failed"}])
    out = run(NMPCController(problem, backend), scenario, 2)
    u, stats = out[1]
    assert stats.fallback
    assert u[0, 0] == V_HI and u[1, 1] == -W_MAX
    assert u[0, 1] == backend.plans[0][1, 0, 1] and u[1, 0] == backend.plans[0][1, 1, 0]


# --------------------------------------------------------------- fallbacks
FAILURES = [
    ({"success": False, "status": "Infeasible_Problem_Detected"}, "Infeasible_Problem_Detected"),
    ({"success": False, "status": ""}, "failed"),
    (lambda plan: {"plan": np.where(np.arange(plan.size).reshape(plan.shape) == 5, np.nan, plan)}, "non-finite plan"),
    (lambda plan: {"plan": plan[:-1]}, "plan of shape (8, 2, 2), expected (9, 2, 2)"),
    (lambda plan: {"plan": np.concatenate([plan, plan[-1:]])}, "plan of shape (10, 2, 2), expected (9, 2, 2)"),
    (lambda plan: {"plan": np.concatenate([plan, plan[..., :1]], axis=-1)}, "plan of shape (9, 2, 3), expected"),
    ({"solve_time": 2.0}, "time_limit"),
    (RuntimeError("solver crashed"), "error: RuntimeError: solver crashed"),
]


@pytest.mark.parametrize("change, status", FAILURES, ids=["failed", "no-status", "nan", "short", "long", "wide", "slow", "raises"])
def test_a_failed_solve_flies_the_shifted_previous_plan_and_the_next_solve_recovers(scenario, change, status):
    problem = make_problem(scenario, time_limit=1.0)
    backend = Recorder(problem, script=[{}, change, {}])
    out = run(NMPCController(problem, backend), scenario, 3)
    u, stats = out[1]
    assert stats.fallback and not stats.success and stats.status.startswith(status)
    assert math.isnan(stats.objective)
    np.testing.assert_array_equal(u, backend.plans[0][1])
    # the next solve starts from the plan being flown, shifted again, without stale warm data
    np.testing.assert_array_equal(backend.warm_starts[2].plan, shifted(backend.plans[0], 2))
    assert backend.warm_starts[2].data is None
    u3, s3 = out[2]
    assert s3.success and not s3.fallback
    np.testing.assert_array_equal(u3, backend.plans[-1][0])


def test_a_failure_on_the_first_step_flies_cruise(scenario):
    problem = make_problem(scenario)
    backend = Recorder(problem, script=[{"success": False, "status": "failed"}])
    ctrl = NMPCController(problem, backend)
    (u, stats), = run(ctrl, scenario, 1)
    assert stats.fallback and not stats.success
    np.testing.assert_array_equal(u, [[100.0, 0.0], [100.0, 0.0]])          # [v0, 0] per UAV
    # nothing is stored from a cruise fallback: the next solve starts from the hold plan again
    x, m, Y = instance(scenario)
    ctrl.compute(0.5, x, m, Y)
    np.testing.assert_array_equal(backend.warm_starts[1].plan, backend.warm_starts[0].plan)


def test_a_failed_normalization_falls_back_without_calling_the_solver(scenario):
    problem = make_problem(scenario)
    backend = Recorder(problem, probes=[10.0, np.nan, 9.0, 10.0, 10.0])
    (u, stats), = run(NMPCController(problem, backend), scenario, 1)
    assert stats.fallback and stats.status.startswith("normalization failed") and stats.iterations == 0
    assert stats.solve_time == 0.0
    assert backend.warm_starts == []
    np.testing.assert_array_equal(u, [[100.0, 0.0], [100.0, 0.0]])


def test_a_uav_over_the_target_estimate_flies_the_previous_plan_without_calling_the_solver(scenario):
    problem = make_problem(scenario)
    backend = Recorder(problem)
    ctrl = NMPCController(problem, backend)
    x, m, Y = instance(scenario)
    ctrl.compute(0.0, x, m, Y)
    over = m.copy()
    over[[0, 2]] = x[1, :2] + [0.6, -0.6]                            # 0.85 m from UAV 2; floor 1 m
    u, stats = ctrl.compute(0.5, x, over, Y)
    assert len(backend.warm_starts) == 1
    assert stats.fallback and "UAV 2 over the target" in stats.status and stats.iterations == 0
    np.testing.assert_array_equal(u, backend.plans[0][1])


def test_the_lowest_numbered_uav_over_the_target_is_named(scenario):
    problem = make_problem(scenario)
    ctrl = NMPCController(problem, Recorder(problem))
    x, m, Y = instance(scenario)
    x[0, :2] = x[1, :2] + [0.3, 0.0]
    over = m.copy()
    over[[0, 2]] = x[1, :2] + [0.15, 0.2]                             # 0.25 m from both UAVs
    _, stats = ctrl.compute(0.0, x, over, Y)
    assert stats.fallback and stats.status.startswith("UAV 1 over the target")


# ------------------------------------------------------- the instance's checks
@pytest.mark.parametrize("shape", [(2, 4), (1, 5), (2, 6), (3, 5), (10,)])
def test_a_uav_state_of_another_shape_is_refused_by_the_controller(scenario, shape):
    from uavtrack.core.errors import ConfigError

    problem = make_problem(scenario)
    backend = Recorder(problem)
    _, m, Y = instance(scenario)
    with pytest.raises(ConfigError, match=r"uav_state must be a finite \(2, 5\) array"):
        NMPCController(problem, backend).compute(0.0, np.zeros(shape), m, Y)
    assert not backend.warm_starts


@pytest.mark.parametrize("shape", [(5,), (3,), (4, 1), (1, 4)])
def test_a_target_mean_of_another_shape_is_refused_by_the_controller(scenario, shape):
    from uavtrack.core.errors import ConfigError

    problem = make_problem(scenario)
    x, _, Y = instance(scenario)
    with pytest.raises(ConfigError, match="target_mean must be a finite"):
        NMPCController(problem, Recorder(problem)).compute(0.0, x, np.ones(shape), Y)


@pytest.mark.parametrize("i, j", [(0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3)])
@pytest.mark.parametrize("how", ["upper", "lower", "antisymmetric"])
def test_an_information_matrix_asymmetric_in_any_one_pair_is_refused_by_the_controller(scenario, i, j, how):
    """One triangle holds the entry (the other 0), or the two hold opposite values, so neither the
    difference, its size, a product nor a sum of the pair can hide it."""
    from uavtrack.core.errors import ConfigError

    problem = make_problem(scenario)
    x, m, _ = instance(scenario)
    Y = np.diag([4e-2, 2.0, 3e-2, 1.0])
    Y[(i, j) if how != "lower" else (j, i)] = 1e-3                # symmetric part stays positive definite
    if how == "antisymmetric":
        Y[j, i] = -1e-3
    with pytest.raises(ConfigError, match="symmetric positive-definite"):
        NMPCController(problem, Recorder(problem)).compute(0.0, x, m, Y)
    Y = 0.5 * (Y + Y.T)                                           # the symmetric one is planned for
    _, stats = NMPCController(problem, Recorder(problem)).compute(0.0, x, m, Y)
    assert stats.success


@pytest.mark.parametrize("pair, twin", [((i, j), t) for i, j in [(0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3)]
                                        for t in ((i, i), (j, j))])
def test_an_asymmetric_pair_is_refused_even_where_one_of_its_entries_equals_a_diagonal_entry(scenario, pair, twin):
    """Y[j, i] = Y[twin] = 1 and Y[i, j] = 1.001: a check comparing the pair with the diagonal entry
    instead of its mirror sees no asymmetry."""
    from uavtrack.core.errors import ConfigError

    problem = make_problem(scenario)
    x, m, _ = instance(scenario)
    i, j = pair
    for a, b in ((i, j), (j, i)):
        Y = np.diag([10.0, 10.0, 10.0, 10.0])
        Y[twin] = 1.0
        Y[b, a], Y[a, b] = 1.0, 1.001
        assert np.all(np.linalg.eigvalsh(0.5 * (Y + Y.T)) > 0)
        with pytest.raises(ConfigError, match="symmetric positive-definite"):
            NMPCController(problem, Recorder(problem)).compute(0.0, x, m, Y)


@pytest.mark.parametrize("shape", [(5, 5), (3, 3), (4, 5), (16,)])
def test_an_information_matrix_of_another_shape_is_refused_by_the_controller(scenario, shape):
    from uavtrack.core.errors import ConfigError

    problem = make_problem(scenario)
    x, m, _ = instance(scenario)
    Y = np.eye(5)[:shape[0], :shape[-1]] if len(shape) == 2 else np.eye(4).ravel()
    with pytest.raises(ConfigError, match=r"symmetric positive-definite \(4, 4\)"):
        NMPCController(problem, Recorder(problem)).compute(0.0, x, m, Y)
    # a 5 x 5 SPD matrix whose raveled entries at the 4 x 4 mirror positions agree pairwise
    Y5 = np.diag([10.0, 1.0, 1.0, 10.0, 10.0])
    Y5[0, 3] = Y5[3, 0] = Y5[1, 4] = Y5[4, 1] = 1.0
    with pytest.raises(ConfigError, match=r"symmetric positive-definite \(4, 4\)"):
        NMPCController(problem, Recorder(problem)).compute(0.0, x, m, Y5)


def test_a_target_mean_whose_entries_sum_to_zero_is_planned_for(scenario):
    problem = make_problem(scenario)
    x, _, Y = instance(scenario)
    m = np.array([5000.0, -3.0, -4997.0, 0.0])
    _, stats = NMPCController(problem, Recorder(problem)).compute(0.0, x, m, Y)
    assert stats.success


def test_an_information_matrix_that_is_not_positive_definite_is_refused_by_the_controller(scenario):
    from uavtrack.core.errors import ConfigError

    problem = make_problem(scenario)
    x, m, _ = instance(scenario)
    big_coupling = np.full((4, 4), 20.0) - 19.0 * np.eye(4)          # symmetric, eigenvalues 61 and -19
    for Y in (np.diag([1.0, 1.0, -1e-3, 1.0]), np.diag([1.0, 0.0, 1.0, 1.0]), np.full((4, 4), np.nan), big_coupling,
              -np.eye(4), np.diag([np.inf, 1.0, 1.0, 1.0])):
        with pytest.raises(ConfigError, match="symmetric positive-definite"):
            NMPCController(problem, Recorder(problem)).compute(0.0, x, m, Y)


# ------------------------------------------------------- the preparation phase
class Preparer(Recorder):
    """A recorder with a preparation phase: keeps every (instance, warm start) it is prepared with."""

    prepares = True

    def __init__(self, problem, **kw):
        self.prepared = []
        super().__init__(problem, **kw)

    def prepare(self, instance, warm):
        self.prepared.append((instance, None if warm is None else
                              WarmStart(plan=np.array(warm.plan, dtype=float), data=warm.data)))


def test_prepare_linearizes_at_the_predicted_next_instance_around_the_shifted_plan(scenario):
    from uavtrack.ocp.prediction import predict_next_instance

    problem = make_problem(scenario)
    backend = Preparer(problem)
    ctrl = NMPCController(problem, backend)
    assert backend.prepared == [(None, None)]                      # construction forgets old preparations
    ctrl.prepare()                                                 # nothing solved yet: nothing to prepare
    assert len(backend.prepared) == 1
    x, m, Y = instance(scenario)
    ctrl.compute(0.0, x, m, Y)
    t0 = time.perf_counter()
    ctrl.prepare()
    wall = time.perf_counter() - t0
    (inst, warm), = backend.prepared[1:]
    x1, m1, Y1 = predict_next_instance(problem, x, backend.plans[0][0], m, Y)
    np.testing.assert_array_equal(inst.uav_state, x1)
    np.testing.assert_array_equal(inst.target_mean, m1)
    np.testing.assert_array_equal(inst.target_information, Y1)
    np.testing.assert_array_equal(warm.plan, shifted(backend.plans[0], 1))
    assert warm.data == ("shifted", ("warm", 0))
    _, stats = ctrl.compute(0.5, x1, m1, Y1)                       # the feedback: shifted once, not twice
    np.testing.assert_array_equal(backend.warm_starts[1].plan, shifted(backend.plans[0], 1))
    assert 0.0 <= stats.extra["prepare_time"] <= wall
    _, stats = ctrl.compute(1.0, x1, m1, Y1)                       # no preparation in between
    assert "prepare_time" not in stats.extra
    ctrl.reset()
    assert backend.prepared[-1] == (None, None)


def test_a_solver_that_raises_reports_the_time_it_took(scenario):
    import time

    problem = make_problem(scenario)
    ctrl = NMPCController(problem, Recorder(problem, script=[lambda plan: time.sleep(0.02) or 1 / 0]))
    x, m, Y = instance(scenario)
    t0 = time.perf_counter()
    _, stats = ctrl.compute(0.0, x, m, Y)
    wall = time.perf_counter() - t0
    assert stats.fallback and stats.status == "error: ZeroDivisionError: division by zero"
    assert 0.02 <= stats.solve_time <= wall and stats.iterations == 0


class PrepareMethodOnly(Recorder):
    """A backend with a ``prepare`` method that does not declare ``prepares``."""

    def __init__(self, problem, **kw):
        self.prepared = []
        super().__init__(problem, **kw)

    def prepare(self, instance, warm):
        self.prepared.append(instance)


class PrepareDeclaredOff(PrepareMethodOnly):
    prepares = False


@pytest.mark.parametrize("kind", [PrepareMethodOnly, PrepareDeclaredOff])
def test_a_backend_with_a_prepare_method_is_prepared_only_if_it_declares_prepares(scenario, kind):
    problem = make_problem(scenario)
    backend = kind(problem)
    ctrl = NMPCController(problem, backend)
    x, m, Y = instance(scenario)
    ctrl.compute(0.0, x, m, Y)
    ctrl.prepare()
    ctrl.reset()
    assert backend.prepared == []


def test_a_uav_far_from_the_estimate_along_one_axis_is_not_over_it(scenario):
    problem = make_problem(scenario)
    backend = Recorder(problem)
    x, m, Y = instance(scenario)
    m = m.copy()
    m[[0, 2]] = [x[0, 0], 2000.0]                                    # UAV 1 right below it, 2 km off in y
    x[0, 1] = 2.0
    _, stats = NMPCController(problem, backend).compute(0.0, x, m, Y)
    assert stats.success and len(backend.warm_starts) == 1


def test_a_solve_that_takes_exactly_the_time_limit_is_accepted(scenario):
    problem = make_problem(scenario, time_limit=0.25)
    backend = Recorder(problem, script=[{"solve_time": 0.25}, {"solve_time": 0.2500001}])
    ctrl = NMPCController(problem, backend)
    x, m, Y = instance(scenario)
    _, first = ctrl.compute(0.0, x, m, Y)
    _, second = ctrl.compute(0.5, x, m, Y)
    assert first.success and not first.fallback
    assert second.fallback and second.status == "time_limit"


def test_after_a_fallback_nothing_is_prepared(scenario):
    problem = make_problem(scenario)
    backend = Preparer(problem, script=[RuntimeError("solver crashed")])
    ctrl = NMPCController(problem, backend)
    x, m, Y = instance(scenario)
    _, stats = ctrl.compute(0.0, x, m, Y)
    assert stats.fallback
    ctrl.prepare()
    assert backend.prepared == [(None, None)]


# ------------------------------------------------- a real solver, move blocking
class RecordingIpopt(Backend):
    """The ipopt backend behind a recorder of what the controller passes in."""

    name = "recording_ipopt"
    supported_constraints = frozenset({"min_standoff", "min_separation", "state_bounds"})

    def __init__(self, problem):
        super().__init__(problem)
        self.inner = make_backend("ipopt", problem)
        self.warm_starts, self.plans = [], []

    def normalization(self, instance):
        return self.inner.normalization(instance)

    def shift_warm(self, data):
        return self.inner.shift_warm(data)

    def solve(self, instance, warm):
        self.warm_starts.append(np.array(warm.plan))
        sol = self.inner.solve(instance, warm)
        self.plans.append(np.array(sol.plan))
        return sol


def test_a_closed_loop_with_move_blocking_flies_the_first_stage_of_every_plan(scenario):
    from uavtrack.sim.closed_loop.runner import run_closed_loop

    problem = make_problem(scenario, horizon=4, stage_span=2)
    backend = RecordingIpopt(problem)
    res = run_closed_loop(scenario, NMPCController(problem, backend), duration=5.0, progress=False)
    assert np.all(res["solver_success"]) and len(backend.plans) == res.steps == 10
    for k in range(res.steps):
        np.testing.assert_array_equal(res["control_cmd"][k], backend.plans[k][0])
        if k:
            np.testing.assert_array_equal(backend.warm_starts[k], backend.plans[k - 1])   # not yet shifted
    assert problem.plan_in_bounds(np.array(backend.plans), tol=1e-9)


def test_an_asymmetry_below_1e_9_in_absolute_terms_but_above_it_relative_to_a_small_matrix_is_refused(scenario):
    """The symmetry tolerance is relative to the largest entry, whatever its size (here 1e-6)."""
    from uavtrack.core.errors import ConfigError

    problem = make_problem(scenario)
    x, m, _ = instance(scenario)
    Y = np.diag([1e-6, 1e-6, 1e-6, 1e-6])
    Y[0, 1], Y[1, 0] = 1e-8, 1e-8 + 1e-12                        # 1e-12 absolute, 1e-6 relative
    with pytest.raises(ConfigError, match="symmetric positive-definite"):
        NMPCController(problem, Recorder(problem)).compute(0.0, x, m, Y)


@pytest.mark.parametrize("scale", [1e-6, 1.0, 1e3])
def test_a_valid_instance_is_accepted_without_the_problems_slower_check(scenario, monkeypatch, scale):
    """The controller's own checks accept every valid instance (symmetric to 1e-9 relative, at any
    scale) without calling ``TrackingProblem.check_instance``, which is there for the error message."""
    problem = make_problem(scenario)
    x, m, _ = instance(scenario)
    Y = scale * np.array([[4.0, 1.0, 0.5, 0.0], [1.0, 3.0, 0.0, 0.2], [0.5, 0.0, 2.0, 0.1], [0.0, 0.2, 0.1, 1.0]])
    Y[2, 0] += 0.4e-9 * 4.0 * scale                              # asymmetric by 0.4e-9 of the largest entry
    calls = []
    monkeypatch.setattr(TrackingProblem, "check_instance", lambda self, *a: calls.append(a))
    ctrl = NMPCController(problem, Recorder(problem))
    _, stats = ctrl.compute(0.0, x, m, Y)
    _, stats2 = ctrl.compute(0.5, x, m, 0.5 * (Y + Y.T))
    assert stats.success and stats2.success
    assert calls == []


def test_a_uav_over_the_target_off_both_axes_is_found_and_nothing_is_timed(scenario):
    problem = make_problem(scenario)
    backend = Recorder(problem)
    x, m, Y = instance(scenario)
    x[0, :2] = [3000.0, -4000.0]
    m = m.copy()
    m[[0, 2]] = [3000.3, -4000.4]                                 # 0.5 m from UAV 1; floor 1 m
    _, stats = NMPCController(problem, backend).compute(0.0, x, m, Y)
    assert stats.fallback and stats.status.startswith("UAV 1 over the target")
    assert stats.solve_time == 0.0 and stats.iterations == 0 and backend.warm_starts == []


def test_a_uav_exactly_at_its_planning_floor_is_not_over_the_target(scenario):
    problem = make_problem(scenario)
    floor = float(problem.sensors[0].planning_min_range)
    backend = Recorder(problem)
    x, m, Y = instance(scenario)
    x[0, :2] = [3000.0, -4000.0]
    m = m.copy()
    m[[0, 2]] = [3000.0 + floor, -4000.0]                         # the distance is the floor, exactly
    assert math.hypot(x[0, 0] - m[0], x[0, 1] - m[2]) == floor
    _, stats = NMPCController(problem, backend).compute(0.0, x, m, Y)
    assert stats.success and len(backend.warm_starts) == 1


def test_a_long_failure_message_is_kept_to_its_first_120_characters(scenario):
    problem = make_problem(scenario)
    ctrl = NMPCController(problem, Recorder(problem, script=[RuntimeError("x" * 300)]))
    x, m, Y = instance(scenario)
    _, stats = ctrl.compute(0.0, x, m, Y)
    expected = ("error: RuntimeError: " + "x" * 300)[:120]
    assert stats.fallback and stats.status == expected and len(expected) == 120
