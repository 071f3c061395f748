"""Scenarios that name their own models: a team of any vehicles and sensors tracking a target of
any motion model, written in TOML or built in Python.

A scenario file becomes a model scenario when it has a ``[vehicle]`` table, or a ``model`` key
in ``[target]``, ``[filter]``, ``[sensor]`` or a ``[uav.sensor]`` sub-table, or a
``[uav.vehicle]`` sub-table::

    Ts = 0.5
    duration = 1500.0

    [target]                       # the truth
    model = "coordinated_turn"     # a built-in name, an entry point, or "package.module:Class"
    turn_rate_deg = 0.5            # the model's own parameters, checked by its declaration
    position = [80000.0, 80000.0]  # m; these three keys place the target (model.initial_state)
    speed = 8.5                    # m/s
    heading_deg = 0.0

    [filter]                       # the estimator's model: default the truth's
    model = "constant_velocity"
    P0_diag = [100.0, 50.0, 100.0, 50.0]

    [vehicle]                      # every UAV's vehicle
    model = "double_integrator"
    [sensor]                       # every UAV's sensor
    model = "range_bearing"

    [[uav]]
    initial_state = [0.0, 0.0, 10.0, 0.0]
    [uav.sensor]                   # this UAV's own sensor (with model: replaces [sensor];
    model = "camera"               # without: changes some of its parameters)

In Python, :class:`ModelScenario` takes the model objects directly
(``ModelScenario(target=CoordinatedTurn(), vehicles=[...], sensors=[...], initial_states=[...])``).
"""
from __future__ import annotations

import copy
import math
from dataclasses import dataclass, field, replace
from typing import Any, Literal, Mapping, cast

import numpy as np
from pydantic import Field, field_validator

from ...core.errors import ConfigError
from ...core.settings import Settings, invalid
from ...estimation.linalg import is_spd
from ...ocp.models.base import SensorModel, TargetMotionModel, VehicleModel
from ...ocp.models.loading import build_model, check_finite_jacobians
from ...ocp.problem import NMPCSettings
from . import limits

MODEL_CONTROLLERS = ("ipopt", "rti", "lvfg", "cruise")
"""The controllers of model scenarios: the model NMPC solved by IPOPT or by one SQP iteration per
sample, and holding every command, for any models; LVFG standoff guidance (default ``[lvfg]``
settings) where its geometry applies: unicycle vehicles (:class:`~uavtrack.ocp.models.vehicles.UnicycleLag`
and its 3-D form) and a filter model whose state begins ``[x, vx, y, vy]``."""

_PLACEMENT = ("position", "speed", "heading_deg")


class ModelRunTable(Settings):
    """The top level of a model scenario file."""

    name: str | None = Field(None, min_length=1, max_length=limits.NAME_MAX_LENGTH, description="scenario name")
    description: str = Field("", description="free text")
    Ts: float = Field(gt=0, le=60.0, description="s, sample time")
    duration: float = Field(gt=0, description="s, simulated time")
    seed: int = Field(0, ge=0, description="default seed")


class PlacementTable(Settings):
    """Where the target starts: position (m), speed (m/s), course (deg from +x)."""

    @field_validator("position")
    @classmethod
    def _on_the_map(cls, value):
        if len(value) != 2 or max(abs(value[0]), abs(value[1])) > limits.MAX_POSITION:
            raise invalid("position", list(value), f"must be [x, y], each within +-{limits.MAX_POSITION:g} m")
        return value

    position: list[float] = Field(description="m, initial position [x, y]")
    speed: float = Field(ge=0, le=1000.0, description="m/s, initial speed")
    heading_deg: float = Field(0.0, description="deg, initial course, counter-clockwise from +x")


class ModelFilterTable(Settings):
    """The estimator's settings besides its model."""

    P0_diag: list[float] | None = Field(None, description="prior variances, one per filter state")
    P0: list[list[float]] | None = Field(None, description="the full prior covariance, instead of P0_diag")
    initial_estimate: Literal["sampled", "truth"] = Field("sampled", description="prior mean: a draw from "
                                                                                "N(truth, P0), or the truth")
    gating: bool = Field(True, description="chi-square innovation gate")
    gate_probability: float = Field(0.9999, gt=0, lt=1, description="probability mass inside the gate")


@dataclass(frozen=True, eq=False)
class ModelScenario:
    """A team of vehicle and sensor models tracking a target model (see the module docstring).

    target : the true motion model; filter_model : the estimator's (default: ``target``);
    vehicles, sensors, initial_states : one per UAV; position, speed, heading_deg : where the
    target starts (m, m/s, deg); prior_variances : the filter's P0 diagonal (default 100 m^2 for
    positions, 50 (m/s)^2 for velocities, 1e-4 for any further state).
    """

    target: TargetMotionModel
    vehicles: tuple[VehicleModel, ...]
    sensors: tuple[SensorModel, ...]
    initial_states: tuple[np.ndarray, ...]
    position: tuple[float, float] = (80000.0, 80000.0)
    speed: float = 8.5
    heading_deg: float = 0.0
    filter_model: TargetMotionModel = None  # type: ignore[assignment]   # default: target
    prior_variances: tuple[float, ...] | None = None
    prior_matrix: tuple[tuple[float, ...], ...] | None = None
    initial_estimate: str = "sampled"
    gate_probability: float | None = 0.9999
    dropout_probability: tuple[float, ...] | None = None
    Ts: float = 0.5
    duration: float = 1500.0
    seed: int = 0
    controller: str = "ipopt"
    nmpc: NMPCSettings = field(default_factory=lambda: NMPCSettings.model_validate({}))
    name: str = "scenario"
    description: str = ""
    source: str = field(default="", compare=False)

    def __post_init__(self):
        object.__setattr__(self, "vehicles", tuple(self.vehicles))
        object.__setattr__(self, "sensors", tuple(self.sensors))
        try:
            states = tuple(np.array(x, dtype=float) for x in self.initial_states)
        except (TypeError, ValueError):
            raise ConfigError(f"initial_states = {self.initial_states!r}: must be one list of numbers per UAV") from None
        object.__setattr__(self, "initial_states", states)
        if self.filter_model is None:
            object.__setattr__(self, "filter_model", self.target)
        self._check()

    # ---------------------------------------------------------------- checks
    def _check(self) -> None:
        for where, value, protocol in (("target", self.target, TargetMotionModel),
                                       ("filter_model", self.filter_model, TargetMotionModel)):
            if not isinstance(value, protocol):
                raise ConfigError(f"{where} = {value!r}: must be a {protocol.__name__} (uavtrack.ocp.models)")
        for i, (v, s) in enumerate(zip(self.vehicles, self.sensors), start=1):
            if not isinstance(v, VehicleModel):
                raise ConfigError(f"[uav.{i}] vehicle = {v!r}: must be a VehicleModel (uavtrack.ocp.models)")
            if not isinstance(s, SensorModel):
                raise ConfigError(f"[uav.{i}] sensor = {s!r}: must be a SensorModel (uavtrack.ocp.models)")
        if not (self.Ts > 0 and math.isfinite(self.Ts) and self.duration >= self.Ts and math.isfinite(self.duration)):
            raise ConfigError(f"Ts = {self.Ts!r}, duration = {self.duration!r}: need 0 < Ts <= duration, both finite")
        n = len(self.vehicles)
        if n < 1 or len(self.sensors) != n or len(self.initial_states) != n:
            raise ConfigError(f"a model scenario needs one vehicle, one sensor and one initial state per UAV; "
                              f"got {n} vehicles, {len(self.sensors)} sensors, {len(self.initial_states)} states")
        problem = limits.name_problem(self.name)
        if problem:
            raise ConfigError(f"name = {self.name[:40]!r}: {problem}")
        if self.controller not in MODEL_CONTROLLERS:
            raise ConfigError(f"[controller] name = {self.controller!r} cannot fly a scenario of its own models; "
                              f"allowed: {', '.join(MODEL_CONTROLLERS)}")
        if self.controller == "lvfg":
            problem = lvfg_problem(self.vehicles, self.filter_model)
            if problem:
                raise ConfigError(problem)
        for i, (v, s, x) in enumerate(zip(self.vehicles, self.sensors, self.initial_states), start=1):
            where = f"[uav.{i}]"
            if x.shape != (v.nx,) or not np.all(np.isfinite(x)):
                raise ConfigError(f"{where} initial_state = {x.tolist()}: must be {v.nx} finite numbers "
                                  f"[{', '.join(v.state_names)}] for the vehicle {type(v).__name__}")
            if s.needs_heading and not v.has_heading:
                raise ConfigError(f"{where} sensor {type(s).__name__} needs a heading; the vehicle "
                                  f"{type(v).__name__} has none")
            check_finite_jacobians(v, f"{where} vehicle", x=x, Ts=self.Ts)
        x0 = self.filter_model.initial_state(self.position, self.speed, math.radians(self.heading_deg))
        check_finite_jacobians(self.filter_model, "[filter]", x=x0, Ts=self.Ts)
        check_finite_jacobians(self.target, "[target]", x=self.initial_target_state, Ts=self.Ts)
        for i, (v, s, x) in enumerate(zip(self.vehicles, self.sensors, self.initial_states), start=1):
            check_finite_jacobians(s, f"[uav.{i}] sensor", x=x0, target=self.filter_model,
                                   pose=np.asarray(v.pose(x), dtype=float))
        P0 = self.prior_covariance
        if P0.shape != (self.filter_model.nx,) * 2 or not is_spd(P0):
            raise ConfigError(f"[filter] P0_diag: must be {self.filter_model.nx} positive variances, one per state "
                              f"[{', '.join(self.filter_model.state_names)}] of {type(self.filter_model).__name__}")
        if np.min(np.diag(P0)) < limits.MIN_PRIOR_VARIANCE or np.max(P0) > limits.MAX_PRIOR_VARIANCE:
            raise ConfigError(f"[filter] P0_diag: variances must be within [{limits.MIN_PRIOR_VARIANCE:g}, "
                              f"{limits.MAX_PRIOR_VARIANCE:g}]")
        if self.initial_estimate not in ("sampled", "truth"):
            raise ConfigError(f"[filter] initial_estimate = {self.initial_estimate!r}: allowed: sampled, truth")
        problem = limits.steps_problem(self.duration, self.Ts)
        if problem:
            raise ConfigError(f"duration = {self.duration!r}: {problem}")

    # ------------------------------------------------------------- derived
    @property
    def n_uavs(self) -> int:
        return len(self.vehicles)

    @property
    def steps(self) -> int:
        return int(round(self.duration / self.Ts))

    @property
    def initial_target_state(self) -> np.ndarray:
        return self.target.initial_state(self.position, self.speed, math.radians(self.heading_deg))

    @property
    def prior_covariance(self) -> np.ndarray:
        """P0 (nx, nx) of the filter: ``prior_matrix``, else the diagonal ``prior_variances``, else defaults."""
        if self.prior_matrix is not None:
            return np.array(self.prior_matrix, dtype=float)
        if self.prior_variances is not None:
            return np.diag(np.asarray(self.prior_variances, dtype=float))
        defaults = {"m": 100.0, "m/s": 50.0}
        return np.diag(np.array([defaults.get(u, 1e-4) for u in self.filter_model.state_units], dtype=float))

    @property
    def mismatched(self) -> bool:
        """The filter's model is not the truth's (then no PCRB and no full-state NEES are computed)."""
        return self.filter_model != self.target

    @property
    def dropouts(self) -> np.ndarray:
        return np.asarray(self.dropout_probability if self.dropout_probability is not None
                          else [0.0] * self.n_uavs, dtype=float)

    def replace(self, **changes: Any) -> "ModelScenario":
        """A checked copy with fields changed (``controller``, ``duration``, ``seed``, ...)."""
        return replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """The scenario in the form of its TOML file, every model and default written out:
        ``model_scenario_from_dict(s.to_dict())`` gives ``s`` back."""
        P0 = self.prior_covariance
        filt: dict[str, Any] = {**self.filter_model.describe(), "initial_estimate": self.initial_estimate,
                                "gating": self.gate_probability is not None}
        if self.gate_probability is not None:
            filt["gate_probability"] = self.gate_probability
        if np.array_equal(P0, np.diag(np.diag(P0))):
            filt["P0_diag"] = np.diag(P0).tolist()
        else:
            filt["P0"] = P0.tolist()
        return {"name": self.name, "description": self.description, "Ts": self.Ts, "duration": self.duration,
                "seed": self.seed, "controller": {"name": self.controller},
                "target": {**self.target.describe(), "position": list(self.position), "speed": self.speed,
                           "heading_deg": self.heading_deg},
                "filter": filt, "nmpc": self.nmpc.to_table(),
                "uav": [{"vehicle": v.describe(), "sensor": s.describe(), "initial_state": x.tolist(),
                         "dropout_probability": float(p)}
                        for v, s, x, p in zip(self.vehicles, self.sensors, self.initial_states, self.dropouts)]}

    def __eq__(self, other):
        if not isinstance(other, ModelScenario):
            return NotImplemented
        return _plain_json(self.to_dict()) == _plain_json(other.to_dict())

    __hash__ = None  # type: ignore[assignment]


def _plain_json(value: Any) -> str:
    import json
    return json.dumps(value, sort_keys=True)


# ------------------------------------------------------------------ TOML
def is_model_scenario(raw: Mapping[str, Any]) -> bool:
    """Whether a parsed scenario file names its own models (see the module docstring)."""
    if "vehicle" in raw:
        return True
    for key in ("target", "filter", "sensor"):
        if isinstance(raw.get(key), Mapping) and "model" in raw[key]:
            return True
    uavs = raw.get("uav", [])
    return isinstance(uavs, list) and any(
        isinstance(u, Mapping) and ("vehicle" in u or isinstance(u.get("sensor"), Mapping) and "model" in u["sensor"])
        for u in uavs)


def _table(raw: Mapping[str, Any], key: str) -> dict[str, Any]:
    value = raw.get(key, {})
    if not isinstance(value, Mapping):
        raise ConfigError(f"[{key}] must be a table")
    return copy.deepcopy(dict(value))


def _own(uav: Mapping[str, Any], key: str, fleet: dict[str, Any], i: int) -> dict[str, Any]:
    """A UAV's own vehicle or sensor table: with a ``model`` key it replaces the fleet's table,
    without one it changes some of the fleet's parameters."""
    own = uav.get(key)
    if own is None:
        return fleet
    if not isinstance(own, Mapping):
        raise ConfigError(f"[uav.{i}] {key} must be a table")
    return dict(own) if "model" in own else {**fleet, **own}


_TOP_KEYS = {"name", "description", "Ts", "duration", "seed", "target", "filter", "vehicle", "sensor", "uav",
             "controller", "nmpc"}


def model_scenario_from_dict(raw: Mapping[str, Any], source: str = "") -> ModelScenario:
    """A :class:`ModelScenario` from a parsed TOML document; ConfigError (one line) on a problem."""
    unknown = sorted(set(raw) - _TOP_KEYS)
    if unknown:
        raise ConfigError(f"unknown table or key {unknown[0]!r} in a model scenario; allowed: "
                          f"{', '.join(sorted(_TOP_KEYS))}")
    run = ModelRunTable.from_table({k: raw[k] for k in ("name", "description", "Ts", "duration", "seed") if k in raw})
    target_table = _table(raw, "target")
    placement = PlacementTable.from_table({k: target_table.pop(k) for k in _PLACEMENT if k in target_table}, "[target]")
    target = build_model("target", target_table, "[target]", default="constant_velocity")
    filter_table = _table(raw, "filter")
    settings = ModelFilterTable.from_table({k: filter_table.pop(k) for k in list(ModelFilterTable.model_fields)
                                            if k in filter_table}, "[filter]")
    if settings.P0 is not None and settings.P0_diag is not None:
        raise ConfigError("[filter] give either P0 or P0_diag, not both")
    filter_model = build_model("target", filter_table, "[filter]") if filter_table else target
    fleet_vehicle, fleet_sensor = _table(raw, "vehicle"), _table(raw, "sensor")
    uavs = raw.get("uav", [])
    if not isinstance(uavs, list) or not uavs:
        raise ConfigError("[[uav]]: a model scenario needs at least one [[uav]] table with its initial_state")
    vehicles, sensors, states, drops = [], [], [], []
    for i, u in enumerate(uavs, start=1):
        if not isinstance(u, Mapping):
            raise ConfigError(f"[uav.{i}] must be a table")
        extra = sorted(set(u) - {"initial_state", "vehicle", "sensor", "dropout_probability"})
        if extra:
            raise ConfigError(f"[uav.{i}] unknown key {extra[0]!r}; allowed: initial_state, vehicle, sensor, "
                              "dropout_probability")
        vehicles.append(build_model("vehicle", _own(u, "vehicle", fleet_vehicle, i), f"[uav.{i}] vehicle",
                                    default="unicycle_lag"))
        sensors.append(build_model("sensor", _own(u, "sensor", fleet_sensor, i), f"[uav.{i}] sensor",
                                   default="range_bearing"))
        x = u.get("initial_state")
        if not isinstance(x, list) or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in x):
            raise ConfigError(f"[uav.{i}] initial_state = {x!r}: must be a list of numbers")
        states.append(np.array(x, dtype=float))
        p = u.get("dropout_probability", 0.0)
        if not isinstance(p, (int, float)) or isinstance(p, bool) or not 0.0 <= p <= 1.0:
            raise ConfigError(f"[uav.{i}] dropout_probability = {p!r}: must be a number in [0, 1]")
        drops.append(float(p))
    controller = _table(raw, "controller").get("name", "ipopt")
    nmpc = NMPCSettings.from_table(_table(raw, "nmpc"), "[nmpc]")
    name = run.name or (source.rsplit("/", 1)[-1].removesuffix(".toml") if source else "scenario")
    return ModelScenario(target=cast(TargetMotionModel, target), filter_model=cast(TargetMotionModel, filter_model),
                         vehicles=tuple(cast(list[VehicleModel], vehicles)), sensors=tuple(cast(list[SensorModel], sensors)),
                         initial_states=tuple(states), position=(placement.position[0], placement.position[1]), speed=placement.speed,
                         heading_deg=placement.heading_deg,
                         prior_variances=tuple(settings.P0_diag) if settings.P0_diag is not None else None,
                         prior_matrix=tuple(map(tuple, settings.P0)) if settings.P0 is not None else None, initial_estimate=settings.initial_estimate,
                         gate_probability=settings.gate_probability if settings.gating else None,
                         dropout_probability=tuple(drops), Ts=run.Ts, duration=run.duration, seed=run.seed,
                         controller=controller, nmpc=nmpc, name=name, description=run.description, source=source)


# ------------------------------------------------------------ the paper's
_PAPER_SENSORS = {"range_bearing": ("RangeBearing", ("sigma_range", "sigma_bearing_deg", "min_range")),
                  "range": ("Range", ("sigma_range", "min_range")),
                  "bearing": ("Bearing", ("sigma_bearing_deg", "min_range"))}


def lvfg_problem(vehicles, target) -> str | None:
    """One line if LVFG's geometry does not apply to these models (see :data:`MODEL_CONTROLLERS`), else None."""
    from ...estimation.target_model import TARGET_STATE_LABELS
    from ...ocp.models.vehicles import UnicycleLag

    for i, v in enumerate(vehicles, start=1):
        if not isinstance(v, UnicycleLag):
            return (f"[controller] name = 'lvfg': [uav.{i}] vehicle model {v.describe()['model']!r} is not a unicycle; "
                    "LVFG steers speed and yaw rate (unicycle_lag, unicycle_lag_3d); fly ipopt, rti or cruise")
    if tuple(target.state_names[:4]) != TARGET_STATE_LABELS:
        return (f"[controller] name = 'lvfg': the filter's target model {target.describe()['model']!r} has the state "
                f"{list(target.state_names)}; LVFG needs one that begins {list(TARGET_STATE_LABELS)}")
    return None


def paper_scenario_as_models(scenario, controller: str = "cruise") -> ModelScenario:
    """A paper :class:`~uavtrack.sim.config.scenario.Scenario` written with the built-in models:
    :class:`~uavtrack.ocp.models.vehicles.UnicycleLag` per UAV, the sensor of its kind, and
    :class:`~uavtrack.ocp.models.targets.ConstantVelocity`. The model path then flies the same
    truth with the same random draws (``tests/models/test_paper_as_models.py``).

    ConfigError for what the model path does not take: 3-D runs and scheduled faults.
    """
    from ...ocp.models import sensors as builtin_sensors
    from ...ocp.models.targets import ConstantVelocity
    from ...ocp.models.vehicles import UnicycleLag

    if scenario.three_d is not None or scenario.faults:
        raise ConfigError(f"{scenario.name}: a scenario with [three_d] or [[fault]] tables has no model form; "
                          "write its models in the file instead (docs/models.md)")
    sensors = []
    for s in scenario.sensors:
        cls_name, fields = _PAPER_SENSORS[s.kind]
        sensors.append(getattr(builtin_sensors, cls_name)(**{f: getattr(s, f) for f in fields}))
    t = scenario.target
    return ModelScenario(target=ConstantVelocity(q=t.process_noise_q),
                         vehicles=tuple(UnicycleLag.from_params(p) for p in scenario.uav_params),
                         sensors=tuple(sensors), initial_states=tuple(scenario.initial_uav_state),
                         position=tuple(t.position), speed=t.speed, heading_deg=t.heading_deg,
                         prior_matrix=tuple(map(tuple, scenario.prior_covariance)),
                         initial_estimate=scenario.filter.initial_estimate,
                         gate_probability=scenario.gate_probability,
                         dropout_probability=tuple(u.dropout_probability for u in scenario.uavs),
                         Ts=scenario.Ts, duration=scenario.duration, seed=scenario.seed, controller=controller,
                         name=scenario.name, description=scenario.description)
