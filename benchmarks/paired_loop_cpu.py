"""CPU time per closed-loop step of one controller, in two checkouts side by side (alternating runs).

    python benchmarks/paired_loop_cpu.py OLD_CHECKOUT NEW_CHECKOUT [--controller rti] [--repeat 5]

Each run imports the package of its checkout (PYTHONPATH), flies ``examples/two_uavs.toml`` for
20 s to warm up and then 750 s, and reports the process CPU time per step; the medians and their
ratio are printed. On a shared machine only the ratio of runs taken side by side means much.
"""
from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys

CHILD = r"""
import sys, time
from uavtrack.sim.config.scenario import load_scenario
from uavtrack.sim.closed_loop.runner import build_controller, run_closed_loop
sc = load_scenario("examples/two_uavs.toml").replace(controller=sys.argv[1])
c = build_controller(sc)
run_closed_loop(sc, c, seed=0, duration=20.0)
t0 = time.process_time(); r = run_closed_loop(sc, c, seed=0, duration=750.0); t1 = time.process_time()
print((t1 - t0) / r.meta["steps"] * 1e3)
"""


def one(tree: str, controller: str) -> float:
    env = {**os.environ, "PYTHONPATH": os.path.abspath(tree)}
    out = subprocess.run([sys.executable, "-c", CHILD, controller], cwd=tree, env=env, check=True,
                         capture_output=True, text=True).stdout
    return float(out.split()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("old")
    ap.add_argument("new")
    ap.add_argument("--controller", default="rti")
    ap.add_argument("--repeat", type=int, default=5)
    a = ap.parse_args()
    old, new = [], []
    for _ in range(a.repeat):
        old.append(one(a.old, a.controller))
        new.append(one(a.new, a.controller))
    mo, mn = statistics.median(old), statistics.median(new)
    print(f"{a.controller}: old {mo:.4f} ms/step, new {mn:.4f} ms/step (medians of {a.repeat}), new/old = {mn / mo:.3f}")


if __name__ == "__main__":
    main()
