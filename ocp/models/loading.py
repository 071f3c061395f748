"""Finding a model by name: the built-ins, entry points, and ``"package.module:Class"``.

A scenario table names its model with ``model = ...`` and gives the model's parameters in the
same table. The name is one of the built-ins (:data:`BUILT_INS`), a name another package
registers in the entry-point group of the family (``uavtrack.vehicles``, ``uavtrack.targets``,
``uavtrack.sensors``), or ``"package.module:Class"``. The class must derive from the family's
protocol (:mod:`.base`) and its parameters are checked by its own declaration.
"""
from __future__ import annotations

import importlib
import logging
from importlib.metadata import entry_points
from typing import Any, Mapping

import numpy as np

from ...core.errors import ConfigError
from .base import Model, SensorModel, TargetMotionModel, VehicleModel
from .sensors import SENSORS
from .targets import TARGETS
from .vehicles import VEHICLES

log = logging.getLogger("uavtrack.models")

PROTOCOLS: dict[str, type[Model]] = {"vehicle": VehicleModel, "target": TargetMotionModel, "sensor": SensorModel}
ENTRY_POINT_GROUPS: dict[str, str] = {"vehicle": "uavtrack.vehicles", "target": "uavtrack.targets",
                                      "sensor": "uavtrack.sensors"}
BUILT_INS: dict[str, dict[str, type[Model]]] = {
    "vehicle": {c.model_name: c for c in VEHICLES},
    "target": {c.model_name: c for c in TARGETS},
    "sensor": {c.model_name: c for c in SENSORS},
}
_REQUIRED: dict[str, tuple[str, ...]] = {
    "vehicle": ("state_names", "control_names", "step", "pose", "control_bounds", "hold_control"),
    "target": ("state_names", "transition", "process_noise", "position", "initial_state"),
    "sensor": ("measurement_names", "angles", "measure", "noise_covariance", "valid"),
}


def _entry_point_class(family: str, name: str):
    try:
        found = [ep for ep in entry_points(group=ENTRY_POINT_GROUPS[family]) if ep.name == name]
    except Exception:   # a broken distribution's metadata: treat as absent
        return None
    if not found:
        return None
    try:
        return found[0].load()
    except Exception as err:
        raise ConfigError(f"the {family} model {name!r} of entry point {found[0].value!r} does not import "
                          f"({type(err).__name__}: {str(err).splitlines()[0] if str(err) else ''})") from None


def known_models(family: str) -> list[str]:
    """Names a scenario can use for a model of ``family`` without a module path."""
    names = set(BUILT_INS[family])
    try:
        names |= {ep.name for ep in entry_points(group=ENTRY_POINT_GROUPS[family])}
    except Exception:
        pass
    return sorted(names)


def model_class(family: str, name: str, where: str) -> type[Model]:
    """The class named ``name`` for ``family`` (``"vehicle"``, ``"target"``, ``"sensor"``).

    ConfigError, one line naming ``where`` (the scenario table), the model and what is wrong: an
    unknown name, a path that does not import, or a class that lacks a member of the protocol.
    """
    if family not in PROTOCOLS:
        raise ValueError(f"family {family!r}: allowed: {', '.join(PROTOCOLS)}")
    if not isinstance(name, str) or not name:
        raise ConfigError(f"{where} model = {name!r}: must be a model name or \"package.module:Class\"")
    cls = BUILT_INS[family].get(name)
    if cls is None and ":" not in name:
        cls = _entry_point_class(family, name)
        if cls is None:
            raise ConfigError(f"{where} model = {name!r} is not a known {family} model; known: "
                              f"{', '.join(known_models(family))}, or \"package.module:Class\"")
    if cls is None:
        module_name, _, attr = name.partition(":")
        try:
            module = importlib.import_module(module_name)
        except Exception as err:
            raise ConfigError(f"{where} model = {name!r}: module {module_name!r} does not import "
                              f"({type(err).__name__}: {str(err).splitlines()[0] if str(err) else ''})") from None
        cls = getattr(module, attr, None) if attr else None
        if cls is None:
            raise ConfigError(f"{where} model = {name!r}: module {module_name!r} has no {attr!r}")
    return check_protocol(family, cls, f"{where} model = {name!r}")


def check_protocol(family: str, cls: Any, where: str) -> type[Model]:
    """``cls`` if it is a concrete subclass of the family's protocol, else ConfigError naming
    the first missing member."""
    protocol = PROTOCOLS[family]
    if not isinstance(cls, type) or not issubclass(cls, protocol):
        raise ConfigError(f"{where}: {cls!r} is not a {family} model (a subclass of "
                          f"uavtrack.ocp.models.base.{protocol.__name__})")
    abstract = sorted(getattr(cls, "__abstractmethods__", ()))
    if abstract:
        raise ConfigError(f"{where}: {cls.__name__} does not implement {abstract[0]}")
    for member in _REQUIRED[family]:
        declared = next((k.__dict__[member] for k in cls.__mro__ if member in k.__dict__), None)
        if declared is None or (isinstance(declared, tuple) and not declared):
            raise ConfigError(f"{where}: {cls.__name__} does not declare {member}")
    return cls


def build_model(family: str, table: Mapping[str, Any], where: str, default: str | None = None) -> Model:
    """The model a scenario table describes: ``model`` names the class, the other keys are its
    parameters (checked by the class's declaration); ``default`` when the table has no ``model``."""
    table = dict(table)
    name = table.pop("model", default)
    cls = model_class(family, name, where)
    return cls.from_table(table, where)


def check_finite_jacobians(model: Model, where: str, *, x: np.ndarray | None = None,
                           u: np.ndarray | None = None, Ts: float = 0.5,
                           target: TargetMotionModel | None = None, pose: np.ndarray | None = None) -> None:
    """ConfigError if the model's Jacobian at the given point (its initial state) holds NaN or inf."""
    x = np.asarray(x, dtype=float)
    if isinstance(model, VehicleModel):
        A, B = model.jacobians(x, u if u is not None else model.hold_control(x), Ts)
        bad = not (np.all(np.isfinite(A)) and np.all(np.isfinite(B)))
    elif isinstance(model, TargetMotionModel):
        bad = not np.all(np.isfinite(model.transition_matrix(x, Ts)))
    else:
        assert isinstance(model, SensorModel) and target is not None
        H = np.array(model.functions(target)["H"](x, np.asarray(pose, dtype=float)))
        bad = not np.all(np.isfinite(H))
    if bad:
        raise ConfigError(f"{where}: the Jacobian of {type(model).__name__} at the initial state is not finite")
