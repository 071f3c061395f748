"""Small scenarios for the tests: plain dicts (TOML documents) and helpers around them."""
from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import tomli_w

from uavtrack.ocp.protocol import ControlStats


def close_range_raw(n_uavs: int = 3, *, duration: float = 25.0, seed: int = 7) -> dict:
    """A scenario with the target a few km away, so the sensors are informative.

    UAVs start on a 1 km line south-west of the target; the target sails
    north-east at 8 m/s. Everything else is the paper's (Tables 2, 3).
    """
    uavs = [{"initial_state": [-1000.0 + 900.0 * i, -2000.0 + 400.0 * i, 0.6 * i, 100.0, 0.0]}
            for i in range(n_uavs)]
    return {
        "name": "close_range",
        "Ts": 0.5,
        "duration": duration,
        "seed": seed,
        "target": {"position": [3000.0, 2500.0], "speed": 8.0, "heading_deg": 45.0,
                   "process_noise_q": 0.01},
        "filter": {"P0_diag": [100.0, 50.0, 100.0, 50.0], "initial_estimate": "sampled",
                   "gating": True, "gate_probability": 0.9999},
        "sensor": {"kind": "range_bearing", "sigma_range": 20.0, "sigma_bearing_deg": 0.3,
                   "min_range": 1.0},
        "fleet": {"v0": 100.0, "dv_max": 10.0, "w_max": 0.35, "tau_v": 0.5, "tau_w": 0.5},
        "controller": {"name": "cruise"},
        "uav": uavs,
    }


def write_toml(path: Path, raw: dict) -> Path:
    path.write_text(tomli_w.dumps(raw), encoding="utf-8")
    return path


DELETE = object()
"""Marker for :func:`modified`: remove the key instead of setting it."""


def modified(raw: dict, path: tuple, value) -> dict:
    """Copy of ``raw`` with ``raw[path[0]][path[1]]... = value``; value ``DELETE`` removes the key."""
    out = copy.deepcopy(raw)
    node = out
    for key in path[:-1]:
        node = node[key]
    if value is DELETE:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return out


class ScriptedController:
    """Test controller: returns ``commands(k, n)`` at step k (any values, incl. wild ones)."""

    name = "scripted"

    def __init__(self, commands):
        self._commands = commands
        self._k = 0

    def reset(self) -> None:
        self._k = 0

    def compute(self, t, uav_state, target_mean, target_information):
        u = np.asarray(self._commands(self._k, uav_state.shape[0]), dtype=float)
        self._k += 1
        return u, ControlStats()

    def describe(self) -> dict:
        return {"name": self.name}
