"""The 3-D NMPC planners: the information NMPC with altitude (docs/three_d.md).

A scenario with a ``[three_d]`` table flies the vehicle model
:class:`~uavtrack.ocp.models.vehicles.UnicycleLag3D`. Two NMPC backends fly it:

* ``ipopt``: :class:`ThreeDNMPC`, the single-shooting 3-D transcription
  (:mod:`uavtrack.ocp.backends.casadi.three_d`);
* ``rti``: :class:`ModelTeamNMPC`, the model NMPC (:mod:`uavtrack.ocp.model_nmpc`) on the team's
  vehicle models and the slant radar model
  (:class:`~uavtrack.ocp.models.sensors.SlantRadar`), one real-time iteration per sample.

:class:`ThreeDNMPC` receives the UAV states ``[x, y, psi, v, omega, h, h_dot]`` (n, 7) and returns the
commands ``[u_v, u_omega, u_h]`` (n, 3) (:attr:`plans_altitude`). The problem settings come from
``[nmpc]`` (horizon, stage span, objective, scale, smoothing); the altitude channel, the sensor
geometry and the visibility weight from ``[three_d]``. ``min_standoff``, ``min_separation``,
``state_bounds`` and ``time_limit`` of ``[nmpc]`` are not part of the 3-D problem.
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np

from ...core.errors import ConfigError
from ...estimation.linalg import spd_inverse
from ...estimation.slant_sensor import SlantSensor
from ...ocp.backends.casadi.three_d import ThreeDTranscription
from ...ocp.model_nmpc import ModelNMPC
from ...ocp.models.sensors import SlantRadar
from ...ocp.models.targets import ConstantVelocity
from ...ocp.problem import NMPCSettings, TrackingProblem
from ...ocp.protocol import ControlStats
from ...ocp.uav_model_3d import NX3, AltitudeParams
from .registry import PlannerContext

THREE_D_VEHICLE = "unicycle_lag_3d"
"""The vehicle model of a scenario with a ``[three_d]`` table."""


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


def slant_radar_models(context: PlannerContext) -> tuple[SlantRadar, ...]:
    """The team's sensors as :class:`~uavtrack.ocp.models.sensors.SlantRadar` models: each UAV's
    ``[sensor]`` seen from altitude with the ``[three_d]`` table's elevation and horizon settings.

    ConfigError, one line, for what the slant radar model does not describe: a range-only or
    bearing-only sensor, and a target reflection height above the sea.
    """
    table = context.three_d
    if table.target_height != 0.0:
        raise ConfigError(f"[three_d] target_height = {table.target_height!r}: the model NMPC (controller 'rti') "
                          "puts the target's reflection at sea level; set target_height = 0 or fly ipopt")
    out = []
    for i, s in enumerate(context.sensors):
        if s.kind != "range_bearing":
            raise ConfigError(f"[uav.{i + 1}] kind = {s.kind!r}: the model NMPC (controller 'rti') flies 3-D "
                              "scenarios with range_bearing sensors only; fly ipopt for this sensor")
        sigma_e = table.sigma_elevation_deg if table.sigma_elevation_deg is not None else s.sigma_bearing_deg
        out.append(SlantRadar(sigma_range=s.sigma_range, sigma_bearing_deg=s.sigma_bearing_deg, min_range=s.min_range,
                              elevation=table.elevation, sigma_elevation_deg=sigma_e, horizon=table.horizon,
                              horizon_width=table.visibility_width))
    return tuple(out)


class ModelTeamNMPC:
    """The model NMPC (:class:`~uavtrack.ocp.model_nmpc.ModelNMPC`) behind the closed loop's
    controller protocol: it takes the (n, nx) vehicle states and the information matrix Y (4, 4)
    and returns the (n, nu) commands. Built for a 3-D scenario with ``method = "rti"``."""

    plans_altitude = True

    def __init__(self, context: PlannerContext, method: str):
        settings = context.settings if isinstance(context.settings, NMPCSettings) else NMPCSettings()
        if not context.three_d.plan_altitude:
            raise ConfigError(f"[three_d] plan_altitude = false: controller {method!r} plans the altitude with the "
                              "other commands; fly ipopt to hold it")
        self.name = method
        self.nmpc = ModelNMPC(context.vehicles, slant_radar_models(context),
                              ConstantVelocity(q=context.target_model.q), context.Ts, settings, method=method)

    def reset(self) -> None:
        self.nmpc.reset()

    def describe(self) -> dict[str, Any]:
        return self.nmpc.describe()

    def compute(self, t: float, uav_state: np.ndarray, target_mean: np.ndarray,
                target_information: np.ndarray) -> tuple[np.ndarray, ControlStats]:
        x = np.asarray(uav_state, dtype=float)
        commands, stats = self.nmpc.compute(t, list(x), np.asarray(target_mean, dtype=float),
                                            spd_inverse(np.asarray(target_information, dtype=float)))
        return np.vstack(commands), stats
