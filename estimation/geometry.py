"""Angles: wrapping, lines of sight and the angles between them (the paper's geometry figures).

Every angle helper of the toolkit lives here, so a fix lands everywhere.
"""
from __future__ import annotations

import casadi as ca
import numpy as np

from .mathns import is_symbolic


def wrap_angle(angle):
    """Wrap angles (rad) to [-pi, pi); NaN stays NaN. Works on numpy values and CasADi symbols."""
    if is_symbolic(angle):
        return ca.atan2(ca.sin(angle), ca.cos(angle))
    return (np.asarray(angle, dtype=float) + np.pi) % (2.0 * np.pi) - np.pi


def unsigned_angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle between 2-D vectors ``a`` and ``b`` (..., 2), in [0, pi] rad (broadcasting)."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    cross = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    dot = np.sum(a * b, axis=-1)
    return np.arctan2(np.abs(cross), dot)


def line_of_sight_bearings(uav_xy: np.ndarray, target_xy: np.ndarray) -> np.ndarray:
    """Bearing (rad, in (-pi, pi]) of every UAV seen from the target: (..., n, 2), (..., 2) -> (..., n)."""
    d = np.asarray(uav_xy, dtype=float) - np.asarray(target_xy, dtype=float)[..., None, :]
    return np.arctan2(d[..., 1], d[..., 0])


def los_angle(uav_a: np.ndarray, uav_b: np.ndarray, target_xy: np.ndarray) -> np.ndarray:
    """Angle (rad, in [0, pi]) at the target between the lines of sight to two UAVs; positions (..., 2) m."""
    t = np.asarray(target_xy, dtype=float)
    return unsigned_angle(np.asarray(uav_a, dtype=float) - t, np.asarray(uav_b, dtype=float) - t)


def pairwise_los_angles(uav_xy: np.ndarray, target_xy: np.ndarray) -> np.ndarray:
    """Angles (rad) at the target between every pair of UAVs: (..., n, 2), (..., 2) -> (..., n (n-1) / 2).

    Pairs in ``itertools.combinations`` order: (1, 2), (1, 3), ..., (2, 3), ...
    """
    d = np.asarray(uav_xy, dtype=float) - np.asarray(target_xy, dtype=float)[..., None, :]
    i, j = np.triu_indices(d.shape[-2], k=1)
    return unsigned_angle(d[..., i, :], d[..., j, :])


def los_angles_to_first(uav_xy: np.ndarray, target_xy: np.ndarray) -> np.ndarray:
    """Angles (rad) at the target between UAV 1 and each other UAV: (..., n, 2), (..., 2) -> (..., n - 1).

    The angle the paper reports: about 90 deg for two UAVs, 60 and 120 deg for three.
    """
    d = np.asarray(uav_xy, dtype=float) - np.asarray(target_xy, dtype=float)[..., None, :]
    return unsigned_angle(d[..., :1, :], d[..., 1:, :])
