"""Nearly-constant-velocity target model, paper eq. (4)-(5).

State ordering is ``[x, vx, y, vy]`` (m, m/s, m, m/s), as in the paper.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

TARGET_STATE_LABELS = ("x", "vx", "y", "vy")
POSITION_INDEX = (0, 2)
"""Indices of the position components in the target state."""


def transition_matrix(Ts: float) -> np.ndarray:
    """State transition F of eq. (5), shape (4, 4), for sample time ``Ts`` (s)."""
    return np.array([[1.0, Ts, 0.0, 0.0],
                     [0.0, 1.0, 0.0, 0.0],
                     [0.0, 0.0, 1.0, Ts],
                     [0.0, 0.0, 0.0, 1.0]])


def noise_gain(Ts: float) -> np.ndarray:
    """Noise gain G of eq. (5), shape (4, 2)."""
    return np.array([[0.5 * Ts**2, 0.0],
                     [Ts, 0.0],
                     [0.0, 0.5 * Ts**2],
                     [0.0, Ts]])


def process_noise(Ts: float, q: float) -> np.ndarray:
    """Process-noise covariance ``Q = G (q I) G^T`` (shape (4, 4)).

    ``q`` is the variance of each component of the white acceleration noise
    ``w(k)`` of eq. (4), in (m/s^2)^2.
    """
    G = noise_gain(Ts)
    return q * G @ G.T


@dataclass(frozen=True)
class TargetModel:
    """Discrete NCV target model with sample time ``Ts`` (s) and noise ``q`` ((m/s^2)^2)."""

    Ts: float
    q: float

    @property
    def F(self) -> np.ndarray:
        return transition_matrix(self.Ts)

    @property
    def G(self) -> np.ndarray:
        return noise_gain(self.Ts)

    @property
    def Q(self) -> np.ndarray:
        return process_noise(self.Ts, self.q)

    def step(self, state: np.ndarray, accel_noise: np.ndarray | None = None) -> np.ndarray:
        """Advance ``state`` (4,) by one sample; ``accel_noise`` is w(k), shape (2,)."""
        nxt = self.F @ np.asarray(state, dtype=float)
        if accel_noise is not None:
            nxt = nxt + self.G @ np.asarray(accel_noise, dtype=float)
        return nxt
