"""What a solver backend is: the interface between one TrackingProblem and one solver.

A backend is constructed once per closed loop from the frozen
:class:`ocp.problem.TrackingProblem` and its own option table, and then
solves one planning instance per sample time. Warm starting, fallbacks and
clipping are the job of :class:`ocp.mpc.NMPCController`, not the backend.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, ClassVar, Mapping

import numpy as np

from ocp.problem import TrackingProblem


@dataclass(frozen=True)
class PlanningInstance:
    """The data of one solve.

    uav_state : (n, 5) current UAV states.
    target_mean : (4,) current target estimate ``[x, vx, y, vy]``.
    target_information : (4, 4) current information matrix Y.
    """

    uav_state: np.ndarray
    target_mean: np.ndarray
    target_information: np.ndarray


@dataclass
class WarmStart:
    """What a backend may reuse from the previous solve (already shifted one stage).

    plan : (N, n, 2) initial guess of the commands.
    data : backend-private data (e.g. lifted states, multipliers), or None.
    """

    plan: np.ndarray
    data: Any = None


@dataclass
class BackendSolution:
    """What a backend returns.

    plan : (N, n, 2) commands; hard-bound backends return it inside the bounds.
    objective : the normalized objective Phi of :func:`ocp.prediction.normalized_objective`
        at ``plan`` (nan if unknown).
    success : the solver reports convergence (or its own acceptable termination).
    status : solver status text.
    iterations : solver iterations.
    solve_time : s of wall time inside the solver call.
    warm : data to pass back (after shifting) as :attr:`WarmStart.data`.
    extra : per-step scalars for the results (e.g. ``bound_violation``).
    """

    plan: np.ndarray
    objective: float
    success: bool
    status: str
    iterations: int
    solve_time: float
    warm: Any = None
    extra: dict[str, float] = field(default_factory=dict)


class Backend:
    """Base class of the solver backends.

    Subclasses set ``name``, ``supported_constraints`` (the subset of
    ``{"min_standoff", "min_separation", "state_bounds"}`` they impose
    exactly), ``option_names`` (the option keys they accept; ``None`` to
    validate themselves) and implement :meth:`solve`. Construction refuses a
    problem that asks for a constraint the backend cannot impose, and options
    it does not know.
    """

    name: ClassVar[str] = "base"
    supported_constraints: ClassVar[frozenset[str]] = frozenset()
    option_names: ClassVar[frozenset[str] | None] = frozenset()
    hard_bounds: ClassVar[bool] = True   # the returned plan satisfies eq. (2) exactly

    def __init__(self, problem: TrackingProblem, options: Mapping[str, Any] | None = None):
        from ocp.validation import ConfigError

        self.problem = problem
        self.options = dict(options or {})
        if self.option_names is not None:
            unknown = sorted(set(self.options) - set(self.option_names))
            if unknown:
                raise ConfigError(f"backend {self.name!r}: unknown option(s) {', '.join(map(repr, unknown))}; "
                                  f"accepted: {', '.join(sorted(self.option_names)) or '(none)'}")
        wanted = requested_constraints(problem)
        missing = sorted(wanted - set(self.supported_constraints))
        if missing:
            raise ConfigError(f"backend {self.name!r} cannot impose {', '.join(missing)} exactly; "
                              f"use a backend that can (e.g. ipopt) or switch them off in [nmpc]")

    def solve(self, instance: PlanningInstance, warm: WarmStart) -> BackendSolution:
        raise NotImplementedError(f"backend {self.name!r} does not implement solve()")

    def describe(self) -> dict[str, Any]:
        return {"backend": self.name, "options": dict(self.options)}


def requested_constraints(problem: TrackingProblem) -> set[str]:
    """The optional hard constraints a problem switches on."""
    s = problem.settings
    out = set()
    if s.min_standoff > 0:
        out.add("min_standoff")
    if s.min_separation > 0:
        out.add("min_separation")
    if s.state_bounds:
        out.add("state_bounds")
    return out
