"""Regenerate every run-derived figure and table the documentation shows, and record how.

    python docs/regenerate.py                 # every entry not yet made at this commit
    python docs/regenerate.py --quick         # only the entries not marked heavy
    python docs/regenerate.py --only readme_run --force
    python docs/regenerate.py --list          # the table below, and what the manifest says of each entry

Each entry of :data:`ENTRIES` is one row: a name, the commands that make its outputs (run in order
from the repository root, under ``nice -n 10``), the files it writes, the pages that show them and
whether it is heavy (a campaign or hours of closed loops; ``--quick`` skips those). After an entry
has run, ``docs/figures/manifest.json`` records for it the commit (and whether the tree had
uncommitted changes), the UTC date, the load average of the machine before and after, the wall
time and the commands. The script is resumable: an entry whose manifest record is for the current
commit and whose outputs are all newer than that record's start is skipped (``--force`` runs it
again); the campaigns it calls are resumable themselves (``uavtrack mc`` flies only missing runs).

Placeholders in a command: ``{python}`` (this interpreter) and ``{work}`` (the scratch directory,
``--work``, default ``build/regenerate``). ``stdout`` names a file to keep a command's output in
(for scripts that print their tables). To add an entry, append an :class:`Entry` to
:data:`ENTRIES`; ``tests/system/test_regenerate.py`` checks that every image a page of ``docs/``
or the README shows is an output of an entry and has a manifest record.
"""
from __future__ import annotations

import argparse
import json
import os
import shlex
import subprocess
import sys
import time
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MANIFEST = ROOT / "docs" / "figures" / "manifest.json"


@dataclass(frozen=True)
class Entry:
    """One row of the table: ``commands`` make ``outputs`` (paths from the repository root)."""

    name: str
    commands: tuple[str, ...]
    outputs: tuple[str, ...]
    docs: tuple[str, ...]
    heavy: bool = False
    stdout: dict[int, str] = field(default_factory=dict)   # command index -> file keeping its stdout


QS = ("1e-2", "1e-4")
TEAM_WORDS = {2: "two", 3: "three", 4: "four", 5: "five"}


def readings_campaign(n: int) -> Entry:
    """The campaigns of n UAVs under both readings (docs/reproduction.md), their reports and figures."""
    w = TEAM_WORDS[n]
    runs = tuple(f"nice -n 10 {{python}} -m uavtrack mc benchmarks/readings/{w}_uavs_q{q}.toml --runs 100 "
                 f"--first-seed 0 --controller rti{' --controller lvfg' if n == 2 else ''} -q "
                 f"--out {{work}}/readings/{w}_uavs_q{q}" for q in QS)
    reports = tuple(f"nice -n 10 {{python}} -m uavtrack report {{work}}/readings/{w}_uavs_q{q} -q" for q in QS)
    figs = ("position_rmse", "entropy", "pcrb", "nees") if n == 2 else ()
    copies = tuple(f"cp {{work}}/readings/{w}_uavs_q{q}/report/{f}.png docs/figures/reproduction/{w}_uavs_q{q}_{f}.png"
                   for q in QS for f in figs)
    outputs = tuple(f"docs/figures/reproduction/{w}_uavs_q{q}_{f}.png" for q in QS for f in figs)
    return Entry(f"readings_{n}", runs + reports + copies, outputs, ("docs/reproduction.md",), heavy=True)


READINGS_TEAMS = Entry(
    "readings_teams",
    tuple(f"nice -n 10 {{python}} -m uavtrack report "
          + " ".join(f"{{work}}/readings/{w}_uavs_q{q}" for w in TEAM_WORDS.values())
          + f" --out {{work}}/readings/teams_q{q} -q" for q in QS)
    + tuple(f"cp {{work}}/readings/teams_q{q}/{f}.png docs/figures/reproduction/teams_q{q}_{f}.png"
            for q in QS for f in ("position_rmse", "entropy")),
    tuple(f"docs/figures/reproduction/teams_q{q}_{f}.png" for q in QS for f in ("position_rmse", "entropy")),
    ("docs/reproduction.md",), heavy=True)

ENTRIES: list[Entry] = [
    Entry("readme_run",
          ("{python} -m uavtrack run two_uavs --out {work}/readme_run --plot --force -q",
           "cp {work}/readme_run/trajectories.png docs/img/two_uavs_rti_trajectories.png",
           "{python} -m uavtrack animate {work}/readme_run --max-frames 60 --fps 5 "
           "--out docs/img/two_uavs_rti_animation.gif --force"),
          ("docs/figures/readme_run.txt", "docs/img/two_uavs_rti_trajectories.png", "docs/img/two_uavs_rti_animation.gif"),
          ("README.md", "docs/plots.md"), stdout={0: "docs/figures/readme_run.txt"}),
    Entry("earth_table",
          ("{python} benchmarks/earth_table.py --out docs/figures/three_d/earth_table.json",),
          ("docs/figures/three_d/earth_table.json",), ("docs/three_d.md",)),
    *(readings_campaign(n) for n in TEAM_WORDS),
    READINGS_TEAMS,
    Entry("readings_summary",
          ("{python} benchmarks/readings.py --campaigns {work}/readings --out docs/figures/reproduction",),
          ("docs/figures/reproduction/readings.json", "docs/figures/reproduction/readings_two_uavs_rmse.png",
           "docs/figures/reproduction/readings_team_size.png"), ("docs/reproduction.md",)),
    Entry("bearing_default",
          ("nice -n 10 {python} -m uavtrack mc examples/bearing_only.toml --runs 10 --first-seed 0 "
           "--controller ipopt -q --out {work}/bearing_default",
           "{python} benchmarks/bearing_default.py {work}/bearing_default "
           "--out docs/figures/reproduction/bearing_default.json"),
          ("docs/figures/reproduction/bearing_default.json",), ("docs/reproduction.md",), heavy=True),
    Entry("reproduction_page",
          ("{python} benchmarks/reproduction_page.py",),
          ("docs/reproduction.md",), ("docs/reproduction.md",)),
    Entry("three_d",
          ("nice -n 10 {python} -m uavtrack.sim.report.three_d_stats examples/three_d_two_uavs.toml "
           "--seeds 0 1 2 3 4 5 6 7 8 9 --duration 1500",),
          ("docs/figures/three_d/comparison_1500s.md",), ("docs/three_d.md",), heavy=True,
          stdout={0: "docs/figures/three_d/comparison_1500s.md"}),
    Entry("readme_bench",
          ("nice -n 10 {python} -m uavtrack bench --backends rti,fatrop,ipopt --uavs 2,5 --steps 100 "
           "--out benchmarks/results/readme_bench.json",),
          ("benchmarks/results/readme_bench.json",), ("README.md",), heavy=True),
    Entry("front",
          ("nice -n 10 {python} -m uavtrack bench --uavs 2 --steps 60 --optimality "
           "--out benchmarks/results/front_settings_2uav.json --backends rti,rti:iterations=2,rti:iterations=3,"
           "ipopt:iterations=1,ipopt:iterations=2,ipopt:iterations=3,ipopt,fatrop:iterations=1,fatrop:iterations=3,"
           "fatrop,sqpmethod:iterations=1,sqpmethod",
           "{python} -m uavtrack bench --figure-from benchmarks/results/front_settings_2uav.json "
           "--figure docs/img/front.png"),
          ("benchmarks/results/front_settings_2uav.json", "docs/img/front.png"), ("docs/nmpc.md",), heavy=True),
    Entry("compare_backends",
          ("nice -n 10 {python} examples/compare_backends.py --backends ipopt,fatrop,gradient --duration 300 "
           "--runs 2 --out docs/figures/compare_backends --force",),
          ("docs/figures/compare_backends/summary.json", "docs/figures/compare_backends/closed_loop.png",
           "docs/figures/compare_backends/pareto.png"), ("docs/gradient.md",), heavy=True),
    Entry("models",
          ("nice -n 10 {python} benchmarks/model_examples.py --seeds 10",),
          ("docs/figures/models/summary.json",) + tuple(
              f"docs/figures/models/{n}_{k}.png" for n in ("multirotor_two_uavs", "turning_ship", "radar_and_camera")
              for k in ("tracks", "errors")), ("docs/models.md",), heavy=True),
]
"""The table of everything the documentation shows from runs. Append rows; keep names unique."""


# ----------------------------------------------------------------------------- machinery
def git_commit(root: Path = ROOT, outputs: frozenset[str] = frozenset()) -> tuple[str, bool]:
    """(short commit, whether tracked files other than ``outputs`` and the manifest differ from it)."""
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=root, capture_output=True,
                            text=True, check=True).stdout.strip()
    status = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=root, capture_output=True,
                            text=True, check=True).stdout.splitlines()
    changed = {line[3:].strip() for line in status if line.strip()}
    return commit, bool(changed - set(outputs) - {"docs/figures/manifest.json", "manifest.json"})


def load_average() -> list[float]:
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except OSError:                  # not every platform has one
        return []


def read_manifest(path: Path = MANIFEST) -> dict:
    if path.exists():
        return json.loads(path.read_text())
    return {"about": "written by docs/regenerate.py: one record per entry of its table", "entries": {}}


def write_manifest(manifest: dict, path: Path = MANIFEST) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    commits = sorted({r["commit"] for r in manifest["entries"].values()})
    manifest["commits"] = commits
    manifest["one_commit"] = len(commits) == 1
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(manifest, indent=2, sort_keys=True) + "\n")
    tmp.replace(path)


def is_current(entry: Entry, record: dict | None, commit: str, root: Path = ROOT) -> bool:
    """True if the record is for ``commit`` and every output exists and is newer than the record's start."""
    if not record or record.get("commit") != commit or record.get("status") != "done":
        return False
    started = record.get("started_unix", 0.0)
    return all((root / o).exists() and (root / o).stat().st_mtime >= started for o in entry.outputs)


def expand(command: str, python: str, work: Path) -> list[str]:
    return [part.replace("{python}", python).replace("{work}", str(work)) for part in shlex.split(command)]


def run_entry(entry: Entry, work: Path, manifest: dict, commit: str, dirty: bool, root: Path = ROOT,
              python: str = sys.executable, manifest_path: Path = MANIFEST) -> None:
    """Run the entry's commands in order; record it in the manifest (written after the entry)."""
    work.mkdir(parents=True, exist_ok=True)
    started, load_before = time.time(), load_average()
    record = {"commit": commit, "dirty_tree": dirty, "heavy": entry.heavy, "docs": list(entry.docs),
              "outputs": list(entry.outputs), "commands": list(entry.commands), "status": "running",
              "date": datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"), "started_unix": started,
              "load_average_before": load_before}
    env = dict(os.environ, PYTHONPATH=str(root) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    for i, command in enumerate(entry.commands):
        argv = expand(command, python, work)
        print(f"[{entry.name}] {' '.join(argv)}", flush=True)
        keep = entry.stdout.get(i)
        done = subprocess.run(argv, cwd=root, env=env, text=True,
                              stdout=subprocess.PIPE if keep else None)
        if keep:
            (root / keep).parent.mkdir(parents=True, exist_ok=True)
            (root / keep).write_text(done.stdout)
        if done.returncode != 0:
            record.update(status="failed", failed_command=command, returncode=done.returncode)
            manifest["entries"][entry.name] = record
            write_manifest(manifest, manifest_path)
            raise SystemExit(f"docs/regenerate.py: entry {entry.name!r}: {argv[0]} exited with {done.returncode}")
    missing = [o for o in entry.outputs if not (root / o).exists()]
    if missing:
        record.update(status="failed", missing_outputs=missing)
        manifest["entries"][entry.name] = record
        write_manifest(manifest, manifest_path)
        raise SystemExit(f"docs/regenerate.py: entry {entry.name!r} did not write {', '.join(missing)}")
    record.update(status="done", wall_time_s=round(time.time() - started, 1), load_average_after=load_average())
    manifest["entries"][entry.name] = record
    write_manifest(manifest, manifest_path)


def main(argv=None, entries: list[Entry] | None = None, root: Path = ROOT, manifest_path: Path = MANIFEST) -> int:
    entries = ENTRIES if entries is None else entries
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="skip the entries marked heavy")
    ap.add_argument("--force", action="store_true", help="run entries even if their outputs are current")
    ap.add_argument("--only", action="append", default=[], metavar="NAME", help="run only this entry (repeatable)")
    ap.add_argument("--list", action="store_true", help="print the table and the manifest's record of each entry")
    ap.add_argument("--work", default=str(root / "build" / "regenerate"), help="scratch directory for runs")
    args = ap.parse_args(argv)
    names = [e.name for e in entries]
    unknown = [n for n in args.only if n not in names]
    if unknown:
        ap.error(f"--only {unknown[0]}: no such entry; entries: {', '.join(names)}")
    manifest = read_manifest(manifest_path)
    commit, dirty = git_commit(root, frozenset(o for e in entries for o in e.outputs))
    if args.list:
        for e in entries:
            r = manifest["entries"].get(e.name)
            state = (f"{r['status']} at {r['commit']} on {r['date']}" if r else "never run")
            print(f"{e.name:18s} {'heavy' if e.heavy else 'quick':5s} {state}; {', '.join(e.outputs)}")
        return 0
    for e in entries:
        if args.only and e.name not in args.only:
            continue
        if args.quick and e.heavy and not args.only:
            print(f"[{e.name}] heavy: skipped (--quick)")
            continue
        if not args.force and is_current(e, manifest["entries"].get(e.name), commit, root):
            print(f"[{e.name}] current at {commit}: skipped (--force runs it again)")
            continue
        run_entry(e, Path(args.work), manifest, commit, dirty, root, manifest_path=manifest_path)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
