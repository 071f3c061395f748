"""The rti backend: hard bounds, convergence to the ipopt optimum, compile cache, bad input, QP failures."""
from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pytest

from uavtrack.ocp import prediction as pr
from uavtrack.ocp.backends import make_backend
from uavtrack.ocp.backends.base import PlanningInstance, WarmStart
from uavtrack.core.errors import ConfigError
from uavtrack.ocp.nmpc_controller import NMPCController
from uavtrack.ocp.problem import NMPCSettings, TrackingProblem
from uavtrack.sim.closed_loop.instances import closed_loop_instances
from uavtrack.sim.config.scenario import load_scenario
from uavtrack.sim.planners.nmpc import build_problem


@pytest.fixture(scope="module")
def two():
    return load_scenario("examples/two_uavs.toml")


@pytest.fixture(scope="module")
def five():
    return load_scenario("examples/five_uavs.toml")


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


@pytest.mark.parametrize("options", [{}, {"hessian": "gauss-newton"}, {"qpsol": "daqp"}, {"iterations": 3},
                                     {"line_search": False}])
def test_every_plan_lies_inside_the_bounds(two, options):
    problem = build_problem(two.planner_context("rti"))
    backend = make_backend("rti", problem, {"codegen": False, **options})
    rng = np.random.default_rng(2024)
    for _ in range(6):
        inst = _random_instance(two, rng)
        guess = problem.control_lower + rng.random((problem.horizon, 2, 2)) * problem.control_range
        sol = backend.solve(inst, WarmStart(guess))
        assert sol.success, sol.status
        assert np.all(sol.plan >= problem.control_lower - 1e-9)
        assert np.all(sol.plan <= problem.control_upper + 1e-9)


def _reference(problem):
    return make_backend("ipopt", problem, {"ipopt.tol": 1e-12, "ipopt.mu_init": 1e-1, "ipopt.max_iter": 500})


@pytest.mark.parametrize("scenario,times", [("two", (0.0, 150.0, 400.0)), ("five", (0.0, 300.0))])
def test_repeated_iterations_from_the_hold_plan_reach_the_ipopt_optimum(request, scenario, times):
    sc = request.getfixturevalue(scenario)
    problem = build_problem(sc.planner_context("rti"))
    ref = _reference(problem)
    rti = make_backend("rti", problem, {"codegen": False, "iterations": 60})
    for inst in closed_loop_instances(sc, list(times)):
        x, m, Y = inst.uav_state, inst.target_mean, inst.target_information
        hold = problem.hold_plan(x)
        r = ref.solve(inst, WarmStart(hold))
        assert r.success, r.status
        J_hold = pr.raw_objective(problem, x, hold, m, Y)
        gain = J_hold - pr.raw_objective(problem, x, r.plan, m, Y)
        sol = rti.solve(inst, WarmStart(hold))
        assert sol.success, sol.status
        J = pr.raw_objective(problem, x, sol.plan, m, Y)
        assert (J_hold - J) >= 0.999 * gain, (J_hold - J) / gain
        du = np.abs(sol.plan[0] - r.plan[0]) / problem.control_range
        assert np.max(du) <= 1e-3, du


@pytest.mark.parametrize("scenario", ["two", "five"])
def test_repeated_iterations_recover_the_stored_instances_reference_improvement(request, scenario):
    """The stored planning instances of benchmarks/instances (with their tightly converged reference
    objective J_ref): repeated RTI iterations from the hold plan recover >= 99.9 % of J_hold - J_ref."""
    sc = request.getfixturevalue(scenario)
    problem = build_problem(sc.planner_context("rti"))
    rti = make_backend("rti", problem, {"codegen": False, "iterations": 300})
    path = Path(__file__).resolve().parents[2] / "benchmarks" / "instances" / f"{sc.name}.npz"
    data = np.load(path)
    for k in range(len(data["times"])):
        x, m, Y = data["cur_uav_state"][k], data["cur_target_mean"][k], data["cur_target_information"][k]
        J_hold, J_ref = float(data["cur_J_hold"][k]), float(data["cur_J_ref"][k])
        assert J_hold > J_ref
        sol = rti.solve(PlanningInstance(x, m, Y), WarmStart(problem.hold_plan(x)))
        assert sol.success, sol.status
        J = pr.raw_objective(problem, x, sol.plan, m, Y)
        assert (J_hold - J) >= 0.999 * (J_hold - J_ref), (data["times"][k], (J_hold - J) / (J_hold - J_ref))


def test_one_iteration_per_sample_tracks_the_optimum_in_the_loop(two):
    """Real-time iterations warm started from the shifted plan stay within 0.1 % of the optimum."""
    problem = build_problem(two.planner_context("rti"))
    ref = _reference(problem)
    ctrl = NMPCController(problem, make_backend("rti", problem, {"codegen": False}))
    insts = closed_loop_instances(two, [100.0 + 0.5 * k for k in range(12)], controller="rti")
    for inst in insts:
        ctrl.compute(0.0, inst.uav_state, inst.target_mean, inst.target_information)
    x, m, Y = insts[-1].uav_state, insts[-1].target_mean, insts[-1].target_information
    hold = problem.hold_plan(x)
    J_hold = pr.raw_objective(problem, x, hold, m, Y)
    gain = J_hold - pr.raw_objective(problem, x, ref.solve(insts[-1], WarmStart(hold)).plan, m, Y)
    assert J_hold - pr.raw_objective(problem, x, ctrl._plan, m, Y) >= 0.999 * gain


def test_normalization_is_computed_once_inside_the_solve_and_reported(two):
    problem = build_problem(two.planner_context("rti"))
    backend = make_backend("rti", problem, {"codegen": False})
    inst = _random_instance(two, np.random.default_rng(9))
    ref = pr.normalization(problem, inst.uav_state, inst.target_mean, inst.target_information)
    sol = backend.solve(inst, WarmStart(problem.hold_plan(inst.uav_state)))
    assert sol.extra["J_hold"] == pytest.approx(ref.J_hold, rel=1e-13)
    assert sol.extra["sigma"] == pytest.approx(ref.sigma, rel=1e-9)
    norm = backend.normalization(inst)
    assert norm.J_hold == pytest.approx(ref.J_hold, rel=1e-13) and norm.sigma == pytest.approx(ref.sigma, rel=1e-12)


def test_unknown_qp_solver_and_unknown_options_are_refused_in_one_line(two):
    problem = build_problem(two.planner_context("rti"))
    with pytest.raises(ConfigError) as err:
        make_backend("rti", problem, {"qpsol": "gurobi"})
    msg = str(err.value)
    assert "gurobi" in msg and "qrqp" in msg and "daqp" in msg and "\n" not in msg
    with pytest.raises(ConfigError) as err:
        make_backend("rti", problem, {"qp_solver": "qrqp"})
    msg = str(err.value)
    assert "qp_solver" in msg and "qpsol" in msg and "iterations" in msg and "\n" not in msg
    with pytest.raises(ConfigError) as err:
        make_backend("rti", problem, {"hessian": "bfgs"})
    assert "bfgs" in str(err.value) and "projected" in str(err.value)
    with pytest.raises(ConfigError) as err:
        make_backend("rti", problem, {"codegen": False, "qpsol_options": {"no_such_option": 1}})
    msg = str(err.value)
    assert "no_such_option" in msg and "qrqp" in msg and "\n" not in msg


def test_constraints_it_cannot_impose_are_refused(two):
    settings = NMPCSettings(min_standoff=1000.0)
    problem = TrackingProblem.build(two.Ts, two.uav_params, two.sensors, two.target_model, settings)
    with pytest.raises(ConfigError, match="min_standoff"):
        make_backend("rti", problem)


def test_a_failing_qp_is_reported_and_the_controller_falls_back(two, monkeypatch):
    problem = build_problem(two.planner_context("rti"))
    backend = make_backend("rti", problem, {"codegen": False})
    ctrl = NMPCController(problem, backend)
    inst = closed_loop_instances(two, [0.0])[0]
    x, m, Y = inst.uav_state, inst.target_mean, inst.target_information
    u0, s0 = ctrl.compute(0.0, x, m, Y)
    assert s0.success

    def failing():
        raise RuntimeError(".../conic.cpp: conic process failed. Set 'error_on_fail' option to false to ignore")
    monkeypatch.setattr(backend._qps[0], "_eval", failing)
    sol = backend.solve(inst, WarmStart(problem.hold_plan(x)))
    assert not sol.success and sol.status.startswith("QP failed")
    u1, s1 = ctrl.compute(0.5, x, m, Y)
    assert not s1.success and s1.fallback and s1.status.startswith("QP failed")
    np.testing.assert_allclose(u1, ctrl._plan[0])
    assert problem.plan_in_bounds(ctrl._plan)


def test_qp_failures_are_counted_in_the_closed_loop_results(two, monkeypatch):
    from uavtrack.sim.closed_loop.runner import run_closed_loop
    from uavtrack.sim.closed_loop.runner import build_controller

    sc = two.replace(controller="rti")
    ctrl = build_controller(sc)
    calls = {"n": 0}
    qp = ctrl.backend._qps[0]
    real = qp._eval

    def sometimes():
        calls["n"] += 1
        if calls["n"] in (3, 4, 9):
            raise RuntimeError("conic process failed")
        return real()
    monkeypatch.setattr(qp, "_eval", sometimes)
    res = run_closed_loop(sc, ctrl, duration=6.0, progress=False)
    assert res.meta["solver_failures"] == 3 and int(np.sum(res["fallback"])) == 3
    assert list(np.flatnonzero(~res["solver_success"])) == [2, 3, 8]


def test_second_construction_loads_the_compile_cache(two, tmp_path, monkeypatch, caplog):
    monkeypatch.setenv("UAVTRACK_CACHE", str(tmp_path))
    settings = NMPCSettings(horizon=3)
    problem = TrackingProblem.build(two.Ts, two.uav_params, two.sensors, two.target_model, settings)
    inst = _random_instance(two, np.random.default_rng(1))
    guess = problem.hold_plan(inst.uav_state)
    with caplog.at_level(logging.WARNING, logger="uavtrack.codegen"):
        first = make_backend("rti", problem, {"codegen": True})
    compiling = [r for r in caplog.records if "compiling" in r.getMessage()]
    assert first.compiled and len(compiling) == 1 and "\n" not in compiling[0].getMessage()
    libs = list((tmp_path / "codegen").glob("rti_*.so"))
    assert len(libs) == 1
    caplog.clear()
    stamp = libs[0].stat().st_mtime_ns
    with caplog.at_level(logging.WARNING, logger="uavtrack.codegen"):
        second = make_backend("rti", problem, {"codegen": True})
    assert second.compiled and not caplog.records
    assert libs[0].stat().st_mtime_ns == stamp
    vm = make_backend("rti", problem, {"codegen": False})
    a, b = second.solve(inst, WarmStart(guess)), vm.solve(inst, WarmStart(guess))
    np.testing.assert_allclose(a.plan, b.plan, atol=1e-9 * np.max(problem.control_range))


def test_without_a_codegen_option_the_environment_decides_and_an_explicit_option_wins(two, tmp_path, monkeypatch):
    monkeypatch.setenv("UAVTRACK_CACHE", str(tmp_path))
    problem = TrackingProblem.build(two.Ts, two.uav_params, two.sensors, two.target_model, NMPCSettings(horizon=3))
    for value in ("0", "off", "False"):
        monkeypatch.setenv("UAVTRACK_CODEGEN", value)
        assert not make_backend("rti", problem).compiled
    monkeypatch.setenv("UAVTRACK_CODEGEN", "1")
    assert not make_backend("rti", problem, {"codegen": False}).compiled
    assert not list(tmp_path.glob("codegen/rti_*.so"))               # nothing was compiled


def test_without_a_c_compiler_the_functions_run_uncompiled_and_one_line_says_so(two, tmp_path, monkeypatch, caplog):
    from uavtrack.core import compile_cache as codegen

    monkeypatch.setenv("UAVTRACK_CACHE", str(tmp_path))
    monkeypatch.setenv("CC", str(tmp_path / "no-such-compiler"))
    monkeypatch.setattr(codegen, "_warned_no_compiler", False)
    settings = NMPCSettings(horizon=3)
    problem = TrackingProblem.build(two.Ts, two.uav_params, two.sensors, two.target_model, settings)
    with caplog.at_level(logging.WARNING, logger="uavtrack.codegen"):
        backend = make_backend("rti", problem, {"codegen": True})
        make_backend("ipopt", problem, {"codegen": True})
    lines = [r.getMessage() for r in caplog.records]
    assert len(lines) == 1 and "no C compiler" in lines[0] and "\n" not in lines[0]
    assert not backend.compiled and not list(tmp_path.glob("codegen/*.so"))
    inst = _random_instance(two, np.random.default_rng(2))
    assert backend.solve(inst, WarmStart(problem.hold_plan(inst.uav_state))).success


def test_prepared_feedback_gives_the_plans_of_the_full_step_when_the_prediction_is_exact(two):
    """With ``prepare``, the controller's preparation linearizes at the predicted next instance; fed
    that very instance, the feedback phase returns the plan of a full step from the same warm start."""
    from uavtrack.ocp.prediction import predict_next_instance

    problem = build_problem(two.planner_context("rti"))
    prepared = NMPCController(problem, make_backend("rti", problem, {"codegen": False, "prepare": True,
                                                                     "line_search": False}))
    full = NMPCController(problem, make_backend("rti", problem, {"codegen": False, "line_search": False}))
    inst = closed_loop_instances(two, [100.0], controller="rti")[0]
    x, m, Y = inst.uav_state, inst.target_mean, inst.target_information
    for _ in range(3):
        u_p, s_p = prepared.compute(0.0, x, m, Y)
        u_f, s_f = full.compute(0.0, x, m, Y)
        np.testing.assert_allclose(u_p, u_f, atol=1e-12)
        prepared.prepare()
        full.prepare()                       # no preparation phase: nothing happens
        x, m, Y = predict_next_instance(problem, x, u_p, m, Y)
    u_p, s_p = prepared.compute(0.0, x, m, Y)
    u_f, s_f = full.compute(0.0, x, m, Y)
    assert s_p.extra.get("prepared") == 1.0 and "prepared" not in s_f.extra and s_p.extra["prepare_time"] > 0
    np.testing.assert_allclose(prepared._plan, full._plan, atol=1e-9 * np.max(problem.control_range))


@pytest.mark.parametrize("qpsol", ["qpoases", "hpipm", "osqp", "proxqp", "daqp"])
def test_every_qp_solver_takes_the_step_of_the_default_one(two, qpsol):
    """One real-time iteration from the hold plan: the same plan to the QP solvers' tolerances
    (within 2e-3 of each command's range: hpipm and osqp stop first, hpipm 1.1e-3 off on the last
    stage) and the same step size."""
    problem = build_problem(two.planner_context("rti"))
    inst = _random_instance(two, np.random.default_rng(4))
    guess = WarmStart(problem.hold_plan(inst.uav_state))
    ref = make_backend("rti", problem, {"codegen": False}).solve(inst, guess)
    sol = make_backend("rti", problem, {"codegen": False, "qpsol": qpsol}).solve(inst, guess)
    assert sol.success and ref.success, (sol.status, ref.status)
    assert sol.extra["step_size"] == ref.extra["step_size"]
    assert np.max(np.abs(sol.plan - ref.plan) / problem.control_range) < 2e-3
    assert np.max(np.abs(sol.plan - guess.plan) / problem.control_range) > 0.1       # a step that matters


def test_a_gauss_newton_hessian_needs_a_convex_objective(two):
    problem = TrackingProblem.build(two.Ts, two.uav_params, two.sensors, two.target_model,
                                    NMPCSettings(objective="det"))
    with pytest.raises(ConfigError, match=r"hessian = 'gauss-newton' .* need objective logdet or trace"):
        make_backend("rti", problem, {"codegen": False, "hessian": "gauss-newton"})
