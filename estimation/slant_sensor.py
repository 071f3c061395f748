"""The 3-D sensor: slant range, azimuth and (optionally) elevation to a target on the sea surface.

A UAV at ``(ux, uy, h)`` observes a target at ``(tx, ty)`` on the sea surface (m). With
``dx = tx - ux``, ``dy = ty - uy`` and the ground range ``rho = hypot(dx, dy)``, the geometry of
:mod:`estimation.earth` (a sphere of radius ``k R``, or the flat Earth as an option) gives:

* slant range ``s`` (m)                         -- the planar sensor's "range" column
* azimuth     ``atan2(dy, dx)`` (rad)           -- its "bearing" column, eq. (6) unchanged
* elevation   ``atan2(-b, a)`` (rad, <= 0)      -- optional third column, the depression of the line of sight

Information about the ground position (eq. 9), per component, with unit vectors ``e`` along the
ground line of sight and ``n`` across it::

    slant range:  (ds/drho)^2 / sigma_r^2              e e^T     (flat: ds/drho = rho / s)
    azimuth:      1 / (sigma_b^2 rho^2)                 n n^T
    elevation:    (del/drho)^2 / sigma_e^2             e e^T     (flat: del/drho = h / s^2)

Beyond the radar horizon of the same sphere (:mod:`estimation.horizon`) nothing is measured.

The formulas are written once on scalar components and serve numpy and CasADi alike
(:mod:`estimation.mathns`); :class:`SlantSensor` offers the interface the filters use
(``columns``, ``R``, ``dim``, ``in_range``, ``predict_components``, ``jacobian_rows``,
``residual``), with the UAV altitude as a fifth component after ``tx, ty, ux, uy``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pydantic import Field, model_validator

from typing import Literal

from ..core.settings import Settings, invalid
from .earth import STANDARD_REFRACTION, effective_radius, gains_per_metre, line_of_sight, sphere_radius
from .earth import elevation as elevation_angle
from .geometry import wrap_angle
from .horizon import beyond_horizon, horizon_distance, visibility_weight
from .mathns import components, namespace
from .sensors import RANGE_FLOOR, SensorModel


class EarthSettings(Settings):
    """The geometry a sensor seen from altitude measures on: declared once, for the ``[three_d]``
    table and the :class:`~uavtrack.ocp.models.sensors.SlantRadar` model alike."""

    earth: Literal["curved", "flat"] = Field(
        "curved", description="geometry of slant range and elevation: a sphere of radius k R (curved) or a "
                              "plane (flat; the horizon stays the sphere's)")
    refraction_k: float = Field(STANDARD_REFRACTION, description="refraction factor k > 0: the sea is a sphere "
                                                                 "of radius k x 6371 km (4/3: standard atmosphere)")

    @model_validator(mode="after")
    def _refraction_factor_is_positive(self):
        if not (math.isfinite(self.refraction_k) and self.refraction_k > 0):
            raise invalid("refraction_k", self.refraction_k,
                          "must be a finite number > 0 (4/3 for the standard atmosphere, 1 for no refraction)")
        return self


class SlantSettings(EarthSettings):
    """The sensor part of the scenario's ``[three_d]`` table."""

    elevation: bool = Field(False, description="the sensor also measures the elevation of the line of sight")
    sigma_elevation_deg: float | None = Field(
        None, gt=0, lt=90, description="deg, standard deviation of the elevation noise (only with elevation = "
                                       "true; default: the sensor's sigma_bearing_deg)")
    target_height: float = Field(0.0, ge=0, description="m, height of the target's radar reflection, for the "
                                                        "horizon only (the geometry puts the target at z = 0)")
    horizon: bool = Field(True, description="no measurement beyond the radar horizon of the k R sphere "
                                            "(about 4.12 (sqrt(h) + sqrt(target_height)) km for k = 4/3)")
    @model_validator(mode="after")
    def _elevation_sigma_needs_elevation(self):
        if self.sigma_elevation_deg is not None and not self.elevation:
            raise invalid("sigma_elevation_deg", self.sigma_elevation_deg,
                          "given without the elevation component; set elevation = true or remove it")
        return self


def _geometry(tx, ty, ux, uy, uh):
    ns = namespace(tx, ty, ux, uy, uh)
    dx = tx - ux
    dy = ty - uy
    return ns, dx, dy, dx * dx + dy * dy


@dataclass(frozen=True)
class SlantSensor:
    """One UAV's 3-D sensor: the planar ``base`` model (kind, sigmas, min_range) seen from altitude.

    elevation : measure the elevation as a third component.
    sigma_elevation : its standard deviation (rad; default 0.3 deg).
    target_height : m, for the horizon only (default 0: at sea level).
    horizon : apply the radar horizon.
    earth : ``"curved"`` (default) or ``"flat"``: the geometry of slant range and elevation.
    refraction_k : the refraction factor k (> 0); the sea is a sphere of radius k R.
    """

    base: SensorModel
    elevation: bool = False
    sigma_elevation: float = math.radians(0.3)
    target_height: float = 0.0
    horizon: bool = True
    earth: str = "curved"
    refraction_k: float = STANDARD_REFRACTION

    def __post_init__(self):
        effective_radius(self.refraction_k, self.earth)       # one line on a bad k or Earth

    @classmethod
    def build(cls, base: SensorModel, settings: SlantSettings) -> "SlantSensor":
        sigma = settings.sigma_elevation_deg if settings.sigma_elevation_deg is not None else base.sigma_bearing_deg
        return cls(base=base, elevation=settings.elevation, sigma_elevation=math.radians(sigma),
                   target_height=settings.target_height, horizon=settings.horizon, earth=settings.earth,
                   refraction_k=settings.refraction_k)

    @property
    def radius(self) -> float | None:
        """m, the radius of the sphere slant range and elevation are computed on (None: flat)."""
        return effective_radius(self.refraction_k, self.earth)

    @property
    def horizon_radius(self) -> float:
        """m, the radius of the sphere whose horizon bounds what is seen (``k R`` for either Earth)."""
        return sphere_radius(self.refraction_k)

    # ------------------------------------------------------------------ layout
    @property
    def has_range(self) -> bool:
        return self.base.has_range

    @property
    def has_bearing(self) -> bool:
        return self.base.has_bearing

    @property
    def dim(self) -> int:
        """Length of one measurement vector: the planar sensor's, plus one with elevation."""
        return self.base.dim + int(self.elevation)

    @property
    def columns(self) -> tuple[int, ...]:
        """Which of the columns ``(slant range, azimuth, elevation)`` this sensor fills."""
        return self.base.columns + ((2,) if self.elevation else ())

    @property
    def R(self) -> np.ndarray:
        """Measurement noise covariance, shape (dim, dim)."""
        var = list(np.diag(self.base.R))
        if self.elevation:
            var.append(self.sigma_elevation**2)
        return np.diag(var)

    @property
    def effective_min_range(self) -> float:
        return self.base.effective_min_range

    @property
    def planning_min_range(self) -> float:
        return self.base.planning_min_range

    # ------------------------------------------------------------ generic core
    def predict_components(self, tx, ty, ux, uy, uh=0.0) -> list:
        """Noise-free measurement as a list of components (slant range, azimuth, elevation as configured)."""
        ns, dx, dy, rho2 = _geometry(tx, ty, ux, uy, uh)
        out = []
        if self.has_range:
            out.append(line_of_sight(rho2, uh, self.radius)[0])
        if self.has_bearing:
            out.append(ns.atan2(dy, dx))
        if self.elevation:
            out.append(elevation_angle(rho2, uh, self.radius))
        return out

    def jacobian_rows(self, tx, ty, ux, uy, uh=0.0) -> list[list]:
        """Rows of dh/d(tx, ty): ``dim`` rows of 2 components (the UAV's horizontal Jacobian is the negative)."""
        ns, dx, dy, rho2 = _geometry(tx, ty, ux, uy, uh)
        g_range, g_elev = gains_per_metre(rho2, uh, self.radius)
        rows = []
        if self.has_range:
            rows.append([g_range * dx, g_range * dy])
        if self.has_bearing:
            rows.append([-dy / rho2, dx / rho2])
        if self.elevation:
            rows.append([g_elev * dx, g_elev * dy])
        return rows

    def position_information(self, tx, ty, ux, uy, uh=0.0) -> tuple:
        """Position block ``(Ixx, Ixy, Iyy)`` of ``H^T R^-1 H`` (eq. 9) at altitude ``uh``.

        The ground range is floored at ``planning_min_range`` (as the planar sensor's), so the
        expression stays finite when a predicted UAV passes over the target.
        """
        ns, dx, dy, rho2 = _geometry(tx, ty, ux, uy, uh)
        rho2 = ns.fmax(rho2, self.planning_min_range**2)
        g_range, g_elev = gains_per_metre(rho2, uh, self.radius)
        ixx = ixy = iyy = 0.0
        if self.has_range:
            a = g_range * g_range / self.base.sigma_range**2
            ixx, ixy, iyy = ixx + a * dx * dx, ixy + a * dx * dy, iyy + a * dy * dy
        if self.has_bearing:
            b = 1.0 / (self.base.sigma_bearing**2 * rho2 * rho2)
            ixx, ixy, iyy = ixx + b * dy * dy, ixy - b * dx * dy, iyy + b * dx * dx
        if self.elevation:
            c = g_elev * g_elev / self.sigma_elevation**2
            ixx, ixy, iyy = ixx + c * dx * dx, ixy + c * dx * dy, iyy + c * dy * dy
        return ixx, ixy, iyy

    def planning_information(self, tx, ty, ux, uy, uh, width: float) -> tuple:
        """:meth:`position_information` times the smooth visibility weight (:mod:`estimation.horizon`).

        ``width`` (m) sets how sharply the weight falls at the horizon; without the horizon rule
        the weight is 1.
        """
        info = self.position_information(tx, ty, ux, uy, uh)
        if not self.horizon:
            return info
        ns, dx, dy, rho2 = _geometry(tx, ty, ux, uy, uh)
        rho = ns.sqrt(ns.fmax(rho2, self.planning_min_range**2))
        w = visibility_weight(rho, uh, self.target_height, width, self.horizon_radius)
        return tuple(w * v for v in info)

    # ----------------------------------------------------------- numpy helpers
    @staticmethod
    def _uav_components(uav_pos):
        u = np.asarray(uav_pos, dtype=float)
        if u.shape[-1] == 2:
            return [u[..., 0], u[..., 1], 0.0 * u[..., 0]]
        return components(u, 3)

    def measure(self, target_pos, uav_pos) -> np.ndarray:
        """h(target, uav): target_pos (..., 2), uav_pos (..., 3) ``[x, y, h]`` -> (..., dim)."""
        tx, ty = components(target_pos, 2)
        ux, uy, uh = self._uav_components(uav_pos)
        return namespace(tx, ux).stack(self.predict_components(tx, ty, ux, uy, uh))

    def jacobian_target(self, target_state, uav_pos) -> np.ndarray:
        """H = dh/d(target state [x, vx, y, vy]), shape (..., dim, 4)."""
        tx, _, ty, _ = components(target_state, 4)
        ux, uy, uh = self._uav_components(uav_pos)
        rows = self.jacobian_rows(tx, ty, ux, uy, uh)
        zero = 0.0 * tx
        return namespace(tx, ux).matrix([[a, zero, b, zero] for a, b in rows])

    def information(self, target_pos, uav_pos) -> np.ndarray:
        """H^T R^-1 H embedded in the 4x4 target state space, shape (..., 4, 4) (no horizon weight)."""
        tx, ty = components(target_pos, 2)
        ux, uy, uh = self._uav_components(uav_pos)
        ixx, ixy, iyy = self.position_information(tx, ty, ux, uy, uh)
        z = 0.0 * (tx + ux)
        return namespace(tx, ux).matrix([[ixx + z, z, ixy + z, z], [z, z, z, z],
                                         [ixy + z, z, iyy + z, z], [z, z, z, z]])

    def residual(self, z, z_pred):
        """Innovation ``z - z_pred`` with the azimuth component wrapped to [-pi, pi)."""
        d = np.asarray(z, dtype=float) - np.asarray(z_pred, dtype=float)
        if self.has_bearing:
            d = d.copy()
            i = int(self.has_range)
            d[..., i] = wrap_angle(d[..., i])
        return d

    def in_range(self, target_pos, uav_pos) -> np.ndarray:
        """True where the slant range is at least ``min_range`` (the horizon is :meth:`visible`)."""
        tx, ty = components(target_pos, 2)
        ux, uy, uh = self._uav_components(uav_pos)
        s = line_of_sight((tx - ux) ** 2 + (ty - uy) ** 2, uh, self.radius)[0]
        return s >= self.effective_min_range

    def horizon_distance(self, h_uav) -> np.ndarray:
        """d_max (m) for a UAV at height ``h_uav`` (m) and this sensor's target height."""
        return horizon_distance(np.asarray(h_uav, dtype=float), self.target_height, self.horizon_radius)

    def visible(self, target_pos, uav_pos) -> np.ndarray:
        """True where the target is within the radar horizon (always, if the horizon rule is off)."""
        tx, ty = components(target_pos, 2)
        ux, uy, uh = self._uav_components(uav_pos)
        if not self.horizon:
            return np.ones(np.shape(tx + ux), dtype=bool)
        return ~beyond_horizon(np.hypot(tx - ux, ty - uy), uh, self.target_height, self.horizon_radius)

    def ground_range_defined(self, target_pos, uav_pos) -> np.ndarray:
        """True where the ground range exceeds ``RANGE_FLOOR`` (the azimuth is defined)."""
        tx, ty = components(target_pos, 2)
        ux, uy, _ = self._uav_components(uav_pos)
        return np.hypot(tx - ux, ty - uy) > RANGE_FLOOR
