"""Solver backends for the NMPC problem, selected by name.

``make_backend("ipopt", problem, options)`` builds one; unknown names are refused with the list
of known ones. Backend modules register themselves with :func:`register_backend` when imported;
the built-in modules are imported on first use, and installed packages add backends through the
entry point group ``"uavtrack.backends"`` (name = backend name, value = its
:class:`~uavtrack.ocp.backends.base.Backend` subclass).

Two options of every backend's table are handled here, not by the backend:

``solver_process`` : true | false | ``"auto"`` (default)
    run the solves in a child process that can be stopped
    (:class:`~uavtrack.ocp.backends.worker.SolverProcess`): ``[nmpc] time_limit`` then ends a
    step when it passes (the step falls back), and a solve that never returns is killed after
    ``hang_limit``. ``"auto"``: for a backend that can hang (fatrop), and for every backend
    when ``time_limit > 0`` (except a real-time iteration with ``prepare``, whose state between
    steps lives in this process).
``hang_limit`` : s (> 0, default 30)
    the watchdog's limit on one solve without a time limit.
"""
from __future__ import annotations

import importlib
import warnings
from importlib.metadata import entry_points
from typing import Any, Mapping

from .base import Backend, BackendSolution, PlanningInstance, WarmStart
from ..problem import TrackingProblem
from ...core.errors import ConfigError

ENTRY_POINT_GROUP = "uavtrack.backends"
_BACKENDS: dict[str, type[Backend]] = {}
_BACKEND_MODULES: tuple[str, ...] = ("uavtrack.ocp.backends.casadi.solvers", "uavtrack.ocp.backends.casadi.rti",
                                     "uavtrack.ocp.backends.gradient.solver")
_loaded = False


def register_backend(cls: type[Backend]) -> type[Backend]:
    """Class decorator: make ``cls`` available under ``cls.name``."""
    if not (isinstance(cls, type) and issubclass(cls, Backend)):
        raise TypeError(f"{cls!r} is not a subclass of uavtrack.ocp.backends.base.Backend")
    if not cls.name.isidentifier():
        raise ValueError(f"backend name {cls.name!r}: must be an identifier (letters, digits, _)")
    _BACKENDS[cls.name] = cls
    return cls


def _load() -> None:
    global _loaded
    if not _loaded:
        _loaded = True
        for mod in _BACKEND_MODULES:
            importlib.import_module(mod)
        for ep in entry_points(group=ENTRY_POINT_GROUP):
            if ep.name in _BACKENDS:
                continue
            try:
                register_backend(ep.load())
            except Exception as err:   # a broken plug-in must not break the toolkit
                warnings.warn(f"uavtrack: backend plug-in {ep.name!r} ({ep.value}) failed to load: "
                              f"{type(err).__name__}: {err}", RuntimeWarning, stacklevel=2)


def available_backends() -> list[str]:
    _load()
    return sorted(_BACKENDS)


def backend_class(name: str) -> type[Backend]:
    _load()
    if name not in _BACKENDS:
        raise ConfigError(f"unknown NMPC backend {name!r}; known backends: {', '.join(available_backends())}")
    return _BACKENDS[name]


def backends_supporting(constraint: str) -> list[str]:
    """The registered backends that impose ``constraint`` (e.g. ``"min_standoff"``) exactly."""
    return [n for n in available_backends() if constraint in backend_class(n).supported_constraints]


PROCESS_OPTIONS = ("solver_process", "hang_limit")


def make_backend(name: str, problem: TrackingProblem, options: Mapping[str, Any] | None = None) -> Backend:
    """Construct backend ``name`` for ``problem`` with its ``options`` table (in a stoppable
    solver process if its option ``solver_process`` asks for one, see the module docstring)."""
    from .worker import HANG_LIMIT, SolverProcess, wants_solver_process

    options = dict(options or {})
    where = f"[nmpc.options.{name}]"
    process = options.pop("solver_process", "auto")
    if not (isinstance(process, bool) or process == "auto"):
        raise ConfigError(f"{where} solver_process = {process!r}: must be true, false or \"auto\"")
    hang_limit = options.pop("hang_limit", HANG_LIMIT)
    if isinstance(hang_limit, bool) or not isinstance(hang_limit, (int, float)) or not 0 < hang_limit < 1e6:
        raise ConfigError(f"{where} hang_limit = {hang_limit!r}: must be a number of seconds, "
                          "greater than 0 and below 1e6")
    backend = backend_class(name)(problem, options)
    time_limit = problem.settings.time_limit
    if process is True and getattr(backend, "prepares", False):
        raise ConfigError(f"{where} solver_process = true cannot be combined with prepare = true "
                          "(the prepared step lives in this process); set one of them to false")
    if wants_solver_process(backend, process, time_limit):
        return SolverProcess(backend, time_limit=time_limit, hang_limit=float(hang_limit))
    return backend


__all__ = ["Backend", "BackendSolution", "PlanningInstance", "WarmStart", "register_backend",
           "available_backends", "backend_class", "backends_supporting", "make_backend", "PROCESS_OPTIONS"]
