"""Per-step time and iterations of the penalty-gradient backend for 2-5 UAVs (next to the paper's Table 4).

Instances come from a cruise closed loop of each example scenario (the
estimate at several times); every instance is solved ``--repeat`` times from
the cruise plan U0 and the fastest and median wall times are reported. With
``--reference`` the objective reached is also compared with a bound-constrained
L-BFGS-B reference (the fraction of the achievable improvement recovered).

Usage (from the repository root)::

    python benchmarks/bench_gradient.py                       # 2-5 UAVs, default options
    python benchmarks/bench_gradient.py --uavs 2 --reference --options scaling=literal,max_iterations=300

Wall-clock times on a shared machine depend on the load; the process CPU time
(``cpu`` columns) much less so. Compare rows of one run, not runs.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from uavtrack.ocp.backends import PlanningInstance, WarmStart, make_backend   # noqa: E402
from uavtrack.ocp.problem import NMPCSettings, TrackingProblem                # noqa: E402
from uavtrack.core.errors import ConfigError                               # noqa: E402
from uavtrack.sim.closed_loop.runner import build_controller                         # noqa: E402
from uavtrack.sim.closed_loop.runner import run_closed_loop                               # noqa: E402
from uavtrack.sim.config.scenario import load_scenario                               # noqa: E402

SCENARIOS = {2: "two_uavs", 3: "three_uavs", 4: "four_uavs", 5: "five_uavs"}
PAPER_TABLE4 = "optimizer 32-48 ms, whole algorithm step 62-242 ms (MATLAB, i7 1.6 GHz, 2-5 UAVs)"


def problem_for(scenario) -> TrackingProblem:
    """The NMPC problem of a scenario (its [nmpc] table, defaults if absent)."""
    return TrackingProblem.build(scenario.Ts, scenario.uav_params, scenario.sensors, scenario.target_model,
                                 NMPCSettings.from_table(scenario.section("nmpc")))


def cruise_instances(scenario, times) -> list[PlanningInstance]:
    res = run_closed_loop(scenario, build_controller(scenario, "cruise"), duration=max(times) + scenario.Ts)
    out = []
    for t in times:
        k = int(round(t / scenario.Ts))
        out.append(PlanningInstance(res["uav_state"][k], res["target_estimate"][k], res["target_information"][k]))
    return out


def reference_phi(problem, inst) -> float:
    """Phi at a bound-constrained L-BFGS-B optimum from the cruise plan (exact costate gradient)."""
    from uavtrack.ocp.reference import lbfgsb_reference

    return lbfgsb_reference(problem, inst)[0]


def parse_options(text: str) -> dict:
    out = {}
    for item in filter(None, text.split(",")):
        if "=" not in item:
            raise ConfigError(f"--options item {item!r}: expected key=value")
        k, v = item.split("=", 1)
        try:
            out[k] = json.loads(v)
        except json.JSONDecodeError:
            out[k] = v
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--uavs", default="2,3,4,5", help="comma list of fleet sizes (2-5)")
    ap.add_argument("--times", default="0,50,100,200,300,400", help="instance times (s) in the cruise loop")
    ap.add_argument("--repeat", type=int, default=3, help="solves per instance")
    ap.add_argument("--options", default="", help="backend options, e.g. gradient=paper,scaling=literal")
    ap.add_argument("--reference", action="store_true", help="also compute the L-BFGS-B reference objective")
    ap.add_argument("--json", help="write the rows to this JSON file (refuses to overwrite)")
    args = ap.parse_args(argv)
    try:
        sizes = [int(s) for s in args.uavs.split(",")]
        bad = [s for s in sizes if s not in SCENARIOS]
        if bad:
            raise ConfigError(f"--uavs {bad}: allowed fleet sizes are {sorted(SCENARIOS)}")
        times = [float(t) for t in args.times.split(",")]
        options = parse_options(args.options)
        if args.json and Path(args.json).exists():
            raise ConfigError(f"--json {args.json}: exists; choose another file")
    except (ConfigError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    root = Path(__file__).resolve().parents[1]
    rows = []
    print(f"paper Table 4: {PAPER_TABLE4}")
    print(f"options: {options or '(defaults)'}; instances at t = {times} s; {args.repeat} solves each; "
          f"{os.cpu_count()} CPUs")
    print(f"{'UAVs':>4} {'min ms':>8} {'median ms':>10} {'max ms':>8} {'cpu min':>8} {'cpu med':>8} "
          f"{'evals':>6} {'statuses':>24}"
          + (f" {'recovered':>10}" if args.reference else ""))
    for n in sizes:
        scenario = load_scenario(root / "examples" / f"{SCENARIOS[n]}.toml")
        problem = problem_for(scenario)
        try:
            backend = make_backend("gradient", problem, options)
        except ConfigError as err:
            print(f"error: {err}", file=sys.stderr)
            return 2
        insts = cruise_instances(scenario, times)
        per_solve, per_cpu, evals, statuses, fracs = [], [], [], {}, []
        for inst in insts:
            for _ in range(args.repeat):
                c0, t0 = time.process_time(), time.perf_counter()
                sol = backend.solve(inst, WarmStart(problem.cruise_plan()))
                per_solve.append(time.perf_counter() - t0)
                per_cpu.append(time.process_time() - c0)
            evals.append(sol.iterations)
            statuses[sol.status] = statuses.get(sol.status, 0) + 1
            if args.reference:
                clipped = np.clip(sol.plan, problem.control_lower, problem.control_upper)
                from uavtrack.ocp.prediction import normalized_objective
                phi = normalized_objective(problem, inst.uav_state, clipped, inst.target_mean,
                                           inst.target_information)
                fracs.append(phi / reference_phi(problem, inst))
        ms = np.array(per_solve) * 1e3
        cpu = np.array(per_cpu) * 1e3
        row = {"uavs": n, "min_ms": float(ms.min()), "median_ms": float(np.median(ms)), "max_ms": float(ms.max()),
               "cpu_min_ms": float(cpu.min()), "cpu_median_ms": float(np.median(cpu)),
               "mean_evaluations": float(np.mean(evals)), "statuses": statuses, "options": options}
        if fracs:
            row["recovered_fraction"] = [float(f) for f in fracs]
        rows.append(row)
        st = ",".join(f"{k}:{v}" for k, v in statuses.items())
        print(f"{n:>4} {ms.min():8.1f} {np.median(ms):10.1f} {ms.max():8.1f} {cpu.min():8.1f} "
              f"{np.median(cpu):8.1f} {np.mean(evals):6.1f} {st:>24}"
              + (f" {min(fracs):.3f}-{max(fracs):.3f}" if fracs else ""))
    if args.json:
        tmp = Path(args.json).with_suffix(".tmp")
        tmp.write_text(json.dumps({"paper_table4": PAPER_TABLE4, "rows": rows}, indent=2))
        tmp.replace(args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
