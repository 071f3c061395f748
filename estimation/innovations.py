"""Per-UAV linearization, validity checks and gating shared by the EIF and the EKF.

Both filters linearize every UAV's measurement at the same prior mean and
make the same accept/reject decision, so the information form and the
covariance form stay algebraically identical.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum
from functools import lru_cache
from typing import Sequence

import numpy as np

from .sensors import SensorModel
from .target_model import POSITION_INDEX


class MeasurementStatus(IntEnum):
    """What the filter did with one UAV's measurement at one step (stored as int8)."""

    USED = 0
    MISSING = 1        #: no measurement (all NaN): dropout or not taken
    NON_FINITE = 2     #: partly NaN or infinite values: skipped, never fused
    GATED = 3          #: rejected by the innovation gate (outlier)
    TOO_CLOSE = 4      #: predicted range below the sensor's ``min_range``
    BEYOND_HORIZON = 5  #: 3-D runs: the target was beyond the radar horizon, nothing was measured


@dataclass(frozen=True)
class Linearized:
    """One accepted measurement, linearized at the prior mean.

    ``rows`` and ``R_inverse_rows`` carry the same numbers as Python floats for the information
    filter's fusion: ``rows[j] = (H[j, 0], H[j, 2])`` (the only nonzero columns: every sensor
    measures the target's position only) and ``R_inverse_rows[j][l] = R^-1[j, l]``.
    """

    H: np.ndarray          # (dim, 4)
    R: np.ndarray          # (dim, dim)
    innovation: np.ndarray  # (dim,), bearing wrapped
    rows: tuple = ()
    R_inverse_rows: tuple = ()

    @property
    def R_inverse(self) -> np.ndarray:
        """``np.linalg.inv(R)`` (computed once per sensor noise model)."""
        return _inverse_of(self.R.tobytes(), self.R.shape)


@lru_cache(maxsize=64)
def _inverse_of(data: bytes, shape: tuple) -> np.ndarray:
    inv = np.linalg.inv(np.frombuffer(data).reshape(shape))
    inv.setflags(write=False)
    return inv


_CONSTANTS: dict[int, tuple] = {}


def _constants_of(sensors: Sequence[SensorModel]) -> list[tuple]:
    """:func:`_sensor_constants` of every sensor, remembered for the sequence object (the filter
    passes the same tuple at every step; the entry keeps a reference to it, so its id stays unique)."""
    hit = _CONSTANTS.get(id(sensors))
    if hit is not None and hit[0] is sensors:
        return hit[1]
    consts = [_sensor_constants(s) for s in sensors]
    if isinstance(sensors, tuple):
        if len(_CONSTANTS) > 64:
            _CONSTANTS.clear()
        _CONSTANTS[id(sensors)] = (sensors, consts)
    return consts


def _sensor_constants(sensor: SensorModel) -> tuple:
    """(columns, R, dim, R^-1 and R as rows of floats, plain, its min range, has a bearing, index of
    the bearing) of a sensor, computed once per (frozen, hashable) sensor model. ``plain``: the 2-D
    sensor of eq. (6), whose range check (``hypot(target - uav) >= effective_min_range``) and
    residual (bearing wrapped) the linearization evaluates inline on floats."""
    try:
        return _cached_sensor_constants(sensor)
    except TypeError:                     # an unhashable sensor model: no caching
        return _make_sensor_constants(sensor)


@lru_cache(maxsize=64)
def _cached_sensor_constants(sensor: SensorModel) -> tuple:
    return _make_sensor_constants(sensor)


def _make_sensor_constants(sensor: SensorModel) -> tuple:
    R = np.array(sensor.R, dtype=float)
    R.setflags(write=False)
    R_inv = _inverse_of(R.tobytes(), R.shape)
    plain = type(sensor) is SensorModel
    return (list(sensor.columns), R, sensor.dim, tuple(map(tuple, R_inv.tolist())), tuple(map(tuple, R.tolist())),
            plain, sensor.effective_min_range if plain else None, bool(sensor.has_bearing),
            int(sensor.has_range))


def gate_threshold(probability: float | None, dim: int) -> float:
    """Chi-square gate for a ``dim``-dimensional innovation; ``inf`` if gating is off."""
    if probability is None:
        return np.inf
    return _chi2_quantile(float(probability), int(dim))


@lru_cache(maxsize=None)
def _chi2_quantile(probability: float, dim: int) -> float:
    """``scipy.stats.chi2.ppf(probability, dim)``, computed as that function does
    (``2 gammaincinv(dim / 2, probability)``), once per argument pair; scipy.special
    imports in a fraction of the time of scipy.stats."""
    from scipy.special import gammaincinv

    return float(2 * gammaincinv(dim / 2, probability))


def _mahalanobis2(S: np.ndarray, nu: np.ndarray) -> float:
    """``nu^T S^-1 nu`` for the innovation covariance S (dim, dim), dim 1 or 2 in closed form.

    Only compared with the gate threshold, so the closed form (a few flops on Python floats,
    instead of a LAPACK solve with numpy's per-call checks) changes no decision but one that
    sits within round-off of the threshold. A non-finite or not positive-definite S (never for
    a finite prior and R > 0) goes through ``numpy.linalg.solve`` as before, errors included.
    """
    if nu.shape == (2,):
        a, b, c, d = S.ravel().tolist()
        det = a * d - b * c
        if a > 0.0 and det > 0.0 and math.isfinite(det):
            n0, n1 = nu.tolist()
            return (d * n0 * n0 - (b + c) * n0 * n1 + a * n1 * n1) / det
    elif nu.shape == (1,):
        s = float(S[0, 0])
        if s > 0.0 and math.isfinite(s):
            return float(nu[0]) ** 2 / s
    return float(nu @ np.linalg.solve(S, nu))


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
    measurements : (n, 2) columns ``[range (m), bearing (rad)]``; NaN where absent (3-D sensors:
        slant range and azimuth, and (n, 3) with the elevation column).
    uav_positions : (n, 2) UAV positions (m) at the measurement time ((n, 3) ``[x, y, h]`` for 3-D sensors).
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
    if measurements.shape not in ((n, 2), (n, 3)):   # 3 columns: a 3-D sensor's elevation
        raise ValueError(f"measurements must have shape ({n}, 2) or ({n}, 3), got {measurements.shape}")
    status = np.zeros(n, dtype=np.int8)
    accepted: list[Linearized] = []
    # Python floats throughout: a few flops per UAV, without numpy's per-call cost on 2-vectors;
    # sqrt and atan2 are those of the sensor's own formulas (numpy's, on float arguments)
    mean = np.asarray(prior_mean, dtype=float)
    tx, ty = float(mean[POSITION_INDEX[0]]), float(mean[POSITION_INDEX[1]])
    target_pos = None
    P = np.asarray(prior_covariance, dtype=float)
    pxx, pxy, pyy = float(P[0, 0]), 0.5 * (float(P[0, 2]) + float(P[2, 0])), float(P[2, 2])
    zero = 0.0 * tx
    rows_z = measurements.tolist()
    rows_u = uav_positions.tolist()
    for i, (sensor, consts) in enumerate(zip(sensors, _constants_of(sensors))):
        columns, R, dim, R_inv, R_rows, plain, min_range, has_bearing, bearing_at = consts
        zi = rows_z[i]
        z = [zi[c] for c in columns]
        if all(v != v for v in z):                     # all NaN
            status[i] = MeasurementStatus.MISSING
            continue
        if not all(math.isfinite(v) for v in z):
            status[i] = MeasurementStatus.NON_FINITE
            continue
        up = rows_u[i]                                 # (x, y) or, for a 3-D sensor, (x, y, h)
        if plain:
            ok = math.hypot(tx - up[0], ty - up[1]) >= min_range
        else:
            if target_pos is None:
                target_pos = mean[list(POSITION_INDEX)]
            ok = bool(sensor.in_range(target_pos, uav_positions[i]))
        if not ok:
            status[i] = MeasurementStatus.TOO_CLOSE
            continue
        # = sensor.jacobian_target(prior_mean, uav) and sensor.measure(target_pos, uav), from the
        # sensor's own component formulas without the generic stacking
        rows = tuple((float(a), float(b)) for a, b in sensor.jacobian_rows(tx, ty, *up))
        pred = [float(v) for v in sensor.predict_components(tx, ty, *up)]
        if plain:
            nu = [zj - pj for zj, pj in zip(z, pred)]
            if has_bearing:                            # = sensor.residual: wrap_angle's formula, on a float
                nu[bearing_at] = (nu[bearing_at] + math.pi) % (2.0 * math.pi) - math.pi
        else:
            nu = sensor.residual(np.array(z), np.array(pred)).tolist()
        if gate_probability is not None:
            # S = H P H^T + R on the position block of P (H has no velocity columns)
            hp = [(a * pxx + b * pxy, a * pxy + b * pyy) for a, b in rows]
            S = np.array([[hp[j][0] * rows[l][0] + hp[j][1] * rows[l][1] + R_rows[j][l] for l in range(dim)]
                          for j in range(dim)])
            if not _mahalanobis2(S, np.array(nu)) <= gate_threshold(gate_probability, dim):
                status[i] = MeasurementStatus.GATED
                continue
        H = np.array([[a, zero, b, zero] for a, b in rows], dtype=float)
        accepted.append(Linearized(H=H, R=R, innovation=np.array(nu), rows=rows, R_inverse_rows=R_inv))
    return accepted, status
