"""Golden runs: short seeded closed loops whose arrays are stored, so a change of behaviour fails loudly.

Regenerate (only when a change of behaviour is intended, and say why in the commit)::

    python -m tests.golden.cases
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from tests.scenario_data import close_range_raw
from uavtrack.sim.closed_loop.runner import build_controller, run_closed_loop
from uavtrack.sim.config.scenario import Scenario, load_scenario

GOLDEN_FILE = Path(__file__).with_name("short_runs.npz")
REPO = Path(__file__).resolve().parents[2]
CONTROLLERS = ("cruise", "lvfg", "ipopt", "fatrop", "sqpmethod", "gradient")
COMPARED = ("uav_state", "target_state", "measurement", "measurement_status", "target_estimate",
            "target_covariance", "entropy", "control_cmd", "control", "solver_success", "fallback")


def cases() -> dict[str, tuple[Scenario, int, float | None]]:
    """name -> (scenario, seed, duration)."""
    out = {}
    for ctrl in CONTROLLERS:
        raw = close_range_raw(2, duration=20.0, seed=3)
        raw["controller"]["name"] = ctrl
        out[f"close_{ctrl}"] = (Scenario.from_dict(raw), 3, None)
    paper = load_scenario(REPO / "examples" / "two_uavs.toml")
    for ctrl in ("ipopt", "lvfg"):
        out[f"paper_{ctrl}"] = (paper.replace(controller=ctrl), 1, 30.0)
    return out


def fly(name: str) -> dict[str, np.ndarray]:
    scenario, seed, duration = cases()[name]
    result = run_closed_loop(scenario, build_controller(scenario), seed=seed, duration=duration, progress=False)
    return {k: result[k] for k in COMPARED}


def regenerate() -> Path:
    arrays = {f"{name}__{k}": v for name in cases() for k, v in fly(name).items()}
    np.savez(GOLDEN_FILE, **arrays)
    return GOLDEN_FILE


if __name__ == "__main__":
    print(f"wrote {regenerate()}")
