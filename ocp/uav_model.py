"""UAV kinematics with first-order speed and yaw-rate lags, paper eq. (1)-(3).

State ``[x, y, psi, v, omega]`` (m, m, rad, m/s, rad/s); control
``[u_v, u_omega]`` (m/s, rad/s): the speed and yaw-rate commands to the
autopilot. Written once on components (:mod:`estimation.mathns`), so the
same code steps the numpy plant and builds the CasADi prediction.
"""
from __future__ import annotations

from typing import Any

import numpy as np
from pydantic import Field, model_validator

from ..core.settings import Settings, invalid
from ..estimation.mathns import components, namespace

Values = Any
"""Floats or numpy arrays, or CasADi symbols: the model is written once for both (:mod:`estimation.mathns`)."""

UAV_STATE_LABELS = ("x", "y", "psi", "v", "omega")
UAV_STATE_UNITS = ("m", "m", "rad", "m/s", "rad/s")
CONTROL_LABELS = ("u_v", "u_omega")
CONTROL_UNITS = ("m/s", "rad/s")
NX = 5
NU = 2


class UAVParams(Settings):
    """Performance of one UAV (the scenario's ``[fleet]`` table; paper Tables 2-3)."""

    v0: float = Field(100.0, gt=0, description="m/s, cruise speed")
    dv_max: float = Field(10.0, gt=0, description="m/s, largest speed-command deviation from v0: |u_v - v0| <= dv_max")
    w_max: float = Field(0.35, gt=0, description="rad/s, yaw-rate command limit: |u_omega| <= w_max")
    tau_v: float = Field(0.5, gt=0, description="s, time constant of the speed autopilot")
    tau_w: float = Field(0.5, gt=0, description="s, time constant of the yaw-rate autopilot")

    @model_validator(mode="after")
    def _speed_stays_positive(self):
        if self.dv_max >= self.v0:
            raise invalid("dv_max", self.dv_max,
                          f"must be < v0 = {self.v0!r} (the slowest commanded speed must stay positive)")
        return self

    @property
    def control_lower(self) -> np.ndarray:
        """Lower control bounds of eq. (2), shape (2,)."""
        return np.array([self.v0 - self.dv_max, -self.w_max])

    @property
    def control_upper(self) -> np.ndarray:
        """Upper control bounds of eq. (2), shape (2,)."""
        return np.array([self.v0 + self.dv_max, self.w_max])

    @property
    def cruise_control(self) -> np.ndarray:
        """``[v0, 0]``: hold speed, fly straight."""
        return np.array([self.v0, 0.0])


def fleet_bounds(uavs) -> tuple[np.ndarray, np.ndarray]:
    """The (n, 2) lower and upper command bounds of eq. (2) of a fleet (a sequence of :class:`UAVParams`)."""
    return np.array([u.control_lower for u in uavs]), np.array([u.control_upper for u in uavs])


def continuous_dynamics(state: Values, control: Values, tau_v: Values, tau_w: Values) -> Values:
    """Right-hand side f(x, u) of eq. (1).

    numpy: state (..., 5), control (..., 2) -> (..., 5). CasADi: column vectors.
    """
    _, _, psi, v, w = components(state, NX)
    uv, uw = components(control, NU)
    ns = namespace(state, control)
    return ns.stack([v * ns.cos(psi), v * ns.sin(psi), w,
                     (uv - v) / tau_v, (uw - w) / tau_w])


def euler_step(state: Values, control: Values, Ts: Values, tau_v: Values, tau_w: Values) -> Values:
    """One Euler step x_{k+1} = x_k + Ts f(x_k, u_k), eq. (3)."""
    return state + Ts * continuous_dynamics(state, control, tau_v, tau_w)


FIRST_STEERED_SAMPLE = 3
"""The first sample after the current one whose UAV position the yaw-rate command moves.

Under eq. (3) the position at sample 1 follows from the current state alone, the one at
sample 2 from the state and the speed command (v_1), and the yaw-rate command first turns the
heading that sample 3's position is stepped with (psi_2 = psi_1 + Ts omega_1). Position
constraints of the NMPC (standoff, separation) start here."""


def state_jacobian(state: np.ndarray, Ts: float, tau_v: float | np.ndarray, tau_w: float | np.ndarray) -> np.ndarray:
    """d f_d / d x of the Euler step (the matrix after eq. 33), shape (..., 5, 5)."""
    _, _, psi, v, _ = components(state, NX)
    ns = namespace(state)
    z, o = 0.0 * psi, 1.0 + 0.0 * psi
    return ns.matrix([
        [o, z, -Ts * v * ns.sin(psi), Ts * ns.cos(psi), z],
        [z, o, Ts * v * ns.cos(psi), Ts * ns.sin(psi), z],
        [z, z, o, z, Ts + z],
        [z, z, z, o - Ts / tau_v, z],
        [z, z, z, z, o - Ts / tau_w],
    ])


def control_jacobian(Ts: float, tau_v: float, tau_w: float) -> np.ndarray:
    """d f_d / d u of the Euler step, eq. (37), shape (5, 2)."""
    B = np.zeros((NX, NU))
    B[3, 0] = Ts / tau_v
    B[4, 1] = Ts / tau_w
    return B


def saturate(control, lower, upper) -> np.ndarray:
    """Clip controls to the actuator bounds of eq. (2) (numpy, broadcasting)."""
    return np.minimum(np.maximum(np.asarray(control, dtype=float), lower), upper)
