"""An independent reference optimum: bounded L-BFGS-B on the normalized objective.

Used to judge the solvers (tests, benchmarks, the backend comparison): it
minimizes Phi of :func:`ocp.prediction.normalized_objective` under the
command bounds of eq. (2) with scipy's L-BFGS-B, using the vectorized
prediction and the exact costate gradient of :mod:`~uavtrack.ocp.backends.gradient.costate` (both
checked against the numpy reference and CasADi's AD in the tests).
"""
from __future__ import annotations

from typing import Iterable

import numpy as np
from scipy.optimize import minimize

from .backends.base import PlanningInstance
from .prediction import normalized_objective
from .problem import TrackingProblem


def lbfgsb_reference(problem: TrackingProblem, instance: PlanningInstance,
                     starts: Iterable[np.ndarray] | None = None) -> tuple[float, np.ndarray]:
    """Best Phi and plan (N, n, 2) over L-BFGS-B runs from ``starts`` (default: the cruise plan).

    Phi is re-evaluated with the numpy reference at the returned plan, with the
    normalization the search used.
    """
    from .backends.gradient.solver import GradientBackend, PenalizedCost

    ev = PenalizedCost(GradientBackend(problem, {"penalty": 0.0}), instance)
    shape = (problem.horizon, problem.n_uavs, 2)

    def cost_and_gradient(z):
        u = z.reshape(shape)
        c, fwd = ev.cost(u)
        return c, ev.gradient(u, fwd).ravel()

    lo = np.broadcast_to(problem.control_lower, shape).ravel()
    hi = np.broadcast_to(problem.control_upper, shape).ravel()
    best, best_plan = np.inf, None
    for x0 in (starts if starts is not None else [problem.cruise_plan()]):
        r = minimize(cost_and_gradient, np.clip(x0, problem.control_lower, problem.control_upper).ravel(),
                     jac=True, method="L-BFGS-B", bounds=list(zip(lo, hi)),
                     options={"ftol": 1e-15, "gtol": 1e-12, "maxiter": 3000})
        if r.fun < best:
            best, best_plan = float(r.fun), r.x.reshape(shape)
    if best_plan is None:
        raise ValueError("lbfgsb_reference: no start gave a finite objective")
    phi = normalized_objective(problem, instance.uav_state, best_plan, instance.target_mean,
                               instance.target_information, ev.norm)
    return phi, best_plan
