"""``uavtrack cache info|warm|clear``: what the compiled-code cache holds, compiling ahead, emptying it.

* ``info``: the cache directory and every library in it: what it is, its size, when it was built,
  how long the build took, and whether it would load (``ok``) or why not;
* ``warm [SCENARIO ...]``: build the controller, the closed loop's compiled step and the PCRB
  recursion of each scenario (default: ``two_uavs`` with its controller, ``rti``), so that the first run does not
  wait for the compiler; it says first what it will compile and roughly how long that takes;
* ``clear``: remove the libraries the cache wrote, with their records and lock files, and say what
  it left (files it cannot tell it wrote: they are never deleted).

The cache directory is ``$UAVTRACK_CACHE/codegen``, else ``uavtrack/codegen`` in the user cache
directory (``$XDG_CACHE_HOME``, by default ``~/.cache``, on Linux).
"""
from __future__ import annotations

import argparse
import datetime
import time

# Rough first-use build times (s) where the cache holds no library of the kind yet: the generated C
# of each kind compiled with the cache's flags. Measured with `uavtrack cache warm` on a cold cache
# of the 2-core development machine (docs/nmpc.md, "First use"); a cache that holds libraries of the
# kind estimates from their recorded build times instead.
_FIRST_BUILD_S = {"rti": 10.0, "loop": 3.0, "pcrb": 2.0, "rollout": 5.0, "ipopt": 120.0, "fatrop": 120.0, "sqpmethod": 120.0}
_UNKNOWN_BUILD_S = 60.0


def build_estimate(tag: str) -> float:
    """Roughly how many seconds building one library of kind ``tag`` takes: the median of the build
    times the cache recorded for that kind, else a first-use figure (:data:`_FIRST_BUILD_S`)."""
    from ...core.compile_cache import cache_entries

    import statistics

    times = [float(e.record["build_s"]) for e in cache_entries()
             if e.record and e.tag == tag and isinstance(e.record.get("build_s"), (int, float))]
    return statistics.median(times) if times else _FIRST_BUILD_S.get(tag, _UNKNOWN_BUILD_S)


def planned_builds(scenario) -> list[tuple[str, str]]:
    """``(tag, what)`` of every library flying ``scenario`` would compile (nothing is compiled)."""
    from ...core.compile_cache import WouldCompile, planning
    from ...estimation.pcrb import recursion_functions
    from ..closed_loop import compiled_step
    from ..closed_loop.runner import build_controller

    found: list[tuple[str, str]] = []
    planar = scenario.three_d is None
    for step in (lambda: build_controller(scenario),
                 lambda: compiled_step.step_functions(scenario) if compiled_step.applies(scenario) else None,
                 lambda: recursion_functions(scenario.target_model.F, scenario.target_model.Q) if planar else None):
        with planning() as planned:
            try:
                step()
            except WouldCompile:
                pass
        found += planned
    return found


def announce(builds: list[tuple[str, str]], echo=print) -> float:
    """Print one line per library to be compiled with its estimate; returns the total estimate (s)."""
    total = 0.0
    for tag, what in builds:
        seconds = build_estimate(tag)
        total += seconds
        echo(f"  to compile: {what} (about {_duration(seconds)})")
    if builds:
        echo(f"  compiling takes about {_duration(total)} in all, once per machine and problem structure")
    return total


def _duration(seconds: float) -> str:
    return f"{seconds:.0f} s" if seconds < 90 else f"{seconds / 60:.0f} min"


def _cmd_info(args: argparse.Namespace) -> int:
    from ...core.compile_cache import cache_dir, cache_entries

    directory = cache_dir()
    entries = cache_entries(directory)
    print(f"compiled-code cache: {directory}" + ("" if directory.is_dir() else " (not created yet)"))
    if not entries:
        print("  no compiled libraries")
    for e in entries:
        r = e.record or {}
        built = datetime.datetime.fromtimestamp(e.path.lstat().st_mtime).strftime("%Y-%m-%d %H:%M")
        took = f", built in {r['build_s']:.1f} s" if isinstance(r.get("build_s"), (int, float)) else ""
        print(f"  {e.path.name}  {r.get('what') or e.tag}  {e.size / 1024:.0f} kB, {built}{took}: "
              f"{'ok' if e.problem is None else e.problem}")
    if directory.is_dir():
        names = {e.path.name for e in entries}
        names |= {e.path.with_suffix(s).name for e in entries for s in (".json", ".lock")}
        other = sorted(p.name for p in directory.iterdir() if p.name not in names)
        if other:
            print(f"  {len(other)} other file(s), not libraries of the cache: {', '.join(other[:5])}"
                  + (" ..." if len(other) > 5 else ""))
    print(f"  {len(entries)} librar{'y' if len(entries) == 1 else 'ies'}, "
          f"{sum(e.size for e in entries) / 2**20:.1f} MB")
    return 0


def _cmd_warm(args: argparse.Namespace) -> int:
    from ...estimation.pcrb import recursion_functions
    from ..closed_loop import compiled_step
    from ..closed_loop.runner import build_controller
    from ..config.examples import resolve_scenario
    from ..config.scenario import Scenario, load_any_scenario
    from .main import UserError

    scenarios = []
    for name in args.scenarios or ["two_uavs"]:
        sc = load_any_scenario(resolve_scenario(name))
        if not isinstance(sc, Scenario):
            raise UserError(f"{name}: a scenario that names its own models; cache warm prepares the "
                            "paper's scenarios (run it once to compile its functions)")
        scenarios.append(sc.replace(controller=args.controller) if args.controller else sc)
    for sc in scenarios:
        builds = planned_builds(sc)
        print(f"{sc.name} ({sc.controller}, {sc.n_uavs} UAVs): "
              + ("everything is compiled already" if not builds else f"{len(builds)} librar"
                 f"{'y' if len(builds) == 1 else 'ies'} to compile"))
        if not builds:
            continue
        announce(builds)
        t0 = time.perf_counter()
        build_controller(sc)
        if compiled_step.applies(sc):
            compiled_step.step_functions(sc)
        if sc.three_d is None:
            recursion_functions(sc.target_model.F, sc.target_model.Q)
        print(f"  compiled in {time.perf_counter() - t0:.1f} s")
    return 0


def _cmd_clear(args: argparse.Namespace) -> int:
    from ...core.compile_cache import cache_dir, clear_cache

    directory = cache_dir()
    removed, kept = clear_cache(directory)
    libraries = sum(p.suffix == ".so" for p in removed)
    print(f"compiled-code cache {directory}: removed {libraries} librar{'y' if libraries == 1 else 'ies'} "
          f"({len(removed)} files)")
    if kept:
        print(f"  left {len(kept)} file(s) the cache cannot tell it wrote: "
              f"{', '.join(p.name for p in kept[:5])}{' ...' if len(kept) > 5 else ''}")
    return 0


def add_parser(subparsers) -> None:
    p = subparsers.add_parser("cache", help="show, prepare or clear the compiled-code cache",
                              description="The compiled-code cache holds the C libraries the CasADi backends "
                                          "and the closed loop compile on first use, once per machine and "
                                          "problem structure. 'info' lists them, 'warm' compiles what a "
                                          "scenario needs ahead of its first run, 'clear' removes what the "
                                          "cache wrote (and nothing else).")
    sub = p.add_subparsers(dest="action", required=True, metavar="ACTION")
    q = sub.add_parser("info", help="list the compiled libraries", description="List the cache directory and "
                       "every compiled library in it, with its size, build time and whether it loads.")
    q.set_defaults(func=_cmd_info)
    q = sub.add_parser("warm", help="compile what a scenario needs before its first run",
                       description="Build the controller and the closed loop's compiled step of each scenario "
                                   "(default: two_uavs), compiling what the cache does not hold yet.")
    q.add_argument("scenarios", nargs="*", metavar="SCENARIO",
                   help="scenario TOML files or bundled examples' names (default: two_uavs)")
    q.add_argument("--controller", help="controller to prepare (default: each scenario's)")
    q.set_defaults(func=_cmd_warm)
    q = sub.add_parser("clear", help="remove the compiled libraries the cache wrote",
                       description="Remove every library the cache wrote, with its record and lock file; files "
                                   "it cannot tell it wrote are left and listed.")
    q.set_defaults(func=_cmd_clear)
