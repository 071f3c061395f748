"""Write docs/reproduction.md from the measured numbers (docs/figures/reproduction/readings.json and
bearing_default.json), so that every number on the page is one of theirs.

    python benchmarks/reproduction_page.py            # rewrites docs/reproduction.md
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
FIG = REPO / "docs" / "figures" / "reproduction"
PAGE = REPO / "docs" / "reproduction.md"


def pct(a: float, b: float) -> str:
    return f"{100 * (a / b - 1):+.0f} %"


def main() -> int:
    r = json.loads((FIG / "readings.json").read_text())
    b = json.loads((FIG / "bearing_default.json").read_text()) if (FIG / "bearing_default.json").exists() else None
    manifest = json.loads((REPO / "docs" / "figures" / "manifest.json").read_text())["entries"]
    num = r["numbers"]
    md = r["tables_markdown"].split("\n\n")
    two = {q: num[q]["2"] for q in ("1e-2", "1e-4")}
    teams_done = {q: sorted(int(n) for n in num[q]) for q in ("1e-2", "1e-4")}
    rec = manifest.get("readings_2", {})
    when = (f"at commit {rec['commit']} on {rec['date'][:10]} (load average {rec['load_average_before'][0]:g} when it "
            f"started, on a 2-core machine shared with other jobs)") if rec.get("status") == "done" else \
        "(its manifest record, docs/figures/manifest.json, names the commit, the date and the load)"

    def e(q, c, key):
        return two[q][c]["time_averaged_error_m"][key]

    def h(q, c, at):
        return two[q][c]["entropy_paper_units"][at]

    paper = r["paper"]
    rmse_np, rmse_lv = paper["rmse"]["nmpc"], paper["rmse"]["lvfg"]
    gap = {q: [h(q, c, at) - paper[f"entropy_{at}"][role] for c, role in (("rti", "nmpc"), ("lvfg", "lvfg"))
               for at in ("300", "1500")] for q in two}
    closest = {}
    for q in two:
        best = min(r["numbers"][q]["2"]["rti"]["time_averaged_error_m"],
                   key=lambda k: abs(e(q, "rti", k) / rmse_np - 1) + abs(e(q, "lvfg", k) / rmse_lv - 1))
        closest[q] = best
    missing_teams = [f"{n} UAVs at q = {q}" for q in two for n in (3, 4, 5) if n not in teams_done[q]]

    out = []
    w = out.append
    w("# The paper's results, reproduced under both readings of its noise parameter\n")
    w("The paper gives the ship's process noise as a \"mean square deviation of the velocity noise 0.01\". "
      "Read as a variance, the white acceleration of eq. (4) has `q = 1e-2 (m/s^2)^2`; read as a standard "
      "deviation, `q = (0.01)^2 = 1e-4`. The shipped examples use `q = 1e-2`. This page flies every figure of the "
      "paper's section 4 under both, each with the same 100 paired seeds (0-99: every planner and every "
      "reading of one seed sees the same initial estimate draw; the ship's track differs between the readings "
      "because its noise does):\n")
    w("```bash\npython docs/regenerate.py --only readings_2 --only readings_3 --only readings_4 --only readings_5 \\\n"
      "    --only readings_teams --only readings_summary --only reproduction_page\n```\n")
    w("runs, for `q` in `1e-2 1e-4` and the scenarios `benchmarks/readings/{two,three,four,five}_uavs_q$q.toml` (the "
      "examples `two_uavs.toml` ... `five_uavs.toml` with only `process_noise_q` changed):\n")
    w("```bash\nnice -n 10 python -m uavtrack mc benchmarks/readings/two_uavs_q$q.toml --runs 100 --first-seed 0 \\\n"
      "    --controller rti --controller lvfg --out campaigns/readings/two_uavs_q$q      # 3-5 UAVs: rti only\n"
      "uavtrack report campaigns/readings/two_uavs_q$q\n"
      "uavtrack report campaigns/readings/{two,three,four,five}_uavs_q$q --out campaigns/readings/teams_q$q\n"
      "python benchmarks/readings.py --campaigns campaigns/readings --out docs/figures/reproduction\n```\n")
    w(f"and this page is written from `docs/figures/reproduction/readings.json` by "
      f"`python benchmarks/reproduction_page.py`. The 2-UAV numbers were made {when}; each team's record in the manifest names its own. The NMPC is the examples' "
      f"default backend, `rti`; the other exact backends solve the same problem (docs/nmpc.md).")
    if missing_teams:
        w(f"\n**Incomplete:** the campaigns of {', '.join(missing_teams)} have not been completed, so their rows "
          "are empty; the command above resumes them and fills the tables.")
    w("\n")
    w("## Two UAVs (paper Figures 3 and 4)\n")
    w("Time-averaged position error under every definition used on this page (e is the position error of one run "
      "at one time; means over the 100 runs at each time, then over time, unless said otherwise): `project`, the "
      "time average of `sqrt(mean_runs |e|^2)` (what `uavtrack report` calls the time-averaged RMSE); "
      "`project_after_100s`, the same over t >= 100 s; `per_axis_rmse`, the time average of "
      "`sqrt(mean_runs (e_x^2 + e_y^2) / 2)`; `per_axis_mae`, of `mean_runs (|e_x| + |e_y|) / 2`; "
      "`mean_euclidean`, of `mean_runs |e|`; `pooled_rms`, `sqrt(mean over runs and times of |e|^2)`; "
      "`median_run_rms`, the median over runs of each run's RMS over time "
      "(`benchmarks/rmse_definitions.py`).\n")
    w(md[0] + "\n")
    w("The figures: `python benchmarks/readings.py --campaigns campaigns/readings --out docs/figures/reproduction` "
      "(both readings in one) and `uavtrack report campaigns/readings/two_uavs_q$q` (5-95 % bands over the runs).\n")
    w("![Position RMSE of NMPC (rti) and LVFG under both readings, 100 paired runs each]"
      "(figures/reproduction/readings_two_uavs_rmse.png)\n")
    for q in ("1e-2", "1e-4"):
        w(f"![Position RMSE with 5-95 % bands, q = {q}](figures/reproduction/two_uavs_q{q}_position_rmse.png)")
        w(f"![Mean entropy, q = {q}](figures/reproduction/two_uavs_q{q}_entropy.png)\n")
    w("**What `q = 1e-2` explains.** The entropies: in the paper's units (below) ours are "
      + ", ".join(f"{x:+.2f}" for x in gap["1e-2"])
      + " from the paper's four values (NMPC at 300 s and 1500 s, LVFG at 300 s and 1500 s), with the same "
      "ordering. **What it does not:** the RMSE. Under the `project` definition ours are "
      f"{e('1e-2', 'rti', 'project'):.2f} m and {e('1e-2', 'lvfg', 'project'):.2f} m against the paper's "
      f"{rmse_np} m and {rmse_lv} m ({pct(e('1e-2', 'rti', 'project'), rmse_np)}, "
      f"{pct(e('1e-2', 'lvfg', 'project'), rmse_lv)}); the definition that comes closest to both, "
      f"`{closest['1e-2']}`, gives {e('1e-2', 'rti', closest['1e-2']):.2f} m and "
      f"{e('1e-2', 'lvfg', closest['1e-2']):.2f} m.\n")
    w("**What `q = 1e-4` explains.** The RMSE: under `project` ours are "
      f"{e('1e-4', 'rti', 'project'):.2f} m and {e('1e-4', 'lvfg', 'project'):.2f} m "
      f"({pct(e('1e-4', 'rti', 'project'), rmse_np)}, {pct(e('1e-4', 'lvfg', 'project'), rmse_lv)} from the paper's); "
      f"the closest definition, `{closest['1e-4']}`, gives {e('1e-4', 'rti', closest['1e-4']):.2f} m and "
      f"{e('1e-4', 'lvfg', closest['1e-4']):.2f} m. **What it does not:** the entropies, which fall "
      + ", ".join(f"{x:+.2f}" for x in gap["1e-4"])
      + " from the paper's (in the paper's units; a smaller process noise leaves a smaller covariance).\n")
    w("Under both readings the NMPC separates the lines of sight to 90 degrees and holds them there "
      f"({two['1e-2']['rti']['final_los_deg']['mean'][0]:.1f} and {two['1e-4']['rti']['final_los_deg']['mean'][0]:.1f} "
      "degrees at 1500 s), LVFG does not "
      f"({two['1e-2']['lvfg']['final_los_deg']['mean'][0]:.1f} and {two['1e-4']['lvfg']['final_los_deg']['mean'][0]:.1f}), "
      "and the ratio of the planners' `project` RMSE is "
      f"{e('1e-2', 'lvfg', 'project') / e('1e-2', 'rti', 'project'):.2f} (q = 1e-2) and "
      f"{e('1e-4', 'lvfg', 'project') / e('1e-4', 'rti', 'project'):.2f} (q = 1e-4), against the paper's "
      f"{rmse_lv / rmse_np:.2f}. Neither reading fits every number of the paper: one fits its entropies, the "
      "other its RMSE.\n")
    w("**The paper's entropy values.** Eq. (17) in nats with the state in m and m/s gives positive values over "
      "this mission; the paper's are negative, about -9. They match the same entropy computed with a base-10 "
      "logarithm and the state in km and km/s: rescaling all four state components by 1e-3 shifts the entropy by "
      "4 ln(1e-3), so `H_paper = (H_nats + 4 ln 1e-3) / ln 10`. We report nats in SI units everywhere else "
      "(`estimation.metrics.gaussian_entropy`); the conversion is `nats_to_paper` in "
      "`benchmarks/rmse_definitions.py`.\n")
    s12 = {q: two[q]["rti"]["rmse_at_1500s_m"] for q in two}
    imp = {q: two[q]["rti"]["paper_entropy_implied_final_sigma_m"] for q in two}
    w("**The RMSE against the paper's entropy.** A consistent filter whose final covariance has the shape of our "
      "NMPC's mean final covariance and the paper's final NMPC entropy (-9.29; scaling P by c shifts eq. 17 by "
      f"2 ln c) has a final position sigma of {imp['1e-2']:.1f} m under q = 1e-2 and {imp['1e-4']:.1f} m under "
      "q = 1e-4: under both readings above the paper's time-averaged 6.5 m. In every campaign here the "
      "time-averaged RMSE is above the RMSE at 1500 s "
      f"({e('1e-2', 'rti', 'project'):.2f} against {s12['1e-2']:.2f} m under q = 1e-2, "
      f"{e('1e-4', 'rti', 'project'):.2f} against {s12['1e-4']:.2f} m under q = 1e-4), because the error falls over "
      "the mission. So, under either reading and if the paper's covariance had the shape of ours, its 6.5 m and "
      "its -9.29 are not the time average and the end of one consistent filter's error; what differs (the "
      "averaging, the filter's tuning, or the covariance's shape) the paper does not say.\n")
    w("## Three, four and five UAVs (paper Figures 5-7)\n")
    w("The NMPC (rti), 100 runs per team and reading; the PCRB is the posterior Cramer-Rao bound along the "
      "flown trajectories (`uavtrack report`), the drop per added UAV is that of the final entropy in the paper's "
      "units, as a difference and as a percentage of the smaller team's value (the paper gives only "
      "percentages).\n")
    w(md[1] + "\n")
    w("The figures: `python benchmarks/readings.py --campaigns campaigns/readings --out docs/figures/reproduction` and "
      "`uavtrack report campaigns/readings/{two,three,four,five}_uavs_q$q --out campaigns/readings/teams_q$q`.\n")
    w("![RMSE and PCRB at 1500 s, and the final entropy, against the team size under both readings]"
      "(figures/reproduction/readings_team_size.png)\n")
    for q in ("1e-2", "1e-4"):
        if all((FIG / f"teams_q{q}_{f}.png").exists() for f in ("position_rmse", "entropy")):
            w(f"![Position RMSE for 2-5 UAVs, q = {q}](figures/reproduction/teams_q{q}_position_rmse.png)")
            w(f"![Mean entropy for 2-5 UAVs, q = {q}](figures/reproduction/teams_q{q}_entropy.png)\n")
    trend = []
    for q in ("1e-2", "1e-4"):
        ns = teams_done[q]
        if len(ns) < 2:
            continue
        hs = [num[q][str(n)]["rti"]["entropy_paper_units"]["1500"] for n in ns]
        drops = [a - c for a, c in zip(hs, hs[1:])]
        falling = all(d > 0 for d in drops)
        shrinking = all(d2 < d1 for d1, d2 in zip(drops, drops[1:]))
        rm = [num[q][str(n)]["rti"]["rmse_at_1500s_m"] for n in ns]
        pc = [num[q][str(n)]["rti"]["pcrb_m"]["final"] for n in ns]
        trend.append(f"under q = {q} ({', '.join(str(n) for n in ns)} UAVs) each added UAV "
                     f"{'lowers' if falling else 'does not always lower'} the final entropy"
                     + (f", by {'less' if shrinking else 'not always less'} than the one before" if len(drops) > 1 else "")
                     + f" (drops {', '.join(f'{d:.3f}' for d in drops)} in the paper's units), and the PCRB at 1500 s "
                     f"goes {', '.join(f'{p:.2f}' for p in pc)} m against the RMSE {', '.join(f'{x:.2f}' for x in rm)} m")
    if trend:
        w("Measured: " + "; ".join(trend) + ". The paper's drops are percentages of its own entropy values, so only "
          "their order and sign compare: a percentage of a logarithmic quantity depends on the units and the base "
          "of the logarithm, while the difference `H_a - H_b = 0.5 ln(det P_a / det P_b)` does not (a difference in "
          "nats is the paper-unit difference times ln 10).\n")
    w("## Consistency, the bound and the cost of a step\n")
    w("From the same campaigns' reports (`uavtrack report`): the average NEES against its chi-square 95 % band "
      "(the NEES of neighbouring steps is correlated, so the fraction of steps inside the band scatters by more "
      "than a binomial count), the innovation gate's rejections against what a consistent filter's gate rejects, "
      "and the wall time of one controller step (two worker processes on a 2-core machine shared with other jobs: "
      "upper figures that say little about speed; `uavtrack bench` measures the cost of a step, docs/nmpc.md).\n")
    w(md[2] + "\n")
    for q in ("1e-2", "1e-4"):
        w(f"![RMSE against the PCRB, q = {q}](figures/reproduction/two_uavs_q{q}_pcrb.png)")
        w(f"![Average NEES with its chi-square 95 % band, q = {q}](figures/reproduction/two_uavs_q{q}_nees.png)\n")
    pair = {q: two[q]["rti"].get("paired") or [] for q in two}
    lines = []
    for q in two:
        for p in pair[q]:
            lines.append(f"q = {q}: the LVFG's per-run RMS error exceeds the NMPC's by {p['rms_error_difference_m']['mean']:.2f} m "
                         f"(standard error {p['rms_error_difference_m']['standard_error']:.2f} m), its per-run RMS bound by "
                         f"{p['rms_bound_difference_m']['mean']:.2f} m (standard error {p['rms_bound_difference_m']['standard_error']:.3f} m)")
    if lines:
        w("**Paired planners on the bound.** " + "; ".join(lines) + ". The bound depends on the trajectories, not "
          "on the noise draw, so planners compared on it need far fewer runs.\n")
    w("## Sensor kinds: bearing-only and range-only\n")
    w("Two examples fly the paper's 2-UAV geometry with one kind of measurement each "
      "(`examples/bearing_only.toml`, `examples/range_only.toml`).\n")
    w("**The optimal geometry is 90 degrees for two sensors of either kind.** The information a UAV's measurement "
      "gives about the target's position is rank one (eq. 9 with one row): a range informs along the line of sight, "
      "`u u^T / sigma_r^2`, a bearing across it, `v v^T / (r^2 sigma_b^2)`. Two rank-one terms of equal weight along "
      "unit vectors at an angle theta have a determinant proportional to `sin^2 theta`, largest at 90 degrees.\n")
    w("**Why bearing-only closes in and range-only does not.** A bearing's information grows as `1 / r^2` without "
      "bound, so the entropy-optimal planner always closes in; a range's information does not depend on the range, so "
      "nothing draws a range-only UAV towards the ship.\n")
    w("**The close-range rules.** An unset `nmpc.min_standoff` is derived from the fleet "
      "(`ocp.problem.close_range_standoff`): with a bearing-only sensor, the circle a UAV flies at full speed on a "
      "third of its yaw-rate limit, `(v0 + dv_max) / (w_max / 3)`, 942.9 m for the paper's UAVs, which leaves two "
      "thirds of the turn rate for keeping in step with its partner. On that circle the two UAVs keep their lines of "
      "sight 90 degrees apart only by circling in step, and what holds the step is a second-order term (the "
      "determinant is flat at 90 degrees). An unset `nmpc.stage_span` is derived the same way "
      "(`ocp.problem.close_range_stage_span`): the look-ahead must cover one radian of the standoff circle, "
      "`r / (v0 + dv_max)` (8.6 s for the paper's UAVs), so the stage span is "
      "`ceil(r / (v0 + dv_max) / (horizon Ts))`, 2 here (9 s). Range and range-bearing sensors keep the paper's "
      "problem (standoff 0, stage span 1; the stored golden runs are identical). An explicit value of either key "
      "always wins; a `stage_span` below the rule's gets one warning line (logger `uavtrack.nmpc`), and backends "
      "that cannot impose the standoff (`rti`, `gradient`) refuse the bearing-only default in one line.\n")
    if b:
        runs = b["runs"]
        ok = sum(x["within_5_deg_of_90"] for x in runs)
        locked = sum(x["locked"] for x in runs)
        brec = manifest.get("bearing_default", {})
        bwhen = (f" at commit {brec['commit']} on {brec['date'][:10]}" if brec.get("status") == "done" else "")
        w("The default on seeds 0-" + f"{max(x['seed'] for x in runs)}" + " (`examples/bearing_only.toml`, which leaves "
          "`stage_span` unset, `ipopt`, 1500 s; `python docs/regenerate.py --only bearing_default`, which runs "
          "`uavtrack mc examples/bearing_only.toml --runs 10 --controller ipopt` and "
          f"`python benchmarks/bearing_default.py`{bwhen}). *Locked* means both UAVs stayed more than 5 degrees on one "
          "side of 90 over the last 50 s:\n")
        w(b["table_markdown"])
        sweep = [x["seed"] for x in runs if x["sweeps"]]
        w(f"{ok} of {len(runs)} runs end within 5 degrees of 90 and {locked} locked"
          + (f"; on seed{'s' if len(sweep) > 1 else ''} {', '.join(map(str, sweep))} both UAVs are on the standoff "
             "circle at the end but the angle sweeps through most of 0-180 degrees over the last 50 s: they circle "
             "out of step, which the default look-ahead does not prevent" if sweep else "") + ". "
          "`tests/system/test_sensor_kinds.py` checks the rule for two standoffs and flies the example in its slow set.\n")
    w("## Choices where the paper is silent\n")
    w("Each is one line to change in the scenario files:\n")
    w("* the ship heads due east;\n* the noise parameter: both readings are on this page; the examples use "
      "`q = 0.01` (m/s^2)^2, the variance reading;\n* the filter's prior mean is drawn from N(truth, P0) with the "
      "run's seed;\n* the innovation gate rejects a measurement beyond the 0.9999 chi-square quantile.\n")
    old = PAGE.read_text()
    tail = old[old.index("## Where the toolkit departs from the paper, and why"):]
    PAGE.write_text("\n".join(out) + "\n" + tail)
    print(f"wrote {PAGE}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
