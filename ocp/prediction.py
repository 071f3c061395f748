"""Numpy reference evaluation of the NMPC prediction and objective (paper eq. 3, 7, 9, 12, 17-19).

This is the ground truth every backend is tested against: a backend's
symbolic prediction must reproduce :func:`predict` to 1e-10 and its
objective must equal :func:`normalized_objective`.

Shapes: n UAVs, N = ``problem.horizon`` stages, S = ``problem.n_samples``
sample times in the look-ahead. A *plan* is an (N, n, 2) array of commands.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..estimation.linalg import logdet_spd, spd_inverse, symmetrize
from .problem import TrackingProblem
from .uav_model import euler_step


@dataclass(frozen=True)
class Prediction:
    """The predicted look-ahead. Index 0 is the current time, 1..S the samples ahead.

    uav_state : (S+1, n, 5); target_mean : (S+1, 4); information : (S+1, 4, 4);
    stage_cost : (S,) the objective's L(Y_j) for j = 1..S.
    """

    uav_state: np.ndarray
    target_mean: np.ndarray
    information: np.ndarray
    stage_cost: np.ndarray


def expand_plan(problem: TrackingProblem, plan: np.ndarray) -> np.ndarray:
    """Per-sample commands (S, n, 2) from a stage plan (N, n, 2) (move blocking)."""
    plan = np.asarray(plan, dtype=float)
    expected = (problem.horizon, problem.n_uavs, 2)
    if plan.shape != expected:
        raise ValueError(f"plan must have shape {expected}, got {plan.shape}")
    return np.repeat(plan, problem.stage_span, axis=0)


def stage_cost(objective: str, Y: np.ndarray) -> float:
    """L(Y) for one information matrix (4, 4): see :mod:`ocp.problem`."""
    if objective == "logdet":
        return -logdet_spd(Y)
    if objective == "det":
        return -float(np.linalg.det(Y))                          # eq. (18)
    if objective == "trace":
        return float(np.trace(spd_inverse(Y)))
    raise ValueError(f"unknown objective {objective!r}")


def information_gain(problem: TrackingProblem, target_pos: np.ndarray, uav_pos: np.ndarray) -> np.ndarray:
    """Sum over UAVs of H^T R^-1 H (eq. 9) as a 4x4 matrix; uav_pos (n, 2), target_pos (2,)."""
    gain = np.zeros((4, 4))
    for sensor, p in zip(problem.sensors, uav_pos):
        ixx, ixy, iyy = sensor.position_information(target_pos[0], target_pos[1], p[0], p[1])
        gain[0, 0] += ixx
        gain[0, 2] += ixy
        gain[2, 0] += ixy
        gain[2, 2] += iyy
    return gain


def predict(problem: TrackingProblem, uav_state: np.ndarray, plan: np.ndarray,
            target_mean: np.ndarray, target_information: np.ndarray) -> Prediction:
    """Propagate UAVs, target mean and information matrix over the look-ahead."""
    commands = expand_plan(problem, plan)
    S, n = problem.n_samples, problem.n_uavs
    F, Q = problem.target_model.F, problem.target_model.Q
    tau_v, tau_w = problem.tau_v, problem.tau_w
    xs = np.empty((S + 1, n, 5))
    ms = np.empty((S + 1, 4))
    Ys = np.empty((S + 1, 4, 4))
    costs = np.empty(S)
    xs[0] = uav_state
    ms[0] = target_mean
    Ys[0] = symmetrize(np.asarray(target_information, dtype=float))
    for j in range(1, S + 1):
        xs[j], ms[j], Ys[j] = _sample_step(problem, xs[j - 1], commands[j - 1], ms[j - 1], Ys[j - 1], F, Q,
                                           tau_v, tau_w)
        costs[j - 1] = stage_cost(problem.objective, Ys[j])
    return Prediction(uav_state=xs, target_mean=ms, information=Ys, stage_cost=costs)


def _sample_step(problem: TrackingProblem, x, u, m, Y, F, Q, tau_v, tau_w):
    """One sample of the prediction: UAVs (eq. 3), target mean (eq. 4, noise-free), information
    (eq. 7, then every UAV's H^T R^-1 H at its predicted position, eq. 9, 12)."""
    x1 = euler_step(x, u, problem.Ts, tau_v, tau_w)
    m1 = F @ m
    Y_pred = spd_inverse(F @ spd_inverse(Y) @ F.T + Q)
    return x1, m1, symmetrize(Y_pred + information_gain(problem, m1[[0, 2]], x1[:, :2]))


def predict_next_instance(problem: TrackingProblem, uav_state: np.ndarray, command: np.ndarray,
                          target_mean: np.ndarray, target_information: np.ndarray):
    """The planning instance expected one sample time ahead: ``(uav_state (n, 5), target_mean (4,),
    target_information (4, 4))`` after flying ``command`` (n, 2) for one sample and fusing the
    measurements every UAV is predicted to take there (the first sample of :func:`predict`)."""
    return _sample_step(problem, np.asarray(uav_state, dtype=float), np.asarray(command, dtype=float),
                        np.asarray(target_mean, dtype=float),
                        symmetrize(np.asarray(target_information, dtype=float)),
                        problem.target_model.F, problem.target_model.Q, problem.tau_v, problem.tau_w)


def raw_objective(problem: TrackingProblem, uav_state, plan, target_mean, target_information) -> float:
    """J = sum_j L(Y_j) over the look-ahead (eq. 19 with the chosen L)."""
    return float(np.sum(predict(problem, uav_state, plan, target_mean, target_information).stage_cost))


def smoothing_penalty(problem: TrackingProblem, uav_state: np.ndarray, plan: np.ndarray) -> float:
    """sum_m sum_i ||W (u_{i,m} - u_{i,m-1})||^2 with u_{i,-1} = current [v, omega], W = 1/range."""
    plan = np.asarray(plan, dtype=float)
    prev = np.concatenate([np.asarray(uav_state, dtype=float)[None, :, 3:5], plan[:-1]], axis=0)
    d = (plan - prev) / problem.control_range
    return float(np.sum(d * d))


@dataclass(frozen=True)
class Normalization:
    """Per-solve objective normalization: ``Phi = (J - J_hold) / sigma + rho * smoothing``.

    J_hold : J of the hold plan (:meth:`TrackingProblem.hold_plan`).
    sigma : ``objective_scale * spread`` (see :func:`normalization_from_values`).
    """

    J_hold: float
    sigma: float


def probe_plans(problem: TrackingProblem, uav_state) -> np.ndarray:
    """The plans (5, N, n, 2) whose objectives define the normalization.

    Row 0 holds the current speed and yaw rate (:meth:`TrackingProblem.hold_plan`);
    rows 1-4 change one command of every UAV to a bound for the whole
    look-ahead, the other held: yaw rate at its upper, at its lower bound,
    speed at its upper, at its lower bound.
    """
    hold = problem.hold_plan(uav_state)
    out = np.broadcast_to(hold, (5,) + hold.shape).copy()
    lo, hi = problem.control_lower, problem.control_upper
    out[1, :, :, 1] = hi[:, 1]
    out[2, :, :, 1] = lo[:, 1]
    out[3, :, :, 0] = hi[:, 0]
    out[4, :, :, 0] = lo[:, 0]
    return out


def normalization_from_values(problem: TrackingProblem, J_probes) -> Normalization:
    """The normalization from the objectives J (5,) of :func:`probe_plans` (in that order).

    ``spread = max_r |J_r - J_hold|`` is the first-order size of what steering
    can change over this look-ahead, so ``(J - J_hold) / sigma`` is O(1 /
    objective_scale) at the optimum at every instance of a mission, whatever
    the objective, the units or the range (J itself may be near zero or
    10^6 times larger than what can be gained). A floor of
    ``1e-12 * max(1, |J_hold|)`` keeps sigma > 0 if no probe changes J.
    """
    J = np.asarray(J_probes, dtype=float)
    if J.shape != (5,) or not np.all(np.isfinite(J)):
        raise ValueError(f"need the 5 finite probe objectives, got {J!r}")
    spread = float(np.max(np.abs(J[1:] - J[0])))
    floor = 1e-12 * max(1.0, abs(float(J[0])))
    return Normalization(J_hold=float(J[0]), sigma=problem.settings.objective_scale * max(spread, floor))


def normalization(problem: TrackingProblem, uav_state, target_mean, target_information) -> Normalization:
    """The normalization of one planning instance (numpy reference; see :func:`normalization_from_values`)."""
    J = [raw_objective(problem, uav_state, plan, target_mean, target_information)
         for plan in probe_plans(problem, uav_state)]
    return normalization_from_values(problem, J)


def normalized_objective(problem: TrackingProblem, uav_state, plan, target_mean, target_information,
                         norm: Normalization | None = None) -> float:
    """Phi: the objective every backend minimizes (see :mod:`ocp.problem`)."""
    if norm is None:
        norm = normalization(problem, uav_state, target_mean, target_information)
    J = raw_objective(problem, uav_state, plan, target_mean, target_information)
    return (J - norm.J_hold) / norm.sigma + problem.settings.smoothing * smoothing_penalty(problem, uav_state, plan)
