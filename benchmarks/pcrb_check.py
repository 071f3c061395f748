"""RMSE against the posterior Cramer-Rao bound, per controller, on the 2-UAV scenario.

For each controller it flies the same seeds (paired runs) and prints

* the time-averaged position RMSE (m): RMSE across the seeds at each step,
  averaged over the steps (the project's definition);
* the time-averaged Monte Carlo PCRB sigma (m) of the trajectories flown
  (:func:`estimation.pcrb.pcrb_for_runs`), and the time-averaged RMS of the
  runs' conditional bounds;
* the efficiency RMSE / bound (time averages, and the median of the per-step ratio);
* the time-averaged ANEES with its 95 % band and the share of steps inside it;
* the spread over the seeds of each run's time-averaged error (RMS over the
  steps) and of its time-averaged conditional bound: the bound depends on the
  flown trajectory only, not on the noise draw, so it varies far less.

    python benchmarks/pcrb_check.py --controllers ipopt,lvfg,cruise --seeds 0-3 --duration 300

Runs are flown one after another in this process (one core).
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from uavtrack.estimation.consistency import campaign_consistency  # noqa: E402
from uavtrack.estimation.metrics import position_rmse  # noqa: E402
from uavtrack.estimation.pcrb import pcrb_for_runs  # noqa: E402
from uavtrack.sim.closed_loop.runner import run_closed_loop  # noqa: E402
from uavtrack.sim.config.scenario import load_scenario  # noqa: E402
from uavtrack.sim.closed_loop.runner import build_controller  # noqa: E402


def _seeds(text: str) -> list[int]:
    out: set[int] = set()
    for part in text.split(","):
        a, _, b = part.strip().partition("-")
        out.update(range(int(a), int(b or a) + 1))
    return sorted(out)


def check(scenario, name: str, seeds: list[int], duration: float) -> dict:
    t0 = time.perf_counter()
    runs = [run_closed_loop(scenario, build_controller(scenario, name), seed=s, duration=duration,
                            progress=False) for s in seeds]
    wall = time.perf_counter() - t0
    bound = pcrb_for_runs(runs, scenario.sensors, scenario.target_model, scenario.prior_covariance)
    truth = np.stack([r["target_state"] for r in runs])
    est = np.stack([r["target_estimate"] for r in runs])
    rmse = position_rmse(truth, est, axis=0)
    cons = campaign_consistency(runs, scenario.gate_probability)
    run_error = np.sqrt(np.mean(np.sum((truth - est)[..., [0, 2]] ** 2, axis=-1), axis=1))   # (M,)
    run_bound = np.sqrt(np.mean(bound.conditional_position_sigma**2, axis=1))            # (M,)
    s = cons.state
    return {
        "controller": name,
        "runs": len(runs),
        "rmse_m": float(np.mean(rmse)),
        "pcrb_sigma_m": float(np.mean(bound.position_sigma)),
        "conditional_rms_sigma_m": float(np.mean(bound.conditional_rms_sigma)),
        "efficiency": float(np.mean(rmse) / np.mean(bound.position_sigma)),
        "efficiency_median_per_step": float(np.median(rmse / bound.position_sigma)),
        "per_run_error_m": {"mean": float(np.mean(run_error)), "std": float(np.std(run_error, ddof=1))},
        "per_run_bound_m": {"mean": float(np.mean(run_bound)), "std": float(np.std(run_bound, ddof=1))},
        "final_rmse_m": float(rmse[-1]),
        "final_pcrb_sigma_m": float(bound.position_sigma[-1]),
        "anees": s.time_average,
        "anees_band": s.band,
        "anees_fraction_inside": s.fraction_inside,
        "gated": cons.gate.gated if cons.gate else None,
        "gated_expected": cons.gate.expected if cons.gate else None,
        "failures": int(sum(r.meta["solver_failures"] for r in runs)),
        "wall_s": wall,
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default=str(REPO / "examples" / "two_uavs.toml"))
    ap.add_argument("--controllers", default="ipopt,lvfg,cruise")
    ap.add_argument("--seeds", default="0-3")
    ap.add_argument("--duration", type=float, default=300.0, help="s of flight per run")
    ap.add_argument("--out", help="write the rows as JSON here")
    args = ap.parse_args(argv)
    scenario = load_scenario(args.scenario)
    seeds = _seeds(args.seeds)
    rows = []
    head = (f"{'controller':<10} {'RMSE m':>8} {'PCRB m':>8} {'cond. m':>8} {'RMSE/PCRB':>9} "
            f"{'median':>7} {'ANEES':>6} {'band':>13} {'inside':>6} {'wall s':>7}")
    print(f"{scenario.name}: seeds {seeds}, {args.duration:g} s")
    print(head)
    for name in args.controllers.split(","):
        r = check(scenario, name.strip(), seeds, args.duration)
        rows.append(r)
        lo, hi = r["anees_band"]
        print(f"{r['controller']:<10} {r['rmse_m']:8.2f} {r['pcrb_sigma_m']:8.2f} "
              f"{r['conditional_rms_sigma_m']:8.2f} {r['efficiency']:9.3f} "
              f"{r['efficiency_median_per_step']:7.3f} {r['anees']:6.2f} {f'[{lo:.2f}, {hi:.2f}]':>13} "
              f"{r['anees_fraction_inside']:6.2f} {r['wall_s']:7.1f}", flush=True)
    print("\nper run (mean +- std over the seeds) of the RMS over time of the error and of the bound")
    for r in rows:
        e, b = r["per_run_error_m"], r["per_run_bound_m"]
        print(f"{r['controller']:<10} error {e['mean']:7.2f} +- {e['std']:5.2f} m   "
              f"bound {b['mean']:7.2f} +- {b['std']:5.2f} m")
    if args.out:
        doc = {"scenario": scenario.name, "seeds": seeds, "duration_s": args.duration, "rows": rows,
               "command": "python benchmarks/pcrb_check.py " + " ".join(argv if argv is not None else sys.argv[1:]),
               "load_average": os.getloadavg()}
        Path(args.out).write_text(json.dumps(doc, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
