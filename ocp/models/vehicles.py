"""Built-in vehicle models: the paper's unicycle with lags (2-D and 3-D) and a double integrator.

Each is a :class:`~uavtrack.ocp.models.base.VehicleModel`; the unicycles step with the very
functions the rest of the toolkit uses (:func:`~uavtrack.ocp.uav_model.euler_step`, eq. 1-3,
and :func:`~uavtrack.ocp.uav_model_3d.euler_step_3d`), so a run with them matches one without.
"""
from __future__ import annotations

from typing import ClassVar

import numpy as np
from pydantic import Field

from ...estimation.mathns import components, namespace
from ..uav_model import (CONTROL_LABELS, CONTROL_UNITS, UAV_STATE_LABELS, UAV_STATE_UNITS, UAVParams,
                         euler_step)
from ..uav_model_3d import ALTITUDE_UNITS, CONTROL3D_LABELS, UAV3D_STATE_LABELS, AltitudeParams, euler_step_3d
from .base import VehicleModel


class UnicycleLag(UAVParams, VehicleModel):
    """The paper's fixed-wing UAV, eq. (1)-(3): state ``[x, y, psi, v, omega]``, commands
    ``[u_v, u_omega]`` through first-order lags; ``|u_v - v0| <= dv_max``, ``|u_omega| <= w_max``.
    Its parameters are the ``[fleet]`` table's (:class:`~uavtrack.ocp.uav_model.UAVParams`)."""

    model_name: ClassVar[str] = "unicycle_lag"
    state_names: ClassVar[tuple[str, ...]] = UAV_STATE_LABELS
    state_units: ClassVar[tuple[str, ...]] = UAV_STATE_UNITS
    control_names: ClassVar[tuple[str, ...]] = CONTROL_LABELS
    control_units: ClassVar[tuple[str, ...]] = CONTROL_UNITS
    has_heading: ClassVar[bool] = True

    altitude: float = Field(0.0, ge=0, description="m, the constant flight altitude a sensor sees")

    @classmethod
    def from_params(cls, params: UAVParams, altitude: float = 0.0) -> "UnicycleLag":
        """The model of a ``[fleet]`` table's :class:`~uavtrack.ocp.uav_model.UAVParams`."""
        return cls(v0=params.v0, dv_max=params.dv_max, w_max=params.w_max, tau_v=params.tau_v,
                   tau_w=params.tau_w, altitude=altitude)

    def step(self, x, u, Ts: float):
        return euler_step(x, u, Ts, self.tau_v, self.tau_w)   # eq. (3)

    def pose(self, x):
        px, py, psi, _, _ = components(x, 5)
        ns = namespace(x)
        return ns.stack([px, py, 0.0 * px + self.altitude, psi])

    def control_bounds(self):
        return self.control_lower, self.control_upper      # eq. (2)

    def hold_control(self, x):
        return self.cruise_control


class UnicycleLag3D(UnicycleLag, AltitudeParams):
    """The unicycle with an altitude channel: state ``[x, y, psi, v, omega, h, h_dot]``, commands
    ``[u_v, u_omega, u_h]``; the climb rate follows ``u_h`` through a lag ``tau_h``, with
    ``|u_h| <= climb_max`` and ``h_min <= h <= h_max`` (the ``[three_d]`` table's
    :class:`~uavtrack.ocp.uav_model_3d.AltitudeParams`). Its pose reports the altitude state h; the
    planar model's constant ``altitude`` is not used."""

    model_name: ClassVar[str] = "unicycle_lag_3d"
    state_names: ClassVar[tuple[str, ...]] = UAV3D_STATE_LABELS
    state_units: ClassVar[tuple[str, ...]] = UAV_STATE_UNITS + ALTITUDE_UNITS
    control_names: ClassVar[tuple[str, ...]] = CONTROL3D_LABELS
    control_units: ClassVar[tuple[str, ...]] = CONTROL_UNITS + ("m/s",)
    three_d: ClassVar[bool] = True

    def step(self, x, u, Ts: float):
        return euler_step_3d(x, u, Ts, self.tau_v, self.tau_w, self.tau_h)

    def pose(self, x):
        px, py, psi, _, _, h, _ = components(x, 7)
        return namespace(x).stack([px, py, h, psi])

    def control_bounds(self):
        lo, hi = super().control_bounds()
        return np.append(lo, -self.climb_max), np.append(hi, self.climb_max)

    def state_bounds(self):
        lo, hi = super().state_bounds()
        lo[5], hi[5] = self.h_min, self.h_max
        return lo, hi

    def hold_control(self, x):
        return np.array([self.v0, 0.0, 0.0])


class DoubleIntegrator(VehicleModel):
    """A multirotor as a planar double integrator: state ``[x, y, vx, vy]``, commands
    ``[ax, ay]``; ``x+ = x + Ts v + Ts^2/2 a``, ``v+ = v + Ts a``, ``|a_i| <= a_max``,
    ``|v| <= v_max``. Its heading is its course, ``atan2(vy, vx)``."""

    model_name: ClassVar[str] = "double_integrator"
    state_names: ClassVar[tuple[str, ...]] = ("x", "y", "vx", "vy")
    state_units: ClassVar[tuple[str, ...]] = ("m", "m", "m/s", "m/s")
    control_names: ClassVar[tuple[str, ...]] = ("ax", "ay")
    control_units: ClassVar[tuple[str, ...]] = ("m/s^2", "m/s^2")
    has_heading: ClassVar[bool] = True

    a_max: float = Field(3.0, gt=0, le=100.0, description="m/s^2, |a_x|, |a_y| <= a_max")
    v_max: float = Field(20.0, gt=0, le=1000.0, description="m/s, |v| <= v_max")
    altitude: float = Field(0.0, ge=0, description="m, the constant flight altitude a sensor sees")

    def step(self, x, u, Ts: float):
        px, py, vx, vy = components(x, 4)
        ax, ay = components(u, 2)
        ns = namespace(x, u)
        h = 0.5 * Ts * Ts
        return ns.stack([px + Ts * vx + h * ax, py + Ts * vy + h * ay, vx + Ts * ax, vy + Ts * ay])

    def pose(self, x):
        px, py, vx, vy = components(x, 4)
        ns = namespace(x)
        return ns.stack([px, py, 0.0 * px + self.altitude, ns.atan2(vy, vx)])

    def control_bounds(self):
        return np.full(2, -self.a_max), np.full(2, self.a_max)

    def state_bounds(self):
        v = self.v_max
        return np.array([-np.inf, -np.inf, -v, -v]), np.array([np.inf, np.inf, v, v])

    def path_constraints(self, x):
        _, _, vx, vy = components(x, 4)
        return [(vx * vx + vy * vy) / (self.v_max * self.v_max) - 1.0]

    def hold_control(self, x):
        return np.zeros(2)

    def admissible_control(self, x, u, Ts: float):
        """u clipped to the box, then shortened so that the next speed stays within v_max (the
        applied acceleration is never larger than the command, component by component)."""
        a = super().admissible_control(x, u, Ts)
        v = np.asarray(x, dtype=float)[2:4]
        return a * _largest_scale(v, a, Ts, self.v_max)


def _largest_scale(v: np.ndarray, a: np.ndarray, Ts: float, v_max: float) -> float:
    """The largest lam in [0, 1] with |v + Ts lam a| <= v_max (0 if |v| > v_max already)."""
    w = Ts * a
    aa, bb, cc = float(w @ w), float(2.0 * v @ w), float(v @ v - v_max * v_max)
    if aa + bb + cc <= 0.0:
        return 1.0
    if cc > 0.0 or aa == 0.0:
        return 0.0
    lam = (-bb + np.sqrt(max(bb * bb - 4.0 * aa * cc, 0.0))) / (2.0 * aa)
    return float(min(max(lam, 0.0), 1.0)) * (1.0 - 1e-12)


VEHICLES: tuple[type[VehicleModel], ...] = (UnicycleLag, UnicycleLag3D, DoubleIntegrator)
