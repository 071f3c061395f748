"""UAV kinematics with first-order speed and yaw-rate lags, paper eq. (1)-(3).

State ``[x, y, psi, v, omega]`` (m, m, rad, m/s, rad/s); control
``[u_v, u_omega]`` (m/s, rad/s): the speed and yaw-rate commands to the
autopilot. Written once on components (:mod:`estimation.mathns`), so the
same code steps the numpy plant and builds the CasADi prediction.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from uavtrack.estimation.mathns import components, namespace

UAV_STATE_LABELS = ("x", "y", "psi", "v", "omega")
UAV_STATE_UNITS = ("m", "m", "rad", "m/s", "rad/s")
CONTROL_LABELS = ("u_v", "u_omega")
CONTROL_UNITS = ("m/s", "rad/s")
NX = 5
NU = 2


@dataclass(frozen=True)
class UAVParams:
    """Performance parameters of one UAV (Table 2-3 of the paper).

    v0 : cruise speed (m/s); dv_max : allowed speed-command deviation from v0 (m/s);
    w_max : yaw-rate command limit (rad/s); tau_v, tau_w : autopilot lags (s).
    """

    v0: float = 100.0
    dv_max: float = 10.0
    w_max: float = 0.35
    tau_v: float = 0.5
    tau_w: float = 0.5

    def __post_init__(self):
        for name in ("v0", "dv_max", "w_max", "tau_v", "tau_w"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"UAV {name} = {v!r}: must be a finite number > 0")
        if self.dv_max >= self.v0:
            raise ValueError(f"UAV dv_max = {self.dv_max!r}: must be < v0 = {self.v0!r} (speed stays positive)")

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


def continuous_dynamics(state, control, tau_v: float, tau_w: float):
    """Right-hand side f(x, u) of eq. (1).

    numpy: state (..., 5), control (..., 2) -> (..., 5). CasADi: column vectors.
    """
    _, _, psi, v, w = components(state, NX)
    uv, uw = components(control, NU)
    ns = namespace(state, control)
    return ns.stack([v * ns.cos(psi), v * ns.sin(psi), w,
                     (uv - v) / tau_v, (uw - w) / tau_w])


def euler_step(state, control, Ts: float, tau_v: float, tau_w: float):
    """One Euler step x_{k+1} = x_k + Ts f(x_k, u_k), eq. (3)."""
    return state + Ts * continuous_dynamics(state, control, tau_v, tau_w)


def state_jacobian(state, Ts: float, tau_v: float, tau_w: float) -> np.ndarray:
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
