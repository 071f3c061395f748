"""Nearly-constant-velocity target model, paper eq. (4)-(5).

State ordering is ``[x, vx, y, vy]`` (m, m/s, m, m/s), as in the paper.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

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
        """Transition matrix (4, 4), eq. (4) (a new array per access)."""
        return self._F.copy()

    @property
    def G(self) -> np.ndarray:
        """Noise gain (4, 2), eq. (5) (a new array per access)."""
        return self._G.copy()

    @property
    def Q(self) -> np.ndarray:
        """Process-noise covariance (4, 4), eq. (5) (a new array per access)."""
        return process_noise(self.Ts, self.q)

    @cached_property
    def _F(self) -> np.ndarray:
        F = transition_matrix(self.Ts)
        F.setflags(write=False)
        return F

    @cached_property
    def _G(self) -> np.ndarray:
        G = noise_gain(self.Ts)
        G.setflags(write=False)
        return G

    def step(self, state: np.ndarray, accel_noise: np.ndarray | None = None) -> np.ndarray:
        """Advance ``state`` (4,) by one sample; ``accel_noise`` is w(k), shape (2,)."""
        nxt = self._F @ np.asarray(state, dtype=float)
        if accel_noise is not None:
            nxt = nxt + self._G @ np.asarray(accel_noise, dtype=float)
        return nxt
