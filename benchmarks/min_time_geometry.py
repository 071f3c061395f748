"""The geometry's kinematic optimum for the paper's teams of 2-5 UAVs (ocp/min_time.py).

    python benchmarks/min_time_geometry.py [OUT.json]      # default: benchmarks/results/min_time_geometry.json

For examples/two_uavs.toml ... five_uavs.toml: the least time (s) for the team's equivalent
line-of-sight separation (two UAVs: the angle between the lines of sight) to reach 89 and 90 deg
(90 counts at 89.99 deg) from the scenario's start, under eq. (1)-(3), against the ship's
noise-free constant-velocity track. Per case: the OCP's least time, the best one-turn manoeuvre
it starts from, the final headings, the NLP solves of the bisection and their wall time
(the machine is shared: wall times are indicative only). Prints one line per case; writes JSON.
"""
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import uavtrack
from uavtrack.ocp.min_time import MinTimeGeometry, constant_velocity_track

root = Path(__file__).resolve().parents[1]
out_path = Path(sys.argv[1]) if len(sys.argv) > 1 else root / "benchmarks" / "results" / "min_time_geometry.json"
cases = []
for name in ("two_uavs", "three_uavs", "four_uavs", "five_uavs"):
    s = uavtrack.load_scenario(root / "examples" / f"{name}.toml")
    track = constant_velocity_track(s.target.initial_state, s.Ts, s.steps)
    solver = MinTimeGeometry(s.uav_params, s.Ts)
    for goal in (89.0, 90.0):
        t0 = time.perf_counter()
        r = solver.solve(s.initial_uav_state, track, goal)
        case = {"scenario": f"examples/{name}.toml", "n_uavs": s.n_uavs, "goal_deg": goal,
                "time_s": r.time_s, "steps": r.steps,
                "turn_then_straight_s": None if r.turn_then_straight_steps is None else r.turn_then_straight_steps * s.Ts,
                "separation_reached_deg": r.separation_deg,
                "final_headings_deg": None if r.steps is None else np.degrees(r.states[-1, :, 2]).round(2).tolist(),
                "solves": r.solves, "history": [[k, R2, ok] for k, R2, ok in r.history],
                "wall_s": round(time.perf_counter() - t0, 1)}
        cases.append(case)
        print(f"{name} {goal:g} deg: {r.time_s} s (one-turn manoeuvre {case['turn_then_straight_s']} s), "
              f"{r.solves} NLP solves, {case['wall_s']} s wall", flush=True)
        out_path.write_text(json.dumps({"command": "python benchmarks/min_time_geometry.py", "cases": cases},
                                       indent=1) + "\n")
