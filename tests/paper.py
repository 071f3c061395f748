"""The paper's equations written out a second time, for the tests' expected values.

Nothing here imports the library's models, filters or prediction: every formula is
typed again from the paper (eq. 1-14, 17-19) with numpy, math and scipy only, so a
wrong factor, sign or index in shared library code (the target model, the sensor
Jacobians, the linearization shared by the EIF and the EKF) cannot hide in the test's
expectation as well. It is deliberately plain (loops, explicit matrices) rather than
fast. Only the status codes (small integers) are taken from the library, so that the
two can be compared.

Conventions (the paper's and the toolkit's): target state ``[x, vx, y, vy]``; UAV state
``[x, y, psi, v, omega]``; commands ``[u_v, u_omega]``; a measurement row is
``[range (m), bearing (rad)]`` with NaN in a column the sensor does not measure;
bearing ``atan2(dy, dx)`` of the target seen from the UAV.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from uavtrack.estimation.innovations import MeasurementStatus

EPS = float(np.finfo(float).eps)


# ------------------------------------------------------------- eq. (4)-(5)
def F_matrix(Ts: float) -> np.ndarray:
    """x_{k+1} = F x_k + G w_k: per axis [[1, Ts], [0, 1]]."""
    return np.array([[1.0, Ts, 0.0, 0.0],
                     [0.0, 1.0, 0.0, 0.0],
                     [0.0, 0.0, 1.0, Ts],
                     [0.0, 0.0, 0.0, 1.0]])


def G_matrix(Ts: float) -> np.ndarray:
    """Noise gain: per axis [Ts^2 / 2, Ts]^T."""
    return np.array([[Ts * Ts / 2.0, 0.0],
                     [Ts, 0.0],
                     [0.0, Ts * Ts / 2.0],
                     [0.0, Ts]])


def Q_matrix(Ts: float, q: float) -> np.ndarray:
    """q [[Ts^4/4, Ts^3/2], [Ts^3/2, Ts^2]] per axis, no coupling between the axes."""
    block = q * np.array([[Ts**4 / 4.0, Ts**3 / 2.0],
                          [Ts**3 / 2.0, Ts**2]])
    Q = np.zeros((4, 4))
    Q[0:2, 0:2] = block
    Q[2:4, 2:4] = block
    return Q


# ------------------------------------------------------------------ eq. (6)
@dataclass(frozen=True)
class Sensor:
    """A sensor described by numbers only: kind, sigmas (m, rad), minimum range (m)."""

    kind: str = "range_bearing"
    sigma_range: float = 20.0
    sigma_bearing: float = math.radians(0.3)
    min_range: float = 1.0

    @classmethod
    def like(cls, settings) -> "Sensor":
        """The same numbers as a library ``SensorModel`` (its fields only, none of its code)."""
        return cls(settings.kind, float(settings.sigma_range), math.radians(settings.sigma_bearing_deg),
                   float(settings.min_range))

    @property
    def columns(self) -> list[int]:
        return {"range_bearing": [0, 1], "range": [0], "bearing": [1]}[self.kind]

    @property
    def R(self) -> np.ndarray:
        var = {0: self.sigma_range**2, 1: self.sigma_bearing**2}
        return np.diag([var[c] for c in self.columns])

    def h(self, target_xy, uav_xy) -> np.ndarray:
        dx, dy = target_xy[0] - uav_xy[0], target_xy[1] - uav_xy[1]
        full = [math.hypot(dx, dy), math.atan2(dy, dx)]
        return np.array([full[c] for c in self.columns])

    def H(self, target_xy, uav_xy) -> np.ndarray:
        """dh / d[x, vx, y, vy]: range [dx/r, 0, dy/r, 0], bearing [-dy/r^2, 0, dx/r^2, 0]."""
        dx, dy = target_xy[0] - uav_xy[0], target_xy[1] - uav_xy[1]
        r2 = dx * dx + dy * dy
        r = math.sqrt(r2)
        rows = {0: [dx / r, 0.0, dy / r, 0.0], 1: [-dy / r2, 0.0, dx / r2, 0.0]}
        return np.array([rows[c] for c in self.columns])


def wrap(angle):
    """Angle(s) (rad) into [-pi, pi)."""
    return (np.asarray(angle, dtype=float) + math.pi) % (2.0 * math.pi) - math.pi


def residual(sensor: Sensor, z, z_pred) -> np.ndarray:
    d = np.asarray(z, dtype=float) - np.asarray(z_pred, dtype=float)
    if 1 in sensor.columns:
        d[-1] = wrap(d[-1])
    return d


# ---------------------------------------------------- EKF, covariance form
def ekf_predict(mean, P, Ts: float, q: float):
    F = F_matrix(Ts)
    return F @ mean, F @ P @ F.T + Q_matrix(Ts, q)


def ekf_update(mean, P, z, uav_xy, sensors, gate_probability):
    """All accepted measurements of one step stacked and fused at the prior mean.

    Per UAV, in this order: all NaN -> MISSING; any NaN or inf -> NON_FINITE; predicted
    range below ``max(min_range, 1e-9)`` -> TOO_CLOSE; Mahalanobis distance^2 of the
    innovation in ``S = H P H^T + R`` above the chi-square quantile of its dimension ->
    GATED; else USED. Joseph-form covariance update.
    Returns (mean, P, status (n,) int8).
    """
    mean = np.asarray(mean, dtype=float)
    P = np.asarray(P, dtype=float)
    status = np.zeros(len(sensors), dtype=np.int8)
    Hs, Rs, nus = [], [], []
    txy = (mean[0], mean[2])
    for i, s in enumerate(sensors):
        zi = np.asarray(z[i], dtype=float)[s.columns]
        if np.all(np.isnan(zi)):
            status[i] = MeasurementStatus.MISSING
            continue
        if not np.all(np.isfinite(zi)):
            status[i] = MeasurementStatus.NON_FINITE
            continue
        if math.hypot(txy[0] - uav_xy[i][0], txy[1] - uav_xy[i][1]) < max(s.min_range, 1e-9):
            status[i] = MeasurementStatus.TOO_CLOSE
            continue
        H = s.H(txy, uav_xy[i])
        nu = residual(s, zi, s.h(txy, uav_xy[i]))
        if gate_probability is not None:
            S = H @ P @ H.T + s.R
            from scipy.stats import chi2   # here: scipy.stats takes about 2 s to import

            if not float(nu @ np.linalg.solve(S, nu)) <= chi2.ppf(gate_probability, len(s.columns)):
                status[i] = MeasurementStatus.GATED
                continue
        Hs.append(H)
        Rs.append(s.R)
        nus.append(nu)
    if not Hs:
        return mean.copy(), P.copy(), status
    H = np.vstack(Hs)
    m = H.shape[0]
    R = np.zeros((m, m))
    row = 0
    for Ri in Rs:
        k = Ri.shape[0]
        R[row:row + k, row:row + k] = Ri
        row += k
    nu = np.concatenate(nus)
    K = P @ H.T @ np.linalg.inv(H @ P @ H.T + R)
    A = np.eye(4) - K @ H
    return mean + K @ nu, A @ P @ A.T + K @ R @ K.T, status


# ----------------------------------------------------- eq. (1)-(3): UAVs
def uav_step(x, u, Ts: float, tau_v: float, tau_w: float) -> np.ndarray:
    """Euler step of eq. (3) for one UAV: x (5,), u (2,)."""
    px, py, psi, v, w = x
    return np.array([px + Ts * v * math.cos(psi), py + Ts * v * math.sin(psi), psi + Ts * w,
                     v + Ts * (u[0] - v) / tau_v, w + Ts * (u[1] - w) / tau_w])


# ------------------------------------------- eq. (7), (9), (12), (17)-(19)
def position_information(sensor: Sensor, target_xy, uav_xy) -> np.ndarray:
    """H^T R^-1 H (4, 4) of one sensor (eq. 9)."""
    H = sensor.H(target_xy, uav_xy)
    return H.T @ np.linalg.inv(sensor.R) @ H


def lookahead(Ts, q, tau_v, tau_w, sensors, uav_state, plan, target_mean, Y0, stage_span=1):
    """The planner's prediction: per sample UAVs step (eq. 3), the mean follows F (eq. 4,
    noise free), Y_pred = (F Y^-1 F^T + Q)^-1 (eq. 7) plus every UAV's H^T R^-1 H at its
    predicted position and the predicted mean (eq. 9, 12). ``plan`` (N, n, 2), each stage held
    ``stage_span`` samples. Returns the list of Y_j, j = 1..N*stage_span, and the UAV states."""
    F, Q = F_matrix(Ts), Q_matrix(Ts, q)
    x = [np.array(row, dtype=float) for row in uav_state]
    m = np.array(target_mean, dtype=float)
    Y = np.array(Y0, dtype=float)
    Ys, xs = [], []
    for stage in plan:
        for _ in range(stage_span):
            x = [uav_step(x[i], stage[i], Ts, tau_v[i], tau_w[i]) for i in range(len(x))]
            m = F @ m
            Y = np.linalg.inv(F @ np.linalg.inv(Y) @ F.T + Q)
            for i, s in enumerate(sensors):
                Y = Y + position_information(s, (m[0], m[2]), (x[i][0], x[i][1]))
            Ys.append(Y)
            xs.append(np.array(x))
    return Ys, xs


def stage_cost(objective: str, Y: np.ndarray) -> float:
    if objective == "logdet":
        sign, ld = np.linalg.slogdet(Y)
        assert sign > 0
        return -ld
    if objective == "det":
        return -float(np.linalg.det(Y))
    if objective == "trace":
        return float(np.trace(np.linalg.inv(Y)))
    raise ValueError(objective)


def stage_cost_error(objective: str, Y: np.ndarray, samples: int = 1) -> float:
    """A first-order bound of the round-off in L(Y_j), from the conditioning of Y_j.

    Every sample of the prediction inverts twice (eq. 7); each inversion perturbs the result
    by a relative ~cond * eps (times the factorization's constant, a few units for 4x4), and
    the perturbations of ``samples`` samples add up. A relative perturbation E of Y changes
    log det Y by tr(Y^-1 dY) <= 4 cond(Y) ||E||, det Y by det Y times that, trace Y^-1 by
    cond(Y) ||E|| trace Y^-1. The constant 16 stands for 2 inversions times a factor 8 of the
    4x4 factorizations.
    """
    c = float(np.linalg.cond(Y))
    size = {"logdet": 4.0, "det": 4.0 * abs(float(np.linalg.det(Y))),
            "trace": float(np.trace(np.linalg.inv(Y)))}[objective]
    return 16.0 * EPS * c * size * samples


def raw_objective(objective: str, Ys) -> float:
    """J = sum_j L(Y_j), eq. (19)."""
    return float(sum(stage_cost(objective, Y) for Y in Ys))


def raw_objective_error(objective: str, Ys) -> float:
    """Round-off bound of :func:`raw_objective` (sum of the stage bounds plus the summation)."""
    return float(sum(stage_cost_error(objective, Y, j) for j, Y in enumerate(Ys, start=1))
                 + len(Ys) * EPS * sum(abs(stage_cost(objective, Y)) for Y in Ys))


def problem_lookahead(problem, uav_state, plan, target_mean, target_information):
    """:func:`lookahead` with the numbers of a library ``TrackingProblem`` (its fields, none of its code)."""
    return lookahead(problem.Ts, problem.target_model.q, [u.tau_v for u in problem.uavs],
                     [u.tau_w for u in problem.uavs], [Sensor.like(s) for s in problem.sensors],
                     uav_state, plan, target_mean, target_information, stage_span=problem.stage_span)


def phi_error(problem, instance, plan, sigma: float) -> float:
    """Round-off bound of the normalized objective Phi = (J - J_hold) / sigma + rho * smoothing at ``plan``:
    the bounds of J at the plan and at the hold plan, magnified by 1 / sigma."""
    args = (instance.uav_state, instance.target_mean, instance.target_information)
    hold = np.broadcast_to(np.clip(instance.uav_state[:, 3:5], problem.control_lower, problem.control_upper),
                           (problem.horizon, problem.n_uavs, 2))
    err = 0.0
    for p in (plan, hold):
        Ys, _ = problem_lookahead(problem, args[0], p, args[1], args[2])
        err += raw_objective_error(problem.objective, Ys)
    return err / sigma + 16 * EPS * (1.0 + problem.settings.smoothing * plan.size)
