"""The controller registry: every planner the closed loop can fly, by name.

A controller family registers

* a factory ``factory(scenario) -> Controller`` under one or more names
  (``"cruise"``, ``"lvfg"``, ``"ipopt"``, ``"gradient"``, ...), and
* optionally the scenario table that configures it (``[nmpc]``, ``[lvfg]``)
  with a parser that validates that table at load time.

``[controller] name = "..."`` in a scenario, or ``--controller`` on the
command line, picks one; an unknown name is refused with the list of known
ones.
"""
from __future__ import annotations

import importlib
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Callable

import numpy as np

from uavtrack.ocp.protocol import ControlStats, Controller
from uavtrack.ocp.config import ConfigError

if TYPE_CHECKING:
    from uavtrack.sim.config.scenario import Scenario

ControllerFactory = Callable[["Scenario"], Controller]
SectionParser = Callable[[dict, "Scenario"], Any]


@dataclass(frozen=True)
class _Entry:
    factory: ControllerFactory
    description: str


_CONTROLLERS: dict[str, _Entry] = {}
_SECTIONS: dict[str, SectionParser] = {}

# Modules that register further controller families when imported.
_PLUGINS: tuple[str, ...] = ("uavtrack.sim.planners.lvfg", "uavtrack.sim.planners.nmpc")
_plugins_loaded = False


def register_controller(name: str, factory: ControllerFactory, description: str = "") -> None:
    """Make ``factory`` available as controller ``name``."""
    _CONTROLLERS[name] = _Entry(factory, description)


def register_section(name: str, parser: SectionParser) -> None:
    """Declare the scenario table ``[name]`` and the parser that validates it.

    ``parser(table, scenario)`` returns the parsed settings or raises
    :class:`ConfigError`; it is called when a scenario is loaded.
    """
    _SECTIONS[name] = parser


def _load_plugins() -> None:
    global _plugins_loaded
    if not _plugins_loaded:
        _plugins_loaded = True
        for mod in _PLUGINS:
            importlib.import_module(mod)


def known_controllers() -> list[str]:
    _load_plugins()
    return sorted(_CONTROLLERS)


def controller_descriptions() -> dict[str, str]:
    _load_plugins()
    return {k: v.description for k, v in sorted(_CONTROLLERS.items())}


def known_sections() -> list[str]:
    _load_plugins()
    return sorted(_SECTIONS)


def parse_section(name: str, table: dict, scenario: "Scenario") -> Any:
    """Validate and parse the scenario table ``[name]``."""
    _load_plugins()
    return _SECTIONS[name](table, scenario)


def build_controller(scenario: "Scenario", name: str | None = None) -> Controller:
    """Instantiate the controller ``name`` (default: the scenario's) for ``scenario``."""
    _load_plugins()
    name = scenario.controller if name is None else name
    if name not in _CONTROLLERS:
        raise ConfigError(f"unknown controller {name!r}; known controllers: {', '.join(known_controllers())}")
    return _CONTROLLERS[name].factory(scenario)


# --------------------------------------------------------------- cruise
class CruiseController:
    """Every UAV holds its cruise speed and flies straight: ``u = [v0, 0]``.

    The do-nothing reference: any planner must beat it.
    """

    name = "cruise"

    def __init__(self, cruise_controls: np.ndarray):
        self._u = np.array(cruise_controls, dtype=float)

    def reset(self) -> None:
        pass

    def compute(self, t, uav_state, target_mean, target_information):
        t0 = time.perf_counter()
        u = self._u.copy()
        return u, ControlStats(solve_time=time.perf_counter() - t0, iterations=0, status="ok")

    def describe(self) -> dict[str, Any]:
        return {"name": self.name}


def _cruise_factory(scenario: "Scenario") -> Controller:
    return CruiseController(np.array([u.params.cruise_control for u in scenario.uavs]))


register_controller("cruise", _cruise_factory, "hold cruise speed, fly straight (u = [v0, 0])")
