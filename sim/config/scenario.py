"""Scenarios: a TOML file validated once into a frozen :class:`Scenario`.

A scenario fixes everything about one closed-loop experiment except the seed: the sample time
and duration, the true target, the filter's prior, the UAV fleet with its sensors, which
controller flies it, the settings of every planner family in their own tables, and optionally
scheduled sensor faults (``[[fault]]``, see :mod:`uavtrack.sim.config.faults`). The tables are
declared in :mod:`uavtrack.sim.config.tables` (and by the planners for theirs); see
``examples/two_uavs.toml`` for an annotated file and ``docs/scenarios.md`` for every key.

Every value is checked when the file is loaded. All problems of a file are reported at once,
one line each, naming the file, the table, the field, the value and what is allowed
(:class:`~uavtrack.core.errors.ConfigError`)::

    examples/two_uavs.toml: [uav.1] w_max = -0.35: must be a finite number > 0

:meth:`Scenario.to_dict` is the scenario as resolved: every default filled in, so an explicit
default and an omitted one give the same dict (and the same config hash).
"""
from __future__ import annotations

import copy
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any, Mapping

import numpy as np
from pydantic import ValidationError

from ...core.errors import ConfigError, ScenarioNotFoundError
from ...core.settings import Settings, problems
from ...estimation.sensors import SensorModel
from ...estimation.target_model import TargetModel
from ...ocp.uav_model import UAVParams, fleet_bounds
from .faults import FaultSchedule, build_schedule
from .limits import limits_problems, planner_size_problems
from .tables import (ControllerTable, FaultTable, FilterTable, FleetTable, RunTable,
                                        TargetTable, ThreeDTable, UAVStart)
from ..planners.registry import (PlannerContext, controller_entry, known_controllers, known_sections,
                                 vehicle_problem)

# Tables every scenario may hold, by key; planner tables ([nmpc], [lvfg], plug-ins') come from the registry.
_TABLES: dict[str, type[Settings]] = {"target": TargetTable, "filter": FilterTable, "sensor": SensorModel,
                                      "fleet": FleetTable, "controller": ControllerTable}
FAULT_KINDS = ("dropout", "outlier")


def _vehicle_models(params: tuple[UAVParams, ...], three_d: ThreeDTable | None) -> tuple[Any, ...]:
    from ...ocp.models.vehicles import UnicycleLag, UnicycleLag3D
    if three_d is None:      # the [fleet] table's parameters are the unicycle model (FleetTable.params)
        return tuple(p if isinstance(p, UnicycleLag) else UnicycleLag.from_params(p) for p in params)
    altitude = {k: getattr(three_d, k) for k in ("climb_max", "tau_h", "h_min", "h_max")}
    return tuple(UnicycleLag3D(**UnicycleLag.from_params(p).to_table(), **altitude) for p in params)


class _FaultList(Settings):
    """Only to name the fields of a fault in error messages."""

    fault: list[FaultTable] = []


@dataclass(frozen=True)
class UAVSpec:
    """One UAV: initial state ``[x, y, psi, v, omega]`` (5,), performance, sensor, dropout probability."""

    initial_state: np.ndarray
    params: UAVParams
    sensor: SensorModel
    dropout_probability: float

    def __eq__(self, other):
        if not isinstance(other, UAVSpec):
            return NotImplemented
        return (np.array_equal(self.initial_state, other.initial_state) and self.params == other.params
                and self.sensor == other.sensor and self.dropout_probability == other.dropout_probability)


@dataclass(frozen=True, eq=False)
class Scenario:
    """A complete, validated experiment description (see the module docstring).

    Build it with :func:`load_scenario` or :meth:`from_dict`; change it with :meth:`replace`.
    """

    run: RunTable
    target: TargetTable
    filter: FilterTable
    sensor: SensorModel           # the fleet's sensor; a UAV may override it
    fleet: FleetTable
    uavs: tuple[UAVSpec, ...]
    controller: str
    sections: Mapping[str, Settings]   # planner tables given in the file ([nmpc], [lvfg], ...)
    faults: FaultSchedule = FaultSchedule()
    fault_tables: tuple = ()
    uav_overrides: tuple[Mapping[str, Any], ...] = ()
    three_d: ThreeDTable | None = None   # [three_d]: 3-D flight (None: planar, the paper's model)
    source: str = field(default="", compare=False)   # provenance only, not content

    # ------------------------------------------------------------ basics
    @property
    def name(self) -> str:
        return self.run.name or (Path(self.source).stem if self.source else "scenario")

    @property
    def description(self) -> str:
        return self.run.description

    @property
    def Ts(self) -> float:
        """Sample time (s)."""
        return self.run.Ts

    @property
    def duration(self) -> float:
        """Simulated time of a run (s)."""
        return self.run.duration

    @property
    def seed(self) -> int:
        return self.run.seed

    @property
    def n_uavs(self) -> int:
        return len(self.uavs)

    @property
    def steps(self) -> int:
        """Number of control steps K = duration / Ts."""
        return int(round(self.duration / self.Ts))

    @property
    def prior_covariance(self) -> np.ndarray:
        """P0 (4, 4) of the filter's prior, (m, m/s)^2 units."""
        return self.filter.covariance

    @property
    def gate_probability(self) -> float | None:
        """Probability mass inside the filter's innovation gate; None: no gate."""
        return self.filter.gate

    @property
    def target_model(self) -> TargetModel:
        return TargetModel(Ts=self.Ts, q=self.target.process_noise_q)

    @property
    def sensors(self) -> tuple[SensorModel, ...]:
        return tuple(u.sensor for u in self.uavs)

    @property
    def uav_params(self) -> tuple[UAVParams, ...]:
        return tuple(u.params for u in self.uavs)

    @property
    def initial_uav_state(self) -> np.ndarray:
        """(n, 5) initial UAV states."""
        return np.array([u.initial_state for u in self.uavs])

    @property
    def control_lower(self) -> np.ndarray:
        """(n, 2) lower control bounds, eq. (2)."""
        return fleet_bounds(self.uav_params)[0]

    @property
    def control_upper(self) -> np.ndarray:
        """(n, 2) upper control bounds, eq. (2)."""
        return fleet_bounds(self.uav_params)[1]

    # ---------------------------------------------------------- planners
    def section(self, name: str) -> Settings | None:
        """The parsed planner table ``[name]`` (its defaults if the file has none; None if unknown)."""
        if name in self.sections:
            return self.sections[name]
        entry = known_sections().get(name)
        return entry.model() if entry is not None else None

    @property
    def vehicle_models(self) -> tuple[Any, ...]:
        """Each UAV's vehicle model: :class:`~uavtrack.ocp.models.vehicles.UnicycleLag` (eq. (1)-(3)) with
        its ``[fleet]``/``[[uav]]`` performance, or :class:`~uavtrack.ocp.models.vehicles.UnicycleLag3D`
        with the ``[three_d]`` altitude channel."""
        return _vehicle_models(self.uav_params, self.three_d)

    def planner_context(self, controller: str | None = None) -> PlannerContext:
        """What controller ``controller`` (default: the scenario's) may know: no true target."""
        entry = controller_entry(self.controller if controller is None else controller)
        return PlannerContext(Ts=self.Ts, uav_params=self.uav_params, sensors=self.sensors,
                              target_model=self.target_model, duration=self.duration,
                              settings=self.section(entry.section) if entry.section else None,
                              vehicles=self.vehicle_models, three_d=self.three_d)

    # ------------------------------------------------------------- data
    def to_dict(self, sections: str = "all") -> dict[str, Any]:
        """The scenario as resolved plain data; ``Scenario.from_dict(s.to_dict()) == s``.

        Every table has every default filled in; a ``[[uav]]`` holds its initial state and only
        the values that differ from ``[fleet]`` and ``[sensor]``. ``sections``: ``"all"`` keeps
        the planner tables of the file; ``"flown"`` keeps only the table of the scenario's
        controller (with its defaults), which is all a run depends on.
        """
        out: dict[str, Any] = self.run.to_table()
        out["name"] = self.name
        for key in ("target", "filter", "sensor", "fleet"):
            out[key] = getattr(self, key).to_table()
        out["controller"] = {"name": self.controller}
        out["uav"] = [copy.deepcopy(dict(o)) for o in self.uav_overrides]
        if sections == "all":
            names = list(self.sections)
        elif sections == "flown":
            entry = controller_entry(self.controller)
            names = [entry.section] if entry.section else []
        else:
            raise ValueError(f"sections = {sections!r}: allowed: 'all', 'flown'")
        for name in names:
            table = self.section(name)
            assert table is not None                  # the names are the scenario's or a controller's sections
            out[name] = table.to_table()
        if self.fault_tables:
            out["fault"] = [f.to_table() for f in self.fault_tables]
        if self.three_d is not None:
            out["three_d"] = self.three_d.to_table()
        return out

    def to_toml(self, sections: str = "all") -> str:
        """The scenario as a TOML document; :func:`load_scenario` on it gives this scenario back."""
        import tomli_w
        return tomli_w.dumps(self.to_dict(sections))

    def __eq__(self, other):
        if not isinstance(other, Scenario):
            return NotImplemented
        return self.to_dict() == other.to_dict()

    def replace(self, changes: Mapping[str, Any] | None = None, /, **keywords: Any) -> "Scenario":
        """A new validated scenario with settings changed.

        Keys are dotted paths into the file's tables, array entries counted from 1 as in the
        error messages: ``{"nmpc.options.fatrop.codegen": True, "uav.2.v0": 90.0}``. Keywords
        change top-level keys; ``controller="fatrop"`` sets ``[controller] name``::

            s = load_scenario("examples/two_uavs.toml").replace({"nmpc.horizon": 12}, controller="fatrop")
        """
        doc = self.to_dict()
        items = dict(changes or {})
        for key, value in keywords.items():
            items["controller.name" if key == "controller" else key] = value
        for key, value in items.items():
            _set_path(doc, key, _python_value(value))
        return Scenario.from_dict(doc, source=self.source)

    # ---------------------------------------------------------- loading
    @classmethod
    def from_dict(cls, raw: Mapping[str, Any], source: str = "") -> "Scenario":
        """Validate ``raw`` (the TOML document as a dict) and build the scenario.

        ConfigError with one line per problem, each prefixed by ``source`` if given.
        """
        try:
            return _parse(copy.deepcopy(dict(raw)), source)
        except ConfigError as err:
            if source:
                raise ConfigError("\n".join(f"{source}: {line}" for line in err.problems)) from None
            raise


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario TOML file of the paper's models; ConfigError on any problem
    (also for a file that names its own models: :func:`load_any_scenario` reads those)."""
    scenario = load_any_scenario(path)
    if not isinstance(scenario, Scenario):
        raise ConfigError(f"{path}: names its own models ([vehicle] or a model key); fly it with "
                          "'uavtrack run' or uavtrack.simulate (campaigns, benchmarks and reports take the "
                          "paper's models only)")
    return scenario


def load_any_scenario(path: str | Path):
    """A :class:`Scenario`, or a :class:`~uavtrack.sim.config.model_scenario.ModelScenario` for a
    file that names its own models; ConfigError on any problem."""
    p = Path(path)
    if not p.is_file():
        raise (ScenarioNotFoundError(f"{p}: scenario file not found") if not p.exists()
               else ConfigError(f"{p}: is not a file"))
    try:
        raw = tomllib.loads(p.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{p}: not valid TOML: {err}") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{p}: not a text (UTF-8) file") from None
    except OSError as err:
        raise ConfigError(f"{p}: cannot be read ({err.strerror or err})") from None
    from .model_scenario import is_model_scenario, model_scenario_from_dict
    if is_model_scenario(raw):
        return model_scenario_from_dict(raw, source=str(p))
    return Scenario.from_dict(raw, source=str(p))


# ------------------------------------------------------------------ parsing
def _set_path(doc: dict, key: str, value: Any) -> None:
    parts = key.split(".")
    node: Any = doc
    for i, part in enumerate(parts):
        last = i == len(parts) - 1
        if isinstance(node, list):
            if not part.isdigit() or not 1 <= int(part) <= len(node):
                raise ConfigError(f"replace {key!r}: {'.'.join(parts[:i])} has entries 1..{len(node)}; "
                                  f"got {part!r}")
            if last:
                node[int(part) - 1] = value
            else:
                node = node[int(part) - 1]
            continue
        if not isinstance(node, dict):
            raise ConfigError(f"replace {key!r}: {'.'.join(parts[:i])} is not a table")
        if last:
            node[part] = value
        else:
            node = node.setdefault(part, {})


class _Problems:
    """Collects problem lines; raises them all at once."""

    def __init__(self):
        self.lines: list[str] = []

    def validate(self, model, value: Any, where: str = "", also_allowed=()):
        try:
            return model.model_validate(value)
        except ValidationError as err:
            self.lines.extend(problems(err, model, where, also_allowed))
            return None

    def raise_if_any(self) -> None:
        if self.lines:
            raise ConfigError("\n".join(dict.fromkeys(self.lines)))


def _parse(raw: dict, source: str) -> Scenario:
    sections = known_sections()
    bad = _Problems()
    table_keys = set(_TABLES) | set(sections) | {"uav", "fault", "three_d"}
    top = {k: v for k, v in raw.items() if k not in table_keys}
    run = bad.validate(RunTable, top, also_allowed=sorted(table_keys))
    for key in sorted(table_keys & set(raw)):
        if key not in ("uav", "fault") and not isinstance(raw[key], dict):
            bad.lines.append(f"{key} = {raw[key]!r}: must be a table ([{key}])")
    parsed = {key: bad.validate(model, raw.get(key, {}) if isinstance(raw.get(key, {}), dict) else {}, f"[{key}]")
              for key, model in _TABLES.items()}
    if "target" not in raw:
        bad.lines.append("missing required key 'target'")
    three_d = (bad.validate(ThreeDTable, raw["three_d"], "[three_d]")
               if isinstance(raw.get("three_d"), dict) else None)
    planner_tables = {name: bad.validate(sections[name].model, raw[name], f"[{name}]")
                      for name in sections if name in raw and isinstance(raw[name], dict)}

    # [[uav]]: each entry is [fleet] and [sensor] with its own overrides
    uav_raw = raw.get("uav")
    uavs: list[UAVSpec] = []
    overrides: list[dict] = []
    fleet_keys = set(FleetTable.model_fields)
    if not isinstance(uav_raw, list) or not uav_raw or not all(isinstance(u, dict) for u in uav_raw):
        bad.lines.append("missing required key 'uav'" if uav_raw is None else
                         f"uav = {uav_raw!r}: must be a non-empty array of tables ([[uav]] entries)")
        uav_raw = []
    fleet, sensor = parsed["fleet"], parsed["sensor"]
    for i, entry in enumerate(uav_raw):
        w = f"[uav.{i + 1}]"
        unknown = sorted(set(entry) - fleet_keys - {"initial_state", "sensor"})
        for key in unknown:
            bad.lines.append(f"{w} unknown key {key!r}; allowed keys: initial_state, sensor, "
                             f"{', '.join(fleet_keys_sorted())}")
        start = bad.validate(UAVStart, {k: v for k, v in entry.items() if k == "initial_state"}, w)
        own = {k: v for k, v in entry.items() if k in fleet_keys}
        own_sensor = entry.get("sensor", {})
        if not isinstance(own_sensor, dict):
            bad.lines.append(f"{w} sensor = {own_sensor!r}: must be a table ([uav.{i + 1}.sensor])")
            own_sensor = {}
        if fleet is None or sensor is None:
            continue
        uav_fleet = bad.validate(FleetTable, {**fleet.to_table(), **own}, w)
        uav_sensor = bad.validate(SensorModel, {**sensor.to_table(), **own_sensor}, f"{w[:-1]}.sensor]")
        if start is None or uav_fleet is None or uav_sensor is None:
            continue
        uavs.append(UAVSpec(initial_state=np.array(start.initial_state, dtype=float), params=uav_fleet.params,
                            sensor=uav_sensor, dropout_probability=uav_fleet.dropout_probability))
        record: dict[str, Any] = {"initial_state": list(start.initial_state)}
        record.update({k: v for k, v in uav_fleet.to_table().items() if v != getattr(fleet, k)})
        sensor_diff = {k: v for k, v in uav_sensor.to_table().items() if v != getattr(sensor, k)}
        if sensor_diff:
            record["sensor"] = sensor_diff
        overrides.append(record)

    fault_tables = []
    if "fault" in raw:
        if not isinstance(raw["fault"], list):
            bad.lines.append("fault must be an array of tables ([[fault]] entries)")
        elif not all(isinstance(f, dict) for f in raw["fault"]):
            bad.lines.extend(f"[fault.{i + 1}] must be a table" for i, f in enumerate(raw["fault"])
                             if not isinstance(f, dict))
        else:
            try:
                fault_tables = _FaultList.model_validate({"fault": raw["fault"]}).fault
            except ValidationError as err:
                bad.lines.extend(problems(err, _FaultList, tags=FAULT_KINDS))
    bad.raise_if_any()

    # rules between tables
    target = parsed["target"]
    for i, u in enumerate(uavs):
        rng0 = math.hypot(target.position[0] - u.initial_state[0], target.position[1] - u.initial_state[1])
        if rng0 <= max(u.sensor.min_range, 0.0) or rng0 == 0.0:
            bad.lines.append(f"[uav.{i + 1}] initial_state = {u.initial_state.tolist()!r}: starts {rng0:g} m "
                             f"from the target; must be farther than the sensor's min_range = "
                             f"{u.sensor.min_range:g} m")
    bad.lines.extend(limits_problems(run, fleet, uav_raw, source))
    controller = parsed["controller"].name
    if controller not in known_controllers():
        bad.lines.append(f"[controller] name = {controller!r}: unknown; allowed: {', '.join(known_controllers())}")
    else:
        bad.lines.extend(planner_size_problems(controller, planner_tables, len(uavs)))
    schedule, fault_problems = build_schedule(fault_tables, [u.sensor for u in uavs], run.Ts, run.duration)
    bad.lines.extend(fault_problems)
    if three_d is not None:
        if len(three_d.initial_altitude) != len(uavs):
            bad.lines.append(f"[three_d] initial_altitude = {three_d.initial_altitude!r}: needs one altitude per "
                             f"[[uav]] ({len(uavs)})")
    if controller in known_controllers() and uavs:    # the controller must fly the team's vehicle model
        problem = vehicle_problem(controller, _vehicle_models((uavs[0].params,), three_d)[0].model_name)
        if problem:
            bad.lines.append(problem)
    bad.raise_if_any()
    scenario = Scenario(run=run, target=target, filter=parsed["filter"], sensor=sensor, fleet=fleet,
                        uavs=tuple(uavs), controller=controller, sections=MappingProxyType(planner_tables),
                        faults=schedule, fault_tables=tuple(fault_tables),
                        uav_overrides=tuple(MappingProxyType(o) for o in overrides), three_d=three_d,
                        source=source)
    for name, settings in planner_tables.items():
        check = sections[name].check
        if check is not None:
            context = PlannerContext(Ts=run.Ts, uav_params=scenario.uav_params, sensors=scenario.sensors,
                                     target_model=scenario.target_model, settings=settings,
                                     duration=run.duration)
            bad.lines.extend(check(settings, context))
    bad.raise_if_any()
    return scenario


def _python_value(value: Any) -> Any:
    """A numpy scalar or array as the Python number or list it holds (``np.int64(9)`` is the integer 9);
    anything else unchanged. A TOML file cannot hold numpy types, but Python callers pass them."""
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (list, tuple)):
        return [_python_value(v) for v in value]
    if isinstance(value, dict):
        return {k: _python_value(v) for k, v in value.items()}
    return value


def fleet_keys_sorted() -> list[str]:
    return list(FleetTable.model_fields)
