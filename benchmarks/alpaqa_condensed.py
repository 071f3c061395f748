"""alpaqa (PANOC, shipped with CasADi) on the condensed box-constrained problem of the rti backend.

    python benchmarks/alpaqa_condensed.py --times 0,150

Solves the 2-UAV instances at the given times of a cruise closed loop with alpaqa on
Phi(U) (the rti backend's condensed objective, bounds -1 <= U <= 1), from the hold plan
and from the converged IPOPT plan, and prints the wall time of the solve and the fraction
of J_hold - J_ref recovered.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import casadi as ca
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from uavtrack.ocp import prediction as pr  # noqa: E402
from uavtrack.ocp.backends import make_backend  # noqa: E402
from uavtrack.ocp.backends.base import PlanningInstance, WarmStart  # noqa: E402
from uavtrack.ocp.backends.casadi.condensed import CondensedModel  # noqa: E402
from uavtrack.ocp.backends.casadi.c_stdio import silenced as _silenced  # noqa: E402
from uavtrack.sim.closed_loop.instances import closed_loop_instances  # noqa: E402
from uavtrack.sim.config.scenario import load_scenario  # noqa: E402
from uavtrack.sim.planners.nmpc import build_problem  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--times", default="0,150")
    args = ap.parse_args(argv)
    root = Path(__file__).resolve().parent.parent
    sc = load_scenario(root / "examples" / "two_uavs.toml")
    problem = build_problem(sc.planner_context("rti"))
    cm = CondensedModel(problem)
    r, U, c = ca.MX.sym("r", cm.n_raw), ca.MX.sym("U", cm.nu), ca.MX.sym("c", 2)
    nlp = {"x": U, "p": ca.vertcat(r, c), "f": cm.objective(r, U, c)[0]}
    with _silenced(True):
        solver = ca.nlpsol("alpaqa_condensed", "alpaqa", nlp, {"print_time": False})
    ref = make_backend("ipopt", problem, {"ipopt.tol": 1e-12, "ipopt.mu_init": 1e-1, "ipopt.max_iter": 500})
    for t in (float(v) for v in args.times.split(",")):
        inst = closed_loop_instances(sc, [t])[0]
        x, m, Y = inst.uav_state, inst.target_mean, inst.target_information
        norm = pr.normalization(problem, x, m, Y)
        hold = problem.hold_plan(x)
        best = ref.solve(PlanningInstance(x, m, Y, norm), WarmStart(hold)).plan
        J_hold, J_ref = pr.raw_objective(problem, x, hold, m, Y), pr.raw_objective(problem, x, best, m, Y)
        p = np.r_[cm.raw(x, m, Y), norm.J_hold, 1 / norm.sigma]
        for start, plan in (("hold plan", hold), ("IPOPT optimum", best)):
            t0 = time.perf_counter()
            with _silenced(True):
                out = solver(x0=np.clip(cm.scale_plan(plan), -1, 1), p=p, lbx=-1, ubx=1)
            dt = time.perf_counter() - t0
            J = pr.raw_objective(problem, x, cm.plan(np.array(out["x"]).ravel()), m, Y)
            print(f"t = {t:6.1f} s, from the {start:13s}: {1e3 * dt:8.2f} ms, "
                  f"recovered {100 * (J_hold - J) / (J_hold - J_ref):8.4f} %")
    return 0


if __name__ == "__main__":
    sys.exit(main())
