"""``uavtrack plot DIR [--out OUTDIR]``: draw the figures of a saved run."""
from __future__ import annotations

import argparse


def _cmd_plot(args: argparse.Namespace) -> int:
    from uavtrack.sim.report.figures import plot_run

    for path in plot_run(args.run_dir, args.out):
        print(f"figure {path}")
    return 0


def add_parser(subparsers) -> None:
    """Register the ``plot`` sub-command."""
    p = subparsers.add_parser("plot", help="draw the figures (PNG) of a saved run",
                              description="Draw trajectories, line-of-sight angles, speed and yaw rate "
                                          "against their bounds, position error and entropy of a saved run.")
    p.add_argument("run_dir", metavar="DIR", help="results directory written by 'uavtrack run'")
    p.add_argument("--out", metavar="OUTDIR",
                   help="directory for the PNG files (default: DIR; created if needed)")
    p.set_defaults(func=_cmd_plot)
