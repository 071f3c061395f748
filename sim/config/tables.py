"""The declared tables of a scenario file (each one a frozen :class:`~uavtrack.core.settings.Settings`).

A scenario TOML file holds these tables; each is declared once, here or where its values are
used (``[sensor]`` is :class:`~uavtrack.estimation.sensors.SensorModel`, ``[fleet]`` extends
:class:`~uavtrack.ocp.uav_model.UAVParams`, ``[nmpc]`` is
:class:`~uavtrack.ocp.problem.NMPCSettings`, ``[lvfg]`` is
:class:`~uavtrack.sim.planners.lvfg.LVFGSettings`, a plug-in's table is its own model).
``docs/scenarios.md`` is written from these declarations (``python -m uavtrack.sim.config.docs``).
"""
from __future__ import annotations

import math
from typing import TYPE_CHECKING, Annotated, Any, Literal, Union

import numpy as np
from pydantic import Field, field_validator, model_validator

from ...core.settings import Matrix, Settings, Vector, invalid
from ...estimation.linalg import is_spd
from ...estimation.slant_sensor import SlantSettings
from ...ocp.models.vehicles import UnicycleLag
from ...ocp.uav_model import UAVParams
from ...ocp.uav_model_3d import AltitudeParams
from . import limits

if TYPE_CHECKING:          # what the type checker sees; pydantic validates the shapes below
    Vector2 = list[float]
    Vector4 = list[float]
    Vector5 = list[float]
    Matrix4 = list[list[float]]
else:
    Vector2, Vector4, Vector5, Matrix4 = Vector(2), Vector(4), Vector(5), Matrix(4)


class RunTable(Settings):
    """The top level of a scenario file: what the run is and how long it lasts."""

    name: str | None = Field(None, min_length=1,
                             description="name of the scenario (default: the file's stem); it names the output "
                                         f"directory, so at most {limits.NAME_MAX_LENGTH} characters and no "
                                         "path separators or control characters")
    description: str = Field("", description="free text")
    Ts: float = Field(gt=0, description="s, sample time of the plant, the filter and the controller")
    duration: float = Field(gt=0, description="s, simulated time of a run")
    seed: int = Field(0, ge=0, description="default seed of the run's random streams (override: --seed)")

    @field_validator("name")
    @classmethod
    def _usable_as_a_directory_name(cls, value):
        problem = limits.name_problem(value) if value is not None else None
        if problem:
            shown = value if len(value) <= 40 else value[:37] + "..."
            raise invalid("name", shown, problem)
        return value

    @model_validator(mode="after")
    def _at_least_one_step(self):
        if self.duration < self.Ts:
            raise invalid("duration", self.duration, f"must be at least one sample time Ts = {self.Ts:g} s")
        too_many = limits.steps_problem(self.duration, self.Ts)
        if too_many:
            raise invalid("duration", self.duration, too_many)
        return self


class TargetTable(Settings):
    """``[target]``: the true target at t = 0 and its motion model (eq. 4-5)."""

    position: Vector2 = Field(description="m, initial position [x, y]")
    speed: float = Field(ge=0, description="m/s, initial speed")
    heading_deg: float = Field(0.0, description="deg, initial course, counter-clockwise from +x (east)")
    process_noise_q: float = Field(0.01, gt=0, le=limits.MAX_PROCESS_NOISE_Q,
                                   description="(m/s^2)^2, variance q of each component of the "
                                               "white acceleration w(k) of eq. (4)")

    @field_validator("position")
    @classmethod
    def _on_the_map(cls, value):
        if max(abs(value[0]), abs(value[1])) > limits.MAX_POSITION:
            raise invalid("position", list(value), f"coordinates must be within +-{limits.MAX_POSITION:g} m")
        return value

    @property
    def initial_state(self) -> np.ndarray:
        """``[x, vx, y, vy]`` at t = 0 (m, m/s), shape (4,)."""
        h = math.radians(self.heading_deg)
        return np.array([self.position[0], self.speed * math.cos(h), self.position[1], self.speed * math.sin(h)])


class FilterTable(Settings):
    """``[filter]``: the EIF's prior and its innovation gate."""

    P0_diag: Vector4 | None = Field(None, description="m^2, (m/s)^2: diagonal of the prior covariance "
                                                        "(default [100, 50, 100, 50], Table 3)")
    P0: Matrix4 | None = Field(None, description="full 4x4 prior covariance, instead of P0_diag")
    initial_estimate: Literal["sampled", "truth"] = Field(
        "sampled", description="prior mean: a draw from N(truth, P0) with the run's seed, or the truth")
    gating: bool = Field(True, description="reject measurements by a chi-square innovation gate")
    gate_probability: float = Field(0.9999, gt=0, lt=1, description="probability mass inside the gate")
    on_divergence: Literal["warn", "abort"] = Field(
        "warn", description="when the gate rejects most measurements for 10 s (the estimate lost the target): "
                            "flag the run in meta.json and its summary (warn), or also stop it there (abort)")

    @model_validator(mode="after")
    def _prior_is_a_covariance(self):
        if self.P0 is not None and self.P0_diag is not None:
            raise invalid("P0", list(map(list, self.P0)), "give either P0 or P0_diag, not both")
        name = "P0" if self.P0 is not None else "P0_diag"
        value = list(map(list, self.P0)) if self.P0 is not None else list(self.P0_diag or ())
        P = self.covariance
        lo, hi = limits.MIN_PRIOR_VARIANCE, limits.MAX_PRIOR_VARIANCE
        bounds = (f"variances must be within [{lo:g}, {hi:g}] and every entry within +-{hi:g} "
                  "(standard deviations 1e-6 to 1e4 m or m/s)")
        if np.max(np.abs(P)) > hi:
            raise invalid(name, value, bounds)
        if not is_spd(P):
            raise invalid(name, value, "the prior covariance P0 must be symmetric positive definite")
        if np.min(np.diag(P)) < lo:
            raise invalid(name, value, bounds)
        return self

    @property
    def covariance(self) -> np.ndarray:
        """P0 (4, 4) in (m, m/s)^2 units."""
        if self.P0 is not None:
            return np.array(self.P0, dtype=float)
        return np.diag(self.P0_diag if self.P0_diag is not None else (100.0, 50.0, 100.0, 50.0))

    @property
    def gate(self) -> float | None:
        """The gate probability, or None when gating is off."""
        return self.gate_probability if self.gating else None


class FleetTable(UAVParams):
    """``[fleet]``: every UAV's performance (eq. 2-3) and sensor dropouts; a ``[[uav]]`` may override any key."""

    dropout_probability: float = Field(0.0, ge=0, le=1, description="chance that a measurement is lost")

    @property
    def params(self) -> UAVParams:
        """The performance part (without the dropout probability), as the vehicle model it describes:
        :class:`~uavtrack.ocp.models.vehicles.UnicycleLag`, the unicycle with lags of eq. (1)-(3)."""
        return UnicycleLag(**{k: getattr(self, k) for k in UAVParams.model_fields})


class UAVStart(Settings):
    """The one key a ``[[uav]]`` table must have."""

    initial_state: Vector5 = Field(description="[x (m), y (m), psi (rad), v (m/s), omega (rad/s)] at t = 0")

    @model_validator(mode="after")
    def _flying(self):
        if not self.initial_state[3] > 0:
            raise invalid("initial_state", list(self.initial_state), "its speed (4th entry) must be > 0")
        if max(abs(self.initial_state[0]), abs(self.initial_state[1])) > limits.MAX_POSITION:
            raise invalid("initial_state", list(self.initial_state),
                          f"its position (x, y) must be within +-{limits.MAX_POSITION:g} m")
        return self


class ThreeDTable(AltitudeParams, SlantSettings):
    """``[three_d]``: 3-D flight over a curved sea (docs/three_d.md); without this table a run is planar.

    Every UAV gets an altitude channel (climb-rate command with its own lag, bounds and band), the
    sensor measures slant range and azimuth (and optionally elevation) to the target at z = 0, and
    nothing is measured beyond the radar horizon.
    """

    initial_altitude: list[float] = Field(min_length=1, description="m, every UAV's altitude at t = 0, "
                                                                    "one per [[uav]], within [h_min, h_max]")
    plan_altitude: bool = Field(True, description="the NMPC chooses the climb rates (false: it holds every "
                                                  "UAV at its altitude); LVFG and cruise always hold it")
    visibility_width: float = Field(2000.0, gt=0, description="m, width of the smooth visibility weight the "
                                                              "NMPC puts on predicted information at the horizon")

    @model_validator(mode="after")
    def _starts_in_the_band(self):
        for i, h in enumerate(self.initial_altitude):
            if not self.h_min <= h <= self.h_max:
                raise invalid(f"initial_altitude[{i}]", h, f"must be within the altitude band [h_min, h_max] = "
                                                           f"[{self.h_min:g}, {self.h_max:g}] m")
        return self


class ControllerTable(Settings):
    """``[controller]``: which planner flies the scenario (``uavtrack controllers`` lists them)."""

    name: str = Field("cruise", description="controller name, e.g. ipopt, fatrop, lvfg, cruise")


class DropoutFault(Settings):
    """``[[fault]] kind = "dropout"``: sensors deliver nothing for ``start <= t < end``."""

    kind: Literal["dropout"] = Field(description="which fault")
    uavs: Any = Field(description='1-based UAV numbers, or "all"')
    start: float = Field(ge=0, description="s, first measurement time lost (inclusive)")
    end: float = Field(ge=0, description="s, measurements are back from here (exclusive)")

    @field_validator("uavs")
    @classmethod
    def _uav_numbers(cls, value):
        if value == "all":
            return value
        if not isinstance(value, list) or not value:
            raise invalid("uavs", value, 'must be "all" or a non-empty list of UAV numbers')
        for j, k in enumerate(value):
            if isinstance(k, bool) or not isinstance(k, int) or k < 1:
                raise invalid(f"uavs[{j}]", k, "must be an integer >= 1")
            if k in value[:j]:
                raise invalid("uavs", value, f"UAV {k} is listed twice")
        return value

    @model_validator(mode="after")
    def _window(self):
        if not self.end > self.start:
            raise invalid("end", self.end, f"must be later than start = {self.start!r}")
        return self


class OutlierFault(Settings):
    """``[[fault]] kind = "outlier"``: one corrupted measurement of one UAV."""

    kind: Literal["outlier"] = Field(description="which fault")
    uav: int = Field(ge=1, description="1-based UAV number")
    time: float = Field(ge=0, description="s; hits the measurement at step round(time / Ts)")
    range_offset_sigma: float = Field(0.0, description="added to the range, in units of sigma_range")
    bearing_offset_sigma: float = Field(0.0, description="added to the bearing, in units of sigma_bearing")

    @model_validator(mode="after")
    def _changes_something(self):
        if self.range_offset_sigma == 0.0 and self.bearing_offset_sigma == 0.0:
            raise invalid("range_offset_sigma", 0.0, "an outlier with range_offset_sigma = bearing_offset_sigma"
                                                     " = 0 changes nothing; give at least one non-zero offset")
        return self


FaultTable = Annotated[Union[DropoutFault, OutlierFault], Field(discriminator="kind")]
