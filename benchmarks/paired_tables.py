"""Tables of docs/nmpc.md ("How fast the geometry opens") and docs/deadline.md from campaign directories.

    python benchmarks/paired_tables.py geometry RTI_RUNS GF_RUNS      # e.g. CAMPAIGN/runs/rti CAMPAIGN2/runs/geometry_first
    python benchmarks/paired_tables.py deadline CAMPAIGN              # a campaign of benchmarks/deadline_close.toml

``geometry``: per seed present in both run folders (paired: same seed, same ship track and noise),
the time to 89 and 90 deg of equivalent separation (ocp/min_time.py), the final entropy (nats) and
sigma_p (m); then medians and the paired differences. ``deadline``: per controller of the campaign,
the time to the scenario's [deadline] accuracy and the hold fraction (sim/report/geometry_time.py)
over the complete runs. Reads only complete runs; prints markdown.
"""
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from uavtrack.ocp.min_time import time_to_separation
from uavtrack.sim.campaign.manifest import read_manifest
from uavtrack.sim.config.scenario import Scenario
from uavtrack.sim.report.geometry_time import deadline_criterion, deadline_row
from uavtrack.sim.report.time_to_accuracy import position_sigma, spread
from uavtrack.sim.results.run_result import RunResult, ResultsError


def runs(folder: Path) -> dict[int, RunResult]:
    out = {}
    for d in sorted(Path(folder).glob("seed_*")):
        try:
            out[int(d.name[5:])] = RunResult.load(d)
        except (ResultsError, OSError, ValueError):
            pass
    return out


def geometry(a_dir: str, b_dir: str) -> None:
    A, B = runs(Path(a_dir)), runs(Path(b_dir))
    seeds = sorted(set(A) & set(B))
    rows = []
    for s in seeds:
        row = []
        for r in (A[s], B[s]):
            tp, xy = r["target_state"][:, [0, 2]], r["uav_state"][:, :, :2]
            row += [time_to_separation(r["t"], xy, tp, 89.0), time_to_separation(r["t"], xy, tp, 90.0),
                    float(r["entropy"][-1]), float(position_sigma(r["target_covariance"])[-1])]
        rows.append((s, row))
    print(f"paired seeds: {len(seeds)} ({', '.join(map(str, seeds))})\n")
    print("| seed | t89 A / B (s) | t90 A / B (s) | final entropy A / B (nats) | final sigma_p A / B (m) |")
    print("|---|---|---|---|---|")
    f = lambda x, p: "never" if x is None else f"{x:.{p}f}"
    for s, r in rows:
        print(f"| {s} | {f(r[0], 1)} / {f(r[4], 1)} | {f(r[1], 1)} / {f(r[5], 1)} | {r[2]:.3f} / {r[6]:.3f} | "
              f"{r[3]:.2f} / {r[7]:.2f} |")
    a = np.array([[np.nan if v is None else v for v in r] for _, r in rows], float)
    print(f"\nmedian t89 A {np.nanmedian(a[:, 0]):.1f} s, B {np.nanmedian(a[:, 4]):.1f} s (B min-max "
          f"{np.nanmin(a[:, 4]):.1f}-{np.nanmax(a[:, 4]):.1f}); median t90 A {np.nanmedian(a[:, 1]):.1f} s, "
          f"B {np.nanmedian(a[:, 5]):.1f} s")
    dH, dS = a[:, 6] - a[:, 2], a[:, 7] - a[:, 3]
    print(f"paired B - A: final entropy mean {dH.mean():+.3f} nats (min-max {dH.min():+.3f} to {dH.max():+.3f}), "
          f"final sigma_p mean {dS.mean():+.2f} m (min-max {dS.min():+.2f} to {dS.max():+.2f}); "
          f"B worse on {int(np.sum(dS > 0))} of {len(dS)} seeds (sigma_p)")


def deadline(campaign: str) -> None:
    d = Path(campaign)
    manifest = read_manifest(d)
    crit = deadline_criterion(Scenario.from_dict(manifest["scenario"]))
    print(f"criterion: {crit}\n")
    print("| controller | complete runs | time to the accuracy: median (min-max), reached | "
          "hold fraction: mean, median (min-max) | runs held fully |")
    print("|---|---|---|---|---|")
    for c in manifest["controllers"]:
        R = runs(d / "runs" / c)
        rows = [deadline_row(r["t"], r["target_covariance"], crit) for r in R.values()]
        if not rows:
            print(f"| {c} | 0 | - | - | - |")
            continue
        s = spread([r["time_to_accuracy_eps_s"] for r in rows])
        h = np.array([r["hold_fraction"] for r in rows], float)
        g = lambda x: "never" if x is None else f"{x:.0f} s"
        print(f"| {c} | {len(rows)} (seeds {', '.join(map(str, R))}) | {g(s['median'])} ({g(s['min'])}-{g(s['max'])}), "
              f"{s['runs_reached']} of {s['runs']} | {h.mean():.2f}, {np.median(h):.2f} ({h.min():.2f}-{h.max():.2f}) | "
              f"{int(np.sum(h >= 1))} |")


if __name__ == "__main__":
    {"geometry": geometry, "deadline": deadline}[sys.argv[1]](*sys.argv[2:])
