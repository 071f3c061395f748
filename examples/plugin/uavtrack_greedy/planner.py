"""A greedy planner: each UAV picks the yaw-rate command whose predicted position adds the most information.

For every UAV in turn, each candidate yaw rate (a grid between -w_max and w_max) is held for
``lookahead`` seconds with the cruise speed; the candidate whose end point maximizes
``log det(Y_pred + sum_i H_i^T R_i^-1 H_i)`` (the UAVs already decided keep their choice) wins.
Y_pred is the current information predicted over the look-ahead by the target model (eq. 7);
the information of each UAV comes from its own sensor model (eq. 9). It is a one-step, myopic
rule: cheap, and a useful lower bar for the NMPC.
"""
from __future__ import annotations

import time
from typing import Any

import numpy as np
from pydantic import Field

from uavtrack import ControlStats, PlannerContext, Settings
from uavtrack.ocp.uav_model import euler_step


class GreedySettings(Settings):
    """The scenario table ``[greedy]`` (every key optional)."""

    lookahead: float = Field(10.0, gt=0, le=600, description="s, how long each candidate command is held")
    yaw_choices: int = Field(5, ge=2, le=101, description="candidate yaw rates, evenly spaced over [-w_max, w_max]")


class GreedyController:
    """The controller protocol: ``reset``, ``compute`` and ``describe`` (see docs/controllers.md)."""

    name = "greedy"

    def __init__(self, context: PlannerContext, settings: GreedySettings):
        self.context, self.settings = context, settings
        self.steps = max(1, int(round(settings.lookahead / context.Ts)))
        model = context.target_model
        F, Q = np.linalg.matrix_power(model.F, self.steps), model.Q
        self._F, self._Q = F, sum(np.linalg.matrix_power(model.F, k) @ Q @ np.linalg.matrix_power(model.F, k).T
                                  for k in range(self.steps))

    def reset(self) -> None:
        pass

    def _end_point(self, state: np.ndarray, command: np.ndarray, i: int) -> np.ndarray:
        p = self.context.uav_params[i]
        for _ in range(self.steps):
            state = euler_step(state, command, self.context.Ts, p.tau_v, p.tau_w)
        return state[:2]

    def compute(self, t, uav_state, target_mean, target_information):
        t0 = time.perf_counter()
        n = self.context.n_uavs
        # information predicted over the look-ahead: (F P F^T + Q_total)^-1
        P = np.linalg.inv(target_information)
        Y = np.linalg.inv(self._F @ P @ self._F.T + self._Q)
        target = (self._F @ target_mean)[[0, 2]]
        commands = self.context.cruise_controls.copy()
        gains = [self.context.sensors[i].information(target, self._end_point(uav_state[i], commands[i], i))
                 for i in range(n)]
        for i in range(n):
            w_max = self.context.uav_params[i].w_max
            best, best_value = None, -np.inf
            for w in np.linspace(-w_max, w_max, self.settings.yaw_choices):
                cmd = np.array([self.context.uav_params[i].v0, w])
                gain = self.context.sensors[i].information(target, self._end_point(uav_state[i], cmd, i))
                total = Y + sum(g for j, g in enumerate(gains) if j != i) + gain
                value = np.linalg.slogdet(total)[1]
                if value > best_value:
                    best, best_value, best_gain = cmd, value, gain
            commands[i], gains[i] = best, best_gain
        return commands, ControlStats(solve_time=time.perf_counter() - t0, iterations=self.settings.yaw_choices * n,
                                      status="ok", objective=-float(best_value))

    def describe(self) -> dict[str, Any]:
        return {"name": self.name, **self.settings.to_table()}


def make_greedy(context: PlannerContext) -> GreedyController:
    """greedy one-step information planner (example plug-in; options: [greedy])"""
    return GreedyController(context, context.settings or GreedySettings())


make_greedy.settings = GreedySettings   # the scenario table [greedy] is declared by this model
