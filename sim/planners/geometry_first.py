"""``geometry_first``: open the lines of sight on the least-time manoeuvre, then fly the NMPC.

The default NMPC looks 4.5 s ahead. Far from the ship that is too short to see which way of
turning opens the angle between the lines of sight fastest, and the team reaches the
information-optimal geometry later than eq. (1)-(3) allow (docs/nmpc.md, "How fast the geometry
opens"). This controller gives the NMPC a geometry reference for that first phase:

* **opening** (until the estimated geometry is reached): every ``replan_interval`` s the
  least-time manoeuvre to ``goal_deg`` of equivalent separation
  (:func:`~uavtrack.ocp.min_time.heading_search`: one full-rate turn, then a straight leg at top
  speed per UAV, toward headings searched on the estimated target's constant-velocity track) is
  planned from the current UAV states. For the paper's teams the minimum-time OCP of
  :mod:`uavtrack.ocp.min_time` finds no faster manoeuvre (``benchmarks/min_time_geometry.py``).
  Each UAV flies its heading: speed command the top speed, yaw-rate command the heading error
  over one sample time, clipped to eq. (2). The first plan searches from scratch; later ones
  refine the previous headings.
* **NMPC**: once the equivalent separation seen from the estimate reaches ``handover_deg``, or
  no plan reaches the goal within the run, the receding NMPC (backend ``backend``, the ``[nmpc]``
  problem) flies the team for the rest of the run.

The planner sees only the estimate (mean and velocity), never the true target.
"""
from __future__ import annotations

import math
import time
from typing import Any

import numpy as np
from pydantic import Field, model_validator

from ...core.budget import Work
from ...core.errors import ConfigError
from ...core.settings import Settings
from ...estimation.geometry import wrap_angle
from ...ocp.backends import make_backend
from ...ocp.min_time import constant_velocity_track, equivalent_separation_deg, heading_search
from ...ocp.nmpc_controller import NMPCController
from ...ocp.problem import NMPCSettings, TrackingProblem
from ...ocp.protocol import ControlStats
from .registry import PlannerContext, register_controller, register_section

SECTION = "geometry_first"


class GeometryFirstSettings(Settings):
    """The ``[geometry_first]`` table: the opening manoeuvre and the NMPC after it (docs/nmpc.md)."""

    goal_deg: float = Field(89.5, gt=0, le=90, description="deg, equivalent line-of-sight separation the opening "
                            "manoeuvre plans for (two UAVs: the angle between their lines of sight)")
    handover_deg: float = Field(89.5, gt=0, le=90, description="deg, the NMPC takes over once the separation "
                                "seen from the estimate reaches this")
    replan_interval: float = Field(50.0, gt=0, allow_inf_nan=False,
                                   description="s between two plans of the opening manoeuvre")
    backend: str = Field("rti", description="NMPC backend after the opening (the [nmpc] problem)")

    @model_validator(mode="after")
    def _order(self):
        if self.handover_deg > self.goal_deg:
            raise ValueError(f"handover_deg = {self.handover_deg!r} must be <= goal_deg = {self.goal_deg!r}")
        return self


class GeometryFirstController:
    """The least-time opening manoeuvre, then the receding NMPC (module docstring)."""

    name = "geometry_first"

    def __init__(self, context: PlannerContext, nmpc_settings: NMPCSettings | None = None):
        if context.n_uavs < 2:
            raise ConfigError("controller 'geometry_first' needs at least 2 UAVs (one UAV has no geometry to open)")
        self.settings: GeometryFirstSettings = (context.settings if isinstance(context.settings, GeometryFirstSettings)
                                                else GeometryFirstSettings.model_validate({}))
        self.Ts = context.Ts
        self.params = context.uav_params
        self.duration = context.duration
        self._lower, self._upper = context.control_lower, context.control_upper
        problem = TrackingProblem.build(context.Ts, context.uav_params, context.sensors, context.target_model,
                                        nmpc_settings or NMPCSettings())
        backend = self.settings.backend
        self.nmpc = NMPCController(problem, make_backend(backend, problem, problem.settings.backend_options(backend)))
        self.reset()

    def reset(self) -> None:
        self.nmpc.reset()
        self._headings: np.ndarray | None = None
        self._next_plan = -math.inf
        self._close = False

    def _plan(self, t: float, x: np.ndarray, m: np.ndarray) -> tuple[np.ndarray | None, int | None]:
        left = (self.duration - t) if self.duration is not None else 1800.0
        steps = max(int(round(left / self.Ts)), 1)
        track = constant_velocity_track(m, self.Ts, steps)
        if self._headings is None:
            k, h = heading_search(x, track, self.params, self.Ts, self.settings.goal_deg)
        else:
            k, h = heading_search(x, track, self.params, self.Ts, self.settings.goal_deg, start=self._headings)
        return (h if k is not None else None), k

    def compute(self, t: float, uav_state: np.ndarray, target_mean: np.ndarray,
                target_information: np.ndarray) -> tuple[np.ndarray, ControlStats]:
        """Commands (n, 2) at ``t`` (s); ``extra``: ``phase`` (0 opening, 1 NMPC) and, while opening,
        ``separation_deg`` (seen from the estimate) and ``planned_reach_s`` (time to the goal)."""
        x = np.asarray(uav_state, dtype=float)
        m = np.asarray(target_mean, dtype=float)
        phi = float(equivalent_separation_deg(x[:, :2], m[[0, 2]]))
        if not self._close and phi >= self.settings.handover_deg:
            self._close = True
            self.nmpc.reset()
        stats = ControlStats(status="opening: heading held")
        if not self._close and t >= self._next_plan - 1e-9:
            t0 = time.perf_counter()
            headings, k = self._plan(t, x, m)
            stats = ControlStats(solve_time=time.perf_counter() - t0, status="opening: planned",
                                 extra={"planned_reach_s": float("nan") if k is None else k * self.Ts})
            if headings is None:                      # the goal is out of reach in the run: the NMPC
                self._close = True
                self.nmpc.reset()
            else:
                self._headings = headings
                self._next_plan = t + self.settings.replan_interval
        if self._close:
            u, s = self.nmpc.compute(t, x, m, target_information)
            s.extra["phase"] = 1.0
            return u, s
        err = wrap_angle(self._headings - x[:, 2] - self.Ts * x[:, 4])
        u = np.clip(np.stack([self._upper[:, 0], err / self.Ts], axis=1), self._lower, self._upper)
        stats.extra.update({"phase": 0.0, "separation_deg": phi})
        return u, stats

    def describe(self) -> dict[str, Any]:
        return {"name": self.name, "geometry_first": self.settings.to_table(), "nmpc": self.nmpc.describe()}


def make_geometry_first(context: PlannerContext) -> GeometryFirstController:
    """Open the lines of sight on the least-time manoeuvre (ocp/min_time.py), then fly the NMPC."""
    return GeometryFirstController(context)


def geometry_first_work(tables, n_uavs: int) -> list[Work]:
    from .nmpc import nmpc_work

    s = tables.get(SECTION) or GeometryFirstSettings()
    return [nmpc_work(s.backend, tables.get("nmpc"), n_uavs)]


setattr(make_geometry_first, "size_estimate", geometry_first_work)
register_section(SECTION, GeometryFirstSettings)
register_controller(SECTION, make_geometry_first,
                    "open the lines of sight on the least-time manoeuvre, then the NMPC", section=SECTION)
