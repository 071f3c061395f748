"""``deadline``: reach a required accuracy by a deadline and keep it, or reach it as early as possible.

The default NMPC minimizes the entropy over the next 4.5 s. This controller asks a different
question: given a required accuracy (``[deadline] accuracy``, m, on ``sqrt(P_xx + P_yy)``) and
optionally a deadline ``T_f`` (``deadline``, s) with a hold time ``H`` (``hold``, s), where should
the team fly *now* so that the estimate is that accurate by ``T_f`` and stays so until
``T_f + H``, or, without a deadline, is that accurate as early as possible?

Two phases:

* **long range** (far from the target, before the deadline): every ``replan_interval`` s the
  shrinking-horizon problem of :mod:`uavtrack.ocp.deadline` is solved over all the time left,
  ``T_f + H - t`` (with an accuracy only: a receding ``horizon`` s), on straight legs that lengthen
  toward the end, with the time the predicted variance spends above ``accuracy^2`` as the cost,
  weighted 10 inside ``[T_f, T_f + H]`` and 0.1 before it (:func:`~uavtrack.ocp.deadline.hold_weights`).
  Each UAV then flies its first leg: speed command the leg's speed, yaw-rate command
  ``heading_gain * wrap(theta - psi)`` clipped to eq. (2); a leg slower than the slowest speed
  command stands for circling in place (yaw-rate command at its bound).
* **close range**: once every UAV is within ``handover_range`` of the estimated target, or the
  hold time has passed, or the accuracy has been reached, the receding NMPC of the ``[nmpc]``
  problem (backend ``backend``) flies the team for the rest of the run, as the default NMPC.

The measurements behind the choice are in ``docs/deadline.md``.
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np
from pydantic import Field, model_validator

from ...core.budget import Work
from ...core.errors import ConfigError
from ...core.settings import Settings
from ...estimation.geometry import wrap_angle
from ...estimation.linalg import spd_inverse
from ...ocp.backends import backend_class, backends_supporting, make_backend
from ...ocp.deadline import LongRangePlanner, LongRangeSolution, hold_weights
from ...ocp.nmpc_controller import NMPCController
from ...ocp.problem import NMPCSettings, TrackingProblem
from ...ocp.protocol import ControlStats
from .registry import PlannerContext, register_controller, register_section

SECTION = "deadline"
DEFAULT_HOLD_S = 300.0
"""s, the default hold time (docs/deadline.md, "The hold time")."""


class DeadlineSettings(Settings):
    """The ``[deadline]`` table: the criterion and the long-range planner (docs/deadline.md)."""

    deadline: float | None = Field(None, gt=0, description="s, T_f: the accuracy must be reached by this time "
                                   "and kept for hold s after it (deadline + hold within the run; "
                                   "default: none, the accuracy as early as possible)")
    accuracy: float | None = Field(None, gt=0, allow_inf_nan=False,
                                   description="m, required position accuracy sqrt(Pxx + Pyy) (required)")
    hold: float = Field(DEFAULT_HOLD_S, gt=0, allow_inf_nan=False,
                        description="s, how long after the deadline the accuracy must be kept "
                                    "(docs/deadline.md: long enough that a fly-over at T_f cannot pass)")
    horizon: float = Field(1500.0, gt=0, description="s, receding long-range horizon when only an accuracy is given")
    backend: str = Field("rti", description="NMPC backend of the close-range phase "
                         "(the default [nmpc] problem: the paper's)")
    handover_range: float = Field(5000.0, ge=0, description="m, the NMPC takes over once every UAV is this close "
                                  "to the estimated target (0: only after the deadline or the accuracy)")
    replan_interval: float = Field(20.0, gt=0, description="s between two long-range solves (shorter when the "
                                   "first leg is shorter)")
    legs: int = Field(8, ge=1, le=40, description="straight legs per UAV in the long-range plan")
    parts: int = Field(32, ge=1, le=400,
                       description="equal parts of the horizon; the legs span 1, 1, 2, 3, ... of them")
    fusions: int = Field(4, ge=1, le=100, description="predict/fuse sub-steps per part (accuracy of the prediction)")
    max_iter: int = Field(60, ge=1, le=10000, description="IPOPT iterations per long-range solve and start")
    heading_gain: float = Field(1.0, gt=0, description="1/s, yaw-rate command per rad of heading error")
    spread_deg: float = Field(40.0, ge=0, le=180, description="deg, the first solve also starts from headings "
                              "fanned out by +-this from the line of sight")

    @model_validator(mode="after")
    def _criterion(self):
        if self.parts < self.legs:
            raise ValueError(f"parts = {self.parts} must be >= legs = {self.legs}")
        return self


def _check(settings: DeadlineSettings, context: PlannerContext):
    duration = getattr(context, "duration", None)
    if settings.deadline is not None and settings.accuracy is None:
        yield (f"[deadline] deadline = {settings.deadline!r} needs an accuracy: the required sqrt(Pxx + Pyy) "
               f"(m) to reach by then; allowed: accuracy > 0")
    elif settings.deadline is not None and duration is not None and settings.deadline > duration + 1e-9:
        yield (f"[deadline] deadline = {settings.deadline!r}: longer than the run (duration = {duration:g} s); "
               f"allowed: 0 < deadline <= {duration:g} s - hold")
    elif (settings.deadline is not None and duration is not None
          and settings.deadline + settings.hold > duration + 1e-9):
        yield (f"[deadline] deadline + hold = {settings.deadline:g} + {settings.hold:g} s runs past the run "
               f"(duration = {duration:g} s); allowed: deadline + hold <= {duration:g} s")


class DeadlineController:
    """Long-range shrinking-horizon planning for a deadline / accuracy, then the receding NMPC.

    Parameters
    ----------
    context : the planner context; ``context.settings`` is the :class:`DeadlineSettings`.
    nmpc_settings : the ``[nmpc]`` problem of the close-range phase.
    """

    name = "deadline"

    def __init__(self, context: PlannerContext, nmpc_settings: NMPCSettings | None = None):
        # the close-range NMPC is the paper's problem unless nmpc_settings is given
        s = context.settings if isinstance(context.settings, DeadlineSettings) else DeadlineSettings.model_validate({})
        if s.accuracy is None:
            raise ConfigError("[deadline] needs accuracy (m, the required sqrt(Pxx + Pyy)), and optionally "
                              "deadline (s, when it must be reached) and hold (s, how long it must be kept); "
                              "allowed: accuracy > 0")
        problems = list(_check(s, context))
        if problems:
            raise ConfigError(problems[0])
        self.deadline: float | None = s.deadline
        self.hold: float = float(s.hold) if s.deadline is not None else 0.0    # s after the deadline
        self.settings = s
        self.Ts = context.Ts
        self._lower, self._upper = context.control_lower, context.control_upper
        self._cruise = context.cruise_controls
        self._sensors = context.sensors
        speed_bounds = np.stack([self._lower[:, 0], self._upper[:, 0]], axis=1)
        # the close-range problem first: a backend that cannot fly it is refused before the long-range NLP is built
        problem = TrackingProblem.build(context.Ts, context.uav_params, context.sensors, context.target_model,
                                        nmpc_settings or NMPCSettings())
        standoff = problem.settings.min_standoff or 0.0
        if standoff > 0 and "min_standoff" not in backend_class(s.backend).supported_constraints:
            raise ConfigError(f"[deadline] backend = {s.backend!r} cannot keep the close-range phase's standoff "
                              f"(min_standoff = {problem.settings.min_standoff:.1f} m; bearing-only sensors get one "
                              f"by default); allowed: {', '.join(backends_supporting('min_standoff'))}")
        self.long_range = LongRangePlanner(context.Ts, context.sensors, context.target_model, speed_bounds,
                                           parts=s.parts, legs=s.legs, fusions=s.fusions, max_iter=s.max_iter)
        self.nmpc = NMPCController(problem, make_backend(s.backend, problem,
                                                         problem.settings.backend_options(s.backend)))
        self.reset()

    def reset(self) -> None:
        self.nmpc.reset()
        self._plan: tuple[float, LongRangeSolution] | None = None     # (t of the plan, its solution)
        self._next_solve = -math.inf
        self._close = False        # the NMPC flies from now on

    # ----------------------------------------------------------- helpers
    def _horizon_left(self, t: float) -> float:
        return self.deadline + self.hold - t if self.deadline is not None else self.settings.horizon

    def _guesses(self, uav_state, target_mean) -> list[np.ndarray]:
        L, n = self.settings.legs, uav_state.shape[0]
        los = np.arctan2(target_mean[2] - uav_state[:, 1], target_mean[0] - uav_state[:, 0])
        if self._plan is not None:
            return [self._plan[1].headings]
        # the outermost UAVs at +-spread_deg, the others evenly between (one UAV: no fan)
        spread = math.radians(self.settings.spread_deg)
        fan = spread * (np.arange(n) - (n - 1) / 2.0) / ((n - 1) / 2.0) if n > 1 else np.zeros(1)
        return [np.tile(los + sign * fan, (L, 1)) for sign in (0.0, 1.0, -1.0)]

    def _leg_command(self, t: float, uav_state: np.ndarray) -> np.ndarray:
        assert self._plan is not None             # compute() plans before the first leg command
        t_plan, sol = self._plan
        ends = np.cumsum(sol.durations)
        leg = min(int(np.searchsorted(ends, t - t_plan + 1e-9, side="right")), len(ends) - 1)
        err = wrap_angle(sol.headings[leg] - uav_state[:, 2])
        yaw = self.settings.heading_gain * err
        loiter = sol.speeds[leg] < self._lower[:, 0] - 1e-6        # a leg slower than flight: circle in place
        yaw = np.where(loiter, self._upper[:, 1], yaw)
        u = np.stack([sol.speeds[leg], yaw], axis=1)
        return np.clip(u, self._lower, self._upper)

    def _handover(self, t: float, uav_state, target_mean, target_information) -> str | None:
        s = self.settings
        if self.deadline is not None and t >= self.deadline + self.hold - 1e-9:
            return "hold time passed"
        if s.accuracy is not None:
            P = spd_inverse(np.asarray(target_information, dtype=float))
            if math.sqrt(max(P[0, 0] + P[2, 2], 0.0)) <= s.accuracy:
                return "accuracy reached"
        if s.handover_range > 0:
            r = np.hypot(uav_state[:, 0] - target_mean[0], uav_state[:, 1] - target_mean[2])
            if np.all(r <= s.handover_range):
                return "within handover range"
        return None

    # ----------------------------------------------------------- protocol
    def compute(self, t: float, uav_state: np.ndarray, target_mean: np.ndarray,
                target_information: np.ndarray) -> tuple[np.ndarray, ControlStats]:
        """Commands (n, 2) at time ``t`` (s) and the step's stats (``extra``: ``phase`` 0 long range,
        1 NMPC; in the long range also ``horizon_left`` s and ``predicted_sigma_end`` m)."""
        x = np.asarray(uav_state, dtype=float)
        m = np.asarray(target_mean, dtype=float)
        if not self._close and self._handover(t, x, m, target_information) is not None:
            self._close = True
            self.nmpc.reset()
        if self._close:
            u, stats = self.nmpc.compute(t, x, m, target_information)
            stats.extra["phase"] = 1.0
            return u, stats
        T_h = self._horizon_left(t)
        if t >= self._next_solve - 1e-9 or self._plan is None:
            P = spd_inverse(np.asarray(target_information, dtype=float))
            s = self.settings
            if self.deadline is not None:
                weights = hold_weights(s.parts, T_h, self.deadline - t, self.hold)
                sol = self.long_range.solve(x[:, :2], m, P, T_h, s.accuracy, False, self._guesses(x, m),
                                            part_weights=weights, min_speed=np.zeros(x.shape[0]))
            else:
                sol = self.long_range.solve(x[:, :2], m, P, T_h, s.accuracy, False, self._guesses(x, m))
            fresh = np.all(np.isfinite(sol.headings)) and np.all(np.isfinite(sol.speeds))
            if fresh:
                self._plan = (t, sol)
            first_leg = float(sol.durations[0])
            self._next_solve = t + max(min(s.replan_interval, first_leg), self.Ts)
            extra = {"phase": 0.0, "horizon_left": T_h, "predicted_sigma_end": float(sol.sigma[-1])}
            if self._plan is None:
                return self._cruise.copy(), ControlStats(solve_time=sol.solve_time, iterations=sol.iterations,
                                                         status=f"long range: {sol.status}"[:120], success=False,
                                                         fallback=True, extra=extra)
            return self._leg_command(t, x), ControlStats(
                solve_time=sol.solve_time, iterations=sol.iterations, status=f"long range: {sol.status}"[:120],
                success=bool(fresh), fallback=not fresh, objective=sol.cost, extra=extra)
        extra = {"phase": 0.0, "horizon_left": T_h}
        return self._leg_command(t, x), ControlStats(status="long range: leg flown", extra=extra)

    def describe(self) -> dict[str, Any]:
        return {"name": self.name, "deadline": {**self.settings.to_table(), "deadline": self.deadline,
                                                "hold": self.hold if self.deadline is not None else None},
                "nmpc": self.nmpc.describe()}


def make_deadline(context: PlannerContext) -> DeadlineController:
    """Deadline / accuracy planner: long-range shrinking horizon to T_f, then the NMPC close in."""
    return DeadlineController(context)


def deadline_work(tables, n_uavs: int) -> list[Work]:
    """The long-range NLP and the close-range backend, each with its estimate."""
    from .nmpc import nmpc_work

    s = tables.get(SECTION) or DeadlineSettings()
    long_range = Work(where=f"[deadline] legs = {s.legs}, parts = {s.parts}, fusions = {s.fusions}, "
                            f"max_iter = {s.max_iter}",
                      what=f"with {n_uavs} UAV(s) the long-range plan",
                      estimate=LongRangePlanner.size_estimate(n_uavs, s.parts, s.legs, s.fusions, s.max_iter),
                      advice="use fewer legs, parts or fusions, or a smaller max_iter")
    return [long_range, nmpc_work(s.backend, tables.get("nmpc"), n_uavs)]


setattr(make_deadline, "size_estimate", deadline_work)
register_section(SECTION, DeadlineSettings, _check)
register_controller(SECTION, make_deadline,
                    "plan for the accuracy at a deadline T_f, or the earliest time an accuracy is reached",
                    section=SECTION)
