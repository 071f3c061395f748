"""Measure what a planner's build costs: wall time of the build, of the first step, and peak memory.

    python benchmarks/build_estimates.py rti HORIZON STAGE_SPAN [N_UAVS]
    python benchmarks/build_estimates.py deadline LEGS PARTS N_UAVS FUSIONS

One build per process (peak memory is the process's), uncompiled (UAVTRACK_CODEGEN=0). The fits
behind ``RTIBackend.size_estimate`` and ``LongRangePlanner.size_estimate`` come from these runs
(docs/reliability.md, "Sizes and times").
"""
from __future__ import annotations

import os
import resource
import sys
import time
from pathlib import Path

os.environ["UAVTRACK_CODEGEN"] = "0"

import numpy as np  # noqa: E402

from uavtrack import load_scenario  # noqa: E402
from uavtrack.sim.closed_loop.runner import build_controller  # noqa: E402
from uavtrack.sim.config.scenario import Scenario  # noqa: E402

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def main(argv: list[str]) -> None:
    kind, a, b = argv[0], int(argv[1]), int(argv[2])
    n = int(argv[3]) if len(argv) > 3 else 2
    raw = load_scenario(EXAMPLES / ("four_uavs.toml" if n == 4 else "two_uavs.toml")).to_dict()
    if kind == "rti":
        raw.setdefault("nmpc", {}).update(horizon=a, stage_span=b)
    else:
        raw["deadline"] = {"legs": a, "parts": b, "fusions": int(argv[4]), "deadline": 300.0}
    raw["controller"] = {"name": kind}
    s = Scenario.from_dict(raw)
    t0 = time.perf_counter()
    ctrl = build_controller(s)
    build = time.perf_counter() - t0
    mean = np.array([s.target.position[0], 0.0, s.target.position[1], 0.0])
    t0 = time.perf_counter()
    ctrl.compute(0.0, s.initial_uav_state, mean, np.eye(4) * 1e-4)
    first = time.perf_counter() - t0
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"{kind} {argv[1:]}: build {build:.2f} s, first step {first:.2f} s, peak {peak:.0f} MB")


if __name__ == "__main__":
    main(sys.argv[1:])
