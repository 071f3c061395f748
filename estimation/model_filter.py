"""Extended Kalman and information filters for any target motion model and any sensors.

The filters take model objects with the interface of :mod:`uavtrack.ocp.models.base`: a target
model (``transition``, ``transition_matrix``, ``process_noise``, ``position``, ``functions``) and
one sensor per vehicle (``measure``, ``noise_covariance``, ``wrap``, ``functions``,
``planning_floor``). Nothing here knows which model it serves. Both forms share one
linearization and one gate, so on the same inputs they fuse the same measurements and agree to
round-off (the EIF's update is eq. 12-14 of the paper, written for any H and R):

* prediction (eq. 7): ``x- = f(x)``, ``P- = F P F^T + Q`` with ``F = df/dx`` at the posterior mean;
* linearization at ``x-``: ``H_i = dh_i/dx``, innovation ``nu_i = z_i - h_i(x-)`` with angles wrapped;
* gate: ``nu_i^T (H_i P- H_i^T + R_i)^-1 nu_i`` against the chi-square quantile of the gate probability;
* update: information ``Y = Y- + sum H_i^T R_i^-1 H_i`` and mean ``x = x- + Y^-1 sum H_i^T R_i^-1 nu_i``
  (EIF), or the batch Kalman gain with the Joseph form (EKF).

Measurements are a list with one (dim_i,) array per vehicle; all-NaN means none was taken.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import Any, Sequence

import numpy as np

from .innovations import MeasurementStatus
from .linalg import spd_inverse, spd_solve, symmetrize
from .sensors import RANGE_FLOOR


@lru_cache(maxsize=64)
def _chi2_threshold(probability: float, dim: int) -> float:
    from scipy.stats import chi2
    return float(chi2.ppf(probability, dim))


@dataclass(frozen=True)
class Accepted:
    """One vehicle's measurement, linearized at the prior mean and accepted by the gate."""

    index: int
    H: np.ndarray            # (dim, nx)
    R_inverse: np.ndarray    # (dim, dim)
    R: np.ndarray            # (dim, dim)
    innovation: np.ndarray   # (dim,)


class ModelFilterCore:
    """Prediction, linearization and gating of a target model seen by a team of sensors.

    target : the target motion model; sensors : one sensor model per vehicle; Ts : s.
    gate_probability : chi-square gate per measurement (None: no gate).
    """

    def __init__(self, target: Any, sensors: Sequence[Any], Ts: float, gate_probability: float | None = 0.9999):
        self.target = target
        self.sensors = tuple(sensors)
        self.Ts = float(Ts)
        self.gate_probability = gate_probability
        self._h = [s.functions(target) for s in self.sensors]
        self._position = target.functions(self.Ts)["position"]

    @property
    def nx(self) -> int:
        return self.target.nx

    def predict_moments(self, x: np.ndarray, P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Eq. (7) for the model: ``(f(x), F P F^T + Q)``, shapes (nx,), (nx, nx)."""
        F = self.target.transition_matrix(x, self.Ts)
        x_pred = np.asarray(self.target.transition(np.asarray(x, dtype=float), self.Ts), dtype=float)
        return x_pred, symmetrize(F @ P @ F.T + self.target.process_noise(x, self.Ts))

    def linearize(self, x_pred: np.ndarray, P_pred: np.ndarray, measurements: Sequence[np.ndarray],
                  poses: np.ndarray, at: np.ndarray | None = None) -> tuple[list[Accepted], np.ndarray]:
        """The accepted measurements and every vehicle's :class:`MeasurementStatus` (n,) int8.

        ``at``: the state to linearize at (default ``x_pred``; the PCRB passes the truth).
        """
        at = x_pred if at is None else np.asarray(at, dtype=float)
        status = np.full(len(self.sensors), MeasurementStatus.MISSING, dtype=np.int8)
        accepted: list[Accepted] = []
        p_at = np.asarray(self._position(at)).ravel()
        for i, (sensor, fn) in enumerate(zip(self.sensors, self._h)):
            z = np.asarray(measurements[i], dtype=float).reshape(-1)
            if z.size != sensor.dim:
                raise ValueError(f"vehicle {i}: a measurement of {z.size} components, the sensor has {sensor.dim}")
            if np.all(np.isnan(z)):
                continue
            if not np.all(np.isfinite(z)):
                status[i] = MeasurementStatus.NON_FINITE
                continue
            pose = np.asarray(poses[i], dtype=float)
            if np.hypot(p_at[0] - pose[0], p_at[1] - pose[1]) < max(sensor.planning_floor(), RANGE_FLOOR):
                status[i] = MeasurementStatus.TOO_CLOSE
                continue
            H = np.array(fn["H"](at, pose))
            nu = sensor.wrap(z - np.asarray(fn["h"](at, pose)).ravel())
            R = sensor.noise_covariance()
            if self.gate_probability is not None:
                S = H @ P_pred @ H.T + R
                if float(nu @ np.linalg.solve(S, nu)) > _chi2_threshold(self.gate_probability, sensor.dim):
                    status[i] = MeasurementStatus.GATED
                    continue
            status[i] = MeasurementStatus.USED
            accepted.append(Accepted(i, H, np.asarray(sensor.R_inverse), R, nu))
        return accepted, status


class ModelEKF(ModelFilterCore):
    """The extended Kalman filter in covariance form (the reference the EIF is checked against)."""

    def step(self, x: np.ndarray, P: np.ndarray, measurements: Sequence[np.ndarray],
             poses: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One prediction and batch update: posterior mean (nx,), covariance (nx, nx), status (n,)."""
        x_pred, P_pred = self.predict_moments(x, P)
        accepted, status = self.linearize(x_pred, P_pred, measurements, poses)
        if not accepted:
            return x_pred, P_pred, status
        H = np.vstack([a.H for a in accepted])
        nu = np.concatenate([a.innovation for a in accepted])
        dims = [a.R.shape[0] for a in accepted]
        R = np.zeros((sum(dims), sum(dims)))
        o = 0
        for a, d in zip(accepted, dims):
            R[o:o + d, o:o + d] = a.R
            o += d
        S = H @ P_pred @ H.T + R
        K = np.linalg.solve(S, H @ P_pred).T
        IKH = np.eye(self.nx) - K @ H
        return x_pred + K @ nu, symmetrize(IKH @ P_pred @ IKH.T + K @ R @ K.T), status


class ModelEIF(ModelFilterCore):
    """The extended information filter, eq. (12)-(14) for any model: information contributions
    ``H^T R^-1 H`` and ``H^T R^-1 nu`` of the vehicles add."""

    def step(self, x: np.ndarray, P: np.ndarray, measurements: Sequence[np.ndarray],
             poses: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """One prediction and update: mean (nx,), covariance (nx, nx), information Y (nx, nx), status (n,)."""
        x_pred, P_pred = self.predict_moments(x, P)
        accepted, status = self.linearize(x_pred, P_pred, measurements, poses)
        x_post, P_post = self.fuse(x_pred, P_pred, accepted)
        return x_post, P_post, spd_inverse(P_post) if accepted else spd_inverse(P_pred), status

    def fuse(self, x_pred: np.ndarray, P_pred: np.ndarray, accepted: Sequence[Accepted]) -> tuple[np.ndarray, np.ndarray]:
        """The information update of the accepted measurements: mean (nx,), covariance (nx, nx)."""
        if not accepted:
            return x_pred, P_pred
        Y_post = symmetrize(spd_inverse(P_pred) + sum(a.H.T @ a.R_inverse @ a.H for a in accepted))   # eq. (12)
        i_nu = np.zeros(self.nx)
        for a in accepted:
            i_nu += a.H.T @ a.R_inverse @ a.innovation                                               # eq. (13)
        x_post = x_pred + spd_solve(Y_post, i_nu)                                                    # eq. (14)
        return x_post, spd_inverse(Y_post)


def model_pcrb(target: Any, sensors: Sequence[Any], Ts: float, truth: np.ndarray, poses: np.ndarray,
               used: np.ndarray, J0: np.ndarray) -> np.ndarray:
    """The posterior Cramer-Rao bound along a flown run, for any models.

    ``J_{k+1} = (F_k J_k^-1 F_k^T + Q_k)^-1 + sum_{i used at k+1} H_i^T R_i^-1 H_i``, with F and H
    at the true states (Tichavsky et al.'s recursion for additive Gaussian noise, written in
    covariance form so that a singular Q, as the paper's, is allowed).

    truth : (K+1, nx) true target states; poses : (K+1, n, 4); used : (K+1, n) bool, which
    measurements the filter fused; J0 : (nx, nx) the prior information. Returns (K+1, nx, nx).
    """
    truth = np.asarray(truth, dtype=float)
    fns = [s.functions(target) for s in sensors]
    J = np.empty((truth.shape[0],) + J0.shape)
    J[0] = J0
    for k in range(truth.shape[0] - 1):
        F = target.transition_matrix(truth[k], Ts)
        Jk = spd_inverse(symmetrize(F @ spd_inverse(J[k]) @ F.T + target.process_noise(truth[k], Ts)))
        for i, (s, fn) in enumerate(zip(sensors, fns)):
            if used[k + 1, i]:
                H = np.array(fn["H"](truth[k + 1], poses[k + 1, i]))
                Jk = Jk + H.T @ s.R_inverse @ H
        J[k + 1] = symmetrize(Jk)
    return J
