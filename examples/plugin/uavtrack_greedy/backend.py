"""A random-search NMPC backend: the simplest solver that fits the Backend interface.

It samples plans uniformly inside the command bounds of eq. (2), evaluates the normalized
objective Phi of every one with the toolkit's numpy prediction, and returns the best (the warm
start included, so it never does worse than the shifted previous plan). Flown as
``--controller random_search``, with options ``[nmpc.options.random_search]``.
"""
from __future__ import annotations

import time

import numpy as np
from pydantic import Field

from uavtrack import Backend, Settings
from uavtrack.ocp.backends import BackendSolution, PlanningInstance, WarmStart
from uavtrack.ocp.prediction import normalized_objective


class RandomSearchOptions(Settings):
    """``[nmpc.options.random_search]``."""

    samples: int = Field(64, ge=1, le=100_000, description="random plans evaluated per solve")
    seed: int = Field(0, ge=0, description="seed of the sampling (the same instance gives the same plan)")


class RandomSearchBackend(Backend):
    """random search over plans inside the bounds (example plug-in)"""

    name = "random_search"
    options_model = RandomSearchOptions
    hard_bounds = True

    def solve(self, instance: PlanningInstance, warm: WarmStart) -> BackendSolution:
        t0 = time.perf_counter()
        p, guess = self.problem, self.check_warm_start(warm)
        rng = np.random.default_rng(self.settings.seed)
        lo, hi = p.control_lower, p.control_upper
        plans = [guess] + [lo + (hi - lo) * rng.random(guess.shape) for _ in range(self.settings.samples)]
        norm = self.normalization(instance)
        values = [normalized_objective(p, instance.uav_state, plan, instance.target_mean,
                                       instance.target_information, norm) for plan in plans]
        best = int(np.argmin(values))
        return BackendSolution(plan=plans[best], objective=float(values[best]), success=True, status="ok",
                               iterations=len(plans), solve_time=time.perf_counter() - t0)
