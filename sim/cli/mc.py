"""``uavtrack mc``: a Monte Carlo campaign of seeded runs per controller on Dask distributed."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "mc", help="Monte Carlo campaign: N seeded runs per controller, on Dask distributed",
        description="Fly every controller on the same N seeds (paired comparison) and write one "
                    "results directory per run into --out. Running the same command again only runs "
                    "what is missing. Aggregate with 'uavtrack report DIR'.")
    p.add_argument("scenario", help="scenario TOML file (e.g. examples/two_uavs.toml) or a bundled example's name")
    p.add_argument("--runs", type=int, required=True, metavar="N", help="seeded runs per controller")
    p.add_argument("--controller", action="append", dest="controllers", metavar="NAME",
                   help="controller to fly (repeat for several; default: the scenario's)")
    p.add_argument("--duration", type=float, metavar="S", help="simulated time per run in s (default: the scenario's)")
    p.add_argument("--first-seed", type=int, metavar="SEED",
                   help="seeds are SEED .. SEED+N-1 (default: the scenario's seed)")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--workers", type=int, metavar="W",
                       help="worker processes of the local Dask cluster (default: number of cores)")
    where.add_argument("--scheduler", metavar="ADDRESS",
                       help="run on an existing Dask scheduler instead: its address (tcp://host:8786) "
                            "or its scheduler file (dask scheduler --scheduler-file PATH)")
    p.add_argument("--connect-timeout", type=float, default=10.0, metavar="S",
                   help="s to wait for the scheduler and a first worker (default: 10)")
    p.add_argument("--out", required=True, metavar="DIR", help="campaign directory (created, or resumed)")
    p.add_argument("--dashboard", action="store_true",
                   help="serve the local cluster's Dask dashboard (port 8787 or a free one; needs bokeh) and print "
                        "its address")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..campaign.execute import run_campaign
    from ..campaign.plan import CampaignError, plan_campaign
    from ...core.interrupts import Interrupted
    from .main import UserError, check_duration, check_out_option
    from ..config.examples import resolve_scenario
    from ..config.scenario import load_any_scenario
    from ...core.progress import plural

    if args.workers is not None and args.workers < 1:
        raise UserError(f"--workers {args.workers}: must be >= 1")
    if args.runs < 1:
        raise UserError(f"--runs {args.runs}: must be >= 1")
    if args.first_seed is not None and args.first_seed < 0:
        raise UserError(f"--first-seed {args.first_seed}: must be >= 0")
    if not args.connect_timeout > 0:
        raise UserError(f"--connect-timeout {args.connect_timeout:g}: must be > 0 s")
    check_out_option(args.out)
    if args.dashboard and args.scheduler:
        raise UserError("--dashboard: an existing scheduler serves its own dashboard; start it with one instead")
    scenario = load_any_scenario(resolve_scenario(args.scenario))
    check_duration(scenario, args.duration)
    plan = plan_campaign(scenario, args.runs, args.controllers, args.duration, args.first_seed)
    out = Path(args.out)
    where = f"the scheduler at {args.scheduler}" if args.scheduler else "a local cluster"
    print(f"{scenario.name}: {plural(len(plan.seeds), 'run')} x {plural(len(plan.controllers), 'controller')} "
          f"({', '.join(plan.controllers)}), {plan.duration:g} s each, seeds {plan.seeds[0]}..{plan.seeds[-1]}")

    def started(client) -> None:
        if args.dashboard:
            print(f"Dask dashboard at {client.dashboard_link}", flush=True)

    try:
        outcome = run_campaign(plan, out, workers=args.workers, scheduler=args.scheduler,
                               connect_timeout=args.connect_timeout,
                               progress=False if args.quiet else None, verbose=args.verbose > 0,
                               dashboard=args.dashboard, on_start=started)
    except CampaignError as err:
        raise UserError(str(err)) from None
    except Interrupted as err:
        print(f"uavtrack: {err}; stopped the campaign, runs in progress were not saved; complete runs are kept "
              f"in {out}, run the same command again to finish it", file=sys.stderr)
        return err.exit_status
    for task, reason in outcome.redone:
        print(f"  redoing {task.relative_dir}: {reason}")
    todo = len(outcome.planned) - len(outcome.skipped)
    if todo == 0:
        print(f"all {len(outcome.planned)} runs already complete in {out}")
    else:
        print(f"{len(outcome.skipped)} of {plural(len(outcome.planned), 'run')} already complete; ran "
              f"{len(outcome.executed)} in {outcome.wall_time:.1f} s on {where} ({plural(outcome.workers, 'worker')})")
    if outcome.failed:
        for task, message in outcome.failed:
            print(f"  FAILED {task.relative_dir}: {message}", file=sys.stderr)
        print(f"uavtrack: error: {plural(len(outcome.failed), 'run')} failed; run the same command again to retry "
              f"{'it' if len(outcome.failed) == 1 else 'them'}",
              file=sys.stderr)
        return 1
    print(f"results in {out}; aggregate with: uavtrack report {out}")
    return 0
