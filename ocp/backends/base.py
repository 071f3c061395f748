"""What a solver backend is: the interface between one TrackingProblem and one solver.

A backend is constructed once per closed loop from the frozen
:class:`ocp.problem.TrackingProblem` and its own option table, and then
solves one planning instance per sample time. Warm starting, fallbacks and
clipping are the job of :class:`~uavtrack.ocp.nmpc_controller.NMPCController`, not the backend.
"""
from __future__ import annotations

import abc
from dataclasses import dataclass, field
from typing import Any, ClassVar, Mapping

import numpy as np

from ...core.budget import SizeEstimate
from ...core.errors import ConfigError
from ...core.settings import Settings
from ..prediction import Normalization, normalization_from_values, probe_plans, raw_objective
from ..problem import NMPCSettings, TrackingProblem


@dataclass(frozen=True)
class PlanningInstance:
    """The data of one solve.

    uav_state : (n, 5) current UAV states.
    target_mean : (4,) current target estimate ``[x, vx, y, vy]``.
    target_information : (4, 4) current information matrix Y.
    normalization : the per-solve normalization of Phi (J_hold, sigma), computed
        once by the controller (:meth:`Backend.normalization`) so that every
        backend minimizes the same Phi; ``None``: the backend computes it.
    """

    uav_state: np.ndarray
    target_mean: np.ndarray
    target_information: np.ndarray
    normalization: Normalization | None = None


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


class Backend(abc.ABC):
    """Base class of the solver backends.

    Subclasses set ``name``, ``supported_constraints`` (the subset of
    ``{"min_standoff", "min_separation", "state_bounds"}`` they impose
    exactly), either ``options_model`` (the :class:`~uavtrack.core.settings.Settings`
    model of their option table, validated into ``self.settings``) or ``option_names = None``
    (they validate their options themselves), and implement :meth:`solve`. Construction
    refuses a problem that asks for a constraint the backend cannot impose, and options it
    does not know.
    """

    name: ClassVar[str] = "base"
    supported_constraints: ClassVar[frozenset[str]] = frozenset()
    options_model: ClassVar[type[Settings] | None] = None
    option_names: ClassVar[frozenset[str] | None] = frozenset()
    hard_bounds: ClassVar[bool] = True   # the returned plan satisfies eq. (2) exactly
    can_hang: ClassVar[bool] = False     # its solver may never return: solves run in a stoppable process

    def __init__(self, problem: TrackingProblem, options: Mapping[str, Any] | None = None):
        self.problem = problem
        self.options = dict(options or {})
        self.settings = None
        if self.options_model is not None:
            self.settings = self.options_model.from_table(self.options, f"[nmpc.options.{self.name}]")
        elif self.option_names is not None:
            unknown = sorted(set(self.options) - set(self.option_names))
            if unknown:
                raise ConfigError(f"backend {self.name!r}: unknown option(s) {', '.join(map(repr, unknown))}; "
                                  f"accepted: {', '.join(sorted(self.option_names)) or '(none)'}")
        wanted = requested_constraints(problem)
        missing = sorted(wanted - set(self.supported_constraints))
        if missing:
            raise ConfigError(f"backend {self.name!r} cannot impose {', '.join(missing)} exactly; "
                              f"use a backend that can (e.g. ipopt) or switch them off in [nmpc]")

    @classmethod
    def size_estimate(cls, n_uavs: int, settings: NMPCSettings, options: Mapping[str, Any] | None = None) -> SizeEstimate | None:
        """Memory and time to build this backend for ``n_uavs`` UAVs and the ``[nmpc]`` ``settings``
        (an :class:`~uavtrack.ocp.problem.NMPCSettings`), before anything is built; None: small
        whatever the settings allow. Compared with the limits of :mod:`uavtrack.core.budget` at load."""
        return None

    @abc.abstractmethod
    def solve(self, instance: PlanningInstance, warm: WarmStart) -> BackendSolution:
        """Solve one planning instance from the warm start; never raises for solver trouble
        (report it with ``success=False``)."""

    def check_warm_start(self, warm: WarmStart) -> np.ndarray:
        """The warm-start plan as a float array, or a ConfigError naming its wrong shape / values."""
        plan = np.asarray(warm.plan, dtype=float)
        expected = (self.problem.horizon, self.problem.n_uavs, 2)
        if plan.shape != expected:
            raise ConfigError(f"backend {self.name!r}: initial guess has shape {plan.shape}, expected {expected} "
                              "(horizon, UAVs, [u_v, u_omega])")
        if not np.all(np.isfinite(plan)):
            raise ConfigError(f"backend {self.name!r}: initial guess has non-finite entries")
        return plan

    def probe_objectives(self, instance: PlanningInstance) -> np.ndarray:
        """J (5,) of :func:`ocp.prediction.probe_plans` (numpy reference; backends may
        override with a faster evaluation of the same quantity)."""
        return np.array([raw_objective(self.problem, instance.uav_state, plan, instance.target_mean,
                                       instance.target_information)
                         for plan in probe_plans(self.problem, instance.uav_state)])

    def normalization(self, instance: PlanningInstance) -> Normalization:
        """The instance's normalization (its own if set, else from :meth:`probe_objectives`)."""
        if instance.normalization is not None:
            return instance.normalization
        return normalization_from_values(self.problem, self.probe_objectives(instance))

    def shift_warm(self, data: Any) -> Any:
        """Shift backend-private warm data (``BackendSolution.warm``) one stage; default: drop it."""
        return None

    def solve_cache(self) -> Any:
        """What :meth:`solve` may reuse of the work done for this instance before it (e.g. the
        normalization's probe rollouts); a solve in another process receives it
        (:meth:`adopt_solve_cache`). Default: nothing."""
        return None

    def adopt_solve_cache(self, cache: Any) -> None:
        """Take over :meth:`solve_cache` of a copy of this backend in another process."""

    def describe(self) -> dict[str, Any]:
        options = self.settings.to_table() if self.settings is not None else dict(self.options)
        return {"backend": self.name, "options": options}


def requested_constraints(problem: TrackingProblem) -> set[str]:
    """The optional hard constraints a problem switches on."""
    s = problem.settings
    out = set()
    if s.min_standoff is not None and s.min_standoff > 0:
        out.add("min_standoff")
    if s.min_separation > 0:
        out.add("min_separation")
    if s.state_bounds:
        out.add("state_bounds")
    return out
