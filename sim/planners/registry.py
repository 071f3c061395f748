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
    """

    Ts: float
    uav_params: tuple[UAVParams, ...]
    sensors: tuple[SensorModel, ...]
    target_model: TargetModel
    settings: Settings | None = None
    duration: float | None = None

    @property
    def n_uavs(self) -> int:
        return len(self.uav_params)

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
                        section: str | None = None, settings: type[Settings] | None = None) -> None:
    """Make ``factory`` available as controller ``name``.

    ``settings``: the model of its scenario table, registered as ``[section]`` (default: ``[name]``).
    ``section`` alone names an already registered table it reads (e.g. ``"nmpc"``).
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
    _CONTROLLERS[name] = ControllerEntry(name, factory, description or _first_doc_line(factory), section, trusted)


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
    contained: Controller = ContainedController(controller, context.control_lower, context.control_upper,  # type: ignore[assignment]
                                                context.cruise_controls)
    return contained
