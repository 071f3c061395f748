"""CPU time of one campaign run (the function every Dask task executes), serially in this process.

    python benchmarks/campaign_run_cpu.py --tree /path/to/other/checkout --runs 3

Imports ``uavtrack`` from ``--tree`` (default: this checkout), so that two trees can be compared
side by side by alternating invocations. Flies ``execute_run`` of the 1500 s two-UAV scenario for
each controller: one run each first (imports, compiled-library loads, first calls), then
``--runs`` seeds each, and prints the process CPU time of every run and the median per
controller. CPU time, not wall time: on a shared machine it leaves out the waits for a core.
"""
from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tree", default=str(Path(__file__).resolve().parents[1]))
    ap.add_argument("--controllers", default="rti,lvfg")
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--duration", type=float, default=1500.0)
    args = ap.parse_args()
    sys.path.insert(0, args.tree)
    import uavtrack
    from uavtrack.sim.campaign.execute import execute_run
    from uavtrack.sim.campaign.plan import plan_campaign
    from uavtrack.sim.config.examples import examples_dir
    from uavtrack.sim.config.scenario import load_scenario

    controllers = args.controllers.split(",")
    plan = plan_campaign(load_scenario(examples_dir() / "two_uavs.toml"), args.runs + 1, controllers, args.duration)
    tasks = plan.tasks()
    cpu: dict[str, list[float]] = {c: [] for c in controllers}
    for i, t in enumerate(tasks):
        c0 = time.process_time()
        execute_run(plan.scenario_dict, t.controller, t.seed, plan.duration, t.config_hash)
        if i >= len(controllers):                      # the first run of each controller warms up
            cpu[t.controller].append(time.process_time() - c0)
    where = Path(uavtrack.__file__).resolve().parents[1]
    print(f"{where}: " + ", ".join(f"{c} {statistics.median(v):.3f} s (runs {', '.join(f'{x:.3f}' for x in v)})"
                                   for c, v in cpu.items()), flush=True)


if __name__ == "__main__":
    main()
