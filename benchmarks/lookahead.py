"""Closed-loop effect of a longer look-ahead (move blocking, ``stage_span``), 2 UAVs of the paper.

For each stage_span it flies the 2-UAV scenario with the ipopt backend and
reports when the line-of-sight angle between the UAVs, seen from the target,
first reaches 45, 80 and 89 degrees, the final entropy and the per-step cost.

    python benchmarks/lookahead.py --spans 1,3,5 --duration 1000 --backend fatrop
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from uavtrack.sim.closed_loop.runner import build_controller  # noqa: E402
from uavtrack.estimation.geometry import los_angle  # noqa: E402
from uavtrack.sim.closed_loop.runner import run_closed_loop  # noqa: E402
from uavtrack.sim.config.scenario import Scenario, load_scenario  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--spans", default="1,3,5")
    ap.add_argument("--horizon", type=int, default=9)
    ap.add_argument("--duration", type=float, default=1000.0)
    ap.add_argument("--backend", default="ipopt")
    ap.add_argument("--scenario", default=str(Path(__file__).resolve().parent.parent / "examples/two_uavs.toml"))
    ap.add_argument("--out")
    args = ap.parse_args(argv)
    base = load_scenario(args.scenario)
    rows = []
    for span in [int(s) for s in args.spans.split(",")]:
        raw = base.to_dict()
        raw.setdefault("nmpc", {}).update({"horizon": args.horizon, "stage_span": span})
        raw.setdefault("controller", {})["name"] = args.backend
        sc = Scenario.from_dict(raw)
        t0 = time.perf_counter()
        res = run_closed_loop(sc, build_controller(sc), duration=args.duration, progress=False)
        wall = time.perf_counter() - t0
        los = np.degrees(los_angle(res["uav_state"][:, 0, :2], res["uav_state"][:, 1, :2],
                                   res["target_state"][:, [0, 2]]))
        t = res["t"]
        reach = {}
        for deg in (45, 80, 89):
            idx = np.nonzero(los >= deg)[0]
            reach[f"t_{deg}deg"] = float(t[idx[0]]) if idx.size else None
        row = {"stage_span": span, "lookahead_s": args.horizon * span * sc.Ts, **reach,
               "los_final_deg": float(los[-1]), "entropy_final": float(res["entropy"][-1]),
               "step_median_ms": 1e3 * float(np.median(res["solve_time"])), "run_wall_s": wall,
               "failures": int(np.sum(~res["solver_success"]))}
        rows.append(row)
        print(json.dumps(row), flush=True)
    if args.out:
        Path(args.out).write_text(json.dumps(rows, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
