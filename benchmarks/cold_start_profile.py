"""What bounds the worst ``rti`` step: the QP solver's iterations from an empty active set.

    python benchmarks/cold_start_profile.py --uavs 2,5,10,20 --qpsol qrqp,daqp --seconds 50

Flies each example scenario with ``rti`` from t = 0 and records, for every step, the QP
solver's iterations (the largest over the QPs of a step: one joint QP for qrqp, one per UAV
for daqp) and the CPU time of the controller call. Prints, per team size and QP solver, the
first four steps' iterations and CPU times (the cold start, whose QP starts from no active
set, and the steps after it), the median over the run and the largest iterations seen.
``--qp-iterations N`` sets the cap (``qp_iterations``); a step at the cap flies the fallback.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from uavtrack.sim.cli.bench import _SCENARIOS, setting_scenario  # noqa: E402
from uavtrack.sim.closed_loop.runner import build_controller, run_closed_loop  # noqa: E402
from uavtrack.sim.config.examples import examples_dir  # noqa: E402
from uavtrack.sim.config.scenario import load_scenario  # noqa: E402


def profile(n: int, qpsol: str, seconds: float, cap: int | None) -> dict:
    setting = f"rti:qpsol={qpsol}" + (f":qp_iterations={cap}" if cap else "")
    sc = setting_scenario(load_scenario(examples_dir() / _SCENARIOS[n]), setting)
    ctrl = build_controller(sc)
    backend = ctrl.backend
    iterations: list[int] = []
    solve_qps = backend._solve_qps

    def counted():
        try:
            return solve_qps()
        finally:
            iterations.append(max(int(call.stats().get("iter_count", -1)) for call in backend._qps))

    backend._solve_qps = counted
    cpu: list[float] = []
    compute = ctrl.compute

    def timed(*args, **kwargs):
        c0 = time.process_time()
        try:
            return compute(*args, **kwargs)
        finally:
            cpu.append(time.process_time() - c0)

    ctrl.compute = timed
    res = run_closed_loop(sc, ctrl, seed=0, duration=seconds, progress=False)
    ms = 1e3 * np.asarray(cpu)
    return {"first_iterations": iterations[:4], "first_cpu_ms": ms[:4].round(3).tolist(),
            "median_cpu_ms": float(np.median(ms)), "max_iterations": int(max(iterations)),
            "median_iterations": float(np.median(iterations)), "fallbacks": int(res.meta["fallbacks"]),
            "qp_cap_hits": int(res.meta["qp_cap_hits"])}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--uavs", default="2,5,10,20")
    ap.add_argument("--qpsol", default="qrqp,daqp")
    ap.add_argument("--seconds", type=float, default=50.0)
    ap.add_argument("--qp-iterations", type=int, default=None)
    args = ap.parse_args()
    print(f"{'UAVs':>4s} {'qpsol':>6s} {'first 4 steps: QP iterations':>30s} {'CPU ms':>28s} {'median ms':>10s} "
          f"{'max it':>7s} {'cap hits':>8s}")
    for n in (int(v) for v in args.uavs.split(",")):
        for qpsol in args.qpsol.split(","):
            p = profile(n, qpsol, args.seconds, args.qp_iterations)
            print(f"{n:4d} {qpsol:>6s} {str(p['first_iterations']):>30s} {str(p['first_cpu_ms']):>28s} "
                  f"{p['median_cpu_ms']:10.3f} {p['max_iterations']:7d} {p['qp_cap_hits']:8d}", flush=True)


if __name__ == "__main__":
    main()
