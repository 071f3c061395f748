"""What a run flies: the plant, the filter and the arrays they fill, chosen from the vehicle model.

The closed loop (:func:`~uavtrack.sim.closed_loop.runner.run_closed_loop`) is the same for every
team; a flight object holds what depends on the team's vehicle model:

* :class:`PlanarFlight`: the paper's unicycle with lags (``"unicycle_lag"``), range/bearing
  sensors, eq. (1)-(6); the plant and filter as compiled functions where
  :mod:`~uavtrack.sim.closed_loop.compiled_step` applies, else numpy;
* :class:`AltitudeFlight`: the same with an altitude channel (``"unicycle_lag_3d"``, a
  ``[three_d]`` table): slant-range sensors behind a radar horizon
  (:mod:`~uavtrack.sim.closed_loop.three_d`), climb-rate commands and their arrays.

:data:`FLIGHTS` maps a vehicle model's name to its flight; :func:`flight_for` picks one.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from ...core.errors import ConfigError
from ...estimation.eif import ExtendedInformationFilter, InformationEstimate
from ...estimation.metrics import gaussian_entropy_from_information
from ...estimation.pcrb import PCRB, pcrb_along_run
from . import compiled_step as _compiled
from . import onboard as _onboard
from . import three_d as _3d
from .plant import Plant
from ..results.schema import allocate


class PlanarFlight:
    """A planar team (see the module docstring).

    Attributes: ``plant`` (:class:`~uavtrack.sim.closed_loop.plant.Plant` or its compiled form),
    ``eif`` (the filter), ``fast`` (the compiled filter step, or None).
    """

    def __init__(self, scenario, seed: int, compiled_step: bool = True):
        self.scenario = scenario
        self.n = scenario.n_uavs
        self.eif = ExtendedInformationFilter(scenario.target_model, self.filter_sensors(scenario),
                                             gate_probability=scenario.gate_probability)
        self.fast: Any = None       # the compiled filter step (or the onboard step), if any
        self.cruise = np.array([u.params.cruise_control for u in scenario.uavs])
        self.plant = self._plant(scenario, seed, compiled_step)

    @staticmethod
    def filter_sensors(scenario):
        """The sensor models the filter fuses."""
        return scenario.sensors

    def _plant(self, scenario, seed: int, compiled_step: bool):
        if compiled_step and _compiled.applies(scenario):
            functions = _compiled.step_functions(scenario)
            self.fast = _compiled.CompiledFilter(self.eif, functions)
            return _compiled.CompiledPlant(scenario, seed, functions)
        return Plant(scenario, seed)

    def attach(self, controller):
        """The controller the loop calls: the onboard step (filter and rti in one compiled call,
        :mod:`~uavtrack.sim.closed_loop.onboard`) if the controller asks for it and the plant and
        filter are compiled, which then also stands for the filter; else ``controller``."""
        if self.fast is None:
            return controller
        controller, self.fast = _onboard.attach(self.scenario, controller, self.plant, self.fast)
        return controller

    # ------------------------------------------------------------------ arrays
    def allocate(self, steps: int) -> dict[str, np.ndarray]:
        """The run's arrays for K = ``steps`` steps."""
        return allocate(steps, self.n)

    def record(self, arr: dict, k: int, est: InformationEstimate, z: np.ndarray, status: np.ndarray,
               entropy: float | None = None) -> None:
        """Store sample k: the true states, the posterior after fusing ``z`` and the measurement statuses."""
        plant = self.plant
        arr["uav_state"][k] = plant.uav_state
        arr["target_state"][k] = plant.target_state
        arr["target_estimate"][k] = est.x if est.x is not None else est.mean
        arr["target_covariance"][k] = est.covariance_view
        arr["target_information"][k] = est.Y
        arr["entropy"][k] = gaussian_entropy_from_information(est.Y) if entropy is None else entropy
        arr["measurement"][k] = z[:, :2]
        arr["measurement_status"][k] = status

    # ------------------------------------------------------------------ the loop's steps
    def first_estimate(self, prior: InformationEstimate):
        """Measure at t = 0 and fuse into the prior: ``(estimate, z, status, None)``."""
        z = self.plant.measure()
        est, status = self.eif.update(prior, z, self.plant.uav_positions)
        return est, z, status, None

    def next_estimate(self, est: InformationEstimate):
        """Measure after a step and fuse: ``(estimate, z, status, entropy or None)``."""
        z = self.plant.measure()
        if self.fast is not None:
            est, status, entropy = self.fast.step(est, z, self.plant.uav_positions)
            return est, z, status, entropy
        est, status = self.eif.update(self.eif.predict(est), z, self.plant.uav_positions)
        return est, z, status, None

    def controller_state(self, controller) -> np.ndarray:
        """The UAV states a controller is given: (n, 5) ``[x, y, psi, v, omega]``."""
        return self.plant.uav_state.copy()

    def accept(self, u_cmd: np.ndarray):
        """A controller's command as the plant takes it, or None if it is not a finite (n, 2) array."""
        u = np.asarray(u_cmd, dtype=float)
        return u if u.shape == (self.n, 2) and np.all(np.isfinite(u)) else None

    def fallback_command(self):
        """What is flown in place of an invalid command: cruise, ``[v0, 0]`` for every UAV."""
        return self.cruise.copy()

    def apply(self, arr: dict, k: int, command) -> None:
        """Fly step k's accepted command and store the command and the applied (saturated) controls."""
        arr["control_cmd"][k] = command
        arr["control"][k] = self.plant.step(command)

    def pcrb(self, arr: dict) -> PCRB:
        """The PCRB along the trajectories flown (eq. (9)-(12)), at the truth, where fused."""
        s = self.scenario
        return pcrb_along_run(arr["target_state"], arr["uav_state"], s.sensors, s.target_model,
                              s.prior_covariance, arr["measurement_status"])

    def loop_step(self) -> dict:
        """How the plant and filter were evaluated (``meta["loop_step"]``)."""
        return {"compiled": self.fast is not None,
                "numpy_filter_steps": self.fast.numpy_steps if self.fast is not None else 0}


class AltitudeFlight(PlanarFlight):
    """A team with an altitude channel (see the module docstring); commands ``[u_v, u_omega, u_h]``."""

    @staticmethod
    def filter_sensors(scenario):
        return _3d.slant_sensors(scenario)

    def _plant(self, scenario, seed: int, compiled_step: bool):
        return _3d.Plant3D(scenario, seed)

    def allocate(self, steps: int) -> dict[str, np.ndarray]:
        arr = super().allocate(steps)
        arr.update(_3d.allocate_three_d(steps, self.n))
        return arr

    def record(self, arr, k, est, z, status, entropy=None) -> None:
        super().record(arr, k, est, z, status, entropy)
        _3d.record_three_d(arr, k, self.plant, z, status)

    def controller_state(self, controller) -> np.ndarray:
        """(n, 7) ``[x, y, psi, v, omega, h, h_dot]`` for a controller that plans the altitude, else (n, 5)."""
        return self.plant.full_state if getattr(controller, "plans_altitude", False) else self.plant.uav_state.copy()

    def accept(self, u_cmd: np.ndarray):
        """``(planar (n, 2), climb (n,))``, or None if the planar part is not finite (n, 2); a missing or
        non-finite climb rate is 0 (hold the climb rate at zero)."""
        planar, climb = _3d.split_command(np.asarray(u_cmd, dtype=float), self.n)
        if planar.shape != (self.n, 2) or not np.all(np.isfinite(planar)):
            return None
        return planar, np.where(np.isfinite(climb), climb, 0.0)

    def fallback_command(self):
        return self.cruise.copy(), np.zeros(self.n)

    def apply(self, arr, k, command) -> None:
        planar, climb = command
        arr["control_cmd"][k] = planar
        arr["control"][k] = self.plant.step(planar, climb)
        arr["climb_cmd"][k], arr["climb"][k] = climb, self.plant.last_climb

    def pcrb(self, arr) -> PCRB:
        return _3d.pcrb_three_d(arr, self.scenario)

    def loop_step(self) -> dict:
        return {"compiled": False, "numpy_filter_steps": 0}


FLIGHTS: dict[str, type[PlanarFlight]] = {"unicycle_lag": PlanarFlight, "unicycle_lag_3d": AltitudeFlight}
"""Vehicle model name -> the flight that flies a team of it."""


def flight_for(scenario, seed: int, compiled_step: bool = True) -> PlanarFlight:
    """The flight of ``scenario``'s team (ConfigError, one line, for a vehicle model no flight serves)."""
    names = sorted({v.model_name for v in scenario.vehicle_models})
    if len(names) != 1 or names[0] not in FLIGHTS:
        raise ConfigError(f"{scenario.name}: the closed loop of the paper's tables flies one vehicle model per "
                          f"team ({', '.join(FLIGHTS)}), not {'+'.join(names)}; write the team as models "
                          "(docs/models.md)")
    return FLIGHTS[names[0]](scenario, seed, compiled_step)
