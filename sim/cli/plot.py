"""``uavtrack plot DIR [--out OUTDIR] [--format png,pdf,svg] [--dpi N]``: draw the figures of a saved run."""
from __future__ import annotations

import argparse


def _cmd_plot(args: argparse.Namespace) -> int:
    import json
    from pathlib import Path

    from .main import check_out_option, figure_options
    from ..report.figures import plot_run
    from ..results.run_result import META_FILE

    if args.out is not None:
        check_out_option(args.out)
    formats, dpi = figure_options(args)
    for path in plot_run(args.run_dir, args.out, formats=formats, dpi=dpi):
        print(f"figure {path}")
    aborted = json.loads((Path(args.run_dir) / META_FILE).read_text()).get("aborted")   # read and checked above
    if aborted:
        print(f"note: this run was aborted {aborted}; the figures show the steps flown before it")
    return 0


def add_parser(subparsers) -> None:
    """Register the ``plot`` sub-command."""
    from .main import add_dpi_option

    p = subparsers.add_parser("plot", help="draw the figures of a saved run (PNG, PDF, SVG)",
                              description="Draw trajectories, line-of-sight angles, speed and yaw rate "
                                          "against their bounds, position error and entropy of a saved run.")
    p.add_argument("run_dir", metavar="DIR", help="results directory written by 'uavtrack run'")
    p.add_argument("--out", metavar="OUTDIR",
                   help="directory for the figure files (default: DIR; created if needed)")
    p.add_argument("--format", default="png", metavar="FMT[,FMT]",
                   help="figure formats: png, pdf, svg, comma-separated (default: png)")
    add_dpi_option(p)
    p.set_defaults(func=_cmd_plot)
