"""3-D UAV kinematics: the planar model of eq. (1)-(3) plus altitude with a climb-rate lag.

State ``[x, y, psi, v, omega, h, h_dot]`` (m, m, rad, m/s, rad/s, m, m/s); control
``[u_v, u_omega, u_h]`` (m/s, rad/s, m/s). The first five states and two controls are the
planar model of :mod:`ocp.uav_model`, unchanged (``v`` is the horizontal speed); the altitude
follows a climb-rate command through its own first-order lag::

    h'     = h_dot
    h_dot' = (u_h - h_dot) / tau_h,        |u_h| <= climb_max,   h_min <= h <= h_max

Written on components (:mod:`estimation.mathns`), so the same code steps the numpy plant and
builds the CasADi prediction. With ``u_h = 0`` and ``h_dot = 0`` the first five states follow
the planar model bit for bit (the planar step is called, not re-derived).
"""
from __future__ import annotations

import casadi as ca
import numpy as np
from pydantic import Field, model_validator

from ..core.settings import Settings, invalid
from ..estimation.mathns import components, is_symbolic, namespace
from .uav_model import CONTROL_LABELS, NU, NX, UAV_STATE_LABELS, euler_step

ALTITUDE_LABELS = ("h", "h_dot")
ALTITUDE_UNITS = ("m", "m/s")
UAV3D_STATE_LABELS = UAV_STATE_LABELS + ALTITUDE_LABELS
CONTROL3D_LABELS = CONTROL_LABELS + ("u_h",)
NX3 = NX + 2
NU3 = NU + 1


class AltitudeParams(Settings):
    """The altitude channel of every UAV (part of the scenario's ``[three_d]`` table)."""

    climb_max: float = Field(10.0, gt=0, description="m/s, climb-rate command limit: |u_h| <= climb_max")
    tau_h: float = Field(1.0, gt=0, description="s, time constant of the climb-rate autopilot")
    h_min: float = Field(300.0, gt=0, description="m, lowest altitude of the band")
    h_max: float = Field(6000.0, gt=0, description="m, highest altitude of the band")

    @model_validator(mode="after")
    def _band_is_an_interval(self):
        if not self.h_min < self.h_max:
            raise invalid("h_min", self.h_min, f"must be < h_max = {self.h_max!r} (the altitude band [h_min, h_max])")
        return self


def altitude_dynamics(altitude, climb_cmd, tau_h: float):
    """Right-hand side of the altitude channel: altitude ``[h, h_dot]``, command ``u_h`` -> ``[h_dot, h_dot']``.

    numpy: altitude (..., 2), climb_cmd (...) -> (..., 2). CasADi: a 2-vector and a scalar.
    """
    _, hd = components(altitude, 2)
    ns = namespace(altitude, climb_cmd)
    return ns.stack([hd, (climb_cmd - hd) / tau_h])


def altitude_step(altitude, climb_cmd, Ts: float, tau_h: float):
    """One Euler step of the altitude channel (the analogue of eq. 3)."""
    return altitude + Ts * altitude_dynamics(altitude, climb_cmd, tau_h)


def euler_step_3d(state, control, Ts: float, tau_v: float, tau_w: float, tau_h: float):
    """One Euler step of the 3-D model: state (..., 7), control (..., 3) -> (..., 7) (CasADi: column vectors)."""
    if is_symbolic(state, control):
        state, control = ca.vertcat(state), ca.vertcat(control)
        planar = euler_step(state[0:NX], control[0:NU], Ts, tau_v, tau_w)   # eq. (3)
        return ca.vertcat(planar, altitude_step(state[NX:NX3], control[NU], Ts, tau_h))
    state = np.asarray(state, dtype=float)
    control = np.asarray(control, dtype=float)
    planar = euler_step(state[..., :NX], control[..., :NU], Ts, tau_v, tau_w)   # eq. (3)
    return np.concatenate([planar, altitude_step(state[..., NX:NX3], control[..., NU], Ts, tau_h)], axis=-1)
