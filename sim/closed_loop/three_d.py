"""The 3-D closed loop: a plant with an altitude channel and slant-range sensors behind a radar horizon.

A scenario with a ``[three_d]`` table (:class:`~uavtrack.sim.config.tables.ThreeDTable`) is flown
by :class:`Plant3D` instead of :class:`~uavtrack.sim.closed_loop.plant.Plant`. The planar part is
the planar plant, unchanged: the same random streams in the same order, so a 3-D run and a planar
run of one seed see the same target track and the same range and bearing noise draws. The
elevation noise comes from a fifth child stream of the seed, which the planar plant never draws.

The runner stores the altitude ``[h, h_dot]`` (``uav_altitude``), the climb-rate commands
(``climb_cmd``, ``climb``) and the elevation column (``measurement_elevation``) beside the planar
arrays, and marks a UAV whose target was beyond the radar horizon with
``MeasurementStatus.BEYOND_HORIZON``.
"""
from __future__ import annotations

import numpy as np

from ...estimation.geometry import wrap_angle
from ...estimation.innovations import MeasurementStatus
from ...estimation.pcrb import PCRB, pcrb_recursion, position_sigma
from ...estimation.slant_sensor import SlantSensor
from ...estimation.target_model import POSITION_INDEX
from ...ocp.uav_model_3d import altitude_step
from .plant import Plant
from ..results.schema import THREE_D_ARRAYS, allocate


def slant_sensors(scenario) -> tuple[SlantSensor, ...]:
    """The 3-D sensors of a scenario with a ``[three_d]`` table: each UAV's sensor seen from altitude."""
    return tuple(SlantSensor.build(s, scenario.three_d) for s in scenario.sensors)


class Plant3D(Plant):
    """Truth simulation of a 3-D run (see the module docstring).

    Attributes beyond :class:`Plant`'s
    -----------------------------------
    altitude_state : (n, 2) true ``[h (m), h_dot (m/s)]``.
    beyond : (n,) bool, which UAVs had the target beyond the radar horizon at the last :meth:`measure`.
    last_climb : (n,) the climb-rate commands applied by the last :meth:`step` (m/s).
    """

    def __init__(self, scenario, seed: int):
        super().__init__(scenario, seed)
        cfg = scenario.three_d
        n = scenario.n_uavs
        self.altitude_state = np.column_stack([np.asarray(cfg.initial_altitude, dtype=float), np.zeros(n)])
        self._slant = slant_sensors(scenario)
        self._tau_h = cfg.tau_h
        self._climb_max = cfg.climb_max
        self._sigma_elevation = np.array([s.sigma_elevation for s in self._slant])
        self._elevation_rng = np.random.default_rng(seed).spawn(5)[4]   # streams 0-3 are the planar plant's
        self._any_elevation = any(s.elevation for s in self._slant)
        self.beyond = np.zeros(n, dtype=bool)
        self.last_climb = np.zeros(n)

    @property
    def full_state(self) -> np.ndarray:
        """(n, 7) ``[x, y, psi, v, omega, h, h_dot]``."""
        return np.hstack([self.uav_state, self.altitude_state])

    @property
    def uav_positions(self) -> np.ndarray:
        """(n, 3) true UAV positions ``[x, y, h]`` (m)."""
        return np.column_stack([self.uav_state[:, :2], self.altitude_state[:, 0]])

    def measure(self) -> np.ndarray:
        """Noisy ``[slant range, azimuth, elevation]`` (n, 3); NaN where not measured.

        As the planar plant's: the same draws of the range/bearing noise and the dropouts, whatever
        is measured; besides, nothing beyond the radar horizon (recorded in :attr:`beyond`).
        """
        n = len(self._slant)
        noise = self._noise_rng.standard_normal((n, 2)) * self._sigma
        dropped = self._drop_rng.random(n) < self._dropout
        elev_noise = (self._elevation_rng.standard_normal(n) * self._sigma_elevation
                      if self._any_elevation else np.zeros(n))
        z = np.full((n, 3), np.nan)
        tp = self.target_position
        tx, ty = float(tp[0]), float(tp[1])
        pos = self.uav_positions
        for i, s in enumerate(self._slant):
            self.beyond[i] = not bool(s.visible(tp, pos[i]))
            if self.beyond[i] or dropped[i] or not s.in_range(tp, pos[i]):
                continue
            clean = np.array(s.predict_components(tx, ty, float(pos[i, 0]), float(pos[i, 1]), float(pos[i, 2])))
            cols = list(s.columns)
            z[i, cols] = clean + np.array([noise[i, 0], noise[i, 1], elev_noise[i]])[cols]
        z[:, 1] = wrap_angle(z[:, 1])
        if self._faults:
            z = self._faults.apply(self.step_index, z)
        return z

    def step(self, control_cmd: np.ndarray, climb_cmd: np.ndarray | None = None) -> np.ndarray:
        """Apply (n, 2) planar commands and (n,) climb-rate commands (default 0: hold the altitude).

        Returns the applied planar controls; the applied climb rates are in :attr:`last_climb`.
        """
        n = self.uav_state.shape[0]
        climb = np.zeros(n) if climb_cmd is None else np.asarray(climb_cmd, dtype=float)
        climb = np.clip(climb, -self._climb_max, self._climb_max)
        self.altitude_state = altitude_step(self.altitude_state, climb, self.scenario.Ts, self._tau_h)
        self.last_climb = climb
        return super().step(control_cmd)


def split_command(u_cmd: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """A controller's command as (planar (n, 2), climb (n,)): (n, 3) is split, anything else keeps climb 0."""
    u = np.asarray(u_cmd, dtype=float)
    if u.shape == (n, 3):
        return u[:, :2].copy(), u[:, 2].copy()
    return u, np.zeros(n)


def allocate_three_d(steps: int, n: int) -> dict[str, np.ndarray]:
    """The 3-D arrays of a run of K = ``steps`` steps and n UAVs."""
    return allocate(steps, n, THREE_D_ARRAYS)


def record_three_d(arr: dict, k: int, plant: Plant3D, z: np.ndarray, status: np.ndarray) -> None:
    """Store step k's altitude and elevation and mark the UAVs that had the target beyond the horizon."""
    arr["uav_altitude"][k] = plant.altitude_state
    arr["measurement_elevation"][k] = z[:, 2] if z.shape[1] > 2 else np.nan
    beyond = plant.beyond & (status == MeasurementStatus.MISSING)
    arr["measurement_status"][k, beyond] = MeasurementStatus.BEYOND_HORIZON


def pcrb_three_d(arr: dict, scenario) -> PCRB:
    """The PCRB along a 3-D run: the slant sensors' information at the true target, only where fused."""
    sensors = slant_sensors(scenario)
    tp = arr["target_state"][:, list(POSITION_INDEX)]
    pos = np.concatenate([arr["uav_state"][:, :, :2], arr["uav_altitude"][:, :, :1]], axis=-1)
    used = arr["measurement_status"] == MeasurementStatus.USED
    info = np.zeros(tp.shape[:-1] + (4, 4))
    for i, s in enumerate(sensors):
        info += np.where(used[:, i, None, None], s.information(tp, pos[:, i]), 0.0)   # eq. (9), (12)
    J = pcrb_recursion(info, scenario.target_model, scenario.prior_covariance)
    return PCRB(information=J, position_sigma=position_sigma(J))
