"""Scenarios: TOML files loaded into validated, frozen dataclasses.

A scenario fixes everything about one closed-loop experiment except the seed:
the sample time and duration, the true target, the filter's prior, the UAV
fleet with its sensors, and which controller flies it (with the settings of
every controller family in their own tables), and optionally scheduled
sensor faults (``[[fault]]`` tables, see :mod:`sim.faults`). See ``examples/two_uavs.toml``
for an annotated file. Every value is checked at load time; a bad one is
refused with one line naming the file, the field, the value and what is
allowed (:class:`ocp.validation.ConfigError`).
"""
from __future__ import annotations

import copy
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from uavtrack.estimation.linalg import is_spd
from uavtrack.estimation.sensors import SENSOR_KINDS, SensorModel
from uavtrack.estimation.target_model import TargetModel
from uavtrack.ocp.uav_model import UAVParams
from uavtrack.ocp.config import (ConfigError, as_bool, as_choice, as_float, as_int, as_vector,
                            check_keys, where_prefix)
from uavtrack.sim.config.faults import FaultSchedule, parse_faults

_TOP_KEYS = ("name", "description", "Ts", "duration", "seed", "target", "filter", "sensor",
             "fleet", "uav", "controller", "fault")
_FLEET_KEYS = ("v0", "dv_max", "w_max", "tau_v", "tau_w", "dropout_probability")
_SENSOR_KEYS = ("kind", "sigma_range", "sigma_bearing_deg", "min_range")

_DEFAULT_FLEET = dict(v0=100.0, dv_max=10.0, w_max=0.35, tau_v=0.5, tau_w=0.5,
                      dropout_probability=0.0)
_DEFAULT_SENSOR = dict(kind="range_bearing", sigma_range=20.0, sigma_bearing_deg=0.3, min_range=1.0)


@dataclass(frozen=True)
class TargetSpec:
    """True target at t = 0: position (m), speed (m/s), heading (rad), noise q ((m/s^2)^2)."""

    position: tuple[float, float]
    speed: float
    heading: float
    process_noise_q: float

    @property
    def initial_state(self) -> np.ndarray:
        """``[x, vx, y, vy]`` at t = 0, shape (4,)."""
        return np.array([self.position[0], self.speed * math.cos(self.heading),
                         self.position[1], self.speed * math.sin(self.heading)])


def _equal_fields(a, b) -> bool:
    """Field-wise equality of two dataclasses of the same type, comparing arrays by value."""
    if type(a) is not type(b):
        return NotImplemented
    for name in a.__dataclass_fields__:
        x, y = getattr(a, name), getattr(b, name)
        if isinstance(x, np.ndarray) or isinstance(y, np.ndarray):
            if not np.array_equal(x, y):
                return False
        elif x != y:
            return False
    return True


@dataclass(frozen=True)
class FilterSpec:
    """The EIF's prior and gate. P0 (4, 4) in (m, m/s)^2 units."""

    P0: np.ndarray
    initial_estimate: str          # "sampled": truth + N(0, P0) draw; "truth": the true state
    gate_probability: float | None  # None: no innovation gate

    __eq__ = _equal_fields   # P0 is an array: compare by value


@dataclass(frozen=True)
class UAVSpec:
    """One UAV: initial state ``[x, y, psi, v, omega]``, performance, sensor, dropout."""

    initial_state: np.ndarray
    params: UAVParams
    sensor: SensorModel
    dropout_probability: float

    __eq__ = _equal_fields   # initial_state is an array: compare by value


@dataclass(frozen=True)
class Scenario:
    """A complete, validated experiment description (see module docstring)."""

    name: str
    Ts: float
    duration: float
    seed: int
    target: TargetSpec
    filter: FilterSpec
    uavs: tuple[UAVSpec, ...]
    controller: str
    raw: dict[str, Any] = field(repr=False, compare=False)
    source: str = field(default="", compare=False)   # provenance only, not content
    faults: FaultSchedule = FaultSchedule()     # scheduled sensor faults, see sim.faults

    # -------------------------------------------------------------- derived
    @property
    def n_uavs(self) -> int:
        return len(self.uavs)

    @property
    def steps(self) -> int:
        """Number of control steps K = duration / Ts."""
        return int(round(self.duration / self.Ts))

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
        return np.array([u.params.control_lower for u in self.uavs])

    @property
    def control_upper(self) -> np.ndarray:
        """(n, 2) upper control bounds, eq. (2)."""
        return np.array([u.params.control_upper for u in self.uavs])

    def section(self, name: str) -> dict[str, Any]:
        """The raw (validated) table of a controller family, e.g. ``"nmpc"``; {} if absent."""
        return copy.deepcopy(self.raw.get(name, {}))

    def to_dict(self) -> dict[str, Any]:
        """The scenario as plain data; ``Scenario.from_dict(s.to_dict()) == s``.

        The resolved ``name`` is included even when the source left it to
        default (to the file's stem), so a copy saved elsewhere keeps it.
        """
        raw = copy.deepcopy(self.raw)
        if "name" not in raw:
            raw = {"name": self.name, **raw}
        return raw

    def to_toml(self) -> str:
        """The scenario as a TOML document; :func:`load_scenario` on it gives this scenario back."""
        import tomli_w
        return tomli_w.dumps(self.to_dict())

    def replace(self, **changes: Any) -> "Scenario":
        """A new validated scenario with top-level keys changed (e.g. ``duration=200.0``).

        ``controller="ipopt"`` sets ``[controller] name``.
        """
        raw = copy.deepcopy(self.raw)
        for key, value in changes.items():
            if key == "controller":
                raw.setdefault("controller", {})["name"] = value
            else:
                raw[key] = value
        return Scenario.from_dict(raw, source=self.source)

    # --------------------------------------------------------------- loading
    @classmethod
    def from_dict(cls, raw: dict[str, Any], source: str = "") -> "Scenario":
        """Validate ``raw`` (the TOML document as a dict) and build the scenario."""
        try:
            return _parse(copy.deepcopy(raw), source)
        except ConfigError as err:
            if source:
                raise ConfigError(f"{source}: {err}") from None
            raise


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario TOML file; ConfigError on any problem."""
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"{p}: scenario file not found" if not p.exists()
                          else f"{p}: is not a file")
    try:
        raw = tomllib.loads(p.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{p}: not valid TOML: {err}") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{p}: not a text (UTF-8) file") from None
    return Scenario.from_dict(raw, source=str(p))


# ----------------------------------------------------------------- parsing
def _table(raw: dict, key: str, where: str) -> dict:
    value = raw.get(key, {})
    if not isinstance(value, dict):
        raise ConfigError(f"{where}{key} must be a table, got {value!r}")
    return value


def _parse_sensor(table: dict, base: dict, where: str) -> SensorModel:
    check_keys(table, where, optional=_SENSOR_KEYS)
    merged = {**base, **table}
    kind = as_choice(merged["kind"], "kind", SENSOR_KINDS, where)
    sr = as_float(merged["sigma_range"], "sigma_range", where, gt=0)
    sb = as_float(merged["sigma_bearing_deg"], "sigma_bearing_deg", where, gt=0, lt=180)
    mr = as_float(merged["min_range"], "min_range", where, ge=0)
    return SensorModel(kind=kind, sigma_range=sr, sigma_bearing=math.radians(sb), min_range=mr)


def _parse_fleet_values(table: dict, base: dict, where: str) -> dict:
    merged = {**base, **{k: v for k, v in table.items() if k in _FLEET_KEYS}}
    out = {}
    for key in ("v0", "dv_max", "w_max", "tau_v", "tau_w"):
        out[key] = as_float(merged[key], key, where, gt=0)
    if out["dv_max"] >= out["v0"]:
        raise ConfigError(f"{where_prefix(where)}dv_max = {out['dv_max']!r}: must be < v0 = {out['v0']!r} "
                          "(the slowest commanded speed must stay positive)")
    out["dropout_probability"] = as_float(merged["dropout_probability"], "dropout_probability",
                                          where, ge=0, le=1)
    return out


def _parse(raw: dict, source: str) -> Scenario:
    from uavtrack.sim.planners.registry import known_controllers, known_sections, parse_section

    sections = known_sections()
    check_keys(raw, "", required=("Ts", "duration", "target", "uav"),
               optional=[k for k in _TOP_KEYS if k not in ("Ts", "duration", "target", "uav")]
               + list(sections))
    name = raw.get("name", Path(source).stem if source else "scenario")
    if not isinstance(name, str) or not name:
        raise ConfigError(f"name = {name!r}: must be a non-empty string")
    if "description" in raw and not isinstance(raw["description"], str):
        raise ConfigError(f"description = {raw['description']!r}: must be a string")
    Ts = as_float(raw["Ts"], "Ts", gt=0)
    duration = as_float(raw["duration"], "duration", gt=0)
    if duration < Ts:
        raise ConfigError(f"duration = {raw['duration']!r}: must be at least one sample time Ts = {Ts:g} s")
    seed = as_int(raw.get("seed", 0), "seed", ge=0)

    # target
    tt = _table(raw, "target", "")
    w = "[target]"
    check_keys(tt, w, required=("position", "speed"), optional=("heading_deg", "process_noise_q"))
    pos = as_vector(tt["position"], "position", 2, w)
    target = TargetSpec(position=(pos[0], pos[1]), speed=as_float(tt["speed"], "speed", w, ge=0),
                        heading=math.radians(as_float(tt.get("heading_deg", 0.0), "heading_deg", w)),
                        process_noise_q=as_float(tt.get("process_noise_q", 0.01), "process_noise_q", w, gt=0))

    # filter
    ft = _table(raw, "filter", "")
    w = "[filter]"
    check_keys(ft, w, optional=("P0_diag", "P0", "initial_estimate", "gating", "gate_probability"))
    if "P0" in ft and "P0_diag" in ft:
        raise ConfigError(f"{w} give either P0 or P0_diag, not both")
    if "P0" in ft:
        rows = ft["P0"]
        if not isinstance(rows, list) or len(rows) != 4:
            raise ConfigError(f"{w} P0 = {rows!r}: must be a 4x4 list of lists")
        P0 = np.array([as_vector(r, f"P0[{i}]", 4, w) for i, r in enumerate(rows)])
    else:
        P0 = np.diag(as_vector(ft.get("P0_diag", [100.0, 50.0, 100.0, 50.0]), "P0_diag", 4, w))
    if not is_spd(P0):
        raise ConfigError(f"{w} P0 = {P0.tolist()!r}: must be symmetric positive definite")
    init = as_choice(ft.get("initial_estimate", "sampled"), "initial_estimate", ("sampled", "truth"), w)
    gating = as_bool(ft.get("gating", True), "gating", w)
    gp = as_float(ft.get("gate_probability", 0.9999), "gate_probability", w, gt=0, lt=1)
    filt = FilterSpec(P0=P0, initial_estimate=init, gate_probability=gp if gating else None)

    # sensors and fleet defaults
    st = _table(raw, "sensor", "")
    base_sensor = _parse_sensor(st, _DEFAULT_SENSOR, "[sensor]")
    base_sensor_dict = {**_DEFAULT_SENSOR, **st}
    fl = _table(raw, "fleet", "")
    check_keys(fl, "[fleet]", optional=_FLEET_KEYS)
    fleet_base = _parse_fleet_values(fl, _DEFAULT_FLEET, "[fleet]")

    uav_tables = raw["uav"]
    if not isinstance(uav_tables, list) or not uav_tables:
        raise ConfigError("uav must be a non-empty array of tables ([[uav]] entries)")
    uavs = []
    for i, ut in enumerate(uav_tables):
        w = f"[uav.{i + 1}]"
        if not isinstance(ut, dict):
            raise ConfigError(f"{w} must be a table")
        check_keys(ut, w, required=("initial_state",), optional=_FLEET_KEYS + ("sensor",))
        state = np.array(as_vector(ut["initial_state"], "initial_state", 5, w))
        vals = _parse_fleet_values(ut, fleet_base, w)
        sens_tab = ut.get("sensor", {})
        if not isinstance(sens_tab, dict):
            raise ConfigError(f"{w} sensor must be a table")
        sensor = _parse_sensor(sens_tab, base_sensor_dict, f"{w}.sensor") if sens_tab else base_sensor
        rng0 = math.hypot(target.position[0] - state[0], target.position[1] - state[1])
        if rng0 <= max(sensor.min_range, 0.0) or rng0 == 0.0:
            raise ConfigError(f"{w} initial_state = {state.tolist()!r}: starts {rng0:g} m from the target; "
                              f"must be farther than the sensor's min_range = {sensor.min_range:g} m")
        if state[3] <= 0:
            raise ConfigError(f"{w} initial_state speed = {state[3]!r}: must be > 0")
        params = UAVParams(v0=vals["v0"], dv_max=vals["dv_max"], w_max=vals["w_max"],
                           tau_v=vals["tau_v"], tau_w=vals["tau_w"])
        uavs.append(UAVSpec(initial_state=state, params=params, sensor=sensor,
                            dropout_probability=vals["dropout_probability"]))

    ct = _table(raw, "controller", "")
    check_keys(ct, "[controller]", optional=("name",))
    controller = as_choice(ct.get("name", "cruise"), "name", known_controllers(), "[controller]")

    faults = parse_faults(raw["fault"], [u.sensor for u in uavs], Ts, duration) if "fault" in raw \
        else FaultSchedule()

    scenario = Scenario(name=name, Ts=Ts, duration=duration, seed=seed, target=target, filter=filt,
                        uavs=tuple(uavs), controller=controller, raw=raw, source=source, faults=faults)
    for sec in sections:
        if sec in raw:
            tab = raw[sec]
            if not isinstance(tab, dict):
                raise ConfigError(f"{sec} must be a table")
            parse_section(sec, tab, scenario)
    return scenario
