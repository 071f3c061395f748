"""The NMPC planner family: the ``[nmpc]`` table and one controller per solver backend.

``[controller] name = "ipopt"`` (or ``--controller ipopt``) flies the NMPC with that backend;
the problem settings come from ``[nmpc]``, the backend's options from
``[nmpc.options.<backend>]``. A backend installed through the ``"uavtrack.backends"`` entry
point becomes a controller of the same name.
"""
from __future__ import annotations

import logging
from typing import cast

from ...core.budget import Work
from ...core.errors import ConfigError
from ...ocp.backends import available_backends, backend_class, backends_supporting, make_backend
from ...ocp.nmpc_controller import NMPCController
from ...ocp.problem import NMPCSettings, TrackingProblem, close_range_stage_span
from .registry import PLANAR_VEHICLE, PlannerContext, register_controller, register_provider, register_section
from .three_d import THREE_D_VEHICLE, ModelTeamNMPC, ThreeDNMPC

SECTION = "nmpc"
log = logging.getLogger("uavtrack.nmpc")


def build_problem(context: PlannerContext) -> TrackingProblem:
    """The frozen NMPC problem a planner context describes (``context.settings``: the ``[nmpc]`` table)."""
    settings = cast(NMPCSettings, context.settings) if context.settings is not None else NMPCSettings()
    return TrackingProblem.build(context.Ts, context.uav_params, context.sensors, context.target_model, settings)


def _check_options(settings: NMPCSettings, context: PlannerContext):
    known = available_backends()
    for name in settings.options:
        if name not in known:
            yield f"[nmpc.options.{name}] unknown backend {name!r}; known backends: {', '.join(known)}"


def nmpc_work(backend: str, settings: NMPCSettings | None, n_uavs: int) -> Work:
    """The build of ``backend`` for the ``[nmpc]`` problem of ``n_uavs`` UAVs, with its estimate."""
    s = settings if settings is not None else NMPCSettings()
    return Work(where=f"[nmpc] horizon = {s.horizon}, stage_span = {s.span}",
                what=f"with {n_uavs} UAV(s) building the {backend} problem",
                estimate=backend_class(backend).size_estimate(n_uavs, s, s.backend_options(backend)),
                advice="shorten the look-ahead")


THREE_D_BUILDERS = {"ipopt": lambda context: ThreeDNMPC(context, context.three_d),
                    "rti": lambda context: ModelTeamNMPC(context, "rti")}
"""The backends that fly the 3-D vehicle model, and how each is built (sim/planners/three_d.py)."""


def _factory(backend: str):
    def build(context: PlannerContext):
        if context.vehicle_model == THREE_D_VEHICLE:
            return THREE_D_BUILDERS[backend](context)
        problem = build_problem(context)
        table = cast("NMPCSettings | None", context.settings)
        unset = table is None or table.min_standoff is None
        default_standoff = unset and (problem.settings.min_standoff or 0.0) > 0      # a bearing-only fleet's rule
        if default_standoff and "min_standoff" not in backend_class(backend).supported_constraints:
            able = backends_supporting("min_standoff")
            raise ConfigError(f"controller {backend!r} cannot keep the default standoff of a bearing-only sensor "
                              f"(nmpc.min_standoff = {problem.settings.min_standoff:.1f} m); "
                              f"use {' or '.join(able)}, or set nmpc.min_standoff = 0 to fly without it")
        s = problem.settings
        needed = close_range_stage_span(problem.uavs, problem.sensors, float(s.min_standoff or 0.0), s.horizon, problem.Ts)
        if problem.stage_span < needed:                  # only an explicit stage_span can fall short of the rule
            log.warning("uavtrack: bearing-only sensors on a standoff of %.1f m with nmpc.stage_span = %d: the "
                        "UAVs can lock short of 90 degrees apart; the default (stage_span unset) is %d "
                        "(docs/reproduction.md, \"Sensor kinds\")", float(s.min_standoff or 0.0), problem.stage_span, needed)
        return NMPCController(problem, make_backend(backend, problem, problem.settings.backend_options(backend)))

    def work(tables, n_uavs: int) -> list[Work]:
        return [nmpc_work(backend, tables.get(SECTION), n_uavs)]

    build.size_estimate = work          # type: ignore[attr-defined]  # read by the registry
    return build


def _register_backends() -> None:
    """One controller per registered backend (those registered later included)."""
    for name in available_backends():
        if name not in _registered:
            _registered.add(name)
            doc = (backend_class(name).__doc__ or "").strip().splitlines()
            vehicles = (PLANAR_VEHICLE, THREE_D_VEHICLE) if name in THREE_D_BUILDERS else (PLANAR_VEHICLE,)
            register_controller(name, _factory(name), f"NMPC, backend {name}: {doc[0] if doc else ''}",
                                section=SECTION, vehicle_models=vehicles)


_registered: set[str] = set()
register_section(SECTION, NMPCSettings, _check_options)
register_provider(_register_backends)
