"""Checked configuration: one clear error line naming the field, the value and what is allowed.

Every user-facing settings object (scenario sections, NMPC problem, backend
options) is parsed through these helpers, so that a typo or an out-of-range
value is refused before anything runs, with a message such as::

    examples/two_uavs.toml: [uav.1] w_max = -0.35: must be a finite number > 0
"""
from __future__ import annotations

import math
from typing import Any, Iterable, Mapping


class ConfigError(ValueError):
    """A user configuration value is wrong. ``str(err)`` is one line for the user."""


def where_prefix(where: str) -> str:
    return f"{where} " if where else ""


def check_keys(table: Mapping[str, Any], where: str, required: Iterable[str] = (),
               optional: Iterable[str] = ()) -> None:
    """Refuse unknown keys (typos) and missing required keys."""
    required, optional = list(required), list(optional)
    allowed = required + optional
    for key in table:
        if key not in allowed:
            raise ConfigError(f"{where_prefix(where)}unknown key {key!r}; allowed keys: {', '.join(allowed) or '(none)'}")
    for key in required:
        if key not in table:
            raise ConfigError(f"{where_prefix(where)}missing required key {key!r}")


def as_float(value: Any, name: str, where: str = "", *, gt: float | None = None,
             ge: float | None = None, lt: float | None = None, le: float | None = None) -> float:
    """A finite float within the given bounds, or a ConfigError."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"{where_prefix(where)}{name} = {value!r}: must be a number")
    v = float(value)
    conds = []
    if gt is not None:
        conds.append((v > gt, f"> {gt:g}"))
    if ge is not None:
        conds.append((v >= ge, f">= {ge:g}"))
    if lt is not None:
        conds.append((v < lt, f"< {lt:g}"))
    if le is not None:
        conds.append((v <= le, f"<= {le:g}"))
    if not math.isfinite(v) or not all(ok for ok, _ in conds):
        rule = " and ".join(text for _, text in conds)
        raise ConfigError(f"{where_prefix(where)}{name} = {value!r}: must be a finite number"
                          + (f" {rule}" if rule else ""))
    return v


def as_int(value: Any, name: str, where: str = "", *, ge: int | None = None,
           le: int | None = None) -> int:
    """An integer within the given bounds, or a ConfigError."""
    if isinstance(value, bool) or not isinstance(value, int):
        raise ConfigError(f"{where_prefix(where)}{name} = {value!r}: must be an integer")
    if (ge is not None and value < ge) or (le is not None and value > le):
        rng = " and ".join(t for t in ((f">= {ge}" if ge is not None else ""),
                                       (f"<= {le}" if le is not None else "")) if t)
        raise ConfigError(f"{where_prefix(where)}{name} = {value!r}: must be an integer {rng}")
    return int(value)


def as_choice(value: Any, name: str, choices: Iterable[str], where: str = "") -> str:
    """One of ``choices``, or a ConfigError listing them."""
    choices = list(choices)
    if value not in choices:
        raise ConfigError(f"{where_prefix(where)}{name} = {value!r}: unknown; allowed: {', '.join(choices)}")
    return value


def as_bool(value: Any, name: str, where: str = "") -> bool:
    if not isinstance(value, bool):
        raise ConfigError(f"{where_prefix(where)}{name} = {value!r}: must be true or false")
    return value


def as_vector(value: Any, name: str, length: int, where: str = "") -> list[float]:
    """A list of ``length`` finite numbers, or a ConfigError."""
    if not isinstance(value, (list, tuple)) or len(value) != length:
        raise ConfigError(f"{where_prefix(where)}{name} = {value!r}: must be a list of {length} numbers")
    return [as_float(v, f"{name}[{i}]", where) for i, v in enumerate(value)]
