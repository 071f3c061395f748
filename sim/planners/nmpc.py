"""Plugin: the ``[nmpc]`` scenario table and one controller per NMPC backend.

``[controller] name = "ipopt"`` (or ``--controller ipopt``) flies the NMPC
with that backend; the shared problem settings come from ``[nmpc]``, the
backend's options from ``[nmpc.options.<backend>]``.
"""
from __future__ import annotations

from typing import TYPE_CHECKING

from uavtrack.ocp.backends import available_backends, backend_class, make_backend
from uavtrack.ocp.nmpc_controller import NMPCController
from uavtrack.ocp.problem import NMPCSettings, TrackingProblem
from uavtrack.ocp.config import ConfigError
from uavtrack.sim.planners.registry import register_controller, register_section

if TYPE_CHECKING:
    from uavtrack.sim.config.scenario import Scenario


def nmpc_settings(scenario: "Scenario") -> NMPCSettings:
    """The validated ``[nmpc]`` settings of a scenario (defaults if the table is absent)."""
    return NMPCSettings.from_table(scenario.section("nmpc"))


def build_problem(scenario: "Scenario", settings: NMPCSettings | None = None) -> TrackingProblem:
    """The frozen NMPC problem of a scenario."""
    return TrackingProblem.build(scenario.Ts, scenario.uav_params, scenario.sensors, scenario.target_model,
                                 settings if settings is not None else nmpc_settings(scenario))


def _parse_nmpc(table: dict, scenario: "Scenario") -> NMPCSettings:
    settings = NMPCSettings.from_table(table)
    known = available_backends()
    for name in settings.options:
        if name not in known:
            raise ConfigError(f"[nmpc.options.{name}]: unknown backend {name!r}; known backends: {', '.join(known)}")
    return settings


def _factory(name: str):
    def build(scenario: "Scenario") -> NMPCController:
        settings = nmpc_settings(scenario)
        problem = build_problem(scenario, settings)
        return NMPCController(problem, make_backend(name, problem, settings.backend_options(name)))
    return build


register_section("nmpc", _parse_nmpc)
for _name in available_backends():
    _doc = (backend_class(_name).__doc__ or "").strip().splitlines()
    register_controller(_name, _factory(_name), f"NMPC, backend {_name}: {_doc[0] if _doc else ''}")
