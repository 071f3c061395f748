"""The 3-D NMPC planner: the information NMPC with altitude, on ipopt (docs/three_d.md).

Built by the closed loop for ``[controller] name = "ipopt"`` when a scenario has a ``[three_d]``
table. It receives the UAV states ``[x, y, psi, v, omega, h, h_dot]`` (n, 7) and returns the
commands ``[u_v, u_omega, u_h]`` (n, 3) (:attr:`plans_altitude`). The problem settings come from
``[nmpc]`` (horizon, stage span, objective, scale, smoothing); the altitude channel, the sensor
geometry and the visibility weight from ``[three_d]``. ``min_standoff``, ``min_separation``,
``state_bounds`` and ``time_limit`` of ``[nmpc]`` are not part of the 3-D problem.
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np

from ...estimation.linalg import spd_inverse
from ...estimation.slant_sensor import SlantSensor
from ...ocp.backends.casadi.three_d import ThreeDTranscription
from ...ocp.problem import NMPCSettings, TrackingProblem
from ...ocp.protocol import ControlStats
from ...ocp.uav_model_3d import NX3, AltitudeParams
from .registry import PlannerContext


class ThreeDNMPC:
    """Receding-horizon 3-D information NMPC (ipopt), warm-started from the shifted last plan.

    A failed or non-finite solve falls back to the next command of the last good plan (which keeps
    the altitude band), or to holding speed, yaw rate and altitude if there is none.
    """

    name = "ipopt"
    plans_altitude = True

    def __init__(self, context: PlannerContext, table):
        settings = context.settings if isinstance(context.settings, NMPCSettings) else NMPCSettings()
        self.problem = TrackingProblem.build(context.Ts, context.uav_params, context.sensors,
                                             context.target_model, settings)
        self.altitude = AltitudeParams(**{k: getattr(table, k) for k in AltitudeParams.model_fields})
        self.sensors = tuple(SlantSensor.build(s, table) for s in context.sensors)
        self.plan_altitude = bool(table.plan_altitude)
        self.visibility_width = float(table.visibility_width)
        self.transcription = ThreeDTranscription(self.problem, self.sensors, self.altitude,
                                                 plan_altitude=self.plan_altitude,
                                                 visibility_width=self.visibility_width)
        self.last_plan: np.ndarray | None = None          # (N, n, 3) physical
        self.last_altitude: np.ndarray | None = None      # (N * span, n) m
        self._step_in_plan = 0

    def reset(self) -> None:
        self.last_plan = None
        self.last_altitude = None
        self._step_in_plan = 0

    def _guess(self) -> np.ndarray | None:
        if self.last_plan is None:
            return None
        return np.concatenate([self.last_plan[1:], self.last_plan[-1:]], axis=0)

    def compute(self, t: float, uav_state: np.ndarray, target_mean: np.ndarray,
                target_information: np.ndarray) -> tuple[np.ndarray, ControlStats]:
        x = np.asarray(uav_state, dtype=float)
        n = self.problem.n_uavs
        if x.shape != (n, NX3):
            raise ValueError(f"the 3-D NMPC needs uav_state of shape ({n}, {NX3}) [x, y, psi, v, omega, h, h_dot]; "
                             f"got {x.shape}")
        P = spd_inverse(np.asarray(target_information, dtype=float))
        sol = self.transcription.solve(x, target_mean, P, guess=self._guess())
        good = sol.success and np.all(np.isfinite(sol.plan)) and self.plan_ok(sol.plan, sol.altitude)
        extra = {"J_hold": sol.J_hold, "sigma": sol.sigma}
        if good:
            self.last_plan, self.last_altitude = sol.plan, sol.altitude
            return sol.plan[0].copy(), ControlStats(solve_time=sol.solve_time, iterations=sol.iterations,
                                                    status=sol.status, success=True, fallback=False,
                                                    objective=sol.objective, extra=extra)
        if self.last_plan is not None and len(self.last_plan) > 1:
            self.last_plan = np.concatenate([self.last_plan[1:], self.last_plan[-1:]], axis=0)
            u = self.last_plan[0].copy()
        else:
            u = self.transcription.hold_plan(x)[0]
            u[:, 2] = 0.0
        return u, ControlStats(solve_time=sol.solve_time, iterations=sol.iterations, status=sol.status,
                               success=False, fallback=True, objective=math.nan, extra=extra)

    def plan_ok(self, plan: np.ndarray, altitude: np.ndarray, tol: float = 1e-6) -> bool:
        """True if a plan (N, n, 3) keeps every command bound and its predicted altitudes (after the first
        sample) the band [h_min, h_max], to ``tol``."""
        c, h = self.transcription.centre, self.transcription.half
        in_box = np.all(plan >= c - h - tol) and np.all(plan <= c + h + tol)
        a = self.altitude
        band = np.all(altitude[1:] >= a.h_min - tol) and np.all(altitude[1:] <= a.h_max + tol)
        return bool(in_box and band)

    def describe(self) -> dict[str, Any]:
        s = self.problem.settings
        return {"name": self.name, "backend": {"name": "ipopt", "model": "3-D single shooting"},
                "nmpc": s.described(),
                "three_d": {"plan_altitude": self.plan_altitude, "visibility_width": self.visibility_width,
                            **self.altitude.to_table()}}
