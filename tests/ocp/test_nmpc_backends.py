"""CasADi backends: agreement on the optimum, hard bounds, optional constraints, bad input, silence."""
from __future__ import annotations


import numpy as np
import pytest

from uavtrack.ocp import prediction as pr
from uavtrack.ocp.backends import Backend, make_backend
from uavtrack.ocp.backends.base import PlanningInstance, WarmStart
from uavtrack.ocp.nmpc_controller import NMPCController
from uavtrack.ocp.problem import NMPCSettings, TrackingProblem
from uavtrack.ocp.uav_model import FIRST_STEERED_SAMPLE
from uavtrack.core.errors import ConfigError
from uavtrack.sim.planners.nmpc import build_problem
from uavtrack.sim.closed_loop.instances import closed_loop_instances

BACKENDS = ("ipopt", "sqpmethod", "fatrop")


def _reference(problem):
    return make_backend("ipopt", problem, {"ipopt.tol": 1e-12, "ipopt.mu_init": 1e-1, "ipopt.max_iter": 500})


def _check_agreement(problem, instances, names):
    """Each backend recovers >= 99.9 % of J_hold - J_ref and matches the reference's first control."""
    ref = _reference(problem)
    backends = {name: make_backend(name, problem) for name in names}
    for inst in instances:
        x, m, Y = inst.uav_state, inst.target_mean, inst.target_information
        hold = problem.hold_plan(x)
        J_hold = pr.raw_objective(problem, x, hold, m, Y)
        r = ref.solve(inst, WarmStart(hold))
        assert r.success, r.status
        J_ref = pr.raw_objective(problem, x, r.plan, m, Y)
        gain = J_hold - J_ref
        assert gain > 0
        for name, backend in backends.items():
            sol = backend.solve(inst, WarmStart(hold))
            assert sol.success, (name, sol.status)
            J = pr.raw_objective(problem, x, sol.plan, m, Y)
            assert (J_hold - J) >= 0.999 * gain, (name, (J_hold - J) / gain)
            du = np.abs(sol.plan[0] - r.plan[0]) / problem.control_range
            assert np.max(du) <= 1e-3, (name, du)
            assert problem.plan_in_bounds(sol.plan, tol=1e-9)


def test_backends_agree_on_two_uav_instances(two_uavs):
    problem = build_problem(two_uavs.planner_context("ipopt"))
    _check_agreement(problem, closed_loop_instances(two_uavs, [0.0, 150.0, 400.0]), BACKENDS)


@pytest.mark.slow                 # the two-UAV agreement test checks the same in the default run
def test_ipopt_and_fatrop_agree_on_five_uav_instances(five_uavs):
    problem = build_problem(five_uavs.planner_context("ipopt"))
    _check_agreement(problem, closed_loop_instances(five_uavs, [0.0, 300.0]), ("ipopt", "fatrop"))


@pytest.mark.slow
def test_sqpmethod_agrees_on_five_uav_instances(five_uavs):
    problem = build_problem(five_uavs.planner_context("ipopt"))
    _check_agreement(problem, closed_loop_instances(five_uavs, [0.0, 300.0]), ("sqpmethod",))


def _random_instance(scenario, rng):
    x = scenario.initial_uav_state.copy()
    n = len(x)
    x[:, :2] += rng.normal(0, 3000, (n, 2))
    x[:, 2] = rng.uniform(-np.pi, np.pi, n)
    x[:, 3] = rng.uniform(90, 110, n)
    x[:, 4] = rng.uniform(-0.35, 0.35, n)
    m = scenario.target.initial_state + np.concatenate([rng.normal(0, 50, 1), rng.normal(0, 2, 1),
                                                        rng.normal(0, 50, 1), rng.normal(0, 2, 1)])
    A = rng.normal(0, 1, (4, 4))
    P = np.diag(rng.uniform(5, 200, 4)) + A @ A.T
    return PlanningInstance(x, m, np.linalg.inv(P))


@pytest.mark.parametrize("name", BACKENDS)
def test_every_plan_lies_inside_the_bounds_exactly(two_uavs, name):
    problem = build_problem(two_uavs.planner_context("ipopt"))
    backend = make_backend(name, problem)
    rng = np.random.default_rng(2024)
    for _ in range(4):
        inst = _random_instance(two_uavs, rng)
        guess = problem.control_lower + rng.random((problem.horizon, 2, 2)) * problem.control_range
        sol = backend.solve(inst, WarmStart(guess))
        assert sol.success, sol.status
        assert np.all(sol.plan >= problem.control_lower - 1e-9)
        assert np.all(sol.plan <= problem.control_upper + 1e-9)


def _close_instance(scenario, rng):
    """UAV 1 flies straight at the target from 1.4 km; UAV 2 flies at UAV 1 from 400 m."""
    m = np.array([10000.0, 8.0, 0.0, 0.0])
    x = np.array([[8600.0, 0.0, 0.0, 100.0, 0.0],
                  [8600.0, -400.0, np.pi / 2, 100.0, 0.0]])
    x[:, :2] += rng.normal(0, 20, (2, 2))
    return PlanningInstance(x, m, np.diag([1 / 50.0, 1 / 2.0, 1 / 60.0, 1 / 3.0]))


@pytest.mark.parametrize("name", BACKENDS)
def test_standoff_and_separation_hold_on_the_predicted_plan(two_uavs, name):
    settings = NMPCSettings(min_standoff=1000.0, min_separation=300.0, state_bounds=True)
    problem = TrackingProblem.build(two_uavs.Ts, two_uavs.uav_params, two_uavs.sensors, two_uavs.target_model, settings)
    backend = make_backend(name, problem)
    rng = np.random.default_rng(1)
    for _ in range(2):
        inst = _close_instance(two_uavs, rng)
        x = inst.uav_state
        # without the constraints, both would be violated by holding course
        hold = pr.predict(problem, x, problem.hold_plan(x), inst.target_mean, inst.target_information)
        assert np.min(np.hypot(*(hold.uav_state[1:, 0, :2] - hold.target_mean[1:][:, [0, 2]]).T)) < 1000
        sol = backend.solve(inst, WarmStart(problem.hold_plan(x)))
        assert sol.success, sol.status
        pred = pr.predict(problem, x, sol.plan, inst.target_mean, inst.target_information)
        k0 = FIRST_STEERED_SAMPLE
        tpos = pred.target_mean[k0:][:, [0, 2]]
        for i in range(2):
            dist = np.hypot(*(pred.uav_state[k0:, i, :2] - tpos).T)
            assert np.all(dist >= 1000.0 * (1 - 1e-6))
        sep = np.hypot(*(pred.uav_state[k0:, 0, :2] - pred.uav_state[k0:, 1, :2]).T)
        assert np.all(sep >= 300.0 * (1 - 1e-6))
        vw = pred.uav_state[1:, :, 3:5]
        assert np.all(vw >= problem.control_lower - 1e-9) and np.all(vw <= problem.control_upper + 1e-9)


@pytest.mark.parametrize("name", BACKENDS)
def test_a_uav_riding_its_standoff_gets_a_plan_when_the_estimate_moves_towards_it(two_uavs, name):
    """UAV 1 flies along its 1000 m standoff circle, 10 m inside it after the estimate moved:
    its positions at samples 1 and 2 are inside whatever the commands (measured before the rule
    of FIRST_STEERED_SAMPLE: Infeasible_Problem_Detected from ipopt, Search_Direction_Becomes_Too_Small
    from sqpmethod, Maximum_Iterations_Exceeded from fatrop), and the plan keeps
    the standoff from sample 3 on."""
    settings = NMPCSettings(min_standoff=1000.0)
    problem = TrackingProblem.build(two_uavs.Ts, two_uavs.uav_params, two_uavs.sensors, two_uavs.target_model, settings)
    m = np.array([10000.0, 0.0, 0.0, 0.0])       # a target at rest: the circle does not move
    x = np.array([[10000.0, -990.0, 0.0, 100.0, 0.0],       # on the circle's tangent, 10 m inside
                  [4000.0, -3000.0, 0.5, 100.0, 0.0]])
    inst = PlanningInstance(x, m, np.diag([1 / 50.0, 1 / 2.0, 1 / 60.0, 1 / 3.0]))
    for v, w in [(90.0, -0.35), (90.0, 0.35), (110.0, -0.35), (110.0, 0.35)]:   # the corners of eq. (2)
        plan = problem.hold_plan(x)
        plan[:, 0] = [v, w]
        pred = pr.predict(problem, x, plan, m, inst.target_information)
        early = np.hypot(*(pred.uav_state[1:FIRST_STEERED_SAMPLE, 0, :2] - [10000.0, 0.0]).T)
        assert np.all(early < 1000.0)                       # no command gets these out
    sol = make_backend(name, problem).solve(inst, WarmStart(problem.hold_plan(x)))
    assert sol.success, sol.status
    pred = pr.predict(problem, x, sol.plan, m, inst.target_information)
    dist = np.hypot(*(pred.uav_state[FIRST_STEERED_SAMPLE:, 0, :2] - pred.target_mean[FIRST_STEERED_SAMPLE:][:, [0, 2]]).T)
    assert np.all(dist >= 1000.0 * (1 - 1e-6))


def test_the_first_steered_sample_is_the_first_one_the_yaw_command_moves(two_uavs):
    """Two yaw-rate commands give the same predicted positions at samples 1 and 2 and different
    ones at sample 3 (eq. 3: the yaw command enters the heading that sample 3 is stepped with)."""
    problem = TrackingProblem.build(two_uavs.Ts, two_uavs.uav_params, two_uavs.sensors, two_uavs.target_model,
                                    NMPCSettings())
    x = two_uavs.initial_uav_state.copy()
    plans = [problem.hold_plan(x), problem.hold_plan(x)]
    plans[1][:, :, 1] = 0.35
    m, Y = two_uavs.target.initial_state, np.diag([1 / 100.0, 1 / 50.0, 1 / 100.0, 1 / 50.0])
    a, b = (pr.predict(problem, x, plan, m, Y).uav_state[:, 0, :2] for plan in plans)
    np.testing.assert_array_equal(a[:FIRST_STEERED_SAMPLE], b[:FIRST_STEERED_SAMPLE])
    assert np.hypot(*(a[FIRST_STEERED_SAMPLE] - b[FIRST_STEERED_SAMPLE])) > 1.0


# ------------------------------------------------------------------- bad input
def test_unknown_backend_is_refused_with_the_known_names(two_uavs):
    with pytest.raises(ConfigError, match="unknown NMPC backend 'nope'.*ipopt"):
        make_backend("nope", build_problem(two_uavs.planner_context("ipopt")))


@pytest.mark.parametrize("name,options,match", [
    ("ipopt", {"ipopt.no_such_option": 1}, "no_such_option"),
    ("ipopt", {"verbose": 3}, "verbose"),
    ("sqpmethod", {"bogus": 1}, "bogus"),
    ("fatrop", {"fatrop.bogus": 1}, "fatrop.bogus"),
])
def test_unknown_backend_options_are_refused_naming_them(two_uavs, name, options, match):
    with pytest.raises(ConfigError, match=match):
        make_backend(name, build_problem(two_uavs.planner_context("ipopt")), options)


@pytest.mark.parametrize("name,options,match", [
    ("fatrop", {"fatrop.max_iter": "x"}, r"fatrop.max_iter = 'x'.*integer"),
    ("fatrop", {"fatrop.tol": True}, r"fatrop.tol = True.*real"),
    ("ipopt", {"ipopt.max_iter": 5.5}, r"ipopt.max_iter = 5.5.*integer"),
    ("ipopt", {"ipopt.tol": True}, r"ipopt.tol = True.*real"),
    ("ipopt", {"ipopt": {"mu_strategy": 1}}, r"ipopt.mu_strategy = 1.*string"),
    ("ipopt", {"ipopt.mu_strategy": "fastest"}, r"mu_strategy = 'fastest'.*\"adaptive\""),
    ("ipopt", {"print_time": 1}, r"print_time = 1.*true or false"),
    ("sqpmethod", {"max_iter": 2.0}, r"max_iter = 2.0.*integer"),
    ("sqpmethod", {"qpsol_options": "x"}, r"qpsol_options = 'x'.*table"),
])
def test_solver_options_of_the_wrong_type_are_refused_not_converted(two_uavs, name, options, match):
    with pytest.raises(ConfigError, match=match):
        make_backend(name, build_problem(two_uavs.planner_context(name)), options)


def test_solver_options_of_their_documented_types_are_accepted(two_uavs):
    from uavtrack.ocp.backends.casadi.option_types import ipopt_option_types

    documented = ipopt_option_types()
    assert documented["max_iter"] == ("integer", None) and documented["tol"] == ("real", None)
    assert "adaptive" in documented["mu_strategy"][1]
    problem = build_problem(two_uavs.planner_context("ipopt"))
    # an integer where a real number is documented converts exactly and is accepted
    b = make_backend("ipopt", problem, {"ipopt.max_iter": 50, "ipopt.tol": 1, "ipopt.mu_strategy": "monotone"})
    assert b.user_solver_options["ipopt.tol"] == 1
    make_backend("fatrop", problem, {"fatrop.max_iter": 50, "fatrop.tol": 1e-6, "solver_process": False})


def test_scenario_options_for_an_unknown_backend_are_refused(two_uavs):
    raw = two_uavs.to_dict()
    raw["nmpc"] = {"options": {"ipot": {"ipopt.max_iter": 10}}}
    with pytest.raises(ConfigError, match="ipot"):
        type(two_uavs).from_dict(raw)


@pytest.mark.parametrize("table,match", [({"horizon": 0}, "horizon"), ({"objective": "entropy"}, "objective"),
                                         ({"stage_span": 0}, "stage_span"), ({"horizn": 9}, "horizn")])
def test_bad_nmpc_settings_are_refused_naming_the_value(table, match):
    with pytest.raises(ConfigError, match=match):
        NMPCSettings.from_table(table)


def test_bounds_with_lower_above_upper_are_refused(two_uavs):
    bad = two_uavs.uav_params[0].model_copy(update={"dv_max": -5.0})   # unvalidated, as a bug could make it
    with pytest.raises(ConfigError, match="lower < upper"):
        TrackingProblem.build(two_uavs.Ts, (bad, two_uavs.uav_params[1]), two_uavs.sensors, two_uavs.target_model)


def test_initial_guess_of_the_wrong_shape_is_refused(two_uavs):
    problem = build_problem(two_uavs.planner_context("ipopt"))
    backend = make_backend("ipopt", problem)
    inst = _random_instance(two_uavs, np.random.default_rng(0))
    with pytest.raises(ConfigError, match=r"initial guess has shape \(8, 2, 2\)"):
        backend.solve(inst, WarmStart(np.zeros((8, 2, 2))))


@pytest.mark.parametrize("field,value,match", [
    ("target_mean", np.array([np.nan, 0, 0, 0]), "target_mean"),
    ("target_information", np.diag([1.0, -1.0, 1.0, 1.0]), "positive-definite"),
    ("target_information", np.full((4, 4), np.inf), "positive-definite"),
    ("uav_state", np.zeros((3, 5)), r"uav_state must be a finite \(2, 5\)"),
])
def test_bad_estimates_are_refused_by_the_controller(two_uavs, field, value, match):
    problem = build_problem(two_uavs.planner_context("ipopt"))
    ctrl = NMPCController(problem, make_backend("ipopt", problem))
    inst = _random_instance(two_uavs, np.random.default_rng(0))
    args = {"uav_state": inst.uav_state, "target_mean": inst.target_mean,
            "target_information": inst.target_information, field: value}
    with pytest.raises(ConfigError, match=match):
        ctrl.compute(0.0, **args)


def test_a_backend_that_cannot_impose_a_constraint_says_so_at_construction(two_uavs):
    class NoConstraints(Backend):
        name = "test-no-constraints"

        def solve(self, instance, warm):
            raise AssertionError("never called")

    settings = NMPCSettings(min_standoff=500.0)
    problem = TrackingProblem.build(two_uavs.Ts, two_uavs.uav_params, two_uavs.sensors, two_uavs.target_model, settings)
    with pytest.raises(ConfigError, match="cannot impose min_standoff"):
        NoConstraints(problem)
    for name in BACKENDS:
        make_backend(name, problem)      # the CasADi backends impose it


def test_backend_base_class_is_abstract(two_uavs):
    with pytest.raises(TypeError):
        Backend(build_problem(two_uavs.planner_context("ipopt")))


@pytest.mark.parametrize("name", BACKENDS)
def test_solvers_print_nothing_unless_verbose(two_uavs, name, capfd):
    problem = build_problem(two_uavs.planner_context("ipopt"))
    backend = make_backend(name, problem, {"max_iter": 5} if name == "sqpmethod" else {})
    inst = _random_instance(two_uavs, np.random.default_rng(4))
    backend.solve(inst, WarmStart(problem.hold_plan(inst.uav_state)))
    out, err = capfd.readouterr()
    assert out == "" and err == ""


def test_verbose_option_shows_the_solver_output(two_uavs, capfd):
    problem = build_problem(two_uavs.planner_context("ipopt"))
    backend = make_backend("ipopt", problem, {"verbose": True})
    inst = _random_instance(two_uavs, np.random.default_rng(4))
    backend.solve(inst, WarmStart(problem.hold_plan(inst.uav_state)))
    out, _ = capfd.readouterr()
    assert "Ipopt" in out


def test_codegen_option_must_be_a_bool(two_uavs):
    with pytest.raises(ConfigError, match="codegen"):
        make_backend("fatrop", build_problem(two_uavs.planner_context("ipopt")), {"codegen": "yes"})


@pytest.mark.slow
@pytest.mark.parametrize("name", ["ipopt", "fatrop"])
def test_compiled_nlp_gives_the_same_plan(two_uavs, name, tmp_path, monkeypatch):
    monkeypatch.setenv("UAVTRACK_CACHE", str(tmp_path))
    problem = build_problem(two_uavs.planner_context("ipopt"))
    inst = closed_loop_instances(two_uavs, [50.0])[0]
    hold = problem.hold_plan(inst.uav_state)
    a = make_backend(name, problem).solve(inst, WarmStart(hold))
    b = make_backend(name, problem, {"codegen": True}).solve(inst, WarmStart(hold))
    assert a.success and b.success
    np.testing.assert_allclose(b.plan, a.plan, atol=1e-9 * np.max(problem.control_range))
    assert list((tmp_path / "codegen").glob("*.so"))
