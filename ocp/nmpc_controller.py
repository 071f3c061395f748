"""The receding-horizon NMPC controller: one backend, warm starts, fallbacks (paper section 3.2).

At every sample time :class:`NMPCController` validates the planning
instance, computes the normalization of Phi once (so every backend minimizes
the same function; a backend with ``normalizes_in_solve = True`` computes the
same quantity inside its solve and reports it), warm starts the backend from
the previous plan (and multipliers) shifted one stage, and applies the first
command of the plan.

A plan is applied only if the backend reports success, it is finite, inside
the command bounds of eq. (2) (to 1e-9; backends without hard bounds are
clipped and the violation recorded), and the solve respected the time limit.
Otherwise the controller falls back to the previous plan shifted one stage
(or cruise if there is none), clipped to the bounds, and records why in the
step's :class:`ControlStats` (``success=False, fallback=True``, ``status``).
"""
from __future__ import annotations

import math
import time
from typing import Any, cast

import numpy as np

from ..estimation.linalg import cholesky_succeeds
from .backends.base import Backend, PlanningInstance, WarmStart
from .prediction import predict_next_instance
from .protocol import ControlStats
from .problem import TrackingProblem

BOUND_TOL = 1e-9


def shift_plan(plan: np.ndarray) -> np.ndarray:
    """The plan (N, n, 2) shifted one stage earlier, the last stage repeated."""
    plan = np.asarray(plan, dtype=float)
    return np.concatenate([plan[1:], plan[-1:]], axis=0)


class NMPCController:
    """The :class:`~uavtrack.ocp.protocol.Controller` that plans with an NMPC backend.

    Parameters
    ----------
    problem : the frozen problem description (also the backend's).
    backend : a constructed :class:`ocp.backends.base.Backend` for ``problem``.

    The controller re-plans at every sample time, also with ``stage_span > 1``.
    """

    def __init__(self, problem: TrackingProblem, backend: Backend):
        if backend.problem is not problem:
            raise ValueError("the backend was built for a different problem")
        self.problem = problem
        self.backend = backend
        self.name = backend.name
        self._lower = problem.control_lower
        self._upper = problem.control_upper
        self._time_limit = problem.settings.time_limit
        self._floor_list = [float(s.planning_min_range) for s in problem.sensors]
        self._shape = (problem.horizon, problem.n_uavs, 2)
        # a backend that computes the normalization inside its solve reports it in the solution's extra
        self._normalizes_in_solve = bool(getattr(backend, "normalizes_in_solve", False))
        self._prepares = callable(getattr(backend, "prepare", None)) and bool(getattr(backend, "prepares", False))
        self.reset()

    def reset(self) -> None:
        self._plan: np.ndarray | None = None
        self._warm_data: Any = None
        self._age = 0          # sample times since the stored plan was made
        self._last: tuple | None = None        # (instance, plan) of the last successful solve
        self._prepare_time: float | None = None
        if self._prepares:
            cast(Any, self.backend).prepare(None, None)   # discard a preparation of an earlier run

    def prepare(self) -> None:
        """The preparation phase of a real-time iteration, called between two sample times.

        Predicts the instance of the next sample time (the UAVs after flying the command
        just returned, the target estimate after the time update and the measurements the
        UAVs are predicted to take, :func:`ocp.prediction.predict_next_instance`) and lets
        the backend linearize there around the plan it will be warm started from, so that
        the next :meth:`compute` only solves the prepared QP (the feedback phase). Does
        nothing for backends without a preparation phase, or after a fallback.
        """
        if not self._prepares or self._last is None:
            return
        t0 = time.perf_counter()
        inst, plan = self._last
        x1, m1, Y1 = predict_next_instance(self.problem, inst.uav_state, plan[0], inst.target_mean,
                                           inst.target_information)
        self._age += 1
        guess, data = self._next_guess()
        self._age -= 1
        assert guess is not None                   # a plan was stored with _last
        cast(Any, self.backend).prepare(PlanningInstance(x1, m1, Y1),
                                        WarmStart(plan=np.clip(guess, self._lower, self._upper), data=data))
        self._prepare_time = time.perf_counter() - t0

    # ----------------------------------------------------------- helpers
    def _next_guess(self) -> tuple[np.ndarray | None, Any]:
        """The stored plan advanced to the current sample time, and matching warm data.

        The plan is shifted by the whole stages elapsed since it was made
        (one per sample time for ``stage_span = 1``; with move blocking the
        previous plan is reused as it is until a whole stage has elapsed).
        """
        if self._plan is None:
            return None, None
        plan, data = self._plan, self._warm_data
        for _ in range(min(self._age // self.problem.stage_span, self.problem.horizon)):
            plan, data = shift_plan(plan), self.backend.shift_warm(data)
        return plan, data

    def _uavs_over_target(self, inst: PlanningInstance) -> list[int]:
        """Indices of UAVs within their sensor's planning floor of the estimated target."""
        mx, my = float(inst.target_mean[0]), float(inst.target_mean[2])
        return [i for i, ((ux, uy, *_), floor) in enumerate(zip(inst.uav_state.tolist(), self._floor_list))
                if math.hypot(ux - mx, uy - my) < floor]

    def _checked_instance(self, uav_state, target_mean, target_information) -> PlanningInstance:
        """The instance as float arrays, after the checks of :meth:`TrackingProblem.check_instance`.

        A fast path accepts exactly what ``check_instance`` accepts (shapes, finite values,
        Y symmetric to 1e-9 relative and positive definite); anything else goes through
        ``check_instance`` itself for its one-line error.
        """
        x = np.array(uav_state, dtype=float)
        m = np.array(target_mean, dtype=float)
        Y = np.array(target_information, dtype=float)
        ok = x.shape == (self.problem.n_uavs, 5) and m.shape == (4,) and Y.shape == (4, 4)
        if ok:
            # on Python floats (a few dozen numbers: cheaper than numpy's per-call cost):
            # finite x, m and Y (a NaN or inf makes the sum non-finite), Y symmetric to 1e-9
            y = Y.ravel().tolist()
            ok = math.isfinite(sum(x.ravel().tolist()) + sum(m.tolist()) + sum(map(abs, y)))
            if ok:
                asym = max(abs(y[1] - y[4]), abs(y[2] - y[8]), abs(y[3] - y[12]),
                           abs(y[6] - y[9]), abs(y[7] - y[13]), abs(y[11] - y[14]))
                ok = asym <= 1e-9 * max(max(map(abs, y)), 1e-300) and cholesky_succeeds(0.5 * (Y + Y.T))
        if not ok:
            self.problem.check_instance(uav_state, target_mean, target_information)
        return PlanningInstance(x, m, Y)

    def _fallback_plan(self, guess: np.ndarray | None) -> np.ndarray:
        plan = guess if guess is not None else self.problem.cruise_plan()
        return np.clip(plan, self._lower, self._upper)

    # ----------------------------------------------------------- protocol
    def compute(self, t: float, uav_state: np.ndarray, target_mean: np.ndarray,
                target_information: np.ndarray) -> tuple[np.ndarray, ControlStats]:
        """Plan at time ``t`` (s); returns the (n, 2) commands and the step's stats."""
        inst = self._checked_instance(uav_state, target_mean, target_information)
        self._age += 1
        guess, data = self._next_guess()
        extra: dict[str, float] = {}
        if self._prepare_time is not None:
            extra["prepare_time"] = self._prepare_time
            self._prepare_time = None
        self._last = None
        over = self._uavs_over_target(inst)
        if over:
            # Below the planning floor the predicted geometry is degenerate (the
            # information saturates, the covariance is nearly singular and the
            # interior-point solvers can stall on NaN trial points, fatrop without
            # returning): fly the previous plan until the UAV has passed over.
            return self._fail(guess, f"UAV {over[0] + 1} over the target estimate; previous plan flown",
                              0.0, 0, extra)
        if not self._normalizes_in_solve:
            try:
                norm = self.backend.normalization(inst)
                inst = PlanningInstance(inst.uav_state, inst.target_mean, inst.target_information, norm)
                extra.update(J_hold=norm.J_hold, sigma=norm.sigma)
            except (ValueError, ArithmeticError) as err:
                return self._fail(guess, f"normalization failed: {err}", 0.0, 0, extra)
        warm_plan = guess if guess is not None else self.problem.hold_plan(inst.uav_state)
        t0 = time.perf_counter()
        try:
            sol = self.backend.solve(inst, WarmStart(plan=np.clip(warm_plan, self._lower, self._upper),
                                                     data=data))
        except Exception as err:   # a backend bug must not reach the plant
            return self._fail(guess, f"error: {type(err).__name__}: {err}", time.perf_counter() - t0, 0, extra)
        extra.update(sol.extra)
        plan = np.asarray(sol.plan, dtype=float)
        reason = None
        if not sol.success:
            reason = sol.status or "failed"
        elif plan.shape != self._shape:
            reason = f"plan of shape {plan.shape}, expected {self._shape}"
        elif not np.isfinite(plan).all():
            reason = "non-finite plan"
        elif self._time_limit > 0 and sol.solve_time > self._time_limit:
            reason = "time_limit"
        else:
            violation = max(float(np.maximum(self._lower - plan, plan - self._upper).max()), 0.0)
            extra["bound_violation"] = violation
            if violation > BOUND_TOL:
                if self.backend.hard_bounds:
                    reason = f"plan violates the bounds by {violation:.3g}"
                else:
                    plan = np.clip(plan, self._lower, self._upper)
        if reason is not None:
            return self._fail(guess, reason, sol.solve_time, sol.iterations, extra)
        self._plan, self._warm_data, self._age = plan, sol.warm, 0
        if self._prepares:
            self._last = (inst, plan)
        return plan[0].copy(), ControlStats(solve_time=sol.solve_time, iterations=sol.iterations,
                                            status=sol.status, success=True, fallback=False,
                                            objective=sol.objective, extra=extra)

    def _fail(self, guess, reason: str, solve_time: float, iterations: int, extra: dict) -> tuple:
        plan = self._fallback_plan(guess)
        if guess is not None:
            # the stored plan now starts at the current stage; keep the samples already spent in it
            self._plan, self._age = plan, self._age % self.problem.stage_span
        self._warm_data = None
        return plan[0].copy(), ControlStats(solve_time=solve_time, iterations=iterations, status=str(reason)[:120],
                                            success=False, fallback=True, objective=math.nan, extra=extra)

    def describe(self) -> dict[str, Any]:
        s = self.problem.settings
        return {"name": self.name, "backend": self.backend.describe(),
                "nmpc": s.described()}
