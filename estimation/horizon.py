"""The radar horizon of the curved Earth (:mod:`estimation.earth`), and the smooth visibility weight
the planner uses.

A radar at height ``h_uav`` sees a target of height ``h_target`` (both m) up to the ground distance
(along the sea surface) at which the straight ray over the sphere of effective radius
``R_e = k R`` grazes it, from both ends::

    d_max = g(h_uav) + g(h_target),   g(h) = R_e atan(sqrt(h (2 R_e + h)) / R_e) ~ sqrt(2 R_e h)

For the standard refraction factor k = 4/3 that is about 4.12 km per sqrt(m) of each height: a
target of height 0 is visible from 113 km only above about 750 m. Beyond ``d_max`` the sensor
gives nothing. It is the same sphere on which :mod:`estimation.earth` computes slant range and
elevation: on the horizon the line of sight grazes the sea at the target.

The planner cannot use that step function: its gradient with respect to the altitude is zero
everywhere, so a UAV below the horizon would never learn that climbing helps. It multiplies the
predicted information by the smooth weight ``0.5 (1 - tanh((d - d_max) / width))`` instead
(1 well inside the horizon, 1/2 on it, about ``exp(-2 (d - d_max) / width)`` beyond it).

Every function works on numpy values and CasADi symbols (:mod:`estimation.mathns`).
"""
from __future__ import annotations

import numpy as np

from .earth import EARTH_RADIUS_M, STANDARD_REFRACTION, grazing_distance
from .mathns import namespace

STANDARD_RADIUS_M = STANDARD_REFRACTION * EARTH_RADIUS_M
"""m, the effective Earth radius k R of the standard atmosphere (k = 4/3)."""


def horizon_distance(h_uav, h_target=0.0, radius: float = STANDARD_RADIUS_M):
    """``d_max`` (m) for heights in m (negative counts as 0) over the sphere of effective radius ``radius`` (m)."""
    return grazing_distance(h_uav, radius) + grazing_distance(h_target, radius)


def horizon_height(ground_distance, radius: float = STANDARD_RADIUS_M):
    """m, the lowest height from which a target at sea level ``ground_distance`` (m) away is on the horizon."""
    ns = namespace(ground_distance)
    theta = ground_distance / radius
    return radius * (1.0 / ns.cos(theta) - 1.0)


def beyond_horizon(ground_distance, h_uav, h_target=0.0, radius: float = STANDARD_RADIUS_M) -> np.ndarray:
    """True where the ground distance (m) exceeds ``d_max`` (strictly: on the horizon still counts as seen)."""
    return np.asarray(ground_distance, dtype=float) > horizon_distance(np.asarray(h_uav, dtype=float), h_target,
                                                                       radius)


def visibility_weight(ground_distance, h_uav, h_target, width: float, radius: float = STANDARD_RADIUS_M):
    """Smooth visibility ``0.5 (1 - tanh((d - d_max) / width))`` in (0, 1); ``width`` in m (> 0)."""
    ns = namespace(ground_distance, h_uav)
    return 0.5 * (1.0 - ns.tanh((ground_distance - horizon_distance(h_uav, h_target, radius)) / width))
