"""The rti QP's iteration cap: a capped QP flies the fallback, is counted, and the next steps go on."""
from __future__ import annotations

import numpy as np
import pytest

from uavtrack.ocp.backends import make_backend
from uavtrack.ocp.backends.base import WarmStart
from uavtrack.ocp.protocol import QP_CAP_STATUS
from uavtrack.sim.closed_loop.instances import closed_loop_instances
from uavtrack.sim.closed_loop.runner import build_controller, run_closed_loop
from uavtrack.sim.planners.nmpc import build_problem
from uavtrack.sim.results.summary import summary_lines


def _capped(scenario, cap: int | None, **more):
    options = {"codegen": False, **more}
    if cap is not None:
        options["qp_iterations"] = cap
    raw = scenario.to_dict()
    raw.setdefault("nmpc", {}).setdefault("options", {})["rti"] = options
    return type(scenario).from_dict(raw, source=scenario.source)


def test_a_capped_qp_fails_with_the_cap_status_and_the_solution_is_not_flown(two_uavs):
    problem = build_problem(two_uavs.planner_context("rti"))
    capped = make_backend("rti", problem, {"codegen": False, "qp_iterations": 2})
    free = make_backend("rti", problem, {"codegen": False})
    inst = closed_loop_instances(two_uavs, [0.0])[0]
    hold = problem.hold_plan(inst.uav_state)
    sol = capped.solve(inst, WarmStart(hold))          # the cold start needs far more than 2 QP iterations
    assert not sol.success
    assert sol.status.startswith(QP_CAP_STATUS) and "(2)" in sol.status
    assert np.isnan(sol.plan).all()
    assert capped.qp_cap_hits == 1
    ok = free.solve(inst, WarmStart(hold))
    assert ok.success and free.qp_cap_hits == 0


def test_capped_steps_fly_the_fallback_are_counted_and_the_active_set_carries_over(two_uavs):
    sc = _capped(two_uavs, 4)
    ctrl = build_controller(sc)
    res = run_closed_loop(sc, ctrl, seed=0, duration=20.0, progress=False)
    status = np.asarray(res["solver_status"]).astype(str)
    capped = np.char.startswith(status, QP_CAP_STATUS)
    assert capped[0], status[:3]
    assert np.all(res["fallback"][capped]) and not np.any(res["solver_success"][capped])
    n = int(capped.sum())
    assert res.meta["qp_cap_hits"] == n == ctrl.backend.qp_cap_hits
    assert res.meta["summary"]["solver"]["qp_cap_hits"] == n
    assert any(f"({n} at the QP iteration cap)" in line for line in summary_lines(res.meta["summary"]))
    # Each capped QP hands its active set on: the cold start completes within a few steps and then
    # the warm QPs stay under the cap (without the carry-over every step would start cold again).
    first_ok = int(np.argmin(capped))
    assert 0 < first_ok <= 12, status[:15]
    assert not capped[first_ok + 5:].any(), status


def test_the_default_cap_leaves_the_two_uav_run_alone(two_uavs):
    sc = _capped(two_uavs, None)
    res = run_closed_loop(sc, build_controller(sc), seed=0, duration=20.0, progress=False)
    assert res.meta["qp_cap_hits"] == 0 and res.meta["fallbacks"] == 0


@pytest.mark.parametrize("qpsol", ["daqp", "qpoases"])
def test_the_cap_applies_to_the_dense_per_uav_solvers(two_uavs, qpsol):
    problem = build_problem(two_uavs.planner_context("rti"))
    backend = make_backend("rti", problem, {"codegen": False, "qp_iterations": 1, "qpsol": qpsol})
    inst = closed_loop_instances(two_uavs, [0.0])[0]
    sol = backend.solve(inst, WarmStart(problem.hold_plan(inst.uav_state)))
    assert not sol.success and sol.status.startswith(QP_CAP_STATUS), sol.status
