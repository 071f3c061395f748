"""The paper's own solution method (section 3.3, Table 1 "IENMPC") as a reference backend.

Problem (20) is turned into the penalized cost (21): the UAV dynamics are
eliminated by the costates (computed by :class:`~uavtrack.ocp.backends.gradient.costate.CostateModel`,
eq. 25-27, 32-33, 36-37) and the command limits of eq. (2) enter as
``mu * l * S`` with ``S_v = (|u_v - v0| - dv_max) / dv_max``,
``S_w = (|u_w| - w_max) / w_max`` and the switch ``l = 1`` only where
``S > 0``. All UAVs' commands are updated together by gradient descent (35)
with the paper's step rule: keep the lowest cost ``J_min`` seen; when an
iteration does not lower it, shrink the step ``Delta <- alpha * Delta``; stop
once ``Delta < epsilon``.

Options (``[nmpc.options.gradient]``):

``gradient`` : ``"exact"`` (default) | ``"paper"``
    the total derivative, or the paper's stage-wise eq. (32) (see :mod:`~uavtrack.ocp.backends.gradient.costate`).
``scaling`` : ``"normalized"`` (default) | ``"literal"``
    ``literal``: the paper as written: the raw cost ``J + penalty`` (J of the
    problem's objective, eq. 19), ``u <- u - Delta * dC/du`` in physical
    units, each iteration steps from the current iterate.
    ``normalized``: the documented fix: the cost is the problem's
    normalized objective Phi plus the penalty; the step is taken in units of
    each command's bound range (``direction``, ``active_bounds``), and a
    failed step is retried from the best plan with the shrunk ``Delta``
    (backtracking). See ``docs/gradient.md`` for why and for measurements.
``direction`` : ``"sign"`` (default) | ``"scaled"`` (normalized scaling only)
    ``sign``: every command moves by ``Delta`` times its bound range against
    the sign of its gradient (steepest descent in the max-norm of the
    range-scaled commands); ``scaled``: the range-scaled gradient divided by
    its largest component, so only the steepest command moves a full ``Delta``.
``active_bounds`` : ``"freeze"`` (default) | ``"penalize"`` (normalized scaling only)
    ``freeze``: a command sitting exactly on a bound whose descent direction
    points outward is left out of the step; ``penalize``: the pure penalty
    method, which cannot move any command once one such command exists
    (every try then leaves the bounds and is rejected).
``step`` (0.05), ``alpha`` (0.9), ``epsilon`` (0.001), ``penalty`` (mu = 1e5):
    Table 3 of the paper.
``max_iterations`` (2000): safety cap on cost evaluations; when it binds the
    solution says so (``status = "max_iterations"``, ``success = False``).

The returned plan is the one that achieved ``J_min`` (it may lie outside the
bounds: ``hard_bounds = False``; the NMPC controller clips the applied
command). ``BackendSolution.objective`` is Phi at that plan (without the
penalty); ``extra`` carries ``bound_violation`` (max of S over the plan, 0 if
feasible), ``penalty`` (the penalty term at the plan in the units of the
minimized cost), ``cost`` (the minimized cost), ``final_step`` (Delta at
exit), ``evaluations`` and ``max_iterations_reached`` (0/1).
"""
from __future__ import annotations

import math
import time
from typing import Any, Literal, Mapping

import numpy as np
from pydantic import Field, model_validator

from .. import register_backend
from ..base import Backend, BackendSolution, PlanningInstance, WarmStart
from .costate import CostateModel, InstanceContext
from ...prediction import normalization_from_values, probe_plans
from ...problem import TrackingProblem
from ....core.errors import ConfigError
from ....core.settings import Settings, invalid

_BATCH = 8            # step sizes tried per vectorized forward pass after a failure (normalized scaling)


class GradientOptions(Settings):
    """Options of the paper's penalty-gradient solver (docs/gradient.md explains each choice)."""

    gradient: Literal["exact", "paper"] = Field("exact", description="total derivative, or the paper's eq. (32)")
    scaling: Literal["normalized", "literal"] = Field("normalized", description="normalized Phi with range-scaled "
                                                      "steps, or the paper as written")
    direction: Literal["sign", "scaled"] = Field("sign", description="step direction (normalized scaling only)")
    active_bounds: Literal["freeze", "penalize"] = Field("freeze", description="commands on a bound "
                                                         "(normalized scaling only)")
    step: float = Field(0.05, gt=0, description="initial step Delta (Table 3)")
    alpha: float = Field(0.9, gt=0, lt=1, description="step shrink factor (Table 3)")
    epsilon: float = Field(0.001, gt=0, description="stop once the step is below this (Table 3)")
    penalty: float = Field(1e5, ge=0, description="penalty weight mu (Table 3)")
    max_iterations: int = Field(2000, ge=1, le=10_000_000, description="cap on cost evaluations")

    @model_validator(mode="after")
    def _consistent(self):
        for key in ("direction", "active_bounds"):
            if self.scaling == "literal" and key in self.model_fields_set:
                raise invalid(key, getattr(self, key), "only applies to scaling = 'normalized' "
                              "(the literal method steps along the raw gradient)")
        if self.epsilon >= self.step:
            raise invalid("epsilon", self.epsilon, f"must be smaller than step = {self.step!r} "
                          "(the iteration stops once the step falls below epsilon)")
        return self


def bound_violation(problem: TrackingProblem, plan: np.ndarray) -> np.ndarray:
    """S of eq. (20) per command, (..., N, n, 2): > 0 outside the bounds, normalized by the half range."""
    lo, hi = problem.control_lower, problem.control_upper
    center, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
    return (np.abs(plan - center) - half) / half


class PenalizedCost:
    """The cost the iteration minimizes, and its gradient, for one planning instance.

    ``cost(plan)`` / ``costs(plans)`` / ``gradient(plan, fwd)``; with ``penalty = 0`` and normalized
    scaling this is Phi of :func:`ocp.prediction.normalized_objective` with its exact gradient
    (used for the L-BFGS-B references in tests, benchmark and example).
    """

    def __init__(self, backend: "GradientBackend", instance: PlanningInstance):
        p = backend.problem
        self.problem = p
        self.model = backend.model
        self.mode = backend.settings.gradient
        self.mu = backend.settings.penalty
        self.literal = backend.settings.scaling == "literal"
        self.uav_state = np.asarray(instance.uav_state, dtype=float)
        self.ctx: InstanceContext = self.model.prepare(instance.uav_state, instance.target_mean,
                                                       instance.target_information)
        if instance.normalization is not None:      # computed once per step by the controller
            self.norm = instance.normalization
        else:                                       # same definition, this backend's fast rollout
            probes = probe_plans(p, self.uav_state)
            self.norm = normalization_from_values(
                p, [float(self.model.forward(self.ctx, plan).J) for plan in probes])
        self.rho = p.settings.smoothing
        lo, hi = p.control_lower, p.control_upper
        self.center, self.half = 0.5 * (lo + hi), 0.5 * (hi - lo)
        self.range = hi - lo

    def phi(self, J: float, plan: np.ndarray) -> float:
        """The normalized objective Phi of :func:`ocp.prediction.normalized_objective`."""
        return (J - self.norm.J_hold) / self.norm.sigma + self.rho * self._smoothing(plan)

    def _smoothing(self, plan):
        prev = np.concatenate([self.uav_state[None, :, 3:5], plan[:-1]], axis=0)
        d = (plan - prev) / self.range
        return float(np.sum(d * d))

    def _smoothing_gradient(self, plan):
        prev = np.concatenate([self.uav_state[None, :, 3:5], plan[:-1]], axis=0)
        D = (plan - prev) / self.range**2
        g = D.copy()
        g[:-1] -= D[1:]
        return 2.0 * g

    def penalty(self, plan) -> float:
        """mu * sum l * S over the plan, eq. (21)."""
        S = (np.abs(plan - self.center) - self.half) / self.half
        return self.mu * float(np.sum(np.maximum(S, 0.0)))

    def _penalty_gradient(self, plan):
        d = plan - self.center
        S = (np.abs(d) - self.half) / self.half
        return self.mu * np.where(S > 0, np.sign(d) / self.half, 0.0)        # eq. (36) penalty terms

    def cost(self, plan):
        """(cost, forward pass) with cost = J + penalty (literal) or Phi + penalty; inf if undefined."""
        try:
            fwd = self.model.forward(self.ctx, plan)
        except (FloatingPointError, np.linalg.LinAlgError):
            return math.inf, None
        J = float(fwd.J)
        c = J if self.literal else self.phi(J, plan)
        c += self.penalty(plan)
        return (c if math.isfinite(c) else math.inf), fwd

    def costs(self, plans: np.ndarray):
        """Costs (B,) of a batch of plans (B, N, n, 2) by one vectorized forward pass, and that pass.

        inf where undefined; the pass is None if the batch had to be evaluated one by one.
        """
        try:
            fwd = self.model.forward(self.ctx, plans)
        except (FloatingPointError, np.linalg.LinAlgError):
            return np.array([self.cost(p)[0] for p in plans]), None
        J = np.asarray(fwd.J, dtype=float)
        if not self.literal:
            current = np.broadcast_to(self.uav_state[:, 3:5], (len(plans), 1) + self.uav_state[:, 3:5].shape)
            prev = np.concatenate([current, plans[:, :-1]], axis=1)
            d = (plans - prev) / self.range
            J = (J - self.norm.J_hold) / self.norm.sigma + self.rho * np.sum(d * d, axis=(1, 2, 3))
        S = (np.abs(plans - self.center) - self.half) / self.half
        out = J + self.mu * np.sum(np.maximum(S, 0.0), axis=(1, 2, 3))
        return np.where(np.isfinite(out), out, np.inf), fwd

    def gradient(self, plan, fwd):
        """dC/d(plan) (N, n, 2) via the costate recursion."""
        g = self.model.gradient(self.ctx, fwd, self.mode)
        if not self.literal:
            g = g / self.norm.sigma + self.rho * self._smoothing_gradient(plan)
        return g + self._penalty_gradient(plan)


@register_backend
class GradientBackend(Backend):
    """Penalty-gradient descent with costate gradients (the paper's IENMPC solver)."""

    name = "gradient"
    supported_constraints = frozenset()
    options_model = GradientOptions
    settings: GradientOptions
    hard_bounds = False

    def __init__(self, problem: TrackingProblem, options: Mapping[str, Any] | None = None):
        super().__init__(problem, options)
        self.model = CostateModel(problem)

    # ------------------------------------------------------------------
    def solve(self, instance: PlanningInstance, warm: WarmStart) -> BackendSolution:
        p = self.problem
        p.check_instance(instance.uav_state, instance.target_mean, instance.target_information)
        plan0 = np.asarray(warm.plan, dtype=float)
        expected = (p.horizon, p.n_uavs, 2)
        if plan0.shape != expected or not np.all(np.isfinite(plan0)):
            raise ConfigError(f"backend 'gradient': warm-start plan must be a finite {expected} array; "
                              f"got shape {plan0.shape}")
        t0 = time.perf_counter()
        ev = PenalizedCost(self, instance)
        if self.settings.scaling == "literal":
            best, best_cost, delta, n_eval, status = self._iterate_literal(ev, plan0, t0)
        else:
            best, best_cost, delta, n_eval, status = self._iterate_normalized(ev, plan0, t0)
        solve_time = time.perf_counter() - t0
        fwd = ev.model.forward(ev.ctx, best)
        phi = ev.phi(float(fwd.J), best)
        viol = float(max(0.0, np.max(bound_violation(p, best))))
        return BackendSolution(
            plan=best, objective=phi, success=status in ("step_below_epsilon", "zero_gradient"),
            status=status, iterations=n_eval, solve_time=solve_time, warm=None,
            extra={"bound_violation": viol, "penalty": ev.penalty(best), "cost": float(best_cost),
                   "final_step": float(delta), "evaluations": float(n_eval),
                   "max_iterations_reached": float(status == "max_iterations")})

    def _out_of_time(self, t0: float) -> bool:
        limit = self.problem.settings.time_limit
        return limit > 0 and time.perf_counter() - t0 > limit

    def _iterate_literal(self, ev: PenalizedCost, plan: np.ndarray, t0: float):
        """Table 1 as written: evaluate, keep J_min or shrink Delta, step from the current iterate."""
        s = self.settings
        delta, eps, alpha = s.step, s.epsilon, s.alpha
        J_min, best, best_grad = math.inf, plan.copy(), None
        u = plan.copy()
        n_eval = 0
        while delta >= eps:
            if n_eval >= s.max_iterations:
                return best, J_min, delta, n_eval, "max_iterations"
            if self._out_of_time(t0):
                return best, J_min, delta, n_eval, "time_limit"
            c, fwd = ev.cost(u)
            n_eval += 1
            if c < J_min:
                J_min, best = c, u.copy()
                g = ev.gradient(u, fwd)
                best_grad = g
            else:
                delta *= alpha
                if fwd is None:                       # undefined cost: no gradient here, go back to the best
                    u, g = best.copy(), best_grad
                else:
                    g = ev.gradient(u, fwd)
            if g is None:
                return best, J_min, delta, n_eval, "undefined_cost"
            if not np.any(g):
                return best, J_min, delta, n_eval, "zero_gradient"
            u = u - delta * g                          # eq. (35)
        return best, J_min, delta, n_eval, "step_below_epsilon"

    def _iterate_normalized(self, ev: PenalizedCost, plan: np.ndarray, t0: float):
        """The paper's step rule on Phi + penalty with range-scaled steps and backtracking from the best plan.

        Sequentially: try ``best - Delta * d``; on success move there and
        recompute the direction d, otherwise ``Delta <- alpha * Delta``. The
        tries along one direction after a failure are evaluated in batches of
        ``_BATCH`` step sizes (one vectorized forward pass); the first improving
        one is taken, so the result and the evaluation count are the
        sequential rule's (up to round-off in comparing nearly equal costs).
        """
        s = self.settings
        delta, eps, alpha, cap = s.step, s.epsilon, s.alpha, s.max_iterations
        best = plan.copy()
        best_cost, fwd = ev.cost(best)
        n_eval = 1
        if fwd is None:
            return best, best_cost, delta, n_eval, "undefined_cost"
        direction = self._direction(ev, best, fwd)
        batch = 1                     # after a success the first try usually succeeds: try it alone
        while delta >= eps:
            if direction is None:
                return best, best_cost, delta, n_eval, "zero_gradient"
            if n_eval >= cap:
                return best, best_cost, delta, n_eval, "max_iterations"
            if self._out_of_time(t0):
                return best, best_cost, delta, n_eval, "time_limit"
            # the step sizes the sequential rule would try next (all >= eps, within the cap)
            steps = delta * alpha ** np.arange(batch)
            steps = steps[: max(1, min(int(np.sum(steps >= eps)), cap - n_eval))]
            cands = best[None] - steps[:, None, None, None] * direction[None]     # eq. (35), range units
            costs, fwd_batch = ev.costs(cands)
            ok = np.flatnonzero(costs < best_cost)
            if ok.size:
                a = int(ok[0])
                n_eval += a + 1
                delta = float(steps[a])
                best, best_cost = cands[a], float(costs[a])
                fwd = fwd_batch.select(a) if fwd_batch is not None else ev.cost(best)[1]
                direction = self._direction(ev, best, fwd)
                batch = 1
            else:
                n_eval += steps.size
                delta = float(steps[-1]) * alpha
                batch = _BATCH
        return best, best_cost, delta, n_eval, "step_below_epsilon"

    def _direction(self, ev: PenalizedCost, plan: np.ndarray, fwd) -> np.ndarray | None:
        """The step direction in physical units for a unit Delta; None if the gradient vanishes.

        With ``z = u / range`` and ``g_z = range * dC/du``:
        ``"sign"``: ``range * sign(g_z)``, the steepest-descent step in the max-norm
        of z (each command moves by ``Delta`` times its range);
        ``"scaled"``: ``range * g_z / max|g_z|`` (the gradient rescaled so that
        its largest component moves by ``Delta`` times its range).
        """
        gz = ev.range * ev.gradient(plan, fwd)
        if self.settings.active_bounds == "freeze":
            # a command sitting on a bound whose descent direction points outward is left alone
            tol = 1e-12 * ev.range
            blocked = (((plan >= ev.center + ev.half - tol) & (gz < 0))
                       | ((plan <= ev.center - ev.half + tol) & (gz > 0)))
            gz = np.where(blocked, 0.0, gz)
        m = float(np.max(np.abs(gz)))
        if not (m > 0 and math.isfinite(m)):
            return None
        if self.settings.direction == "sign":
            return ev.range * np.sign(gz)
        return ev.range * gz / m
