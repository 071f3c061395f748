"""Both readings of the paper's noise parameter, side by side: every figure of its section 4.

The paper gives the ship's process noise as a "mean square deviation 0.01". Read as a variance,
q = 1e-2 (m/s^2)^2; read as a standard deviation, q = (0.01)^2 = 1e-4. This script reads the
campaigns of benchmarks/readings/*.toml (``uavtrack mc`` with 100 paired seeds each, the 2-UAV
one with rti and LVFG, the 3-5 UAV ones with rti) and their ``uavtrack report`` summaries, and
writes, per reading:

* the time-averaged position error under every definition of benchmarks/rmse_definitions.py;
* the entropies at 300 s and 1500 s (mean over runs) in nats and in the paper's units
  (``H_paper = (H_nats + 4 ln 1e-3) / ln 10``);
* the final angles between the lines of sight;
* the team-size trend: RMSE and PCRB (time average and at 1500 s), the final entropy and its drop
  per added UAV, against the paper's percentages;

into one JSON file, two figures and the markdown tables docs/reproduction.md shows.

    python benchmarks/readings.py --campaigns campaigns/readings --out docs/figures/reproduction
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "benchmarks"))

from rmse_definitions import definitions, nats_to_paper, paper_to_nats  # noqa: E402
from uavtrack.estimation.metrics import gaussian_entropy  # noqa: E402
from uavtrack.sim.campaign.manifest import load_verified_run, manifest_tasks, read_manifest  # noqa: E402
from uavtrack.sim.results.run_result import ResultsError  # noqa: E402

READINGS = {"1e-2": "q = 1e-2 (0.01 read as a variance)", "1e-4": "q = 1e-4 (0.01 read as a standard deviation)"}
TEAMS = {2: "two", 3: "three", 4: "four", 5: "five"}
DEFINITIONS = ("project", "project_after_100s", "per_axis_rmse", "per_axis_mae", "mean_euclidean", "pooled_rms",
               "median_run_rms")
PAPER = {"rmse": {"nmpc": 6.5, "lvfg": 16.6}, "entropy_300": {"nmpc": -8.76, "lvfg": -8.02},
         "entropy_1500": {"nmpc": -9.29, "lvfg": -8.97}, "drop_percent": {3: 2.83, 4: 2.41, 5: 1.63}}


def campaign_numbers(d: Path) -> dict[str, dict]:
    """Per controller of the campaign in ``d``: error definitions, entropies, angles, report figures."""
    manifest = read_manifest(d)
    summary = json.loads((d / "report" / "summary.json").read_text())
    out = {}
    for name in manifest["controllers"]:
        errors, h300, h1500, seeds, covs, t = [], [], [], [], [], None
        for task in manifest_tasks(manifest):
            if task.controller != name:
                continue
            try:
                r = load_verified_run(d / task.relative_dir, task, int(manifest["steps"]))
            except ResultsError:
                continue
            t = np.asarray(r["t"])
            errors.append(r["target_state"][:, [0, 2]] - r["target_estimate"][:, [0, 2]])
            h = np.asarray(r["entropy"])
            h300.append(float(h[int(np.argmin(np.abs(t - 300.0)))]))
            h1500.append(float(h[-1]))
            covs.append(np.asarray(r["target_covariance"][-1]))
            seeds.append(task.seed)
        e = np.asarray(errors)
        rmse_t = np.sqrt(np.mean(np.sum(e**2, axis=-1), axis=0))
        rep = summary["controllers"][name]
        P = np.mean(covs, axis=0)
        role = "lvfg" if name == "lvfg" else "nmpc"
        # a consistent filter with P's shape and the paper's final entropy: P scaled by c, 2 ln c = H_paper - H(P)
        c = math.exp((paper_to_nats(PAPER["entropy_1500"][role]) - gaussian_entropy(P)) / 2.0)
        out[name] = {
            "runs": len(errors), "seeds": [min(seeds), max(seeds)],
            "time_averaged_error_m": definitions(e, t),
            "rmse_at_1500s_m": float(rmse_t[-1]),
            "entropy_nats": {"300": float(np.mean(h300)), "1500": float(np.mean(h1500))},
            "entropy_paper_units": {"300": nats_to_paper(float(np.mean(h300))),
                                    "1500": nats_to_paper(float(np.mean(h1500)))},
            "final_los_deg": {"pairs": rep["final_line_of_sight_angles_deg"]["pairs"],
                              "mean": rep["final_line_of_sight_angles_deg"]["mean"],
                              "std": rep["final_line_of_sight_angles_deg"]["std"]},
            "pcrb_m": {"time_average": rep["pcrb"]["conditional_rms_sigma_m"]["time_average"],
                       "final": rep["pcrb"]["conditional_rms_sigma_m"]["final"]},
            "final_position_sigma_m": float(math.sqrt(P[0, 0] + P[2, 2])),
            "paper_entropy_implied_final_sigma_m": float(math.sqrt(c * (P[0, 0] + P[2, 2]))),
            "solver": rep["solver"],
            "consistency": {"position_anees": rep["consistency"]["position_nees"]["time_average"],
                            "position_band": rep["consistency"]["position_nees"]["band"],
                            "position_inside": rep["consistency"]["position_nees"]["fraction_inside"],
                            "state_anees": rep["consistency"]["state_nees"]["time_average"],
                            "state_band": rep["consistency"]["state_nees"]["band"],
                            "state_inside": rep["consistency"]["state_nees"]["fraction_inside"],
                            "gated": rep["consistency"]["gate"]["gated"],
                            "gate_tests": rep["consistency"]["gate"]["gate_tests"],
                            "gated_expected": rep["consistency"]["gate"]["expected"],
                            "gated_bounds_95": rep["consistency"]["gate"]["bounds_95"]},
            "controller_time_ms": rep["timing"]["controller_time_ms"],
            "paired": summary.get("planner_comparison"),
            "_rmse_t": rmse_t.tolist(), "_t": t.tolist(),
        }
    return out


def tables(numbers: dict) -> str:
    """The markdown tables of docs/reproduction.md from the numbers of :func:`main`."""
    lines = ["| | paper | q = 1e-2: NMPC | q = 1e-2: LVFG | q = 1e-4: NMPC | q = 1e-4: LVFG |",
             "|---|---|---|---|---|---|"]
    two = {q: numbers[q].get("2") for q in READINGS}

    def cell(q, ctrl, f):
        c = two[q][ctrl] if two[q] else None
        return f(c) if c else "not run"

    lines.append("| paper: time-averaged RMSE (NMPC / LVFG) | 6.5 / 16.6 m | | | | |")
    for key in DEFINITIONS:
        lines.append(f"| {key} (m) | | " + " | ".join(
            cell(q, ctrl, lambda c, key=key: f"{c['time_averaged_error_m'][key]:.2f}")
            for q in READINGS for ctrl in ("rti", "lvfg")) + " |")
    lines.append("| RMSE at 1500 s (m) | | " + " | ".join(
        cell(q, ctrl, lambda c: f"{c['rmse_at_1500s_m']:.2f}") for q in READINGS for ctrl in ("rti", "lvfg")) + " |")
    lines.append("| PCRB: time average / at 1500 s (m) | | " + " | ".join(
        cell(q, ctrl, lambda c: f"{c['pcrb_m']['time_average']:.2f} / {c['pcrb_m']['final']:.2f}")
        for q in READINGS for ctrl in ("rti", "lvfg")) + " |")
    for at in ("300", "1500"):
        p = PAPER[f"entropy_{at}"]
        lines.append(f"| entropy at {at} s, paper's units | {p['nmpc']} / {p['lvfg']} | " + " | ".join(
            cell(q, ctrl, lambda c, at=at: f"{c['entropy_paper_units'][at]:.2f}")
            for q in READINGS for ctrl in ("rti", "lvfg")) + " |")
        lines.append(f"| entropy at {at} s, nats | | " + " | ".join(
            cell(q, ctrl, lambda c, at=at: f"{c['entropy_nats'][at]:.3f}")
            for q in READINGS for ctrl in ("rti", "lvfg")) + " |")
    lines.append("| final angle between the lines of sight (deg) | ~90 | " + " | ".join(
        cell(q, ctrl, lambda c: f"{c['final_los_deg']['mean'][0]:.1f}") for q in READINGS for ctrl in ("rti", "lvfg"))
        + " |")
    lines += ["", "| team | reading | runs | RMSE time average (m) | RMSE at 1500 s (m) | PCRB time average / 1500 s (m) "
              "| final entropy (nats) | paper's units | drop per added UAV (paper's units, %) | paper's drop (%) "
              "| final angles between the lines of sight (deg) |",
              "|---|---|---|---|---|---|---|---|---|---|---|"]
    for n in TEAMS:
        for q in READINGS:
            c = (numbers[q].get(str(n)) or {}).get("rti")
            if not c:
                lines.append(f"| {n} UAVs | q = {q} | not run | | | | | | | | |")
                continue
            prev = (numbers[q].get(str(n - 1)) or {}).get("rti")
            drop = ""
            if prev:
                a, b = prev["entropy_paper_units"]["1500"], c["entropy_paper_units"]["1500"]
                drop = f"{a - b:.3f} ({100 * (a - b) / abs(a):.2f} %)"
            pairs = ", ".join(f"{i}-{j}: {m:.1f}" for (i, j), m in zip(c["final_los_deg"]["pairs"],
                                                                       c["final_los_deg"]["mean"]))
            lines.append(f"| {n} UAVs | q = {q} | {c['runs']} | {c['time_averaged_error_m']['project']:.2f} | "
                         f"{c['rmse_at_1500s_m']:.2f} | {c['pcrb_m']['time_average']:.2f} / {c['pcrb_m']['final']:.2f} | "
                         f"{c['entropy_nats']['1500']:.3f} | {c['entropy_paper_units']['1500']:.3f} | {drop} | "
                         f"{PAPER['drop_percent'].get(n, '')} | {pairs} |")
    lines += ["", "| team | reading | controller | ANEES position (band) | inside the band | ANEES state (band) "
              "| inside | gated (expected, 95 % bounds) | step time median / p95 / max (ms) | solver failures / fallbacks |",
              "|---|---|---|---|---|---|---|---|---|---|"]
    for n in TEAMS:
        for q in READINGS:
            for ctrl, c in (numbers[q].get(str(n)) or {}).items():
                k, tm, sv = c["consistency"], c["controller_time_ms"], c["solver"]
                lines.append(f"| {n} UAVs | q = {q} | {ctrl} | {k['position_anees']:.2f} ({k['position_band'][0]:.2f}-"
                             f"{k['position_band'][1]:.2f}) | {100 * k['position_inside']:.1f} % | {k['state_anees']:.2f} "
                             f"({k['state_band'][0]:.2f}-{k['state_band'][1]:.2f}) | {100 * k['state_inside']:.1f} % | "
                             f"{k['gated']} of {k['gate_tests']} ({k['gated_expected']:.1f}, {k['gated_bounds_95'][0]}-"
                             f"{k['gated_bounds_95'][1]}) | {tm['median']:.2f} / {tm['p95']:.1f} / {tm['max']:.0f} | "
                             f"{sv['failures']} / {sv['fallbacks']} |")
    return "\n".join(lines) + "\n"


def figures(numbers: dict, out: Path) -> list[Path]:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written = []
    fig, ax = plt.subplots(figsize=(8, 4.5))
    styles = {"1e-2": "-", "1e-4": "--"}
    for q in READINGS:
        two = numbers[q].get("2") or {}
        for ctrl, color in (("rti", "tab:blue"), ("lvfg", "tab:red")):
            if ctrl in two:
                ax.plot(two[ctrl]["_t"], two[ctrl]["_rmse_t"], styles[q], color=color,
                        label=f"{'NMPC (rti)' if ctrl == 'rti' else 'LVFG'}, q = {q}")
    ax.set_yscale("log")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("position RMSE over 100 runs (m)")
    ax.set_title("Two UAVs under both readings of the noise parameter")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    p = out / "readings_two_uavs_rmse.png"
    fig.savefig(p, dpi=120, bbox_inches="tight")
    plt.close(fig)
    written.append(p)

    fig, axes = plt.subplots(1, 2, figsize=(11, 4), layout="constrained")
    for q in READINGS:
        ns = [n for n in TEAMS if (numbers[q].get(str(n)) or {}).get("rti")]
        if not ns:
            continue
        c = [numbers[q][str(n)]["rti"] for n in ns]
        axes[0].plot(ns, [x["rmse_at_1500s_m"] for x in c], "o" + styles[q], color="tab:blue", label=f"RMSE, q = {q}")
        axes[0].plot(ns, [x["pcrb_m"]["final"] for x in c], "s" + styles[q], color="tab:gray", label=f"PCRB, q = {q}")
        axes[1].plot(ns, [x["entropy_paper_units"]["1500"] for x in c], "o" + styles[q], color="tab:blue",
                     label=f"ours, q = {q}")
    paper = [-9.29]
    for n in (3, 4, 5):
        paper.append(paper[-1] * (1 + PAPER["drop_percent"][n] / 100))
    axes[1].plot([2, 3, 4, 5], paper, "k^:", label="paper")
    axes[0].set_xlabel("UAVs")
    axes[0].set_ylabel("at 1500 s (m)")
    axes[0].set_title("Position RMSE and PCRB at 1500 s")
    axes[1].set_xlabel("UAVs")
    axes[1].set_ylabel("entropy at 1500 s, paper's units")
    axes[1].set_title("Final entropy")
    for a in axes:
        a.grid(True, alpha=0.3)
        a.legend(fontsize=8)
        a.set_xticks(list(TEAMS))
    p = out / "readings_team_size.png"
    fig.savefig(p, dpi=120, bbox_inches="tight")
    plt.close(fig)
    written.append(p)
    return written


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--campaigns", default="campaigns/readings", help="directory of the campaigns")
    ap.add_argument("--out", default="docs/figures/reproduction", help="where readings.json and the figures go")
    args = ap.parse_args(argv)
    root, out = Path(args.campaigns), Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    numbers: dict[str, dict] = {q: {} for q in READINGS}
    for q in READINGS:
        for n, word in TEAMS.items():
            d = root / f"{word}_uavs_q{q}"
            if (d / "report" / "summary.json").exists():
                numbers[q][str(n)] = campaign_numbers(d)
    for p in figures(numbers, out):
        print(f"wrote {p}")
    md = tables(numbers)
    stored = {q: {n: {c: {k: v for k, v in x.items() if not k.startswith("_")} for c, x in cs.items()}
                  for n, cs in ns.items()} for q, ns in numbers.items()}
    (out / "readings.json").write_text(json.dumps({"command": "python benchmarks/readings.py "
                                                   + " ".join(argv if argv is not None else sys.argv[1:]),
                                                   "readings": READINGS, "paper": PAPER, "numbers": stored,
                                                   "tables_markdown": md}, indent=2) + "\n")
    print(md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
