"""The planner registry: every controller the closed loop can fly, by name, and the tables that configure them.

A planner family registers

* a factory ``factory(context) -> Controller`` under a name (``"cruise"``, ``"lvfg"``,
  ``"ipopt"``, ...), where ``context`` is a :class:`PlannerContext`: what a planner may know
  (sample time, the UAVs' performance and sensors, the target model, its own settings), never
  the true target;
* optionally the scenario table that configures it (``[nmpc]``, ``[lvfg]``, a plug-in's own
  table), declared once as a :class:`~uavtrack.core.settings.Settings` model and validated when
  a scenario is loaded.

Built-in families are imported on first use. Installed packages add more through entry points
(see ``docs/controllers.md``)::

    [project.entry-points."uavtrack.controllers"]
    mine = "my_package.planner:make_controller"     # name = controller name, value = its factory

A factory may carry the attributes ``settings`` (its table's model; the table is named after the
controller), ``description`` (one line for ``uavtrack controllers``; default: the first line of
its docstring) and ``size_estimate(tables, n_uavs)`` (a list of :class:`~uavtrack.core.budget.Work`,
the builds it will make with their estimates, held to the limits at load and in
:func:`make_controller`). A controller that does not come with the toolkit is contained
(:mod:`~uavtrack.sim.planners.contained`): its failures are recorded per step and never reach
the plant. A name that is taken is refused. NMPC backends plug in through ``"uavtrack.backends"`` (see
:mod:`uavtrack.ocp.backends`); each becomes a controller of the same name.
"""
from __future__ import annotations

import importlib
import logging
from dataclasses import dataclass
from importlib.metadata import entry_points
from typing import Any, Callable, Iterable

import numpy as np

from ...core.errors import ConfigError
from ...core.settings import Settings
from ...estimation.sensors import SensorModel
from ...estimation.target_model import TargetModel
from ...ocp.protocol import Controller
from ...ocp.uav_model import UAVParams, fleet_bounds

ENTRY_POINT_GROUP = "uavtrack.controllers"
PLANAR_VEHICLE = "unicycle_lag"
"""The vehicle model a controller flies unless it declares others (``vehicle_models``)."""
log = logging.getLogger("uavtrack.plugins")


@dataclass(frozen=True)
class PlannerContext:
    """What a planner may know when it is built.

    Ts : sample time (s).
    uav_params : per-UAV performance (n entries).
    sensors : per-UAV sensor models (n entries).
    target_model : the NCV target model of eq. (4)-(5) at ``Ts``.
    settings : the planner family's parsed table (e.g. :class:`~uavtrack.ocp.problem.NMPCSettings`),
        or None if the family has none.
    duration : the run's simulated time (s), if known (a deadline must lie within it).
    vehicles : per-UAV vehicle models (:mod:`uavtrack.ocp.models.vehicles`): the unicycle with
        lags of ``uav_params``, with an altitude channel in a 3-D scenario (empty: planar).
    three_d : the scenario's ``[three_d]`` table, or None for a planar scenario.
    """

    Ts: float
    uav_params: tuple[UAVParams, ...]
    sensors: tuple[SensorModel, ...]
    target_model: TargetModel
    settings: Settings | None = None
    duration: float | None = None
    vehicles: tuple[Any, ...] = ()
    three_d: Any = None

    @property
    def n_uavs(self) -> int:
        return len(self.uav_params)

    @property
    def vehicle_model(self) -> str:
        """The name of the team's vehicle model (``"unicycle_lag"`` when :attr:`vehicles` is empty)."""
        names = {v.model_name for v in self.vehicles} or {PLANAR_VEHICLE}
        return names.pop() if len(names) == 1 else "+".join(sorted(names))

    @property
    def control_lower(self) -> np.ndarray:
        """(n, 2) lower command bounds, eq. (2)."""
        return fleet_bounds(self.uav_params)[0]

    @property
    def control_upper(self) -> np.ndarray:
        """(n, 2) upper command bounds, eq. (2)."""
        return fleet_bounds(self.uav_params)[1]

    @property
    def cruise_controls(self) -> np.ndarray:
        """(n, 2) cruise commands ``[v0, 0]``."""
        return np.array([p.cruise_control for p in self.uav_params])

    def command_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(n, nu) lower and upper command bounds of the vehicle models (eq. (2), and ``|u_h| <= climb_max``
        with an altitude channel); the planar (n, 2) bounds when :attr:`vehicles` is empty."""
        if not self.vehicles:
            return self.control_lower, self.control_upper
        bounds = [v.control_bounds() for v in self.vehicles]
        return np.array([b[0] for b in bounds], dtype=float), np.array([b[1] for b in bounds], dtype=float)

    def hold_commands(self) -> np.ndarray:
        """(n, nu) commands that hold cruise: ``[v0, 0]``, with a climb rate of 0 under an altitude channel."""
        if not self.vehicles:
            return self.cruise_controls
        return np.array([np.asarray(v.hold_control(None), dtype=float) for v in self.vehicles])

    def command_names(self) -> tuple[str, ...]:
        """The names of the command components (``u_v``, ``u_omega`` [, ``u_h``])."""
        return tuple(self.vehicles[0].control_names) if self.vehicles else ("u_v", "u_omega")


ControllerFactory = Callable[[PlannerContext], Controller]
SectionCheck = Callable[[Any, PlannerContext], Iterable[str]]


@dataclass(frozen=True)
class ControllerEntry:
    """A registered controller: its factory, one line of description, the table it reads."""

    name: str
    factory: ControllerFactory
    description: str
    section: str | None
    trusted: bool = False     # comes with the toolkit: built without containment (contained.py)
    vehicle_models: tuple[str, ...] = (PLANAR_VEHICLE,)   # the vehicle models it can fly

    def flies(self, vehicle_model: str) -> bool:
        """True if this controller can fly a team of ``vehicle_model`` vehicles."""
        return vehicle_model in self.vehicle_models


@dataclass(frozen=True)
class SectionEntry:
    """A registered scenario table: its model and an optional check against the rest of the scenario."""

    name: str
    model: type[Settings]
    check: SectionCheck | None = None


_CONTROLLERS: dict[str, ControllerEntry] = {}
_SECTIONS: dict[str, SectionEntry] = {}
_PROVIDERS: list[Callable[[], None]] = []

# Built-in planner families, imported on first use.
_BUILTIN: tuple[str, ...] = ("uavtrack.sim.planners.cruise", "uavtrack.sim.planners.lvfg",
                             "uavtrack.sim.planners.nmpc", "uavtrack.sim.planners.deadline",
                             "uavtrack.sim.planners.geometry_first")
_loaded = False


def register_section(name: str, model: type[Settings], check: SectionCheck | None = None) -> None:
    """Declare the scenario table ``[name]``, validated by ``model`` when a scenario is loaded.

    ``check(settings, context)`` may return problem lines that need the rest of the scenario
    (e.g. a speed within every UAV's bounds); each line names the table and the field.
    """
    if not (isinstance(model, type) and issubclass(model, Settings)):
        raise TypeError(f"section {name!r}: model must be a uavtrack Settings subclass, got {model!r}")
    _SECTIONS[name] = SectionEntry(name, model, check)


def register_controller(name: str, factory: ControllerFactory, description: str = "", *,
                        section: str | None = None, settings: type[Settings] | None = None,
                        vehicle_models: Iterable[str] | None = None) -> None:
    """Make ``factory`` available as controller ``name``.

    ``settings``: the model of its scenario table, registered as ``[section]`` (default: ``[name]``).
    ``section`` alone names an already registered table it reads (e.g. ``"nmpc"``).
    ``vehicle_models``: the names of the vehicle models it flies (default: the factory's
    ``vehicle_models`` attribute, else the planar unicycle with lags only); a scenario of another
    model is refused at load, naming the controller and the model.
    """
    if not isinstance(name, str) or not name.isidentifier():
        raise ValueError(f"controller name {name!r}: must be an identifier (letters, digits, _)")
    if not callable(factory):
        raise TypeError(f"controller {name!r}: factory {factory!r} is not callable")
    trusted = (getattr(factory, "__module__", "") or "").startswith(__package__ + ".")
    if not trusted:
        load_plugins()       # the built-in names are taken before any plug-in registers
    if name in _CONTROLLERS and _CONTROLLERS[name].factory is not factory:
        raise ValueError(f"controller name {name!r} is taken (by {_origin(_CONTROLLERS[name].factory)}); "
                         "choose another name, or unregister_controller it first")
    if settings is not None:
        section = section or name
        register_section(section, settings)
    if vehicle_models is None:
        vehicle_models = getattr(factory, "vehicle_models", (PLANAR_VEHICLE,))
    vehicles = tuple(vehicle_models) if not isinstance(vehicle_models, str) else (vehicle_models,)
    if not vehicles or not all(isinstance(v, str) and v for v in vehicles):
        raise ValueError(f"controller {name!r}: vehicle_models = {vehicle_models!r}: must be non-empty model names")
    _CONTROLLERS[name] = ControllerEntry(name, factory, description or _first_doc_line(factory), section, trusted,
                                         vehicles)


def _origin(factory: Any) -> str:
    return f"{getattr(factory, '__module__', '?')}.{getattr(factory, '__qualname__', repr(factory))}"


def unregister_controller(name: str) -> None:
    """Remove controller ``name`` (and its table, if no other controller reads it)."""
    entry = _CONTROLLERS.pop(name, None)
    if entry is not None and entry.section and not any(e.section == entry.section for e in _CONTROLLERS.values()):
        _SECTIONS.pop(entry.section, None)


def register_provider(provider: Callable[[], None]) -> None:
    """Call ``provider()`` before every lookup, so it can register controllers that appeared since
    (the NMPC family adds one controller per backend registered at any time)."""
    _PROVIDERS.append(provider)


def _first_doc_line(obj: Any) -> str:
    doc = (getattr(obj, "__doc__", None) or "").strip().splitlines()
    return doc[0] if doc else ""


def load_plugins() -> None:
    """Import the built-in families and every installed ``uavtrack.controllers`` entry point (once)."""
    global _loaded
    if _loaded:
        for provider in _PROVIDERS:
            provider()
        return
    _loaded = True
    for module in _BUILTIN:
        importlib.import_module(module)
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        try:
            factory = ep.load()
            if ep.name in _CONTROLLERS:
                raise ValueError(f"the name is taken by {_origin(_CONTROLLERS[ep.name].factory)}")
            register_controller(ep.name, factory, getattr(factory, "description", ""),
                                settings=getattr(factory, "settings", None))
        except Exception as err:   # a broken plug-in must not break the toolkit: one line, once per process
            text = (str(err).strip().splitlines() or [""])[0]
            log.warning(f"uavtrack: controller plug-in {ep.name!r} ({ep.value}) was not loaded: "
                        f"{type(err).__name__}{': ' + text if text else ''}")
    for provider in _PROVIDERS:
        provider()


def known_controllers() -> list[str]:
    load_plugins()
    return sorted(_CONTROLLERS)


def controller_descriptions() -> dict[str, str]:
    load_plugins()
    return {k: v.description for k, v in sorted(_CONTROLLERS.items())}


def controller_entry(name: str) -> ControllerEntry:
    """The registered controller ``name``; ConfigError listing the known ones otherwise."""
    load_plugins()
    if name not in _CONTROLLERS:
        raise ConfigError(f"unknown controller {name!r}; known controllers: {', '.join(known_controllers())}")
    return _CONTROLLERS[name]


def controllers_flying(vehicle_model: str) -> list[str]:
    """The registered controllers that can fly a team of ``vehicle_model`` vehicles, sorted."""
    load_plugins()
    return sorted(k for k, v in _CONTROLLERS.items() if v.flies(vehicle_model))


def vehicle_problem(name: str, vehicle_model: str) -> str | None:
    """One line if controller ``name`` cannot fly ``vehicle_model`` vehicles, else None."""
    if controller_entry(name).flies(vehicle_model):
        return None
    return (f"[controller] name = {name!r}: cannot fly the vehicle model {vehicle_model!r}; controllers that can: "
            f"{', '.join(controllers_flying(vehicle_model))}")


def known_sections() -> dict[str, SectionEntry]:
    """The scenario tables planners declare, by name."""
    load_plugins()
    return dict(sorted(_SECTIONS.items()))


def make_controller(name: str, context: PlannerContext) -> Controller:
    """Build controller ``name`` for ``context`` (its ``settings`` must be the family's table).

    The size and time estimate of its build is checked first (ConfigError, one line, beyond a
    limit of :mod:`uavtrack.core.budget`). A controller that does not come with the toolkit is
    contained (:class:`~uavtrack.sim.planners.contained.ContainedController`), and a factory of
    one that raises gives a ConfigError of one line.
    """
    entry = controller_entry(name)
    problem = vehicle_problem(name, context.vehicle_model)
    if problem:
        raise ConfigError(problem)
    estimate = getattr(entry.factory, "size_estimate", None)
    if estimate is not None:
        tables = {entry.section: context.settings} if entry.section and context.settings is not None else {}
        for work in estimate(tables, context.n_uavs):
            problem = work.problem()
            if problem:
                raise ConfigError(problem)
    if entry.trusted:
        return entry.factory(context)
    from .contained import ContainedController
    try:
        controller = entry.factory(context)
    except (ConfigError, KeyboardInterrupt):
        raise
    except Exception as err:
        text = (str(err).strip().splitlines() or [""])[0]
        raise ConfigError(f"controller {name!r}: its factory failed: {type(err).__name__}"
                          f"{': ' + text if text else ''}") from None
    lower, upper = context.command_bounds()
    contained: Controller = ContainedController(controller, lower, upper, context.hold_commands(),  # type: ignore[assignment]
                                                names=context.command_names())
    return contained
