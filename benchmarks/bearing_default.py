"""The bearing-only default look-ahead on seeds 0-9: final angle, swing, standoff, lock.

Reads a campaign of examples/bearing_only.toml (its [nmpc] leaves stage_span unset, so the NMPC
looks one radian of the standoff circle ahead, docs/reproduction.md "Sensor kinds") and prints,
per seed: the stage span the controller used, the angle between the two lines of sight at
1500 s and its range over 1450-1500 s, the closest approach to the ship against the standoff,
the entropy at 1500 s, the solver failures and fallbacks, whether the run *locked* (both UAVs
in step more than 5 degrees short of, or past, 90 degrees over the last 50 s) and whether the angle
*sweeps* (through more than 90 degrees over the last 50 s: the two UAVs do not circle in step).

    python benchmarks/bearing_default.py CAMPAIGN_DIR --out docs/figures/reproduction/bearing_default.json
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from uavtrack.estimation.geometry import pairwise_los_angles  # noqa: E402
from uavtrack.sim.campaign.manifest import load_verified_run, manifest_tasks, read_manifest  # noqa: E402
from uavtrack.sim.results.run_result import ResultsError  # noqa: E402

TOLERANCE_DEG = 5.0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("campaign")
    ap.add_argument("--out")
    args = ap.parse_args(argv)
    d = Path(args.campaign)
    manifest = read_manifest(d)
    rows = []
    for task in manifest_tasks(manifest):
        try:
            r = load_verified_run(d / task.relative_dir, task, int(manifest["steps"]))
        except ResultsError:
            continue
        meta = json.loads((d / task.relative_dir / "meta.json").read_text())
        nmpc = meta["controller"].get("nmpc", {})
        t = np.asarray(r["t"])
        truth = r["target_state"][:, [0, 2]]
        angle = np.degrees(pairwise_los_angles(r["uav_state"][:, :, :2], truth))[:, 0]
        late = t >= t[-1] - 50.0
        ranges = np.hypot(*(r["uav_state"][:, :, :2] - truth[:, None, :]).transpose(2, 0, 1))
        final = float(angle[-1])
        lo, hi = float(angle[late].min()), float(angle[late].max())
        rows.append({"seed": task.seed, "stage_span": nmpc.get("stage_span"), "min_standoff_m": nmpc.get("min_standoff"),
                     "final_los_deg": final, "los_last_50s_deg": [lo, hi],
                     "within_5_deg_of_90": abs(final - 90.0) <= TOLERANCE_DEG,
                     "locked": bool(hi < 90.0 - TOLERANCE_DEG or lo > 90.0 + TOLERANCE_DEG),
                     "sweeps": bool(hi - lo > 90.0),
                     "closest_approach_m": float(ranges[t > 0].min()),
                     "entropy_final_nats": float(r["entropy"][-1]),
                     "solver_failures": int(meta.get("solver_failures", 0)), "fallbacks": int(meta.get("fallbacks", 0))})
    rows.sort(key=lambda x: x["seed"])
    lines = ["| seed | stage span | standoff (m) | LOS at 1500 s (deg) | LOS over 1450-1500 s (deg) | locked "
             "| closest approach (m) | entropy at 1500 s (nats) | failures / fallbacks |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for x in rows:
        lines.append(f"| {x['seed']} | {x['stage_span']} | {x['min_standoff_m']:.1f} | {x['final_los_deg']:.1f} | "
                     f"{x['los_last_50s_deg'][0]:.1f}-{x['los_last_50s_deg'][1]:.1f} | {'yes' if x['locked'] else 'no'} | "
                     f"{'yes' if x['sweeps'] else 'no'} | "
                     f"{x['closest_approach_m']:.1f} | {x['entropy_final_nats']:.2f} | "
                     f"{x['solver_failures']} / {x['fallbacks']} |")
    md = "\n".join(lines) + "\n"
    print(md)
    print(f"{sum(x['within_5_deg_of_90'] for x in rows)} of {len(rows)} within {TOLERANCE_DEG:g} deg of 90; "
          f"{sum(x['locked'] for x in rows)} locked; {sum(x['sweeps'] for x in rows)} sweep")
    if args.out:
        Path(args.out).write_text(json.dumps({"command": "python benchmarks/bearing_default.py "
                                              + " ".join(argv if argv is not None else sys.argv[1:]),
                                              "runs": rows, "table_markdown": md}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
