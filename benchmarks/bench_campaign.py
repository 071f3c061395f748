"""Benchmark: a Monte Carlo campaign on a local Dask cluster against the same runs done serially.

Measures, side by side in one invocation,

* the serial wall time of one full run (median of ``--serial-runs`` runs in
  this process),
* the wall time of ``uavtrack mc`` for ``--runs`` runs on ``--workers``
  processes (a fresh campaign directory, cluster start-up included), run as
  a child process, and the peak resident memory of that client process
  (scheduler included: a LocalCluster's scheduler lives in the client),
* the ratio of the campaign's wall time to the ideal
  ``runs * serial / workers``, and to the time the workers spent inside the
  runs (``sum of in-worker run times / workers``): the latter isolates
  Dask's own overhead from CPU contention on a shared machine.

Usage::

    python benchmarks/bench_campaign.py examples/two_uavs.toml --runs 20 --workers 2 --controller cruise

Not a test: timings on a shared machine are noisy; compare the ratio.
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def serial_time(scenario_path: str, controller: str, runs: int, duration: float | None) -> list[float]:
    from uavtrack.sim.closed_loop.runner import build_controller
    from uavtrack.sim.closed_loop.runner import run_closed_loop
    from uavtrack.sim.config.scenario import load_scenario

    scenario = load_scenario(scenario_path).replace(controller=controller)
    times = []
    for seed in range(runs):
        t0 = time.perf_counter()
        run_closed_loop(scenario, build_controller(scenario), seed=1000 + seed, duration=duration, progress=False)
        times.append(time.perf_counter() - t0)
    return times


def campaign_child(args: argparse.Namespace) -> None:
    """Run the campaign in this process and print wall time and peak memory as JSON."""
    from uavtrack.sim.campaign.execute import run_campaign
    from uavtrack.sim.campaign.plan import plan_campaign
    from uavtrack.sim.config.scenario import load_scenario

    plan = plan_campaign(load_scenario(args.scenario), args.runs, [args.controller], args.duration)
    t0 = time.perf_counter()
    outcome = run_campaign(plan, args.out, workers=args.workers, progress=False)
    wall = time.perf_counter() - t0
    assert not outcome.failed and len(outcome.executed) == args.runs
    worker_times = [s.wall_time for s in outcome.executed]
    print(json.dumps({"wall_s": wall, "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                      "worker_run_s_mean": statistics.fmean(worker_times), "worker_run_s_sum": sum(worker_times),
                      "workers": outcome.workers}))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("scenario")
    p.add_argument("--runs", type=int, default=20)
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    p.add_argument("--controller", default="cruise")
    p.add_argument("--duration", type=float, default=None)
    p.add_argument("--serial-runs", type=int, default=3)
    p.add_argument("--out", help=argparse.SUPPRESS)
    p.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.child:
        campaign_child(args)
        return

    serial = serial_time(args.scenario, args.controller, args.serial_runs, args.duration)
    per_run = statistics.median(serial)
    tmp = Path(tempfile.mkdtemp(prefix="bench_campaign_"))
    try:
        cmd = [sys.executable, __file__, args.scenario, "--runs", str(args.runs), "--workers", str(args.workers),
               "--controller", args.controller, "--out", str(tmp / "campaign"), "--child"]
        if args.duration is not None:
            cmd += ["--duration", str(args.duration)]
        child = json.loads(subprocess.run(cmd, check=True, capture_output=True, text=True).stdout)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    ideal = args.runs * per_run / args.workers
    print(f"scenario {args.scenario}, controller {args.controller}, duration "
          f"{args.duration if args.duration is not None else 'scenario default'}")
    print(f"serial run      median {per_run:.2f} s over {len(serial)} runs ({', '.join(f'{t:.2f}' for t in serial)})")
    print(f"campaign        {args.runs} runs on {child['workers']} workers: {child['wall_s']:.1f} s wall "
          f"(mean run in a worker {child['worker_run_s_mean']:.2f} s)")
    print(f"ideal           runs x serial / workers = {ideal:.1f} s; campaign / ideal = {child['wall_s'] / ideal:.2f}")
    busy = child["worker_run_s_sum"] / child["workers"]
    print(f"dask overhead   campaign / (sum of run times in the workers / workers) = {child['wall_s'] / busy:.3f} "
          f"({child['wall_s'] - busy:.1f} s: cluster start, scheduling, gathering, writing)")
    print(f"client peak RSS {child['peak_rss_mib']:.0f} MiB (LocalCluster scheduler included)")
    print(f"load average    {' '.join(f'{x:.1f}' for x in os.getloadavg())} (machine shared: noisy)")


if __name__ == "__main__":
    main()
