"""Fly the model examples for their full duration and write the figures and the table of
docs/models.md (docs/figures/models/).

    python benchmarks/model_examples.py [--duration S] [--seeds N]

Each example of ``examples/`` that names its own models is flown once (seed 0) with its own
controller; the turning ship is also flown with the paper's constant-velocity filter on the same
truth, and both filters are compared over ``--seeds`` seeds with the cruise controller (the
filters' consistency does not depend on the planner, and cruise is quick). Writes
``summary.json`` (with the commit, date and machine load) and the figures.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from uavtrack.estimation.consistency import anees_band  # noqa: E402
from uavtrack.ocp.models.targets import ConstantVelocity  # noqa: E402
from uavtrack.sim.closed_loop.model_loop import run_model_loop  # noqa: E402
from uavtrack.sim.config.scenario import load_any_scenario  # noqa: E402
from uavtrack.sim.report.model_figures import plot_model_run  # noqa: E402
from uavtrack.sim.results.provenance import toolkit_version  # noqa: E402

OUT = REPO / "docs" / "figures" / "models"
EXAMPLES = ("multirotor_two_uavs", "turning_ship", "radar_and_camera")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=None, help="s (default: each example's)")
    parser.add_argument("--seeds", type=int, default=20, help="seeds of the CT / CV filter comparison")
    args = parser.parse_args(argv)
    OUT.mkdir(parents=True, exist_ok=True)
    summary = {"command": "python benchmarks/model_examples.py" + (f" --duration {args.duration:g}" if args.duration else "")
               + f" --seeds {args.seeds}",
               "version": toolkit_version(), "date": datetime.now(timezone.utc).isoformat(timespec="seconds"),
               "load_average": os.getloadavg(), "runs": {}}
    for name in EXAMPLES:
        scenario = load_any_scenario(REPO / "examples" / f"{name}.toml")
        t0 = time.perf_counter()
        result = run_model_loop(scenario, duration=args.duration, progress=True)
        files = plot_model_run(result, OUT, formats=("png",), dpi=110)
        for f in files:
            f.rename(OUT / f"{name}_{f.name}")
        s = result.summary()
        s["wall_s"] = time.perf_counter() - t0
        if name == "multirotor_two_uavs":
            a = result.arrays
            p = a["pose"][:, :, :2] - a["target_position"][:, None, :]
            b = np.arctan2(p[..., 1], p[..., 0])
            s["final_los_angle_deg"] = float(np.degrees(np.abs((b[-1, 0] - b[-1, 1] + np.pi) % (2 * np.pi) - np.pi)))
            s["max_abs_acceleration"] = float(np.nanmax(np.abs(a["control"])))
            s["max_speed"] = float(np.nanmax(np.hypot(a["uav_state"][..., 2], a["uav_state"][..., 3])))
        summary["runs"][name] = s
        print(name, json.dumps(s), flush=True)
    base = load_any_scenario(REPO / "examples" / "turning_ship.toml").replace(controller="cruise")
    filters = {"coordinated_turn": base,
               "constant_velocity": base.replace(filter_model=ConstantVelocity(q=0.01),
                                                 prior_variances=(100.0, 50.0, 100.0, 50.0))}
    table = {}
    for label, scenario in filters.items():
        rmse, anees = [], []
        for seed in range(args.seeds):
            r = run_model_loop(scenario, seed=seed, duration=args.duration)
            s = r.summary()
            rmse.append(s["position_rmse_m"])
            anees.append(s["anees_position"])
        lo, hi = anees_band(len(anees) * (r.steps + 1), 2)
        table[label] = {"position_rmse_m_median": float(np.median(rmse)),
                        "position_rmse_m_range": [float(min(rmse)), float(max(rmse))],
                        "anees_position_mean": float(np.mean(anees)),
                        "anees_band_white": [lo, hi], "seeds": args.seeds}
        print(label, json.dumps(table[label]), flush=True)
    summary["turning_ship_filters"] = table
    (OUT / "summary.json").write_text(json.dumps(summary, indent=2, sort_keys=True) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
