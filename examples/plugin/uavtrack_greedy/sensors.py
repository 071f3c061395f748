"""A sensor model of the example plug-in: a passive direction finder.

It measures the bearing to the ship, with a noise that grows with distance (a receiver whose
angular accuracy falls with signal strength), and hears nothing beyond ``max_range``. Written
on components (``uavtrack.estimation.mathns``), so the plant, the filter and the planner all use
this one definition; its Jacobians come from CasADi. Registered as the sensor model
``direction_finder`` by this package's entry point ``uavtrack.sensors``.
"""
from __future__ import annotations

import math
from typing import ClassVar

import numpy as np
from pydantic import Field

from uavtrack.estimation.mathns import components, namespace
from uavtrack.ocp.models.base import SensorModel


class DirectionFinder(SensorModel):
    """Bearing only (rad), within ``max_range`` (m)."""

    model_name: ClassVar[str] = "direction_finder"
    measurement_names: ClassVar[tuple[str, ...]] = ("bearing",)
    measurement_units: ClassVar[tuple[str, ...]] = ("rad",)
    angles: ClassVar[tuple[bool, ...]] = (True,)

    sigma_bearing_deg: float = Field(1.0, gt=0, lt=90, description="deg, standard deviation of the bearing")
    max_range: float = Field(40000.0, gt=0, description="m, nothing is heard farther than this")
    min_range: float = Field(500.0, ge=1.0, description="m, the planner gains nothing closer than this")

    def measure(self, p, pose):
        tx, ty = components(p, 2)
        ux, uy, _, _ = components(pose, 4)
        return namespace(p, pose).stack([namespace(p, pose).atan2(ty - uy, tx - ux)])

    def noise_covariance(self):
        return np.array([[math.radians(self.sigma_bearing_deg) ** 2]])

    def valid(self, p, pose):
        d = np.asarray(p, dtype=float)[..., :2] - np.asarray(pose, dtype=float)[..., :2]
        r = np.hypot(d[..., 0], d[..., 1])
        return (r <= self.max_range) & (r >= 1.0)

    def visibility(self, p, pose):
        tx, ty = components(p, 2)
        ux, uy, _, _ = components(pose, 4)
        ns = namespace(p, pose)
        r = ns.sqrt((tx - ux) ** 2 + (ty - uy) ** 2)
        return 0.5 * (1.0 - ns.tanh((r - self.max_range) / 1000.0))

    def planning_floor(self) -> float:
        return self.min_range
