"""Planning instances taken from a scenario, for backend comparisons (tests and ``uavtrack bench``)."""
from __future__ import annotations

from typing import Sequence

import numpy as np

from ...ocp.backends.base import PlanningInstance
from ..config.scenario import Scenario


def closed_loop_instances(scenario: Scenario, times: Sequence[float], controller: str = "cruise",
                          seed: int | None = None) -> list[PlanningInstance]:
    """Instances at the given times (s) of a closed loop flown by ``controller`` (default cruise)."""
    from .runner import build_controller
    from .runner import run_closed_loop

    times = [float(t) for t in times]
    ks = [int(round(t / scenario.Ts)) for t in times]
    duration = max(max(ks), 1) * scenario.Ts
    sc = scenario.replace(controller=controller)
    res = run_closed_loop(sc, build_controller(sc), seed=seed, duration=duration, progress=False)
    return [PlanningInstance(np.array(res["uav_state"][k]), np.array(res["target_estimate"][k]),
                             np.array(res["target_information"][k])) for k in ks]
