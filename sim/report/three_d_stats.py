"""What a 3-D run reached: geometry, D-optimality residual, altitude profile, accuracy; and a paired comparison.

:func:`d_optimality_residual` measures how far the fleet's geometry is from the best one at the same
ground ranges and altitudes: ``1 - det I / max det I``, where ``I`` is the summed position
information (eq. 9, 12) of the slant sensors at the true target, and the maximum is over rotating
every UAV but the first around the target (ground range and altitude kept). 0 means D-optimal.

Run as a module, it flies a 3-D scenario on paired seeds with the 3-D NMPC, the same NMPC held at
constant altitude, the NMPC with a near-step visibility weight, LVFG and cruise, and prints one
JSON line per run (docs/three_d.md)::

    python -m uavtrack.sim.report.three_d_stats examples/three_d_two_uavs.toml --seeds 1 2 3 --duration 300
"""
from __future__ import annotations

import argparse
import json
import math
import time
from typing import Any

import numpy as np

from ...estimation.geometry import los_angles_to_first
from ...estimation.innovations import MeasurementStatus
from ...estimation.target_model import POSITION_INDEX
from ..closed_loop.runner import simulate
from ..closed_loop.three_d import slant_sensors
from ..config.scenario import load_scenario


def _det2(I: np.ndarray) -> float:
    return float(I[0, 0] * I[2, 2] - I[0, 2] ** 2)


def d_optimality_residual(target_xy, uav_xyh, sensors, grid: int = 360) -> float:
    """``1 - det I / max det I`` over rotations of UAVs 2..n about the target (1-degree grid; n <= 3)."""
    t = np.asarray(target_xy, dtype=float)
    u = np.asarray(uav_xyh, dtype=float)
    n = len(u)
    ground = np.hypot(u[:, 0] - t[0], u[:, 1] - t[1])
    angle = np.arctan2(u[:, 1] - t[1], u[:, 0] - t[0])

    def info_at(i, a):
        pos = np.stack([t[0] + ground[i] * np.cos(a), t[1] + ground[i] * np.sin(a),
                        np.broadcast_to(u[i, 2], np.shape(a))], axis=-1)
        return sensors[i].information(np.broadcast_to(t, pos.shape[:-1] + (2,)), pos)

    actual = np.sum([sensors[i].information(t, u[i]) for i in range(n)], axis=0)
    if n == 1:
        return 0.0
    if n > 3:
        raise ValueError("d_optimality_residual searches rotations of at most 3 UAVs")
    rel = np.linspace(0.0, 2 * np.pi, grid, endpoint=False)
    base = sensors[0].information(t, u[0])
    if n == 2:
        I = base + info_at(1, angle[0] + rel)
    else:
        A, B = np.meshgrid(rel, rel, indexing="ij")
        I = base + info_at(1, angle[0] + A) + info_at(2, angle[0] + B)
    best = np.max(I[..., 0, 0] * I[..., 2, 2] - I[..., 0, 2] ** 2)
    best = max(best, _det2(actual))
    return float(1.0 - _det2(actual) / best) if best > 0 else math.nan


def run_summary_3d(result, scenario) -> dict:
    """First measurement per UAV, altitude profile, geometry, residual and accuracy of one 3-D run."""
    t = result["t"]
    st = result["measurement_status"]
    first = []
    for i in range(st.shape[1]):
        used = np.flatnonzero(st[:, i] == MeasurementStatus.USED)
        first.append(float(t[used[0]]) if used.size else None)
    tp = result["target_state"][:, list(POSITION_INDEX)]
    err = np.hypot(*(result["target_estimate"][:, list(POSITION_INDEX)] - tp).T)
    half = len(t) // 2
    pos = np.concatenate([result["uav_state"][:, :, :2], result["uav_altitude"][:, :, :1]], axis=-1)
    sensors = slant_sensors(scenario)
    los = los_angles_to_first(result["uav_state"][-1, :, :2], tp[-1])
    every = max(1, int(round(60.0 / scenario.Ts)))
    return {
        "first_measurement_s": first,
        "altitude_every_60s_m": np.round(result["uav_altitude"][::every, :, 0], 1).tolist(),
        "final_altitude_m": np.round(result["uav_altitude"][-1, :, 0], 1).tolist(),
        "final_ground_range_km": np.round(np.hypot(*(pos[-1, :, :2] - tp[-1]).T) / 1e3, 2).tolist(),
        "final_los_deg": np.round(np.degrees(los), 1).tolist(),
        "final_d_opt_residual": round(d_optimality_residual(tp[-1], pos[-1], sensors), 4),
        "final_error_m": round(float(err[-1]), 2),
        "rmse_second_half_m": round(float(np.sqrt(np.mean(err[half:] ** 2))), 2),
        "final_entropy": round(float(result["entropy"][-1]), 3),
        "mean_entropy_second_half": round(float(np.mean(result["entropy"][half:])), 3),
        "solver_failures": int(np.sum(~result["solver_success"])),
    }


VARIANTS: dict[str, tuple[str, dict[str, Any]]] = {
    "nmpc_3d": ("ipopt", {}),
    "nmpc_const_alt": ("ipopt", {"three_d.plan_altitude": False}),
    "nmpc_3d_step_visibility": ("ipopt", {"three_d.visibility_width": 1.0}),
    "lvfg": ("lvfg", {}),
    "cruise": ("cruise", {}),
}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description="paired 3-D comparison (one JSON line per run)")
    ap.add_argument("scenario")
    ap.add_argument("--seeds", type=int, nargs="+", default=[1])
    ap.add_argument("--duration", type=float, default=None)
    ap.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    args = ap.parse_args(argv)
    base = load_scenario(args.scenario)
    for seed in args.seeds:
        for name in args.variants:
            controller, changes = VARIANTS[name]
            scenario = base.replace(changes, controller=controller)
            t0 = time.perf_counter()
            r = simulate(scenario, seed=seed, duration=args.duration)
            line = {"scenario": base.name, "variant": name, "seed": seed, "duration": float(r["t"][-1]),
                    "wall_s": round(time.perf_counter() - t0, 1), **run_summary_3d(r, scenario)}
            print(json.dumps(line), flush=True)


if __name__ == "__main__":
    main()
