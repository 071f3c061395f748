"""Edges of the backend machinery that the solver tests do not reach: the registry and its plug-ins,
the option-type checks, the solver process's server loop (run in this process), the interrupt
behind a CasADi error, and the shared Backend checks."""
from __future__ import annotations

import multiprocessing as mp
import signal
import warnings
from dataclasses import dataclass

import numpy as np
import pytest

from uavtrack.core.errors import ConfigError
from uavtrack.ocp import backends as registry
from uavtrack.ocp.backends import backends_supporting, make_backend, register_backend
from uavtrack.ocp.backends.base import Backend, BackendSolution, PlanningInstance, WarmStart
from uavtrack.ocp.backends.casadi import option_types as ot
from uavtrack.ocp.backends.casadi.codegen import plain_settings
from uavtrack.ocp.backends.casadi.solvers import _reraise_interrupt
from uavtrack.ocp.backends import worker
from uavtrack.sim.config.scenario import load_scenario
from uavtrack.sim.planners.nmpc import build_problem


@pytest.fixture(scope="module")
def problem():
    return build_problem(load_scenario("examples/two_uavs.toml").planner_context("ipopt"))


def _instance(problem) -> PlanningInstance:
    x = np.tile([0.0, 0.0, 0.0, 100.0, 0.0], (problem.n_uavs, 1))
    x[:, 1] = 1e3 * np.arange(problem.n_uavs)
    return PlanningInstance(x, np.array([1e4, 0.0, 5e3, 0.0]), np.eye(4))


# ------------------------------------------------------------------ registry
def test_only_backend_classes_with_identifier_names_can_be_registered():
    with pytest.raises(TypeError, match="not a subclass"):
        register_backend(object)

    class Spaced(Backend):
        name = "two words"
    with pytest.raises(ValueError, match="must be an identifier"):
        register_backend(Spaced)
    assert "two words" not in registry.available_backends()


def test_a_broken_backend_plug_in_warns_and_a_plug_in_named_like_a_built_in_is_skipped(monkeypatch):
    class EP:
        def __init__(self, name, load):
            self.name, self.value, self._load = name, f"pkg:{name}", load

        def load(self):
            return self._load()

    loaded = []

    def broken():
        raise ImportError("no module named pkg")

    def shadow():
        loaded.append("ipopt")
        raise AssertionError("a plug-in named like a built-in backend must not be loaded")

    monkeypatch.setattr(registry, "_loaded", False)
    monkeypatch.setattr(registry, "entry_points", lambda group: [EP("ipopt", shadow), EP("broken", broken)])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        names = registry.available_backends()
    assert "ipopt" in names and "broken" not in names and not loaded
    (w,) = [w for w in caught if issubclass(w.category, RuntimeWarning)]
    assert "'broken'" in str(w.message) and "ImportError" in str(w.message)


def test_backends_supporting_a_constraint_are_those_that_impose_it():
    able = backends_supporting("min_standoff")
    assert "ipopt" in able and "rti" not in able and "gradient" not in able
    assert backends_supporting("no_such_constraint") == []


def test_a_solver_process_and_a_prepared_step_cannot_be_combined(problem):
    rti = build_problem(load_scenario("examples/two_uavs.toml").planner_context("rti"))
    with pytest.raises(ConfigError, match="solver_process = true cannot be combined with prepare = true"):
        make_backend("rti", rti, {"solver_process": True, "prepare": True, "codegen": False})


# -------------------------------------------------------------- option types
@pytest.mark.parametrize("value, kind, ok", [
    ([1, 2], "integer list", True), ((1, 2.5), "integer list", False), ([True], "integer list", False),
    (["a", "b"], "string list", True), ("ab", "string list", False), ([0.5, 1], "real list", True),
    ({"a": 1}, "table", True), ([("a", 1)], "table", False), (print, "function", True),
])
def test_option_kinds_are_checked_entry_by_entry_and_unknown_kinds_are_left_to_the_solver(value, kind, ok):
    assert ot._is_kind(value, kind) is ok


def test_an_ipopt_option_inside_an_ipopt_table_is_checked_like_a_dotted_one():
    with pytest.raises(ConfigError, match=r"ipopt\.tol"):
        ot.check_option_types("ipopt", {"ipopt": {"tol": "small"}}, "[nmpc.options.ipopt]")
    ot.check_option_types("ipopt", {"ipopt": {"tol": 1e-6}}, "[nmpc.options.ipopt]")


def test_qp_options_of_the_wrong_type_are_refused_and_unknown_names_left_to_the_solver():
    with pytest.raises(ConfigError, match="max_iter"):
        ot.check_qp_option_types("qrqp", {"max_iter": "ten"}, "[nmpc.options.rti] qpsol_options")
    ot.check_qp_option_types("qrqp", {"max_iter": 10, "no_such_option": "x"}, "[nmpc.options.rti] qpsol_options")


# ------------------------------------------------------ interrupts in errors
def test_the_keyboard_interrupt_behind_a_casadi_error_is_raised_again():
    with pytest.raises(KeyboardInterrupt):
        _reraise_interrupt(RuntimeError("Error in Function::call: KeyboardInterrupt"))
    err = SystemError("returned a result with an exception set")
    err.__cause__ = KeyboardInterrupt()
    with pytest.raises(KeyboardInterrupt):
        _reraise_interrupt(err)
    deeper = RuntimeError("outer")
    deeper.__context__ = ValueError("middle")
    deeper.__context__.__context__ = KeyboardInterrupt()
    with pytest.raises(KeyboardInterrupt):
        _reraise_interrupt(deeper)


def test_an_error_without_an_interrupt_behind_it_is_left_alone_even_with_a_cycle_of_causes():
    a, b = RuntimeError("a"), ValueError("b")
    a.__context__, b.__context__ = b, a
    assert _reraise_interrupt(a) is None
    assert _reraise_interrupt(RuntimeError("plain")) is None


# -------------------------------------------------------- the solver process
class Echo(Backend):
    """Returns the warm start; raises for a target estimate with negative x; records adopted caches."""

    name = "echo"

    def __init__(self, problem):
        super().__init__(problem, {})
        self.adopted = []

    def adopt_solve_cache(self, cache):
        self.adopted.append(cache)

    def solve(self, instance, warm):
        if instance.target_mean[0] < 0:
            raise ValueError("a target west of the origin")
        return BackendSolution(plan=np.asarray(warm.plan, float), objective=1.5, success=True, status="ok",
                               iterations=2, solve_time=0.0)


def test_the_server_loop_answers_solves_reports_errors_and_stops_on_none(problem, monkeypatch):
    """worker._serve, run in this process on a pipe: a solve's solution with the time it was busy,
    an exception sent back (not raised in the server) after which it goes on, a cache adopted
    before the solve, and the end of the loop at ``None``."""
    monkeypatch.setattr(worker, "_die_with_parent", lambda: None)
    saved = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    parent, child = mp.Pipe()
    inst = _instance(problem)
    west = PlanningInstance(inst.uav_state, -inst.target_mean, inst.target_information)
    plan = problem.hold_plan(inst.uav_state)
    parent.send((inst, WarmStart(plan), {"probes": 1}))
    parent.send((west, WarmStart(plan), None))
    parent.send((inst, WarmStart(plan), None))
    parent.send(None)
    backend = Echo(problem)
    try:
        worker._serve(backend, child)
        assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN     # the child ignores Ctrl-C
    finally:
        signal.signal(signal.SIGINT, saved[0])
        signal.signal(signal.SIGTERM, saved[1])
    first, error, third = parent.recv(), parent.recv(), parent.recv()
    assert first.success and np.array_equal(first.plan, plan) and first.extra["worker_busy"] >= 0
    assert isinstance(error, ValueError) and "west" in str(error)
    assert third.success and not parent.poll()
    assert backend.adopted == [{"probes": 1}]


def test_the_server_loop_ends_when_the_parent_closes_the_pipe(problem, monkeypatch):
    monkeypatch.setattr(worker, "_die_with_parent", lambda: None)
    saved = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    parent, child = mp.Pipe()
    parent.close()
    try:
        assert worker._serve(Echo(problem), child) is None
    finally:
        signal.signal(signal.SIGINT, saved[0])
        signal.signal(signal.SIGTERM, saved[1])


def test_an_error_of_the_inner_backend_is_raised_in_the_parent_and_the_process_goes_on(problem):
    proc = worker.SolverProcess(Echo(problem))
    try:
        inst = _instance(problem)
        west = PlanningInstance(inst.uav_state, -inst.target_mean, inst.target_information)
        with pytest.raises(ValueError, match="west of the origin"):
            proc.solve(west, WarmStart(problem.hold_plan(inst.uav_state)))
        sol = proc.solve(inst, WarmStart(problem.hold_plan(inst.uav_state)))
        assert sol.success and sol.iterations == 2 and proc.restarts == 0
        assert sol.extra["worker_overhead"] >= 0 and "worker_busy" not in sol.extra
    finally:
        proc.close()
    proc.close()                    # closing twice is harmless
    assert proc._proc is None and proc._conn is None


def test_a_solver_process_without_its_inner_backend_has_no_attributes():
    """What unpickling or a failed __init__ leaves: no endless recursion through __getattr__."""
    bare = worker.SolverProcess.__new__(worker.SolverProcess)
    with pytest.raises(AttributeError):
        bare.transcription


# ------------------------------------------------------------- Backend base
def test_a_backend_with_declared_option_names_refuses_others_naming_what_it_accepts(problem):
    class Named(Echo):
        name = "named"
        options_model = None
        option_names = ("tol",)

        def __init__(self, problem, options):
            Backend.__init__(self, problem, options)

    Named(problem, {"tol": 1.0})
    with pytest.raises(ConfigError, match=r"unknown option\(s\) 'tolerance'; accepted: tol"):
        Named(problem, {"tolerance": 1.0})


def test_a_warm_start_with_non_finite_entries_is_refused_and_the_default_shift_drops_warm_data(problem):
    backend = Echo(problem)
    plan = problem.hold_plan(_instance(problem).uav_state)
    plan[1, 0, 0] = np.nan
    with pytest.raises(ConfigError, match="non-finite entries"):
        backend.check_warm_start(WarmStart(plan))
    assert backend.shift_warm({"lam": np.ones(3)}) is None


# --------------------------------------------------------------- describing
def test_plain_settings_reads_declared_fields_of_dataclasses_and_pydantic_models_only():
    """The cache key takes declared fields (and the class name); an object with no declaration is
    refused, so no attribute can enter or leave a key by accident."""
    from uavtrack.ocp.uav_model import UAVParams

    @dataclass
    class D:
        a: float = 1.0
        nested: UAVParams = UAVParams()

    class Plain:
        def __init__(self):
            self.b = 2

    d = plain_settings(D())
    assert d["model"] == "test_plain_settings_reads_declared_fields_of_dataclasses_and_pydantic_models_only.<locals>.D"
    assert d["a"] == 1.0 and d["nested"]["model"] == "UAVParams" and d["nested"]["v0"] == UAVParams().v0
    assert plain_settings(UAVParams())["w_max"] == UAVParams().w_max
    with pytest.raises(TypeError, match="Plain: not a declared settings object"):
        plain_settings(Plain())


# ------------------------------------------------------- solver construction
@pytest.mark.parametrize("cap", [0, 100001, True, 2.5, "3"])
def test_an_iteration_cap_outside_1_to_100000_is_refused_before_anything_is_built(problem, cap):
    with pytest.raises(ConfigError, match=rf"\[nmpc.options.ipopt\] iterations = {cap!r}: must be an integer from 1"):
        make_backend("ipopt", problem, {"codegen": False, "iterations": cap})


def test_the_condensed_model_knows_its_hessian_models_and_projects_only_small_blocks(problem):
    import casadi as ca

    from uavtrack.ocp.backends.casadi.condensed import CondensedModel, _psd_projection

    with pytest.raises(ValueError, match="hessian = 'newton': allowed"):
        CondensedModel(problem, hessian="newton", build=False)
    a = ca.SX.sym("a")
    f = ca.Function("p", [a], [_psd_projection(ca.reshape(a, 1, 1))])
    assert float(f(-2.0)) == 0.0 and float(f(3.0)) == 3.0
    with pytest.raises(ValueError, match="only 1x1 and 2x2 blocks"):
        _psd_projection(ca.SX.sym("A", 3, 3))


def test_the_lbfgsb_reference_keeps_the_best_start_and_needs_one(problem):
    from uavtrack.ocp.reference import lbfgsb_reference

    inst = _instance(problem)
    cruise = problem.cruise_plan()
    phi, plan = lbfgsb_reference(problem, inst, [cruise])
    phi2, plan2 = lbfgsb_reference(problem, inst, [cruise, problem.hold_plan(inst.uav_state)])
    assert phi2 <= phi + 1e-9 * (1 + abs(phi))
    assert np.all(plan2 >= problem.control_lower - 1e-12) and np.all(plan2 <= problem.control_upper + 1e-12)
    with pytest.raises(ValueError, match="no start gave a finite objective"):
        lbfgsb_reference(problem, inst, [])


def test_a_solver_process_whose_child_is_gone_starts_a_new_one_for_the_next_solve(problem):
    proc = worker.SolverProcess(Echo(problem))
    try:
        first = proc._proc.pid
        proc._kill()                                  # no child and no pipe left
        inst = _instance(problem)
        sol = proc.solve(inst, WarmStart(problem.hold_plan(inst.uav_state)))
        assert sol.success and proc._proc is not None and proc._proc.pid != first
    finally:
        proc.close()
