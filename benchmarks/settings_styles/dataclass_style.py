"""Prototype: the same tables declared with dataclass field metadata and one generic parser."""
from __future__ import annotations

import math
import typing
from dataclasses import MISSING, dataclass, field, fields
from typing import Any, Literal


class ConfigError(ValueError):
    pass


def setting(default=MISSING, doc="", *, gt=None, ge=None, lt=None, le=None, choices=None):
    return field(default=default, metadata={"doc": doc, "gt": gt, "ge": ge, "lt": lt, "le": le})


def _check(value, name, typ, meta, where):
    lead = f"{where} " if where else ""
    origin = typing.get_origin(typ)
    if origin is Literal:
        if value not in typing.get_args(typ):
            return f"{lead}{name} = {value!r}: unknown; allowed: {', '.join(typing.get_args(typ))}"
        return None
    if typ is bool:
        return None if isinstance(value, bool) else f"{lead}{name} = {value!r}: must be true or false"
    if typ is int:
        if isinstance(value, bool) or not isinstance(value, int):
            return f"{lead}{name} = {value!r}: must be an integer"
    elif typ is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            return f"{lead}{name} = {value!r}: must be a finite number"
    elif typ is str:
        if not isinstance(value, str):
            return f"{lead}{name} = {value!r}: must be a string"
    elif origin is dict:
        if not isinstance(value, dict):
            return f"{lead}{name} = {value!r}: must be a table"
    rules = [(meta.get("gt"), ">", lambda v, b: v > b), (meta.get("ge"), ">=", lambda v, b: v >= b),
             (meta.get("lt"), "<", lambda v, b: v < b), (meta.get("le"), "<=", lambda v, b: v <= b)]
    active = [(b, s, f) for b, s, f in rules if b is not None]
    if active and not all(f(value, b) for b, s, f in active):
        text = " and ".join(f"{s} {b:g}" for b, s, _ in active)
        return f"{lead}{name} = {value!r}: must be a finite number {text}"
    return None


def parse(cls, table: dict, where: str = ""):
    hints = typing.get_type_hints(cls)
    names = [f.name for f in fields(cls)]
    problems = [f"{where + ' ' if where else ''}unknown key {k!r}; allowed keys: {', '.join(names)}"
                for k in table if k not in names]
    values = {}
    for f in fields(cls):
        if f.name not in table:
            if f.default is MISSING and f.default_factory is MISSING:
                problems.append(f"{where + ' ' if where else ''}missing required key {f.name!r}")
            continue
        bad = _check(table[f.name], f.name, hints[f.name], f.metadata, where)
        if bad:
            problems.append(bad)
        else:
            values[f.name] = table[f.name]
    if problems:
        raise ConfigError("\n".join(problems))
    obj = cls(**values)
    for check in getattr(cls, "_checks", ()):
        msg = check(obj)
        if msg:
            raise ConfigError(f"{where + ' ' if where else ''}{msg}")
    return obj


def markdown_table(cls) -> str:
    rows = ["| key | type | default | allowed | meaning |", "|---|---|---|---|---|"]
    for f in fields(cls):
        m = f.metadata
        bounds = ", ".join(f"{s} {m[k]:g}" for k, s in (("gt", ">"), ("ge", ">="), ("lt", "<"), ("le", "<="))
                           if m.get(k) is not None)
        rows.append(f"| `{f.name}` | {f.type} | {f.default!r} | {bounds} | {m.get('doc', '')} |")
    return "\n".join(rows)


@dataclass(frozen=True)
class UAVParams:
    v0: float = setting(100.0, "m/s, cruise speed", gt=0)
    dv_max: float = setting(10.0, "m/s, largest speed-command deviation from v0", gt=0)
    w_max: float = setting(0.35, "rad/s, yaw-rate command limit", gt=0)
    tau_v: float = setting(0.5, "s, time constant of the speed autopilot", gt=0)
    tau_w: float = setting(0.5, "s, time constant of the yaw-rate autopilot", gt=0)

    _checks = (lambda s: None if s.dv_max < s.v0 else
               f"dv_max = {s.dv_max!r}: must be < v0 = {s.v0!r} (the slowest commanded speed must stay positive)",)

    def __post_init__(self):
        parse(type(self), {f.name: getattr(self, f.name) for f in fields(self)})   # direct construction checked too


@dataclass(frozen=True)
class SensorModel:
    kind: Literal["range_bearing", "range", "bearing"] = setting("range_bearing", "what the sensor measures")
    sigma_range: float = setting(20.0, "m, standard deviation of the range noise", gt=0)
    sigma_bearing_deg: float = setting(0.3, "deg, standard deviation of the bearing noise", gt=0, lt=180)
    min_range: float = setting(1.0, "m, no measurement closer than this", ge=0)


@dataclass(frozen=True)
class NMPCSettings:
    horizon: int = setting(9, "prediction stages N (paper: Np = 9)", ge=1, le=200)
    stage_span: int = setting(1, "sample times per stage (1: the paper)", ge=1, le=100)
    objective: Literal["logdet", "det", "trace"] = setting("logdet", "stage cost")
    objective_scale: float = setting(1e-2, "sigma / spread of the per-solve normalization of Phi", gt=0)
    smoothing: float = setting(1e-4, "weight rho of the control-change penalty", ge=0)
    min_standoff: float = setting(0.0, "m, hard standoff from the predicted target (0 = off)", ge=0)
    min_separation: float = setting(0.0, "m, hard separation between UAVs (0 = off)", ge=0)
    state_bounds: bool = setting(False, "the predicted speed and yaw-rate states also obey eq. (2)")
    time_limit: float = setting(0.0, "s of wall time per solve (0 = none)", ge=0)
    options: dict[str, dict[str, Any]] = field(default_factory=dict, metadata={"doc": "per-backend option tables"})
