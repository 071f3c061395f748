"""Seeded closed-loop campaigns shared by the PCRB and consistency tests (cached per process)."""
from __future__ import annotations

from functools import lru_cache
from typing import Sequence

import numpy as np

from uavtrack.estimation.eif import ExtendedInformationFilter, InformationEstimate
from uavtrack.estimation.sensors import SensorModel
from uavtrack.sim.closed_loop.plant import Plant
from uavtrack.sim.closed_loop.runner import run_closed_loop
from uavtrack.sim.config.scenario import Scenario
from uavtrack.sim.closed_loop.runner import build_controller
from tests.scenario_data import close_range_raw


def close_range_scenario(n_uavs: int = 3, duration: float = 300.0, kind: str = "range_bearing") -> Scenario:
    raw = close_range_raw(n_uavs, duration=duration)
    raw["sensor"]["kind"] = kind
    return Scenario.from_dict(raw)


@lru_cache(maxsize=None)
def cruise_campaign(runs: int, duration: float, n_uavs: int = 3) -> tuple[Scenario, tuple]:
    """``runs`` seeds (0, 1, ...) of the close-range scenario flown by the cruise controller."""
    scenario = close_range_scenario(n_uavs, duration)
    results = tuple(run_closed_loop(scenario, build_controller(scenario, "cruise"), seed=s)
                    for s in range(runs))
    return scenario, results


def fly_cruise_with_filter(scenario: Scenario, seed: int, filter_sensors: Sequence[SensorModel]) -> dict:
    """The runner's loop (cruise commands) with the filter's sensor models replaced.

    The plant measures with ``scenario.sensors``; the EIF fuses with
    ``filter_sensors``. With ``filter_sensors = scenario.sensors`` this is
    :func:`run_closed_loop` with the cruise controller, array for array.
    """
    K = scenario.steps
    plant = Plant(scenario, seed)
    eif = ExtendedInformationFilter(scenario.target_model, filter_sensors,
                                    gate_probability=scenario.gate_probability)
    cruise = np.array([u.params.cruise_control for u in scenario.uavs])
    out = {"target_state": np.empty((K + 1, 4)), "target_estimate": np.empty((K + 1, 4)),
           "target_covariance": np.empty((K + 1, 4, 4)),
           "uav_state": np.empty((K + 1, scenario.n_uavs, 5)),
           "measurement_status": np.empty((K + 1, scenario.n_uavs), dtype=np.int8)}
    est = InformationEstimate.from_moments(plant.initial_estimate, scenario.prior_covariance)
    for k in range(K + 1):
        if k:
            plant.step(cruise)
            est = eif.predict(est)
        est, status = eif.update(est, plant.measure(), plant.uav_positions)
        out["target_state"][k] = plant.target_state
        out["target_estimate"][k] = est.mean
        out["target_covariance"][k] = est.covariance
        out["uav_state"][k] = plant.uav_state
        out["measurement_status"][k] = status
    return out


@lru_cache(maxsize=None)
def mistuned_campaign(runs: int, duration: float, range_sigma_factor: float,
                      kind: str = "range") -> tuple[Scenario, tuple]:
    """Cruise runs whose filter assumes ``range_sigma_factor`` times the plant's range sigma.

    With ``kind = "range"`` the filter's whole R is scaled by the factor squared.
    """
    scenario = close_range_scenario(3, duration, kind)
    sensors = [SensorModel(kind=s.kind, sigma_range=range_sigma_factor * s.sigma_range)
               for s in scenario.sensors]
    return scenario, tuple(fly_cruise_with_filter(scenario, s, sensors) for s in range(runs))
