"""The do-nothing reference planner: every UAV holds its cruise speed and flies straight."""
from __future__ import annotations

import time
from typing import Any

import numpy as np

from ...ocp.protocol import ControlStats
from .registry import PlannerContext, register_controller


class CruiseController:
    """Every UAV commands ``u = [v0, 0]``: hold cruise speed, fly straight. Any planner must beat it."""

    name = "cruise"

    def __init__(self, cruise_controls: np.ndarray):
        self._u = np.array(cruise_controls, dtype=float)

    def reset(self) -> None:
        pass

    def compute(self, t, uav_state, target_mean, target_information):
        t0 = time.perf_counter()
        u = self._u.copy()
        return u, ControlStats(solve_time=time.perf_counter() - t0, iterations=0, status="ok")

    def describe(self) -> dict[str, Any]:
        return {"name": self.name}


def make_cruise(context: PlannerContext) -> CruiseController:
    """hold cruise speed, fly straight (u = [v0, 0])"""
    return CruiseController(context.cruise_controls)


register_controller("cruise", make_cruise, vehicle_models=("unicycle_lag", "unicycle_lag_3d"))
