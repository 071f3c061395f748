"""``uavtrack export DIR --format csv|netcdf [--out OUTDIR]``: a saved run as CSV or netCDF."""
from __future__ import annotations

import argparse


def _cmd_export(args: argparse.Namespace) -> int:
    from .main import UserError
    from ..results.export import EXPORT_FORMATS, export_run

    if args.format not in EXPORT_FORMATS:
        raise UserError(f"--format {args.format}: unknown export format; allowed: {', '.join(EXPORT_FORMATS)}")
    for path in export_run(args.run_dir, args.format, args.out):
        print(f"wrote {path}")
    return 0


def add_parser(subparsers) -> None:
    """Register the ``export`` sub-command."""
    p = subparsers.add_parser(
        "export", help="write a saved run as CSV or netCDF",
        description="Write a saved run for other tools. csv: timeseries.csv (one row per sample time: target, "
                    "estimate, error, entropy, every UAV, solver) and uav_timeseries.csv (one row per sample time "
                    "and UAV); units are in the column names. netcdf: run.nc with the named dimensions of the "
                    "result schema, units as attributes and meta.json as an attribute (needs xarray: "
                    "pip install 'uavtrack[data]').")
    p.add_argument("run_dir", metavar="DIR", help="results directory written by 'uavtrack run'")
    p.add_argument("--format", required=True, metavar="FORMAT", help="csv or netcdf")
    p.add_argument("--out", metavar="OUTDIR", help="directory for the files (default: DIR; created if needed)")
    p.set_defaults(func=_cmd_export)
