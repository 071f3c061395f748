"""Per-UAV linearization, validity checks and gating shared by the EIF and the EKF.

Both filters linearize every UAV's measurement at the same prior mean and
make the same accept/reject decision, so the information form and the
covariance form stay algebraically identical.
"""
from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum
from typing import Sequence

import numpy as np
from scipy.stats import chi2

from uavtrack.estimation.sensors import SensorModel
from uavtrack.estimation.target_model import POSITION_INDEX


class MeasurementStatus(IntEnum):
    """What the filter did with one UAV's measurement at one step (stored as int8)."""

    USED = 0
    MISSING = 1        #: no measurement (all NaN): dropout or not taken
    NON_FINITE = 2     #: partly NaN or infinite values: skipped, never fused
    GATED = 3          #: rejected by the innovation gate (outlier)
    TOO_CLOSE = 4      #: predicted range below the sensor's ``min_range``


@dataclass(frozen=True)
class Linearized:
    """One accepted measurement, linearized at the prior mean."""

    H: np.ndarray          # (dim, 4)
    R: np.ndarray          # (dim, dim)
    innovation: np.ndarray  # (dim,), bearing wrapped


def gate_threshold(probability: float | None, dim: int) -> float:
    """Chi-square gate for a ``dim``-dimensional innovation; ``inf`` if gating is off."""
    if probability is None:
        return np.inf
    return float(chi2.ppf(probability, dim))


def linearize_measurements(
    sensors: Sequence[SensorModel],
    measurements: np.ndarray,
    uav_positions: np.ndarray,
    prior_mean: np.ndarray,
    prior_covariance: np.ndarray,
    gate_probability: float | None,
) -> tuple[list[Linearized], np.ndarray]:
    """Check, linearize and gate every UAV's measurement.

    Parameters
    ----------
    measurements : (n, 2) columns ``[range (m), bearing (rad)]``; NaN where absent.
    uav_positions : (n, 2) UAV positions (m) at the measurement time.
    prior_mean, prior_covariance : predicted target estimate, (4,), (4, 4).
    gate_probability : chi-square gate probability (e.g. 0.9999) or None for no gate.

    Returns
    -------
    accepted : list of :class:`Linearized` for the measurements to fuse.
    status : (n,) int8 array of :class:`MeasurementStatus` codes.
    """
    measurements = np.asarray(measurements, dtype=float)
    uav_positions = np.asarray(uav_positions, dtype=float)
    n = len(sensors)
    if measurements.shape != (n, 2):
        raise ValueError(f"measurements must have shape ({n}, 2), got {measurements.shape}")
    status = np.zeros(n, dtype=np.int8)
    accepted: list[Linearized] = []
    target_pos = prior_mean[list(POSITION_INDEX)]
    for i, sensor in enumerate(sensors):
        z = measurements[i, list(sensor.columns)]
        if np.all(np.isnan(z)):
            status[i] = MeasurementStatus.MISSING
            continue
        if not np.all(np.isfinite(z)):
            status[i] = MeasurementStatus.NON_FINITE
            continue
        if not sensor.in_range(target_pos, uav_positions[i]):
            status[i] = MeasurementStatus.TOO_CLOSE
            continue
        H = sensor.jacobian_target(prior_mean, uav_positions[i])
        nu = sensor.residual(z, sensor.measure(target_pos, uav_positions[i]))
        R = sensor.R
        if gate_probability is not None:
            S = H @ prior_covariance @ H.T + R
            d2 = float(nu @ np.linalg.solve(S, nu))
            if not d2 <= gate_threshold(gate_probability, sensor.dim):
                status[i] = MeasurementStatus.GATED
                continue
        accepted.append(Linearized(H=H, R=R, innovation=nu))
    return accepted, status
