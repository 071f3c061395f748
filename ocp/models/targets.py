"""Built-in target motion models: nearly constant velocity (the paper's, eq. 4-5) and a
coordinated turn with the turn rate in the state."""
from __future__ import annotations

import math
from typing import ClassVar

import casadi as ca
import numpy as np
from pydantic import Field

from ...estimation.mathns import components, is_symbolic, namespace
from ...estimation.target_model import TARGET_STATE_LABELS, noise_gain, process_noise, transition_matrix
from .base import TargetMotionModel


class ConstantVelocity(TargetMotionModel):
    """Nearly constant velocity, eq. (4)-(5): state ``[x, vx, y, vy]``, ``x+ = F x + G w``,
    ``w ~ N(0, q I)``; ``q`` is the variance of each component of the white acceleration."""

    model_name: ClassVar[str] = "constant_velocity"
    state_names: ClassVar[tuple[str, ...]] = TARGET_STATE_LABELS
    state_units: ClassVar[tuple[str, ...]] = ("m", "m/s", "m", "m/s")
    linear: ClassVar[bool] = True

    q: float = Field(0.01, gt=0, le=1e4, description="(m/s^2)^2, variance of each acceleration component")

    def transition(self, x, Ts: float):
        if not is_symbolic(x):
            return transition_matrix(Ts) @ np.asarray(x, dtype=float).T if np.ndim(x) == 1 else \
                np.asarray(x, dtype=float) @ transition_matrix(Ts).T          # F x, eq. (5), as the paper's plant
        px, vx, py, vy = components(x, 4)
        return namespace(x).stack([px + Ts * vx, vx, py + Ts * vy, vy])   # F x, eq. (5)

    def process_noise(self, x, Ts: float) -> np.ndarray:
        return process_noise(Ts, self.q)                                   # q G G^T, eq. (5)

    def transition_matrix(self, x, Ts: float) -> np.ndarray:
        return transition_matrix(Ts)

    def position(self, x):
        px, _, py, _ = components(x, 4)
        return namespace(x).stack([px, py])

    def initial_state(self, position, speed: float, heading: float) -> np.ndarray:
        return np.array([position[0], speed * math.cos(heading), position[1], speed * math.sin(heading)])

    def sample_noise(self, x, Ts: float, rng: np.random.Generator) -> np.ndarray:
        """G w with w ~ N(0, q I) (2,): the draw the paper's model makes."""
        return noise_gain(Ts) @ (rng.standard_normal(2) * math.sqrt(self.q))


_SMALL_TURN = 1e-4
"""rad/s: below this turn rate the coordinated turn is evaluated by its Taylor series."""


def _turn_terms(w, Ts: float):
    """``sin(w Ts) / w`` and ``(1 - cos(w Ts)) / w``, smooth through w = 0 (numpy or CasADi)."""
    ns = namespace(w)
    small_a = Ts - w * w * Ts**3 / 6.0
    small_b = w * Ts * Ts / 2.0 - w**3 * Ts**4 / 24.0
    if is_symbolic(w):
        safe = ca.if_else(ca.fabs(w) < _SMALL_TURN, _SMALL_TURN, w)
        small = ca.fabs(w) < _SMALL_TURN
        return (ca.if_else(small, small_a, ns.sin(safe * Ts) / safe),
                ca.if_else(small, small_b, (1.0 - ns.cos(safe * Ts)) / safe))
    w = np.asarray(w, dtype=float)
    small = np.abs(w) < _SMALL_TURN
    safe = np.where(small, _SMALL_TURN, w)
    return (np.where(small, small_a, np.sin(safe * Ts) / safe),
            np.where(small, small_b, (1.0 - np.cos(safe * Ts)) / safe))


class CoordinatedTurn(TargetMotionModel):
    """A ship turning at a nearly constant rate: state ``[x, vx, y, vy, omega]``.

    The velocity turns by ``omega Ts`` per sample and the position follows the arc exactly;
    accelerations ``~ N(0, q)`` per axis enter as in eq. (5), the turn rate drifts by
    ``N(0, q_omega Ts^2)`` per sample. A nonlinear model: the filters linearize it.
    """

    model_name: ClassVar[str] = "coordinated_turn"
    state_names: ClassVar[tuple[str, ...]] = TARGET_STATE_LABELS + ("omega",)
    state_units: ClassVar[tuple[str, ...]] = ("m", "m/s", "m", "m/s", "rad/s")

    q: float = Field(0.01, gt=0, le=1e4, description="(m/s^2)^2, variance of each acceleration component")
    q_omega: float = Field(1e-8, gt=0, le=1.0, description="(rad/s^2)^2, variance of the turn-rate acceleration")
    turn_rate_deg: float = Field(0.0, ge=-30.0, le=30.0, description="deg/s, initial turn rate (+: counter-clockwise)")

    def transition(self, x, Ts: float):
        px, vx, py, vy, w = components(x, 5)
        a, b = _turn_terms(w, Ts)
        c, s = namespace(x).cos(w * Ts), namespace(x).sin(w * Ts)
        return namespace(x).stack([px + a * vx - b * vy, c * vx - s * vy, py + b * vx + a * vy,
                                   s * vx + c * vy, w])

    def process_noise(self, x, Ts: float) -> np.ndarray:
        Q = np.zeros((5, 5))
        Q[:4, :4] = process_noise(Ts, self.q)
        Q[4, 4] = self.q_omega * Ts * Ts
        return Q

    def position(self, x):
        px, _, py, _, _ = components(x, 5)
        return namespace(x).stack([px, py])

    def initial_state(self, position, speed: float, heading: float) -> np.ndarray:
        return np.array([position[0], speed * math.cos(heading), position[1], speed * math.sin(heading),
                         math.radians(self.turn_rate_deg)])


TARGETS: tuple[type[TargetMotionModel], ...] = (ConstantVelocity, CoordinatedTurn)
