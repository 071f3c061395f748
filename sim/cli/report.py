"""``uavtrack report``: Monte Carlo statistics and figures of a campaign directory."""
from __future__ import annotations

import argparse

from ...core.progress import plural
from ..report.geometry_time import summary_lines as geometry_lines
from ..report.time_to_accuracy import summary_lines


def add_parser(subparsers) -> None:
    from .main import add_dpi_option

    p = subparsers.add_parser(
        "report", help="aggregate a campaign: RMSE and entropy over time, geometry, solve times",
        description="Read the runs of a campaign directory (from 'uavtrack mc') one at a time and write "
                    "summary.json, timeseries.csv (means and 5-95 %% bands over time), runs.csv (one row "
                    "per run) and the error/entropy figures. With several campaign directories (e.g. 2, 3, "
                    "4 and 5 UAVs), one report compares them all.")
    p.add_argument("directories", nargs="+", metavar="DIR", help="campaign directory written by 'uavtrack mc'")
    p.add_argument("--out", metavar="OUT",
                   help="where to write the report (default: DIR/report; required with several DIRs)")
    p.add_argument("--format", default="png", metavar="FMT[,FMT]",
                   help="figure formats: png, pdf, svg, comma-separated (default: png)")
    p.add_argument("--no-optimum", dest="optimum", action="store_false",
                   help="skip the geometry's kinematic optimum (a minimum-time OCP per campaign, seconds to minutes)")
    add_dpi_option(p)
    p.set_defaults(func=run)


def _fmt(x) -> str:
    return "-" if x is None else f"{x:.2f}"


def _print_summary(s: dict) -> None:
    label = f" [{s['label']}]" if 'label' in s else ""
    print(f"{s['scenario_name']}{label}: {plural(len(s['seeds']), 'seed')}, {s['duration_s']:g} s, "
          f"{plural(s['n_uavs'], 'UAV')}")
    for name, c in s["controllers"].items():
        if not c["runs"]:
            print(f"  {name}: no complete run")
            continue
        r, h, g, sv = (c["position_rmse_m"], c["entropy_nats"], c["final_line_of_sight_angles_deg"],
                       c["solver"])
        ct = c["timing"]["controller_time_ms"]
        angles = ", ".join(f"{i}-{j} {m:.1f}+-{sd:.1f}" for (i, j), m, sd in zip(g["pairs"], g["mean"], g["std"]))
        print(f"  {name} ({plural(c['runs'], 'run')})")
        print(f"    position RMSE   time average {r['time_average']:.2f} m, final {r['final']:.2f} m")
        print(f"    entropy         {h['initial']:.3f} -> {h['final']:.3f} nats (time average {h['time_average']:.3f})")
        print(f"    final LOS angle {angles} deg")
        print(f"    controller time median {_fmt(ct['median'])} ms, p95 {_fmt(ct['p95'])} ms, "
              f"max {_fmt(ct['max'])} ms, mean {_fmt(ct['mean'])} ms per step")
        print(f"    solver          {plural(sv['failures'], 'failure')}, {plural(sv['fallbacks'], 'fallback')} "
              f"({plural(sv['runs_with_failures'], 'run')} with failures)")
        for line in summary_lines(c.get("accuracy", {"time_to_accuracy_s": {}, "position_sigma_at_s_m": {}})):
            print(f"    {line}")
        for line in geometry_lines(c.get("geometry_time_s", {}), c.get("deadline_criterion")):
            print(f"    {line}")
        _print_bounds(c)


def _print_bounds(c: dict) -> None:
    """The PCRB, ANEES and gate-count lines of one controller."""
    b, ns, gate = c["pcrb"], c["consistency"]["state_nees"], c["consistency"]["gate"]
    if "position_sigma_m" in b:
        print(f"    PCRB            time average {b['position_sigma_m']['time_average']:.2f} m, final "
              f"{b['position_sigma_m']['final']:.2f} m; RMSE / bound {b['efficiency']['time_average']:.3f}")
    else:
        print(f"    PCRB            {b['note']}")
    band = (f"95 % band {ns['band'][0]:.2f}-{ns['band'][1]:.2f}, {100 * ns['fraction_inside']:.0f} % of steps "
            f"inside{', flagged' if ns['flagged'] else ''}" if ns["band"] is not None else ns["note"])
    print(f"    ANEES (4 dof)   {ns['time_average']:.2f}; {band}")
    if "gated" in gate:
        print(f"    gated           {gate['gated']} of {gate['gate_tests']} measurements, {gate['expected']:.1f} "
              f"expected (95 %: {gate['bounds_95'][0]}-{gate['bounds_95'][1]}){', flagged' if gate['flagged'] else ''}")
    else:
        print(f"    gated           {gate['note']}")


def run(args: argparse.Namespace) -> int:
    from ..campaign.plan import CampaignError
    from .main import UserError, figure_options
    from ..report.campaign_report import write_comparison, write_report

    if args.out is not None and not args.out.strip():
        raise UserError(f"--out {args.out!r}: must name a directory")
    if len(args.directories) > 1 and not args.out:
        raise UserError("several campaign directories: give --out for the comparison report")
    formats, dpi = figure_options(args)
    try:
        if len(args.directories) == 1:
            report, written = write_report(args.directories[0], args.out, formats=formats, dpi=dpi,
                                           optimum=args.optimum)
            summaries = [report.summary]
        else:
            summary, written = write_comparison(args.directories, args.out, formats=formats, dpi=dpi,
                                                optimum=args.optimum)
            summaries = summary["campaigns"]
    except CampaignError as err:
        raise UserError(str(err)) from None
    missing = 0
    for s in summaries:
        _print_summary(s)
        for cmp in s.get("planner_comparison", []):
            e, b = cmp["rms_error_difference_m"], cmp["rms_bound_difference_m"]
            se = (f" +- {e['standard_error']:.2f} m (s.e.); bound {b['mean']:+.2f} +- {b['standard_error']:.2f} m"
                  if e["standard_error"] is not None else f"; bound {b['mean']:+.2f} m ({cmp['note']})")
            print(f"  {cmp['controllers'][0]} - {cmp['controllers'][1]} over {plural(cmp['paired_seeds'], 'paired seed')}: "
                  f"RMS error {e['mean']:+.2f} m{se}")
        missing += sum(c["runs_missing"] for c in s["controllers"].values())
    if missing:
        print(f"warning: {plural(missing, 'run')} of the campaign {'is' if missing == 1 else 'are'} missing or "
              f"incomplete and {'was' if missing == 1 else 'were'} left out; "
              f"rerun the 'uavtrack mc' command to complete them")
    for path in written:
        print(f"wrote {path}")
    return 0
