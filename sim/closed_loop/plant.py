"""The plant: true target, UAV fleet and noisy sensors, driven by one seeded generator.

Randomness comes only from ``numpy.random.default_rng(seed)``, split into
independent child streams for the initial estimate, the target's process
noise, the measurement noise and the dropouts. The streams do not depend on
the controller, so two controllers flown with the same seed see the same
target track and the same noise draws (paired comparisons).

Scheduled faults (``scenario.faults``, see :mod:`~uavtrack.sim.config.faults`) are injected
into the measurements after all draws of a step are made, so they never
shift a random stream: a run with a fault differs from the run without it
only in the measurements the fault names (and what the loop does with them).
"""
from __future__ import annotations

import numpy as np

from ...estimation.geometry import wrap_angle
from ...estimation.target_model import POSITION_INDEX
from ...ocp.uav_model import euler_step, saturate


class Plant:
    """Truth simulation for one closed-loop run.

    Attributes
    ----------
    uav_state : (n, 5) true UAV states ``[x, y, psi, v, omega]``.
    target_state : (4,) true target ``[x, vx, y, vy]``.
    initial_estimate : (4,) the filter's prior mean for this seed.
    step_index : k, the number of :meth:`step` calls so far; the current
        time is ``k * Ts``.
    """

    def __init__(self, scenario, seed: int):
        self.scenario = scenario
        root = np.random.default_rng(seed)
        init_rng, self._target_rng, self._noise_rng, self._drop_rng = root.spawn(4)
        self.uav_state = scenario.initial_uav_state.copy()
        self.target_state = scenario.target.initial_state.copy()
        self._model = scenario.target_model
        self._lower = scenario.control_lower
        self._upper = scenario.control_upper
        self._tau_v = np.array([u.params.tau_v for u in scenario.uavs])
        self._tau_w = np.array([u.params.tau_w for u in scenario.uavs])
        self._sensors = scenario.sensors
        self._dropout = np.array([u.dropout_probability for u in scenario.uavs])
        self._sigma = np.array([[s.sigma_range, s.sigma_bearing] for s in self._sensors])
        self._columns = [list(s.columns) for s in self._sensors]
        self._faults = scenario.faults
        self.step_index = 0
        L = np.linalg.cholesky(scenario.prior_covariance)
        draw = init_rng.standard_normal(4)
        if scenario.filter.initial_estimate == "sampled":
            self.initial_estimate = self.target_state + L @ draw
        else:
            self.initial_estimate = self.target_state.copy()

    @property
    def uav_positions(self) -> np.ndarray:
        """(n, 2) true UAV positions (m)."""
        return self.uav_state[:, :2].copy()

    @property
    def target_position(self) -> np.ndarray:
        return self.target_state[list(POSITION_INDEX)].copy()

    @property
    def time(self) -> float:
        """Current simulated time (s)."""
        return self.step_index * self.scenario.Ts

    def measure(self) -> np.ndarray:
        """Noisy measurements at the current time, eq. (6).

        Returns (n, 2) ``[range (m), bearing (rad)]``; NaN in the columns a
        sensor does not measure, and in whole rows for dropouts (random or
        scheduled) or when the UAV is closer than the sensor's ``min_range``.
        A fixed number of random draws is made per call, whatever is dropped,
        and scheduled faults are applied after the draws.
        """
        n = len(self._sensors)
        noise = self._noise_rng.standard_normal((n, 2)) * self._sigma
        dropped = self._drop_rng.random(n) < self._dropout
        z = np.full((n, 2), np.nan)
        tp = self.target_position
        tx, ty = float(tp[0]), float(tp[1])    # Python floats: the same results as SensorModel.measure's 0-d arrays
        for i, s in enumerate(self._sensors):
            uav = self.uav_state[i, :2]
            if dropped[i] or not s.in_range(tp, uav):
                continue
            # = s.measure(tp, uav), from the sensor's component formulas without the generic stacking
            clean = np.array(s.predict_components(tx, ty, float(uav[0]), float(uav[1])), dtype=float)
            cols = self._columns[i]
            z[i, cols] = clean + noise[i, cols]
        z[:, 1] = wrap_angle(z[:, 1])
        if self._faults:
            z = self._faults.apply(self.step_index, z)
        return z

    def step(self, control_cmd: np.ndarray) -> np.ndarray:
        """Apply (n, 2) commands for one sample time; returns the applied (saturated) controls."""
        u = saturate(control_cmd, self._lower, self._upper)
        Ts = self.scenario.Ts
        self.uav_state = euler_step(self.uav_state, u, Ts, self._tau_v, self._tau_w)   # eq. (3)
        w = self._target_rng.standard_normal(2) * np.sqrt(self._model.q)
        self.target_state = self._model.step(self.target_state, w)
        self.step_index += 1
        return u
