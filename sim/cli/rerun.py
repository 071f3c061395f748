"""``uavtrack rerun DIR [--out OUTDIR]``: fly a recorded run again and say whether the results are identical."""
from __future__ import annotations

import argparse
from pathlib import Path


def _cmd_rerun(args: argparse.Namespace) -> int:
    from .main import _check_output
    from ..closed_loop.rerun import rerun

    out = Path(args.out) if args.out else None
    if out is not None:
        _check_output(out, args.force)
    outcome = rerun(args.run_dir, progress=not args.quiet)
    if out is not None:
        outcome.result.save(out, force=args.force)
    for key, old, new in outcome.environment_changes:
        print(f"note: {key} was {old!r} when recorded, is {new!r} now")
    if outcome.identical:
        print(f"{args.run_dir}: flown again, results.npz is byte-identical"
              + (f"; the new run is in {out}" if out is not None else ""))
        return 0
    print(f"{args.run_dir}: flown again, results differ in {', '.join(outcome.differing) or 'their bytes'}"
          + (f"; the new run is in {out}" if out is not None else ""))
    return 1


def add_parser(subparsers) -> None:
    """Register the ``rerun`` sub-command."""
    p = subparsers.add_parser(
        "rerun", help="fly a recorded run again and compare",
        description="Rebuild the scenario recorded in DIR/meta.json (as flown: every default, the seed, "
                    "duration and controller), fly it again and say whether results.npz comes out "
                    "byte-identical (exit status 0) or which arrays differ (exit status 1). Differences "
                    "between the recorded and the current versions of the toolkit and its libraries are "
                    "listed. Nothing is written unless --out is given.")
    p.add_argument("run_dir", metavar="DIR", help="results directory written by 'uavtrack run' or a campaign")
    p.add_argument("--out", metavar="OUTDIR", help="also save the new run there")
    p.add_argument("--force", action="store_true", help="overwrite --out if it is an existing results directory")
    p.set_defaults(func=_cmd_rerun)
