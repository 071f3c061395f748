"""Built-in sensor models: range and bearing (eq. 6) alone or together, slant range with azimuth
and elevation from altitude, and a camera with a field of view.

Each is a :class:`~uavtrack.ocp.models.base.SensorModel`. A sensor's components are declared
as data (``measurement_names``, ``angles``) and built from one table of component formulas, so
a range-only and a bearing-only sensor differ by their declarations, not by branches.
"""
from __future__ import annotations

import abc
import math
from typing import ClassVar

import numpy as np
from pydantic import Field, model_validator


from ...core.settings import invalid
from ...estimation.earth import effective_radius, elevation, slant_range, sphere_radius
from ...estimation.horizon import horizon_distance, visibility_weight
from ...estimation.mathns import components, namespace
from ...estimation.sensors import PLANNING_RANGE_FLOOR, RANGE_FLOOR
from ...estimation.slant_sensor import EarthSettings
from .base import SensorModel


def _geometry(p, pose):
    tx, ty = components(p, 2)
    ux, uy, uh, psi = components(pose, 4)
    ns = namespace(p, pose)
    dx, dy = tx - ux, ty - uy
    rho2 = dx * dx + dy * dy
    return ns, dx, dy, rho2, uh, psi


COMPONENTS = {
    "range": lambda ns, dx, dy, rho2, uh, radius: ns.sqrt(rho2),                 # m, eq. (6)
    "slant_range": lambda ns, dx, dy, rho2, uh, radius: slant_range(rho2, uh, radius),  # m
    "bearing": lambda ns, dx, dy, rho2, uh, radius: ns.atan2(dy, dx),            # rad, eq. (6)
    "elevation": lambda ns, dx, dy, rho2, uh, radius: elevation(rho2, uh, radius),  # rad, <= 0: a depression
}
"""The measurement components a built-in sensor is made of, from the ground offsets
``dx, dy`` (target minus vehicle, m), ``rho2 = dx^2 + dy^2``, the vehicle's height ``uh`` and the
radius of the Earth the slant geometry uses (:mod:`uavtrack.estimation.earth`; None: flat)."""


class _GeometricSensor(SensorModel):
    """A sensor built from the component formulas, with a minimum range."""

    min_range: float = Field(1.0, ge=0, le=1e6, description="m, no measurement closer than this")

    @abc.abstractmethod
    def _sigmas(self) -> tuple[float, ...]:
        """The standard deviations of the components, in the order of ``measurement_names``."""

    def earth_radius(self) -> float | None:
        """m, the radius of the sphere the slant components are computed on (None: a flat Earth)."""
        return None

    def measure(self, p, pose):
        ns, dx, dy, rho2, uh, _ = _geometry(p, pose)
        radius = self.earth_radius()
        return ns.stack([COMPONENTS[n](ns, dx, dy, rho2, uh, radius) for n in self.measurement_names])

    def noise_covariance(self) -> np.ndarray:
        return np.diag(np.square(self._sigmas()))

    def _distance(self, dx, dy, uh):
        if not self.needs_altitude:
            return np.sqrt(dx * dx + dy * dy)
        return slant_range(dx * dx + dy * dy, uh, self.earth_radius())

    def valid(self, p, pose):
        _, dx, dy, _, uh, _ = _geometry(np.asarray(p, dtype=float), np.asarray(pose, dtype=float))
        return (self._distance(dx, dy, uh) >= max(self.min_range, RANGE_FLOOR)) & (np.hypot(dx, dy) > RANGE_FLOOR)

    def planning_floor(self) -> float:
        return max(self.min_range, PLANNING_RANGE_FLOOR)


class RangeBearing(_GeometricSensor):
    """The paper's sensor, eq. (6): ground range (m) and bearing (rad)."""

    model_name: ClassVar[str] = "range_bearing"
    measurement_names: ClassVar[tuple[str, ...]] = ("range", "bearing")
    measurement_units: ClassVar[tuple[str, ...]] = ("m", "rad")
    angles: ClassVar[tuple[bool, ...]] = (False, True)

    sigma_range: float = Field(20.0, gt=1e-6, le=1e6, description="m, standard deviation of the range noise")
    sigma_bearing_deg: float = Field(0.3, gt=1e-6, lt=180, description="deg, standard deviation of the bearing noise")

    def _sigmas(self):
        return (self.sigma_range, math.radians(self.sigma_bearing_deg))


class Range(_GeometricSensor):
    """Ground range only (m)."""

    model_name: ClassVar[str] = "range"
    measurement_names: ClassVar[tuple[str, ...]] = ("range",)
    measurement_units: ClassVar[tuple[str, ...]] = ("m",)
    angles: ClassVar[tuple[bool, ...]] = (False,)

    sigma_range: float = Field(20.0, gt=1e-6, le=1e6, description="m, standard deviation of the range noise")

    def _sigmas(self):
        return (self.sigma_range,)


class Bearing(_GeometricSensor):
    """Bearing only (rad)."""

    model_name: ClassVar[str] = "bearing"
    measurement_names: ClassVar[tuple[str, ...]] = ("bearing",)
    measurement_units: ClassVar[tuple[str, ...]] = ("rad",)
    angles: ClassVar[tuple[bool, ...]] = (True,)

    sigma_bearing_deg: float = Field(0.3, gt=1e-6, lt=180, description="deg, standard deviation of the bearing noise")

    def _sigmas(self):
        return (math.radians(self.sigma_bearing_deg),)


class SlantRadar(_GeometricSensor, EarthSettings):
    """A radar seen from altitude: slant range (m), azimuth (rad) and, if asked, elevation (rad) on
    the curved Earth of radius k R (:mod:`uavtrack.estimation.earth`; ``earth = "flat"`` as an
    option), nothing beyond that sphere's radar horizon (:mod:`uavtrack.estimation.horizon`)."""

    model_name: ClassVar[str] = "slant_radar"
    measurement_units: ClassVar[tuple[str, ...]] = ("m", "rad", "rad")
    needs_altitude: ClassVar[bool] = True

    sigma_range: float = Field(20.0, gt=1e-6, le=1e6, description="m, standard deviation of the slant-range noise")
    sigma_bearing_deg: float = Field(0.3, gt=1e-6, lt=180, description="deg, standard deviation of the azimuth noise")
    elevation: bool = Field(False, description="also measure the elevation of the line of sight")
    sigma_elevation_deg: float = Field(0.3, gt=1e-6, lt=90, description="deg, standard deviation of the elevation noise")
    horizon: bool = Field(True, description="nothing beyond the radar horizon")
    horizon_width: float = Field(2000.0, gt=0, description="m, width of the planner's smooth horizon weight")
    def earth_radius(self) -> float | None:
        return effective_radius(self.refraction_k, self.earth)

    @property
    def measurement_names(self) -> tuple[str, ...]:   # type: ignore[override]
        return ("slant_range", "bearing") + (("elevation",) if self.elevation else ())

    @property
    def angles(self) -> tuple[bool, ...]:   # type: ignore[override]
        return (False, True) + ((True,) if self.elevation else ())

    def _sigmas(self):
        s = (self.sigma_range, math.radians(self.sigma_bearing_deg))
        return s + ((math.radians(self.sigma_elevation_deg),) if self.elevation else ())

    def valid(self, p, pose):
        ok = super().valid(p, pose)
        if not self.horizon:
            return ok
        _, dx, dy, _, uh, _ = _geometry(np.asarray(p, dtype=float), np.asarray(pose, dtype=float))
        return ok & (np.hypot(dx, dy) <= horizon_distance(uh, 0.0, sphere_radius(self.refraction_k)))

    def visibility(self, p, pose):
        if not self.horizon:
            return 1.0
        ns, dx, dy, rho2, uh, _ = _geometry(p, pose)
        return visibility_weight(ns.sqrt(ns.fmax(rho2, self.planning_floor() ** 2)), uh, 0.0, self.horizon_width,
                                 sphere_radius(self.refraction_k))


class Camera(_GeometricSensor):
    """A camera looking along the vehicle's heading: bearing (rad) and, if asked, elevation
    (rad), only for a target inside the field of view ``|bearing - heading| <= fov/2``."""

    model_name: ClassVar[str] = "camera"
    measurement_units: ClassVar[tuple[str, ...]] = ("rad", "rad")
    needs_heading: ClassVar[bool] = True
    needs_altitude: ClassVar[bool] = True

    fov_deg: float = Field(60.0, description="deg, full width of the field of view, in (0, 360]")
    sigma_bearing_deg: float = Field(0.5, gt=1e-6, lt=180, description="deg, standard deviation of the bearing noise")
    elevation: bool = Field(False, description="also measure the elevation of the line of sight")
    sigma_elevation_deg: float = Field(0.5, gt=1e-6, lt=90, description="deg, standard deviation of the elevation noise")
    max_range: float = Field(50000.0, gt=0, description="m, nothing is seen farther than this")
    edge_width_deg: float = Field(3.0, gt=0, le=90, description="deg, width of the planner's smooth edge of the view")

    @model_validator(mode="after")
    def _field_of_view(self):
        if not 0.0 < self.fov_deg <= 360.0:
            raise invalid("fov_deg", self.fov_deg, "must be in (0, 360] degrees (the full width of the view)")
        return self

    @property
    def measurement_names(self) -> tuple[str, ...]:   # type: ignore[override]
        return ("bearing",) + (("elevation",) if self.elevation else ())

    @property
    def angles(self) -> tuple[bool, ...]:   # type: ignore[override]
        return (True,) + ((True,) if self.elevation else ())

    def _sigmas(self):
        s = (math.radians(self.sigma_bearing_deg),)
        return s + ((math.radians(self.sigma_elevation_deg),) if self.elevation else ())

    def off_axis(self, p, pose) -> np.ndarray:
        """rad, the angle in [0, pi] between the heading and the line of sight (numpy)."""
        _, dx, dy, _, _, psi = _geometry(np.asarray(p, dtype=float), np.asarray(pose, dtype=float))
        c = (dx * np.cos(psi) + dy * np.sin(psi)) / np.maximum(np.hypot(dx, dy), RANGE_FLOOR)
        return np.arccos(np.clip(c, -1.0, 1.0))

    def valid(self, p, pose):
        ok = super().valid(p, pose)
        _, dx, dy, _, _, _ = _geometry(np.asarray(p, dtype=float), np.asarray(pose, dtype=float))
        in_view = self.off_axis(p, pose) <= math.radians(self.fov_deg) / 2.0 if self.fov_deg < 360.0 else True
        return ok & in_view & (np.hypot(dx, dy) <= self.max_range)

    def visibility(self, p, pose):
        """A logistic weight of ``cos(off-axis angle) - cos(fov/2)``: 1/2 on the edge of the view."""
        if self.fov_deg >= 360.0:
            return 1.0
        ns, dx, dy, rho2, _, psi = _geometry(p, pose)
        rho = ns.sqrt(ns.fmax(rho2, self.planning_floor() ** 2))
        c = (dx * ns.cos(psi) + dy * ns.sin(psi)) / rho
        half = math.radians(self.fov_deg) / 2.0
        width = math.sin(half) * math.radians(self.edge_width_deg) + 1e-6
        return 0.5 * (1.0 + ns.tanh((c - math.cos(half)) / width))


SENSORS: tuple[type[SensorModel], ...] = (RangeBearing, Range, Bearing, SlantRadar, Camera)
