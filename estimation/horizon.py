"""The radar horizon of the standard 4/3-Earth model, and the smooth visibility weight the planner uses.

A radar at height ``h_uav`` sees a target of height ``h_target`` (both m) up to the ground distance
(along the sea surface)::

    d_max = 4.12 (sqrt(h_uav) + sqrt(h_target)) km

(refraction makes the Earth look 4/3 times larger than it is). A target of height 0 is visible from
113 km only above about 750 m. Beyond ``d_max`` the sensor gives nothing.

The planner cannot use that step function: its gradient with respect to the altitude is zero
everywhere, so a UAV below the horizon would never learn that climbing helps. It multiplies the
predicted information by the smooth weight ``0.5 (1 - tanh((d - d_max) / width))`` instead
(1 well inside the horizon, 1/2 on it, about ``exp(-2 (d - d_max) / width)`` beyond it).

Every function works on numpy values and CasADi symbols (:mod:`estimation.mathns`).
"""
from __future__ import annotations

import numpy as np

from .mathns import namespace

HORIZON_M_PER_SQRT_M = 4120.0
"""m of horizon distance per sqrt(m) of height: 4.12 km / sqrt(m), the 4/3-Earth radius model."""


def horizon_distance(h_uav, h_target=0.0):
    """``d_max = 4.12 (sqrt(h_uav) + sqrt(h_target))`` km, returned in m; heights in m (negative counts as 0)."""
    ns = namespace(h_uav, h_target)
    return HORIZON_M_PER_SQRT_M * (ns.sqrt(ns.fmax(h_uav, 0.0)) + ns.sqrt(ns.fmax(h_target, 0.0)))


def beyond_horizon(ground_distance, h_uav, h_target=0.0) -> np.ndarray:
    """True where the ground distance (m) exceeds ``d_max`` (strictly: on the horizon still counts as seen)."""
    return np.asarray(ground_distance, dtype=float) > horizon_distance(np.asarray(h_uav, dtype=float), h_target)


def visibility_weight(ground_distance, h_uav, h_target, width: float):
    """Smooth visibility ``0.5 (1 - tanh((d - d_max) / width))`` in (0, 1); ``width`` in m (> 0)."""
    ns = namespace(ground_distance, h_uav)
    return 0.5 * (1.0 - ns.tanh((ground_distance - horizon_distance(h_uav, h_target)) / width))
