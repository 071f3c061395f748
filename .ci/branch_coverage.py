"""Branch coverage of the default suite: the total against a floor, per folder, and the modules below 90 %.

Reads the JSON report of ``pytest --cov --cov-report=json:coverage.json`` (the coverage settings
are in pyproject.toml) and exits with status 1 when the branch coverage of the library is below
:data:`BRANCH_FLOOR`. ``--markdown`` prints the table of docs/testing.md instead.

    pytest --cov --cov-report=json:coverage.json && python .ci/branch_coverage.py coverage.json
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

BRANCH_FLOOR = 85.5
"""% of branches taken by the default suite, below which CI fails: set half a point under the 86.0 %
measured when it was set (docs/testing.md). Raise it when tests raise the coverage."""
LISTED_BELOW = 90.0
"""Modules whose branch coverage is below this are listed."""


def branch_counts(report: dict) -> dict[str, tuple[int, int]]:
    """(branches, branches taken) per measured file."""
    return {name: (f["summary"]["num_branches"], f["summary"]["covered_branches"])
            for name, f in report["files"].items()}


def percent(taken: int, branches: int) -> float:
    return 100.0 * taken / branches if branches else 100.0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("report", type=Path, help="coverage JSON report (pytest --cov-report=json:PATH)")
    p.add_argument("--markdown", action="store_true", help="print the modules below 90 %% as a markdown table")
    args = p.parse_args(argv)
    counts = branch_counts(json.loads(args.report.read_text()))
    total_b = sum(b for b, _ in counts.values())
    total_t = sum(t for _, t in counts.values())
    total = percent(total_t, total_b)
    folders: dict[str, list[int]] = {}
    for name, (b, t) in counts.items():
        acc = folders.setdefault(name.split("/")[0], [0, 0])
        acc[0] += b
        acc[1] += t
    low = sorted((percent(t, b), name, b, t) for name, (b, t) in counts.items() if percent(t, b) < LISTED_BELOW)
    if args.markdown:
        print("| module | branches | taken | branch coverage |\n|---|---|---|---|")
        for pc, name, b, t in low:
            print(f"| `{name}` | {b} | {t} | {pc:.1f} % |")
        return 0
    print(f"branch coverage: {total:.1f} % of {total_b} branches (floor {BRANCH_FLOOR:.1f} %)")
    for folder, (b, t) in sorted(folders.items()):
        print(f"  {folder + '/':12s} {percent(t, b):5.1f} % of {b}")
    print(f"{len(low)} modules below {LISTED_BELOW:.0f} %: " + ", ".join(name for _, name, _, _ in low))
    if total < BRANCH_FLOOR:
        print(f"branch coverage {total:.1f} % is below the floor of {BRANCH_FLOOR:.1f} %", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
