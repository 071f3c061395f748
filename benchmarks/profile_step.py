"""Where the time of one warm-started NMPC step goes (process CPU time, so machine load does not count).

    python benchmarks/profile_step.py --backend fatrop --uavs 2 [--codegen]

Replays 60 consecutive instances of an ipopt closed loop (from t = 100 s) through a fresh
controller and splits the CPU time per step into: the normalization probes (5 rollouts),
the solver's NLP function evaluations (by function, from the solver's own statistics),
the rest of the solver call (solver internals: linear algebra, line search, interface),
and the remaining Python overhead of the controller.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from uavtrack.ocp.backends import make_backend  # noqa: E402
from uavtrack.ocp.nmpc_controller import NMPCController  # noqa: E402
from uavtrack.sim.planners.nmpc import build_problem  # noqa: E402
from uavtrack.sim.closed_loop.instances import closed_loop_instances  # noqa: E402
from uavtrack.sim.config.scenario import load_scenario  # noqa: E402

_FILES = {2: "two", 3: "three", 4: "four", 5: "five"}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--backend", default="fatrop")
    ap.add_argument("--uavs", type=int, default=2)
    ap.add_argument("--codegen", action="store_true")
    ap.add_argument("--steps", type=int, default=60)
    args = ap.parse_args(argv)
    root = Path(__file__).resolve().parent.parent
    sc = load_scenario(root / "examples" / f"{_FILES[args.uavs]}_uavs.toml")
    problem = build_problem(sc.planner_context("ipopt"))
    insts = closed_loop_instances(sc, [100.0 + 0.5 * k for k in range(args.steps + 1)], controller="ipopt")
    backend = make_backend(args.backend, problem, {"codegen": True} if args.codegen else {})
    ctrl = NMPCController(problem, backend)
    probe_cpu = 0.0
    orig_probe = backend._probe

    def timed_probe(instance):
        nonlocal probe_cpu
        c0 = time.process_time()
        out = orig_probe(instance)
        probe_cpu += time.process_time() - c0
        return out
    backend._probe = timed_probe
    solver_call = 0.0
    orig_solver = backend.solver

    class Timed:
        def __call__(self, **kw):
            nonlocal solver_call
            c0 = time.process_time()
            out = orig_solver(**kw)
            solver_call += time.process_time() - c0
            return out

        def stats(self):
            return orig_solver.stats()
    backend.solver = Timed()
    evals: dict[str, float] = {}
    iters, total = [], 0.0
    for k, inst in enumerate(insts):
        if k == 1:      # the first step is a cold start: leave it out
            probe_cpu = solver_call = total = 0.0
            evals.clear()
            iters.clear()
        c0 = time.process_time()
        ctrl.compute(0.0, inst.uav_state, inst.target_mean, inst.target_information)
        total += time.process_time() - c0
        st = orig_solver.stats()
        iters.append(st.get("iter_count", 0))
        for key, v in st.items():
            if key.startswith("t_proc_nlp"):
                evals[key[7:]] = evals.get(key[7:], 0.0) + v
    K = len(insts) - 1
    ms = lambda v: 1e3 * v / K  # noqa: E731
    ev = sum(evals.values())
    print(f"{args.backend}, {args.uavs} UAVs{' (codegen)' if args.codegen else ''}: "
          f"{ms(total):.2f} ms CPU per step, {np.mean(iters):.1f} iterations")
    print(f"  normalization probes       {ms(probe_cpu):6.2f} ms")
    for key, v in sorted(evals.items(), key=lambda kv: -kv[1]):
        print(f"  {key:26s} {ms(v):6.2f} ms")
    print(f"  solver internals           {ms(solver_call - ev):6.2f} ms "
          f"({ms(solver_call - ev) / max(np.mean(iters), 1):.2f} ms per iteration)")
    print(f"  controller Python overhead {ms(total - solver_call - probe_cpu):6.2f} ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
