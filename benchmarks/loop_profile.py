"""Where the time of a whole closed-loop run goes, outside and inside the controller.

    python benchmarks/loop_profile.py                       # cruise and rti, 1500 s of two_uavs
    python benchmarks/loop_profile.py --controllers lvfg,rti --duration 600
    python benchmarks/loop_profile.py --numpy-step          # the numpy plant and filter instead

Flies the scenario once per controller (after a 5 s warm-up that loads compiled code) and adds up
the wall time of each part of the loop over the run: the controller call, the filter's step, the
plant's measurements and steps, the entropy of each estimate and the PCRB at the end. By default
the plant and filter are the compiled step of :mod:`uavtrack.sim.closed_loop.compiled_step`
(where the scenario allows it); ``--numpy-step`` times the numpy plant and filter instead. What is left of the loop's total is the runner's own bookkeeping (recording the
arrays, the plant and filter watches). Start-up (imports, loading the scenario) and saving the
results are not in these figures; time a whole ``uavtrack run`` for those.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from uavtrack.estimation import eif as _eif  # noqa: E402
from uavtrack.sim.closed_loop import compiled_step as _compiled  # noqa: E402
from uavtrack.sim.closed_loop import plant as _plant  # noqa: E402
from uavtrack.sim.closed_loop import runner as _runner  # noqa: E402
from uavtrack.sim.config.scenario import load_scenario  # noqa: E402

_totals: dict[str, float] = {}


def _timed(owner, name: str, label: str) -> None:
    original = getattr(owner, name)

    def wrapper(*args, **kwargs):
        t0 = time.perf_counter()
        try:
            return original(*args, **kwargs)
        finally:
            _totals[label] = _totals.get(label, 0.0) + time.perf_counter() - t0

    setattr(owner, name, wrapper)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default=str(ROOT / "examples" / "two_uavs.toml"))
    ap.add_argument("--controllers", default="cruise,rti")
    ap.add_argument("--duration", type=float, default=None, help="s (default: the scenario's)")
    ap.add_argument("--numpy-step", action="store_true", help="the numpy plant and filter, not the compiled step")
    args = ap.parse_args(argv)
    _timed(_compiled.CompiledFilter, "step", "filter step (compiled)")
    _timed(_compiled.CompiledPlant, "measure", "plant measurements (compiled)")
    _timed(_compiled.CompiledPlant, "step", "plant step (compiled)")
    _timed(_eif.ExtendedInformationFilter, "predict", "filter time update")
    _timed(_eif.ExtendedInformationFilter, "update", "filter measurement update")
    _timed(_plant.Plant, "measure", "plant measurements")
    _timed(_plant.Plant, "step", "plant step")
    _timed(_runner, "gaussian_entropy_from_information", "entropy")
    _timed(_runner, "pcrb_along_run", "PCRB")
    scenario = load_scenario(args.scenario)
    for name in args.controllers.split(","):
        controller = _runner.build_controller(scenario, name)
        compiled = not args.numpy_step
        _runner.run_closed_loop(scenario, controller, duration=5.0, progress=False, compiled_step=compiled)
        _totals.clear()
        t0 = time.perf_counter()
        result = _runner.run_closed_loop(scenario, controller, duration=args.duration, progress=False,
                                         compiled_step=compiled)
        total = time.perf_counter() - t0
        parts = {"controller": float(result["solve_time"].sum()), **_totals}
        steps = result["solve_time"].size
        print(f"{scenario.name} / {name}: {steps} steps, loop {total:.2f} s ({1e3 * total / steps:.3f} ms per step)")
        for label, seconds in sorted(parts.items(), key=lambda kv: -kv[1]):
            print(f"  {label:28s} {seconds:6.2f} s  {1e3 * seconds / steps:7.3f} ms per step")
        print(f"  {'the rest of the loop':28s} {total - sum(parts.values()):6.2f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
