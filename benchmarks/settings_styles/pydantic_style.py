"""The same tables declared as pydantic models (the generic part is uavtrack/core/settings.py)."""
from __future__ import annotations

from typing import Any, Literal

from pydantic import Field, model_validator

from uavtrack.core.settings import Settings, invalid


class UAVParams(Settings):
    v0: float = Field(100.0, gt=0, description="m/s, cruise speed")
    dv_max: float = Field(10.0, gt=0, description="m/s, largest speed-command deviation from v0")
    w_max: float = Field(0.35, gt=0, description="rad/s, yaw-rate command limit")
    tau_v: float = Field(0.5, gt=0, description="s, time constant of the speed autopilot")
    tau_w: float = Field(0.5, gt=0, description="s, time constant of the yaw-rate autopilot")

    @model_validator(mode="after")
    def _speed_stays_positive(self):
        if self.dv_max >= self.v0:
            raise invalid("dv_max", self.dv_max, f"must be < v0 = {self.v0!r} (the slowest commanded speed must stay positive)")
        return self


class SensorModel(Settings):
    kind: Literal["range_bearing", "range", "bearing"] = Field("range_bearing", description="what the sensor measures")
    sigma_range: float = Field(20.0, gt=0, description="m, standard deviation of the range noise")
    sigma_bearing_deg: float = Field(0.3, gt=0, lt=180, description="deg, standard deviation of the bearing noise")
    min_range: float = Field(1.0, ge=0, description="m, no measurement closer than this")


class NMPCSettings(Settings):
    horizon: int = Field(9, ge=1, le=200, description="prediction stages N (paper: Np = 9)")
    stage_span: int = Field(1, ge=1, le=100, description="sample times per stage (1: the paper)")
    objective: Literal["logdet", "det", "trace"] = Field("logdet", description="stage cost")
    objective_scale: float = Field(1e-2, gt=0, description="sigma / spread of the per-solve normalization of Phi")
    smoothing: float = Field(1e-4, ge=0, description="weight rho of the control-change penalty")
    min_standoff: float = Field(0.0, ge=0, description="m, hard standoff from the predicted target (0 = off)")
    min_separation: float = Field(0.0, ge=0, description="m, hard separation between UAVs (0 = off)")
    state_bounds: bool = Field(False, description="the predicted speed and yaw-rate states also obey eq. (2)")
    time_limit: float = Field(0.0, ge=0, description="s of wall time per solve (0 = none)")
    options: dict[str, dict[str, Any]] = Field(default_factory=dict, description="per-backend option tables")
