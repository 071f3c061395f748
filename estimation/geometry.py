"""Line-of-sight geometry shared by the figures and the campaign reports."""
from __future__ import annotations

import numpy as np


def unsigned_angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle between 2-D vectors ``a`` and ``b`` (..., 2), in [0, pi] rad (broadcasting)."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    cross = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    dot = np.sum(a * b, axis=-1)
    return np.arctan2(np.abs(cross), dot)
