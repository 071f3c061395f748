"""The onboard step (filter update + one rti iteration in one compiled call) against the Python path.

    python benchmarks/onboard_step.py --uavs 2,5 --seconds 300 --repeat 3
    python benchmarks/onboard_step.py --uavs 2 --c              # also the exported C library's step
    python benchmarks/onboard_step.py --uavs 2 --quality 10     # 10 paired 1500 s runs

Flies the example scenario (two_uavs, five_uavs, ...) with the rti controller twice per repeat,
alternating: the Python path (compiled filter step, then the controller's compute) and the
onboard path (``[nmpc.options.rti] onboard = true``). Per sample time it times what stands
between the measurements and the command: the filter step plus the controller call, from
Python (medians over the run; the first sample, which the Python path takes in both, is left
out), and the compiled onboard call alone. ``--c`` exports the scenario's C library
(``uavtrack export-controller``), builds it with the Makefile's flags and replays its 200 steps
``--c-repeat`` times (the median per step). ``--quality N`` flies N paired seeds for the
scenario's whole duration on both paths and reports the largest differences of the final
entropy (nats) and of the final line-of-sight angles (deg).

Compiled code is used as in a normal run (the cache; ``UAVTRACK_CODEGEN=0``: the virtual machine).
"""
from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from uavtrack.ocp.nmpc_controller import NMPCController  # noqa: E402
from uavtrack.sim.closed_loop import onboard as onboard_mod  # noqa: E402
from uavtrack.sim.closed_loop.compiled_step import CompiledFilter  # noqa: E402
from uavtrack.sim.closed_loop.runner import build_controller, run_closed_loop  # noqa: E402
from uavtrack.sim.config.examples import resolve_scenario  # noqa: E402
from uavtrack.sim.config.scenario import load_scenario  # noqa: E402

NAMES = {2: "two_uavs", 3: "three_uavs", 4: "four_uavs", 5: "five_uavs", 10: "ten_uavs", 20: "twenty_uavs"}
_times: dict[str, list[float]] = {"filter": [], "compute": []}


def _timed(cls, name: str, slot: str):
    real = getattr(cls, name)

    def wrapper(self, *args):
        t0 = time.perf_counter()
        out = real(self, *args)
        _times[slot].append(time.perf_counter() - t0)
        return out
    setattr(cls, name, wrapper)


_timed(CompiledFilter, "step", "filter")
_timed(NMPCController, "compute", "compute")
_timed(onboard_mod.OnboardStep, "step", "filter")
_timed(onboard_mod.OnboardStep, "compute", "compute")


def _fly(scenario, seconds: float | None = None, seed: int | None = None):
    """One run; the per-sample Python times (filter of sample k + controller at k, k >= 1)."""
    for v in _times.values():
        v.clear()
    result = run_closed_loop(scenario, build_controller(scenario), duration=seconds, seed=seed)
    f, c = np.array(_times["filter"]), np.array(_times["compute"])
    # order: compute(0), filter(1), compute(1), ..., compute(K-1), filter(K); sample k: filter(k) + compute(k)
    K = min(len(f), len(c))
    per_sample = f[:K - 1] + c[1:K]
    return result, per_sample


def _timing(n: int, seconds: float, repeat: int) -> dict:
    scenario = load_scenario(resolve_scenario(NAMES[n]))
    python, onboard, calls = [], [], []
    on = scenario.replace({"nmpc.options.rti.onboard": True})
    _fly(on, 10.0)                    # compile / load everything once
    _fly(scenario, 10.0)
    for _ in range(repeat):
        _, t = _fly(scenario, seconds)
        python.append(np.median(t))
        result, t = _fly(on, seconds)
        onboard.append(np.median(t))
        calls.append(np.median(result["solver_time"][1:]))
        assert result.meta["loop_step"]["onboard_steps"] == result.meta["steps"] - 1
    return {"uavs": n, "python_path_us": 1e6 * float(np.median(python)),
            "onboard_from_python_us": 1e6 * float(np.median(onboard)),
            "onboard_call_us": 1e6 * float(np.median(calls)), "repeats": repeat, "seconds": seconds}


def _c_step(n: int, repeat: int) -> dict:
    if shutil.which("make") is None:
        return {"uavs": n, "c_step_us": None, "why": "no make"}
    from uavtrack.sim.cli.main import main
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "controller"
        if main(["export-controller", NAMES[n], "--out", str(out), "--quiet"]) != 0:
            return {"uavs": n, "c_step_us": None, "why": "export failed"}
        subprocess.run(["make", "-s", "-C", str(out)], check=True, capture_output=True)
        run = subprocess.run(["./replay", "replay.csv", "replayed.csv", str(repeat)], cwd=out, capture_output=True,
                             text=True)
        line = run.stderr.strip()
        median = float(line.split("per step ")[1].split(" us")[0])
        flags = next(ln for ln in (out / "Makefile").read_text().splitlines() if ln.startswith("CFLAGS"))
        return {"uavs": n, "c_step_us": median, "replay": line, "cflags": flags.split("=", 1)[1].strip()}


def _quality(n: int, seeds: int) -> dict:
    scenario = load_scenario(resolve_scenario(NAMES[n]))
    on = scenario.replace({"nmpc.options.rti.onboard": True})
    dh, dlos, dcmd = [], [], []
    for seed in range(seeds):
        a, _ = _fly(scenario, seed=seed)
        b, _ = _fly(on, seed=seed)
        sa, sb = a.meta["summary"], b.meta["summary"]
        dh.append(abs(sa["entropy_nats"]["final"] - sb["entropy_nats"]["final"]))
        dlos.append(float(np.max(np.abs(np.subtract(sa["final_los_angles_deg"]["angles"],
                                                    sb["final_los_angles_deg"]["angles"])))))
        dcmd.append(float(np.max(np.abs(a["control_cmd"] - b["control_cmd"]))))
    return {"uavs": n, "seeds": seeds, "duration_s": scenario.duration, "max_entropy_diff_nats": max(dh),
            "max_los_diff_deg": max(dlos), "max_command_diff": max(dcmd)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--uavs", default="2,5", help="team sizes, comma-separated (2, 3, 4, 5, 10, 20)")
    ap.add_argument("--seconds", type=float, default=300.0, help="simulated time per timing run (s)")
    ap.add_argument("--repeat", type=int, default=3, help="timing runs per path")
    ap.add_argument("--c", action="store_true", help="also time the exported C library's step")
    ap.add_argument("--c-repeat", type=int, default=20, help="replays of the C library's 200 steps")
    ap.add_argument("--quality", type=int, default=0, metavar="SEEDS", help="paired whole runs per team size")
    ap.add_argument("--no-timing", action="store_true", help="skip the timing runs (only --c and --quality)")
    ap.add_argument("--json", metavar="FILE", help="also write the results as JSON")
    args = ap.parse_args()
    out = {"timing": [], "c": [], "quality": []}
    for n in (int(v) for v in args.uavs.split(",")):
        if not args.no_timing:
            t = _timing(n, args.seconds, args.repeat)
            out["timing"].append(t)
            print(f"{n:3d} UAVs: per sample, filter + controller from Python: python path "
                  f"{t['python_path_us']:.1f} us, onboard {t['onboard_from_python_us']:.1f} us (the compiled call "
                  f"{t['onboard_call_us']:.1f} us)")
        if args.c:
            c = _c_step(n, args.c_repeat)
            out["c"].append(c)
            print(f"{n:3d} UAVs: exported C step {c['c_step_us']} us median ({c.get('cflags', c.get('why'))})")
        if args.quality:
            q = _quality(n, args.quality)
            out["quality"].append(q)
            print(f"{n:3d} UAVs: {q['seeds']} paired {q['duration_s']:g} s runs: final entropy within "
                  f"{q['max_entropy_diff_nats']:.3g} nats, final LOS within {q['max_los_diff_deg']:.3g} deg, "
                  f"commands within {q['max_command_diff']:.3g}")
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
