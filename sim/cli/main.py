"""The ``uavtrack`` command line (also ``python -m uavtrack``).

Sub-commands are small modules, each with ``add_parser(subparsers)`` that
registers its arguments and sets ``func``; ``main`` dispatches. User
mistakes (bad config, missing file, existing output) end with one line on
stderr and exit status 2, never a traceback. With argcomplete installed
(``pip install 'uavtrack[completion]'``), ``eval "$(register-python-argcomplete
uavtrack)"`` completes commands and options in bash and zsh.
"""
from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys
from pathlib import Path

from ...core.errors import ConfigError, UavtrackError
from ...core.interrupts import Interrupted, deferred_interrupts, handle_interrupts
from ...core.progress import plural
from ..results.io import ENVIRONMENT_ERRNOS, WriteError, probe_writable, write_error
from .logs import add_logging_options, level_of, log_level_in, logging_to, parse_level

# Modules providing further sub-commands via ``add_parser(subparsers)``.
_COMMAND_MODULES: tuple[str, ...] = ("uavtrack.sim.cli.plot", "uavtrack.sim.cli.animate", "uavtrack.sim.cli.export",
                                    "uavtrack.sim.cli.rerun", "uavtrack.sim.cli.mc", "uavtrack.sim.cli.report",
                                     "uavtrack.sim.cli.bench", "uavtrack.sim.cli.cache",
                                     "uavtrack.sim.cli.export_controller")


log = logging.getLogger("uavtrack.cli")


class UserError(UavtrackError, ValueError):
    """A mistake in the user's request; printed as one line."""


class RunFailed(UavtrackError, RuntimeError):
    """A run that started but could not finish (it diverged); printed as one line, exit status 1."""


def _cmd_run(args: argparse.Namespace) -> int:
    from ..closed_loop.runner import build_controller
    from ..closed_loop.runner import run_closed_loop
    from ..config.examples import resolve_scenario
    from ..config.scenario import Scenario, load_any_scenario

    from ..closed_loop.watch import RunAborted
    from ..results.summary import futile_run_problem, summary_lines

    scenario = load_any_scenario(resolve_scenario(args.scenario))
    if not isinstance(scenario, Scenario):
        return _run_models(args, scenario)
    if args.controller:
        scenario = scenario.replace(controller=args.controller)
    check_duration(scenario, args.duration)
    if args.seed is not None and args.seed < 0:
        raise UserError(f"--seed {args.seed}: must be >= 0")
    out = Path(check_out_option(args.out)) if args.out is not None else Path("runs") / f"{scenario.name}-{scenario.controller}-seed{args.seed if args.seed is not None else scenario.seed}"
    _check_output(out, args.force)
    if args.plot:
        formats, dpi = figure_options(args)
    log.info("%s: controller %s, seed %s, %g s; results to %s", scenario.name, scenario.controller,
             args.seed if args.seed is not None else scenario.seed,
             args.duration if args.duration is not None else scenario.duration, out)
    controller = build_controller(scenario)
    log.debug("controller built: %r", controller)
    try:
        result = run_closed_loop(scenario, controller, seed=args.seed, duration=args.duration,
                                 progress=not args.quiet)
    except RunAborted as err:
        if err.result is None:
            raise RunFailed(f"run aborted {err.reason}; no step was flown, nothing written") from None
        with deferred_interrupts():
            saved = err.result.save(out, force=args.force)
        raise RunFailed(f"run aborted {err.reason}; the {err.result.steps} steps flown before it are saved in "
                        f"{saved}, marked as aborted") from None
    with deferred_interrupts():   # a signal during the save takes effect once the run is complete in place
        saved = result.save(out, force=args.force)
    figures = []
    if args.plot:
        from ..report.figures import plot_run
        figures = plot_run(saved, formats=formats, dpi=dpi)
    futile = futile_run_problem(result.meta["summary"])
    if args.json:
        from ..results.io import strict_json
        print(strict_json({"scenario_name": scenario.name, "controller": scenario.controller,
                           "seed": result.meta["seed"], "results_dir": str(saved),
                           "figures": [str(p) for p in figures], **result.summary()}, sort_keys=True))
    else:
        print(f"{scenario.name}: controller {scenario.controller}, seed {result.meta['seed']}, "
              f"{plural(scenario.n_uavs, 'UAV')}")
        for line in summary_lines(result.summary()):
            print("  " + line)
        print(f"results written to {saved}")
        for p in figures:
            print(f"figure {p}")
    if futile:
        raise RunFailed(f"the run flew no planned command: {futile}; its results are saved in {saved}")
    return 0


def _run_models(args: argparse.Namespace, scenario) -> int:
    """``uavtrack run`` of a scenario that names its own models (vehicle, target, sensors)."""
    from ..closed_loop.model_loop import build_model_controller, run_model_loop

    if args.controller:
        scenario = scenario.replace(controller=args.controller)
    if args.duration is not None:
        if not args.duration >= scenario.Ts:
            raise UserError(f"--duration {args.duration:g}: must be at least one sample time ({scenario.Ts:g} s)")
        try:
            scenario = scenario.replace(duration=float(args.duration))
        except ConfigError as err:
            raise UserError(f"--duration {args.duration:g}: {str(err).split(': ', 1)[-1]}") from None
    if args.seed is not None and args.seed < 0:
        raise UserError(f"--seed {args.seed}: must be >= 0")
    seed = args.seed if args.seed is not None else scenario.seed
    out = (Path(check_out_option(args.out)) if args.out is not None
           else Path("runs") / f"{scenario.name}-{scenario.controller}-seed{seed}")
    _check_output(out, args.force)
    if args.plot:
        formats, dpi = figure_options(args)
    result = run_model_loop(scenario, build_model_controller(scenario), seed=seed, duration=args.duration,
                            progress=not args.quiet)
    with deferred_interrupts():
        saved = result.save(out, force=args.force)
    figures = []
    if args.plot:
        from ..report.model_figures import plot_model_run
        figures = plot_model_run(result, saved, formats=formats, dpi=dpi)
    summary = result.summary()
    if args.json:
        from ..results.io import strict_json
        print(strict_json({"scenario_name": scenario.name, "controller": scenario.controller, "seed": seed,
                           "results_dir": str(saved), "figures": [str(p) for p in figures], **summary},
                          sort_keys=True))
        return 0
    print(f"{scenario.name}: controller {scenario.controller}, seed {seed}, {plural(scenario.n_uavs, 'UAV')} "
          f"({', '.join(type(v).__name__ + '+' + type(s).__name__ for v, s in zip(scenario.vehicles, scenario.sensors))}), "
          f"target {type(scenario.target).__name__}, filter {type(scenario.filter_model).__name__}")
    print(f"  steps                {summary['steps']} ({summary['duration_s']:g} s)")
    print(f"  final position error {summary['final_position_error_m']:.2f} m")
    print(f"  position RMSE        {summary['position_rmse_m']:.2f} m (over time)")
    print(f"  entropy              {summary['entropy_initial']:.3f} -> {summary['entropy_final']:.3f} nats")
    if "anees_position" in summary:
        lo, hi = summary["anees_band"]
        print(f"  position ANEES       {summary['anees_position']:.2f} (95 % band {lo:.2f}-{hi:.2f} for white errors)")
    print("  target in view       " + ", ".join(f"UAV {i + 1} {100 * f:.1f} %" for i, f in enumerate(summary["in_view_fraction"])))
    print(f"  solver failures      {summary['solver_failures']}, fallbacks {summary['fallbacks']}")
    print(f"results written to {saved}")
    for p in figures:
        print(f"figure {p}")
    return 0


def check_out_option(value: str, option: str = "--out") -> str:
    """``value`` if it can name an output directory (UserError for an empty one)."""
    if not value.strip():
        raise UserError(f"{option} {value!r}: must name a directory")
    return value


def check_duration(scenario, duration: float | None, option: str = "--duration"):
    """The scenario with ``duration`` (s) set, checked as the loader checks a file's (UserError naming the option)."""
    if duration is None:
        return scenario
    if not duration >= scenario.Ts:
        raise UserError(f"{option} {duration:g}: must be at least one sample time ({scenario.Ts:g} s)")
    try:
        return scenario.replace(duration=float(duration))
    except ConfigError as err:
        line = err.problems[0]
        detail = line.split(f"duration = {float(duration)!r}: ", 1)[-1]
        raise UserError(f"{option} {duration:g}: {detail}") from None


def _check_output(out: Path, force: bool) -> None:
    from ..results.run_result import check_replaceable, recover_interrupted_replace

    recover_interrupted_replace(out)   # an old run an interrupted replace moved aside comes back first
    if out.exists() and not out.is_dir():
        raise UserError(f"{out}: exists and is not a directory (--force replaces only a results directory); "
                        "choose another --out")
    if (out.exists() or out.is_symlink()) and not force:
        raise UserError(f"{out}: already exists; use --force to overwrite it, or choose another --out")
    check_replaceable(out)
    parent = out.parent if str(out.parent) else Path(".")
    probe = parent
    while not probe.exists():
        probe = probe.parent
    if not probe.is_dir():
        raise UserError(f"{out}: cannot be created, {probe} is not a directory")
    probe_writable(probe, "the run")   # a full or read-only disk, or no permission: exit 1 before any work


def _cmd_controllers(args: argparse.Namespace) -> int:
    from ..planners.registry import controller_descriptions
    descriptions = controller_descriptions()
    width = max(map(len, descriptions), default=0)
    for name, desc in descriptions.items():
        print(f"{name:{width}s}  {desc}")
    return 0


def add_dpi_option(p: argparse.ArgumentParser, what: str = "PNG figures") -> None:
    """``--dpi N``; its default is the figure style's (read when the command runs)."""
    p.add_argument("--dpi", type=_number, metavar="N",
                   help=f"resolution of {what}, dots per inch, 30 to 1200 (default: 150)")


def _number(text: str):
    """An argparse type that leaves the range check to the command (one line naming the range)."""
    try:
        return int(text)
    except ValueError:
        try:
            return float(text)
        except ValueError:
            return text


def figure_options(args: argparse.Namespace, option: str = "--format") -> tuple[tuple[str, ...], int]:
    """The checked ``--format`` and ``--dpi`` of a command (ConfigError, one line, if wrong)."""
    from ..report.style import DEFAULT_DPI, check_dpi, parse_formats
    return parse_formats(args.format, option), check_dpi(DEFAULT_DPI if args.dpi is None else args.dpi)


class _VersionAction(argparse.Action):
    """``--version``: the toolkit's version and commit, computed only when asked for."""

    def __init__(self, option_strings, dest=argparse.SUPPRESS, default=argparse.SUPPRESS, help=None):
        super().__init__(option_strings=option_strings, dest=dest, default=default, nargs=0, help=help)

    def __call__(self, parser, namespace, values, option_string=None):
        print(version_text())
        parser.exit()


def version_text() -> str:
    """``uavtrack 0.1.1.dev88+g47c655b38 (commit 47c655b38a2e..., Python 3.11.7)``."""
    from ..results.provenance import toolkit_version_text
    return toolkit_version_text()


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="uavtrack", description=(
        "Information-driven trajectory optimization of UAV teams tracking a marine target: fly a "
        "scenario, draw and animate its results, export them, run Monte Carlo campaigns and report on "
        "them. 'uavtrack COMMAND --help' describes each command."))
    parser.add_argument("--version", action=_VersionAction, help="print the version and commit, and exit")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("run", help="run one closed loop and write its results",
                       description="Fly a scenario once (controller -> plant -> sensors -> EIF at every sample "
                                   "time), print its summary and write a results directory (results.npz, "
                                   "timing.npz, meta.json). SCENARIO is a TOML file or the name of a bundled "
                                   "example (two_uavs, three_uavs, four_uavs, five_uavs, ...).")
    p.add_argument("scenario", metavar="SCENARIO",
                   help="scenario TOML file (e.g. examples/two_uavs.toml) or a bundled example's name (two_uavs)")
    p.add_argument("--controller", help="controller name (default: the scenario's); see 'uavtrack controllers'")
    p.add_argument("--seed", type=int, help="random seed (default: the scenario's)")
    p.add_argument("--duration", type=float, help="simulated time in s (default: the scenario's)")
    p.add_argument("--out", help="results directory (default: runs/<scenario>-<controller>-seed<N>)")
    p.add_argument("--force", action="store_true", help="overwrite an existing results directory")
    p.add_argument("--plot", action="store_true", help="also draw the figures into the results directory")
    p.add_argument("--format", default="png", metavar="FMT[,FMT]",
                   help="figure formats with --plot: png, pdf, svg, comma-separated (default: png)")
    add_dpi_option(p)
    p.add_argument("--json", action="store_true",
                   help="print the summary as one JSON object on stdout, and nothing else there")
    p.set_defaults(func=_cmd_run)

    p = sub.add_parser("controllers", help="list the available controllers",
                       description="List every registered controller (the NMPC backends, the baselines and "
                                   "installed plug-ins) with a one-line description.")
    p.set_defaults(func=_cmd_controllers)

    for mod in _COMMAND_MODULES:
        importlib.import_module(mod).add_parser(sub)
    add_logging_options(parser, top=True)
    for command in sub.choices.values():
        add_logging_options(command)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the command line; returns the exit status (0 ok, 1 a run failed, 2 a user error,
    130 / 143 stopped by SIGINT / SIGTERM)."""
    with handle_interrupts():
        try:
            level = parse_level(text) if (text := log_level_in(sys.argv[1:] if argv is None else argv)) else None
            parser = build_parser()
            if "_ARGCOMPLETE" in os.environ:   # shell completion asks; only then is argcomplete imported
                try:
                    import argcomplete
                except ImportError:
                    pass
                else:
                    from .completion import attach
                    attach(parser)
                    argcomplete.autocomplete(parser)
            args = parser.parse_args(argv)
            with logging_to(level if level is not None else level_of(args.verbose, args.quiet, None)):
                return int(args.func(args) or 0)
        except WriteError as err:        # the disk, a quota or permissions: the environment's, exit 1
            print(f"uavtrack: error: {err}", file=sys.stderr)
            return 1
        except UavtrackError as err:   # a run that could not finish is a RuntimeError: exit 1
            print(f"uavtrack: error: {err}", file=sys.stderr)
            return 1 if isinstance(err, RuntimeError) else 2
        except OSError as err:
            if err.errno not in ENVIRONMENT_ERRNOS:
                raise
            print(f"uavtrack: error: {write_error(err, err.filename or '?')}", file=sys.stderr)
            return 1
        except Interrupted as err:
            print(f"uavtrack: {err}; stopped, unfinished runs were not saved", file=sys.stderr)
            return err.exit_status
        except KeyboardInterrupt:
            print("uavtrack: interrupted; stopped, unfinished runs were not saved", file=sys.stderr)
            return 130
        except BrokenPipeError:   # stdout closed early (uavtrack controllers | head): not an error
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())
            return 0


if __name__ == "__main__":
    sys.exit(main())
