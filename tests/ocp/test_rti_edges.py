"""The rti backend's less travelled paths: the probe objectives against the numpy prediction, a
normalization given with the instance, warm starts that need converting, every way a step fails
(non-finite probes or linearization, a Hessian or QP solution that is not finite, QP options that
fail a trivial QP), a preparation that cannot linearize, and the Gauss-Newton curvature of the
trace objective."""
from __future__ import annotations

import numpy as np
import pytest

from uavtrack.core.errors import ConfigError
from uavtrack.ocp import prediction as pr
from uavtrack.ocp.backends.base import PlanningInstance, WarmStart
from uavtrack.ocp.backends.casadi.rti import RTIBackend
from uavtrack.ocp.problem import NMPCSettings, TrackingProblem
from uavtrack.sim.config.scenario import load_scenario
from uavtrack.sim.planners.nmpc import build_problem


@pytest.fixture(scope="module")
def scenario():
    return load_scenario("examples/two_uavs.toml")


@pytest.fixture(scope="module")
def problem(scenario):
    return build_problem(scenario.planner_context("rti"))


@pytest.fixture(scope="module")
def backend(problem):
    return RTIBackend(problem, {"codegen": False})


def _instance(scenario, seed=0) -> PlanningInstance:
    rng = np.random.default_rng(seed)
    x = scenario.initial_uav_state.copy()
    x[:, :2] += rng.normal(0, 3000, (len(x), 2))
    m = scenario.target.initial_state + rng.normal(0, 20, 4)
    A = rng.normal(0, 1, (4, 4))
    return PlanningInstance(x, m, np.linalg.inv(np.diag(rng.uniform(5, 200, 4)) + A @ A.T))


def _nan_instance(inst) -> PlanningInstance:
    Y = inst.target_information.copy()
    Y[0, 0] = np.nan
    return PlanningInstance(inst.uav_state, inst.target_mean, Y)


def test_the_probe_objectives_are_those_of_the_numpy_prediction(problem, scenario, backend):
    inst = _instance(scenario, 1)
    J = backend.probe_objectives(inst)
    ref = [pr.raw_objective(problem, inst.uav_state, plan, inst.target_mean, inst.target_information)
           for plan in pr.probe_plans(problem, inst.uav_state)]
    np.testing.assert_allclose(J, ref, rtol=1e-9)
    assert len(set(np.round(J, 6))) > 1            # the probes differ: a wrong order would show


def test_a_normalization_given_with_the_instance_is_used_as_given(problem, scenario, backend):
    inst = _instance(scenario, 2)
    norm = pr.normalization(problem, inst.uav_state, inst.target_mean, inst.target_information)
    given = PlanningInstance(inst.uav_state, inst.target_mean, inst.target_information, norm)
    assert backend.normalization(given) is norm
    guess = WarmStart(problem.hold_plan(inst.uav_state))
    inside, outside = backend.solve(inst, guess), backend.solve(given, guess)
    assert inside.success and outside.success
    assert outside.extra["J_hold"] == norm.J_hold and outside.extra["sigma"] == pytest.approx(norm.sigma, rel=1e-15)
    np.testing.assert_allclose(outside.plan, inside.plan, atol=1e-9 * problem.control_range.max())
    # a different normalization changes the problem solved: the step is not the same one
    other = PlanningInstance(inst.uav_state, inst.target_mean, inst.target_information,
                             pr.Normalization(J_hold=norm.J_hold, sigma=100 * norm.sigma))
    assert backend.solve(other, guess).objective != pytest.approx(inside.objective, rel=1e-6)


def test_non_finite_probe_objectives_are_refused_in_one_line(scenario, backend):
    with pytest.raises(ValueError, match="need the 5 finite probe objectives"):
        backend.normalization(_nan_instance(_instance(scenario, 3)))


def test_a_warm_start_of_integers_or_lists_is_converted_and_one_of_the_wrong_shape_refused(problem, scenario,
                                                                                       backend):
    inst = _instance(scenario, 4)
    hold = problem.hold_plan(inst.uav_state)
    ref = backend.solve(inst, WarmStart(hold))
    listed = backend.solve(inst, WarmStart(hold.tolist()))
    assert listed.success and np.array_equal(listed.plan, ref.plan)
    assert backend.check_warm_start(WarmStart(np.rint(hold).astype(int))).dtype == np.float64
    with pytest.raises(ConfigError, match="initial guess has shape"):
        backend.check_warm_start(WarmStart(hold[:-1]))


def test_non_finite_probes_fail_the_step_as_a_normalization_failure(problem, scenario, backend):
    inst = _nan_instance(_instance(scenario, 5))
    sol = backend.solve(inst, WarmStart(problem.hold_plan(inst.uav_state)))
    assert not sol.success and sol.status == "normalization failed: non-finite probe objectives"
    assert np.isnan(sol.plan).all()


def test_a_non_finite_linearization_with_a_given_normalization_fails_the_step(problem, scenario, backend):
    inst = _instance(scenario, 6)
    norm = pr.normalization(problem, inst.uav_state, inst.target_mean, inst.target_information)
    bad = _nan_instance(inst)
    sol = backend.solve(PlanningInstance(bad.uav_state, bad.target_mean, bad.target_information, norm),
                        WarmStart(problem.hold_plan(inst.uav_state)))
    assert not sol.success and sol.status == "non-finite linearization"


def test_a_hessian_that_is_not_finite_fails_the_step(problem, scenario):
    backend = RTIBackend(problem, {"codegen": False, "hessian": "clipped"})
    inst = _instance(scenario, 7)
    backend._fill_instance(inst)
    backend.c.fill(0.0)
    backend.plan_in[:] = problem.hold_plan(inst.uav_state).reshape(-1)
    assert backend._lin() == 0
    backend.H[0, 0] = np.inf
    with pytest.raises((FloatingPointError, np.linalg.LinAlgError)):
        backend._modify_hessian()

    class Broken(RTIBackend):
        def _modify_hessian(self):
            raise np.linalg.LinAlgError("Eigenvalues did not converge")

    sol = Broken(problem, {"codegen": False, "hessian": "clipped"}).solve(inst, WarmStart(problem.hold_plan(inst.uav_state)))
    assert not sol.success and sol.status == "Hessian: Eigenvalues did not converge"


def test_a_qp_solution_that_is_not_finite_fails_the_step(problem, scenario):
    class NaNStep(RTIBackend):
        def __init__(self, problem):
            super().__init__(problem, {"codegen": False})
            solve = self._qps[0]

            def nan_step() -> int:
                status = solve()
                self.du[3] = np.nan
                return status
            self._qps[0] = nan_step

    inst = _instance(scenario, 8)
    sol = NaNStep(problem).solve(inst, WarmStart(problem.hold_plan(inst.uav_state)))
    assert not sol.success and sol.status == "QP failed: non-finite QP solution"


def test_qp_options_that_fail_a_trivial_qp_are_refused_when_the_backend_is_built(problem):
    with pytest.raises(ConfigError, match=r"qpsol_options = \{'max_iter': -1\}: the QP solver 'qrqp' fails a trivial QP"):
        RTIBackend(problem, {"codegen": False, "qpsol_options": {"max_iter": -1}})
    ok = RTIBackend(problem, {"codegen": False, "qpsol_options": {"max_iter": 50}})
    assert ok.settings.qpsol_options == {"max_iter": 50}


def test_a_preparation_that_cannot_linearize_is_dropped_and_the_next_step_is_a_full_one(problem, scenario):
    backend = RTIBackend(problem, {"codegen": False, "prepare": True})
    inst = _instance(scenario, 9)
    warm = WarmStart(problem.hold_plan(inst.uav_state))
    backend.prepare(_nan_instance(inst), warm)
    assert backend._prepared is None
    assert backend.solve(inst, warm).status == "rti"
    backend.prepare(inst, warm)                        # and a good one is kept and used
    assert backend.solve(inst, warm).status == "rti (prepared)"


def test_the_gauss_newton_curvature_of_the_trace_objective_is_positive_semidefinite_and_steps_descend(scenario):
    problem = TrackingProblem.build(scenario.Ts, scenario.uav_params, scenario.sensors, scenario.target_model,
                                    NMPCSettings(objective="trace"))
    backend = RTIBackend(problem, {"codegen": False, "hessian": "gauss-newton"})
    inst = _instance(scenario, 10)
    guess = problem.hold_plan(inst.uav_state)
    sol = backend.solve(inst, WarmStart(guess))
    assert sol.success, sol.status
    blocks = backend._ggn_blocks()                   # at the last linearization
    assert blocks.shape == (problem.n_uavs, backend.m, backend.m)
    np.testing.assert_allclose(blocks, np.swapaxes(blocks, 1, 2), rtol=1e-9, atol=1e-12 * np.abs(blocks).max())
    assert np.linalg.eigvalsh(0.5 * (blocks + np.swapaxes(blocks, 1, 2))).min() >= -1e-9 * np.abs(blocks).max()
    assert np.abs(blocks).max() > 0
    norm = pr.normalization(problem, inst.uav_state, inst.target_mean, inst.target_information)
    phi = lambda plan: pr.normalized_objective(problem, inst.uav_state, plan, inst.target_mean,  # noqa: E731
                                               inst.target_information, norm)
    assert phi(sol.plan) <= phi(guess) + 1e-7 * (1 + abs(phi(guess)))


def test_the_probe_rollouts_run_once_per_instance(problem, scenario):
    backend = RTIBackend(problem, {"codegen": False})
    calls = []
    probes = backend._probes

    def counted():
        calls.append(1)
        return probes()
    backend._probes = counted
    inst = _instance(scenario, 11)
    first = backend.probe_objectives(inst)
    again = backend.probe_objectives(PlanningInstance(inst.uav_state.copy(), inst.target_mean.copy(),
                                                      inst.target_information.copy()))
    assert len(calls) == 1 and np.array_equal(first, again)
    backend.probe_objectives(_instance(scenario, 12))
    assert len(calls) == 2


def test_a_prepared_step_with_the_clipped_hessian_is_the_full_step(problem, scenario):
    """The preparation modifies the Hessian as the full step does (here: clipped, no curvature term),
    so the feedback step from the same instance gives the full step's plan."""
    inst = _instance(scenario, 13)
    warm = WarmStart(problem.hold_plan(inst.uav_state))
    prepared = RTIBackend(problem, {"codegen": False, "hessian": "clipped", "prepare": True, "line_search": False})
    full = RTIBackend(problem, {"codegen": False, "hessian": "clipped", "line_search": False})
    prepared.prepare(inst, warm)
    sol_p, sol_f = prepared.solve(inst, warm), full.solve(inst, warm)
    assert sol_p.status == "rti (prepared)" and sol_f.status == "rti"
    np.testing.assert_allclose(sol_p.plan, sol_f.plan, atol=1e-9 * problem.control_range.max())
