"""The controller protocol every planner implements (NMPC backends and baselines alike).

The closed loop calls ``controller.compute(...)`` once per sample time with
the current UAV states and the current fused target estimate, and applies
the returned commands (after actuator saturation) to the plant::

    u, stats = controller.compute(t, uav_state, target_mean, target_information)
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np


QP_CAP_STATUS = "QP iteration cap"
"""How the status of a step whose QP stopped at its iteration cap begins (counted in ``meta["qp_cap_hits"]``)."""


@dataclass
class ControlStats:
    """What one call of a controller reports.

    solve_time : wall time spent in the optimizer itself (s); the runner
        measures the whole call separately.
    iterations : solver iterations (0 for closed-form controllers).
    status : short solver status text, e.g. ``"Solve_Succeeded"``, ``"ok"``.
    success : False if the solver failed and the returned command came from
        a fallback.
    fallback : True if the command is not the solver's fresh first control.
    objective : objective value of the returned plan (nan if none).
    extra : further per-step scalars (float); the runner stores each key as
        an array ``stat_<key>`` of shape (K,), NaN where a step lacks it.
    """

    solve_time: float = 0.0
    iterations: int = 0
    status: str = "ok"
    success: bool = True
    fallback: bool = False
    objective: float = float("nan")
    extra: dict[str, float] = field(default_factory=dict)


@runtime_checkable
class Controller(Protocol):
    """A planner for the UAV team.

    ``compute`` receives
      t : current time (s);
      uav_state : (n, 5) states ``[x, y, psi, v, omega]``;
      target_mean : (4,) estimate ``[x, vx, y, vy]``;
      target_information : (4, 4) information matrix Y = P^-1,
    and returns the (n, 2) commands ``[u_v, u_omega]`` and a :class:`ControlStats`.
    """

    name: str

    def reset(self) -> None:
        """Forget any warm-start state before a new run."""

    def compute(self, t: float, uav_state: np.ndarray, target_mean: np.ndarray,
                target_information: np.ndarray) -> tuple[np.ndarray, ControlStats]:
        ...

    def describe(self) -> dict[str, Any]:
        """JSON-serializable description (name and options) stored with results."""
