"""Extended Kalman filter in covariance form: the reference the EIF is checked against.

All UAV measurements of one step are stacked and linearized at the same
prior mean, exactly like the EIF, so the two are algebraically equivalent.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
from scipy.linalg import block_diag

from .innovations import linearize_measurements
from .linalg import symmetrize
from .sensors import SensorModel
from .target_model import TargetModel


@dataclass(frozen=True)
class MomentEstimate:
    """Target estimate as mean (4,) and covariance (4, 4)."""

    mean: np.ndarray
    covariance: np.ndarray


class ExtendedKalmanFilter:
    """Covariance-form twin of :class:`estimation.eif.ExtendedInformationFilter`."""

    def __init__(self, model: TargetModel, sensors: Sequence[SensorModel],
                 gate_probability: float | None = 0.9999):
        self.model = model
        self.sensors = tuple(sensors)
        self.gate_probability = gate_probability
        self._F = model.F
        self._Q = model.Q

    def predict(self, est: MomentEstimate) -> MomentEstimate:
        F = self._F
        return MomentEstimate(mean=F @ est.mean,
                              covariance=symmetrize(F @ est.covariance @ F.T + self._Q))

    def update(self, est: MomentEstimate, measurements: np.ndarray,
               uav_positions: np.ndarray) -> tuple[MomentEstimate, np.ndarray]:
        accepted, status = linearize_measurements(
            self.sensors, measurements, uav_positions, est.mean,
            est.covariance, self.gate_probability)
        if not accepted:
            return est, status
        H = np.vstack([m.H for m in accepted])
        R = block_diag(*[m.R for m in accepted])
        nu = np.concatenate([m.innovation for m in accepted])
        P = est.covariance
        S = H @ P @ H.T + R
        K = np.linalg.solve(S, H @ P).T
        I_KH = np.eye(4) - K @ H
        P_post = I_KH @ P @ I_KH.T + K @ R @ K.T           # Joseph form
        return MomentEstimate(mean=est.mean + K @ nu, covariance=symmetrize(P_post)), status
