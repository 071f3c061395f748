"""``uavtrack export-controller SCENARIO --out DIR``: the scenario's onboard rti step as a C library."""
from __future__ import annotations

import argparse
from pathlib import Path


def _cmd_export_controller(args: argparse.Namespace) -> int:
    from .main import UserError, check_out_option
    from ...core.compile_cache import find_compiler
    from ..closed_loop.onboard_export import export_controller, export_problem
    from ..closed_loop.runner import build_controller
    from ..config.examples import resolve_scenario
    from ..config.scenario import Scenario, load_any_scenario

    out = Path(check_out_option(args.out))
    if out.exists() or out.is_symlink():
        raise UserError(f"{out}: already exists; export-controller writes a new directory, choose another --out")
    if find_compiler() is None:
        raise UserError("no C compiler found (gcc, cc or $CC): the exported library could not be built or "
                        "checked; install one or set CC")
    if args.steps is not None and not 1 <= args.steps <= 100000:
        raise UserError(f"--steps {args.steps}: must be from 1 to 100000")
    if args.seed is not None and args.seed < 0:
        raise UserError(f"--seed {args.seed}: must be >= 0")
    scenario = load_any_scenario(resolve_scenario(args.scenario))
    if isinstance(scenario, Scenario) and args.controller:
        scenario = scenario.replace(controller=args.controller)
    why = export_problem(scenario, getattr(scenario, "controller", "?"))
    if why is None:
        controller = build_controller(scenario)
        why = export_problem(scenario, scenario.controller, controller)
    if why:
        raise UserError(f"{getattr(scenario, 'name', args.scenario)}: {why}")
    files = export_controller(scenario, controller, out, steps=args.steps or 200, seed=args.seed)
    print(f"{scenario.name}: the onboard rti step of {scenario.n_uavs} UAVs written to {out} "
          f"({', '.join(p.name for p in files)}); build it with 'make -C {out}', check it with 'make -C {out} check'")
    return 0


def add_parser(subparsers) -> None:
    """Register the ``export-controller`` sub-command."""
    p = subparsers.add_parser(
        "export-controller", help="write the scenario's rti controller step as a C library",
        description="Write a self-contained C library of the onboard step of the scenario's rti controller (the "
                    "filter update with its gate, one real-time iteration with the QP solver qrqp, the fallbacks) "
                    "into the new directory DIR: CasADi's generated C (no Python, no CasADi runtime), "
                    "uavtrack_controller.h (init, set-measurements, step, get-commands, with units and shapes), "
                    "a main.c that replays replay.csv (a run flown by the Python loop, as text) and a Makefile. "
                    "Only planar scenarios with the sensors of eq. (6) and rti with its default numerics "
                    "(qpsol = qrqp, hessian = projected, one iteration, no preparation, no time limit) can be "
                    "exported. Needs a C compiler.")
    p.add_argument("scenario", metavar="SCENARIO",
                   help="scenario TOML file or a bundled example's name (two_uavs)")
    p.add_argument("--out", required=True, metavar="DIR", help="directory to create (must not exist)")
    p.add_argument("--controller", help="controller name (default: the scenario's; only rti can be exported)")
    p.add_argument("--steps", type=int, help="sample times of the recorded run in replay.csv (default: 200)")
    p.add_argument("--seed", type=int, help="seed of the recorded run (default: the scenario's)")
    p.set_defaults(func=_cmd_export_controller)
