"""Posterior Cramer-Rao bound (PCRB) of the target estimate along flown UAV trajectories.

For the NCV target (eq. 4-5: linear dynamics ``x_{k+1} = F x_k + G w_k``,
``Q = q G G^T``) observed through the range/bearing sensors of eq. (6) with
additive Gaussian noise ``R_i``, the Bayesian information matrix of the
target state obeys the recursion of Tichavsky, Muravchik and Nehorai (1998)

    J_0     = P0^-1 + sum_i E[H_i^T R_i^-1 H_i](0)
    J_{k+1} = (Q + F J_k^-1 F^T)^-1 + sum_i E[H_i^T R_i^-1 H_i](k+1)

and ``E[(x_k - x_hat_k)(x_k - x_hat_k)^T] >= J_k^-1`` for every estimator.
``Q`` is singular (rank 2), so the prediction is written in covariance form
and never needs ``Q^-1``. ``H_i`` is the Jacobian of UAV ``i``'s measurement
with respect to the target state, so ``H_i^T R_i^-1 H_i`` is eq. (9)
evaluated at the true target position.

Time convention (that of :mod:`sim.closed_loop.runner`): index ``k`` is
time ``t[k] = k Ts``; ``J_k`` bounds the posterior after the measurements
taken at ``t[k]`` (k = 0 included), so ``J_k^-1`` is comparable with the
filter's ``target_covariance[k]``. ``P0`` is the prior before the first
measurement.

Two evaluations are provided:

* the *conditional* bound of one run (:func:`pcrb_along_run`): the
  expectation is replaced by the value at the run's true target states and
  flown UAV positions. It is the floor for that trajectory, not for the
  error of one noise draw, which can lie below it;
* the *Monte Carlo* bound of a campaign (:func:`pcrb_monte_carlo`): the
  expectation is the average of the per-run contributions at each step,
  which is Tichavsky's estimate of the unconditional PCRB and the floor of
  the campaign's RMSE. Its position sigma never exceeds the RMS of the
  runs' conditional sigmas (the prediction map ``J -> (Q + F J^-1 F^T)^-1``
  is matrix-concave and increasing).

Which measurements count is decided by the filter's measurement status
(:class:`estimation.innovations.MeasurementStatus`): only those the filter
fused (``USED``) contribute, so dropouts, gated outliers and too-close
measurements are accounted for exactly as the filter saw them.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping, NamedTuple, Sequence

import numpy as np
from scipy.linalg.lapack import dpotrf, dpotrs

from .innovations import MeasurementStatus
from .linalg import spd_inverse, symmetrize
from .sensors import SensorModel
from .target_model import POSITION_INDEX, TargetModel

_POS = list(POSITION_INDEX)


class PCRB(NamedTuple):
    """The bound along one run (or a campaign's Monte Carlo bound).

    information : (K+1, 4, 4) Bayesian information matrix ``J_k`` of
        ``[x, vx, y, vy]`` (units of the inverse covariance).
    position_sigma : (K+1,) ``sqrt(trace of the position block of J_k^-1)``
        (m): the floor of the position RMSE at ``t[k]``.
    """

    information: np.ndarray
    position_sigma: np.ndarray


@dataclass(frozen=True)
class CampaignPCRB:
    """The PCRB of a campaign of ``runs`` runs of the same scenario.

    information, position_sigma : (K+1, 4, 4), (K+1,): the Monte Carlo
        PCRB (per-step average of the measurement information over the runs,
        then the recursion); the floor of the campaign's position RMSE (m).
    conditional_position_sigma : (runs, K+1) each run's conditional bound (m).
    conditional_rms_sigma : (K+1,) ``sqrt(mean over runs of
        conditional_position_sigma^2)`` (m); always >= ``position_sigma``.
    """

    information: np.ndarray
    position_sigma: np.ndarray
    conditional_position_sigma: np.ndarray
    conditional_rms_sigma: np.ndarray

    @property
    def runs(self) -> int:
        return int(self.conditional_position_sigma.shape[0])


# ------------------------------------------------------------------ helpers
def _spd_inverse_batched(A: np.ndarray) -> np.ndarray:
    """Inverse of a stack of SPD matrices (..., m, m) through Cholesky factors.

    ``A^-1 = L^-T L^-1`` with ``A = L L^T``. A stack that fails to factor
    (round-off lost definiteness) falls back to an eigen-decomposition with
    the eigenvalues floored at ``1e-15 * max|eig|``, as
    :func:`estimation.linalg.spd_inverse` does.
    """
    A = symmetrize(np.asarray(A, dtype=float))
    try:
        L = np.linalg.cholesky(A)
    except np.linalg.LinAlgError:
        w, V = np.linalg.eigh(A)
        scale = np.max(np.abs(w), axis=-1, keepdims=True)
        w = np.maximum(w, 1e-15 * np.maximum(scale, 1e-300))
        return symmetrize((V / w[..., None, :]) @ np.swapaxes(V, -1, -2))
    eye = np.broadcast_to(np.eye(A.shape[-1]), A.shape)
    Linv = np.linalg.solve(L, eye)
    return symmetrize(np.swapaxes(Linv, -1, -2) @ Linv)


_EYE4 = np.eye(4)


def _inverse_4(A: np.ndarray) -> np.ndarray:
    """Inverse of one symmetric positive-definite (4, 4) matrix: potrf/potrs without argument
    checks (about half the time of :func:`estimation.linalg.spd_inverse`, which it falls back
    to if the factorization fails or A is not finite)."""
    c, info = dpotrf(A, lower=1, clean=0)
    if info == 0:
        inv, info = dpotrs(c, _EYE4, lower=1)
        if info == 0 and np.isfinite(inv).all():
            return 0.5 * (inv + inv.T)
    return spd_inverse(A)


def _check_truth(target_state: np.ndarray | None, where: str = "run") -> np.ndarray:
    if target_state is None:
        raise ValueError(f"{where} has no truth (target_state): a PCRB needs the true target track, "
                         "which only simulated runs have")
    ts = np.asarray(target_state, dtype=float)
    if ts.ndim < 2 or ts.shape[-1] != 4:
        raise ValueError(f"{where}: target_state must have shape (K+1, 4), got {ts.shape}")
    if ts.size == 0 or not np.all(np.isfinite(ts)):
        raise ValueError(f"{where} has no truth (target_state is empty or not finite): a PCRB needs "
                         "the true target track, which only simulated runs have")
    return ts


# ----------------------------------------------------------------- pieces
def measurement_information(target_state: np.ndarray, uav_state: np.ndarray,
                            sensors: Sequence[SensorModel],
                            status: np.ndarray | None = None) -> np.ndarray:
    """Fused measurement information ``sum_i H_i^T R_i^-1 H_i`` (eq. 9, 12) at each step.

    Parameters
    ----------
    target_state : (..., K+1, 4) true target states ``[x, vx, y, vy]`` (m, m/s).
    uav_state : (..., K+1, n, >=2) UAV states; columns 0, 1 are the position (m).
    sensors : one :class:`SensorModel` per UAV (n).
    status : (..., K+1, n) :class:`MeasurementStatus` codes as the filter
        recorded them; only ``USED`` (0) contributes. ``None``: every UAV
        contributes wherever its true range is at least the sensor's
        ``min_range`` (the plant's rule, without dropouts or gating).

    Returns
    -------
    (..., K+1, 4, 4) information matrices; zero where nothing was fused.
    The sensors' ``information`` is used, which floors the range at
    ``max(min_range, 1 m)``; the filter never fuses closer than ``min_range``.
    """
    ts = np.asarray(target_state, dtype=float)
    us = np.asarray(uav_state, dtype=float)
    n = len(sensors)
    if us.ndim < 3 or us.shape[:-2] != ts.shape[:-1] or us.shape[-2] != n or us.shape[-1] < 2:
        raise ValueError(f"uav_state must have shape {ts.shape[:-1] + (n,)} + (>=2,) to match "
                         f"target_state {ts.shape} and {n} sensors, got {us.shape}")
    tp = ts[..., _POS]
    if status is None:
        used = np.stack([s.in_range(tp, us[..., i, :2]) for i, s in enumerate(sensors)], axis=-1)
    else:
        st = np.asarray(status)
        if st.shape != us.shape[:-1]:
            raise ValueError(f"measurement status must have shape {us.shape[:-1]} (steps, UAVs), "
                             f"got {st.shape}")
        used = st == MeasurementStatus.USED
    info = np.zeros(ts.shape[:-1] + (4, 4))
    for i, sensor in enumerate(sensors):
        Ii = sensor.information(tp, us[..., i, :2])                        # eq. (9)
        info += np.where(used[..., i, None, None], Ii, 0.0)                # eq. (12)
    return info


def pcrb_recursion(measurement_info: np.ndarray, target_model: TargetModel,
                   P0: np.ndarray) -> np.ndarray:
    """The PCRB recursion over steps for given per-step measurement information.

    ``J_0 = P0^-1 + I_0``, ``J_{k+1} = (Q + F J_k^-1 F^T)^-1 + I_{k+1}``.

    measurement_info : (..., K+1, 4, 4) ``I_k``; leading axes (e.g. runs)
        are independent recursions evaluated together.
    P0 : (4, 4) prior covariance at t[0] ((m, m/s)^2).
    Returns (..., K+1, 4, 4) ``J_k``.
    """
    I = np.asarray(measurement_info, dtype=float)
    if I.ndim < 3 or I.shape[-2:] != (4, 4):
        raise ValueError(f"measurement information must have shape (..., K+1, 4, 4), got {I.shape}")
    P0 = np.asarray(P0, dtype=float)
    if P0.shape != (4, 4):
        raise ValueError(f"P0 must have shape (4, 4), got {P0.shape}")
    F, Q = target_model.F, target_model.Q
    J = np.empty_like(I)
    batch = I.shape[:-3]
    if not batch and I.shape[0] > _CHUNK:
        Jc = _compiled_recursion(I, F, Q, symmetrize(spd_inverse(P0) + I[0]))
        if Jc is not None:
            return Jc
    if not batch:     # one run: 4x4 LAPACK calls without the stacked-array machinery (same formulas)
        FT = np.ascontiguousarray(F.T)
        Jk = symmetrize(spd_inverse(P0) + I[0])
        J[0] = Jk
        for k in range(1, I.shape[0]):
            P_pred = F @ _inverse_4(Jk) @ FT + Q                             # eq. (7) at the truth
            Jk = _inverse_4(P_pred) + I[k]
            Jk = 0.5 * (Jk + Jk.T)
            J[k] = Jk
        return J
    Jk = symmetrize(np.broadcast_to(_spd_inverse_batched(P0), batch + (4, 4)) + I[..., 0, :, :])
    J[..., 0, :, :] = Jk
    for k in range(1, I.shape[-3]):
        P_pred = symmetrize(F @ _spd_inverse_batched(Jk) @ F.T + Q)        # eq. (7) at the truth
        Jk = symmetrize(_spd_inverse_batched(P_pred) + I[..., k, :, :])
        J[..., k, :, :] = Jk
    return J


_CHUNK = 500    # steps per call of the compiled recursion
_buffered: dict[int, tuple] = {}


def _spd_inverse_sx(A):
    """Inverse of a symmetric positive-definite 4x4 CasADi matrix through its Cholesky factor
    (NaN where A is not positive definite): the same arithmetic as the LAPACK path's potrf/potrs."""
    import casadi as ca

    n = A.shape[0]
    L = [[None] * n for _ in range(n)]
    for j in range(n):
        d = A[j, j] - sum((L[j][k] * L[j][k] for k in range(j)), ca.SX(0))
        L[j][j] = ca.sqrt(d)
        for i in range(j + 1, n):
            L[i][j] = (A[i, j] - sum((L[i][k] * L[j][k] for k in range(j)), ca.SX(0))) / L[j][j]
    Linv = [[ca.SX(0)] * n for _ in range(n)]                   # forward substitution: L Linv = I
    for c in range(n):
        for i in range(c, n):
            rhs = (1.0 if i == c else 0.0) - sum((L[i][k] * Linv[k][c] for k in range(c, i)), ca.SX(0))
            Linv[i][c] = rhs / L[i][i]
    M = ca.SX(n, n)
    for i in range(n):
        for j in range(n):
            M[i, j] = sum((Linv[k][i] * Linv[k][j] for k in range(max(i, j), n)), ca.SX(0))
    return M


def _recursion_functions(F: np.ndarray, Q: np.ndarray):
    import casadi as ca

    J, I = ca.SX.sym("J", 4, 4), ca.SX.sym("I", 4, 4)
    Fm, Qm = ca.DM(F), ca.DM(Q)
    P_pred = ca.mtimes([Fm, _spd_inverse_sx(J), Fm.T]) + Qm                      # eq. (7) at the truth
    Jn = _spd_inverse_sx(0.5 * (P_pred + P_pred.T)) + I
    Jn = 0.5 * (Jn + Jn.T)
    step = ca.Function("pcrb_step", [J, I], [Jn])
    return [step.mapaccum("pcrb_chunk", _CHUNK, [0], [0])]      # J carried; I: (4, 4 CHUNK), one block a step


def recursion_functions(F: np.ndarray, Q: np.ndarray) -> dict:
    """The compiled chunk of the one-run recursion for the target model ``F, Q`` (eq. 5), from the
    compiled-code cache (built on first use; uncompiled with ``UAVTRACK_CODEGEN=0``)."""
    from ..core.compile_cache import cached_functions, codegen_default

    fns, _ = cached_functions("pcrb", {"chunk": _CHUNK, "F": np.asarray(F).tolist(), "Q": np.asarray(Q).tolist()},
                              ["pcrb_chunk"], lambda: _recursion_functions(F, Q), compile=codegen_default(),
                              what="the PCRB recursion", sources=("estimation/pcrb.py",))
    return fns


def _compiled_recursion(I: np.ndarray, F: np.ndarray, Q: np.ndarray, J0: np.ndarray) -> np.ndarray | None:
    """The one-run recursion of :func:`pcrb_recursion` from ``J0`` in compiled chunks of :data:`_CHUNK`
    steps (about 1 us per step instead of 100); None if it gives a non-finite matrix (a factorization
    that failed), for the LAPACK path with its fallback to take over."""
    from ..core.compile_cache import BufferedCall

    fns = recursion_functions(F, Q)
    call = _buffered.get(id(fns["pcrb_chunk"]))
    if call is None:
        f = fns["pcrb_chunk"]
        bufs = [np.zeros((4, 4), order="F"), np.zeros((4, 4 * _CHUNK), order="F")]
        call = _buffered[id(f)] = (BufferedCall(f, bufs, [np.zeros((4, 4 * _CHUNK), order="F")]), f)
    call = call[0]
    Jb, Ib = call.inputs
    res = call.outputs[0]
    K1 = I.shape[0]
    out = np.empty_like(I)
    out[0] = J0
    Jb[:] = J0
    Ib3 = Ib.reshape(4, 4, _CHUNK, order="F")              # Ib3[r, c, j] = I_j[r, c] (views of the buffers)
    res3 = res.reshape(4, 4, _CHUNK, order="F")
    for start in range(1, K1, _CHUNK):
        m = min(_CHUNK, K1 - start)
        Ib3[:, :, :m] = I[start:start + m].transpose(1, 2, 0)
        if m < _CHUNK:
            Ib3[:, :, m:] = 0.0
        call()
        out[start:start + m] = res3[:, :, :m].transpose(2, 0, 1)
        Jb[:] = out[start + m - 1]
    return out if np.isfinite(out).all() else None


def position_sigma(information: np.ndarray) -> np.ndarray:
    """``sqrt(trace of the position block of J^-1)`` (m); (..., 4, 4) -> (...)."""
    P = _spd_inverse_batched(information)
    return np.sqrt(P[..., 0, 0] + P[..., 2, 2])


# --------------------------------------------------------------- one run
def pcrb_along_run(target_state: np.ndarray, uav_state: np.ndarray,
                   sensors: Sequence[SensorModel], target_model: TargetModel,
                   P0: np.ndarray, status: np.ndarray | None = None) -> PCRB:
    """Conditional PCRB of one run, at its true target states.

    Parameters
    ----------
    target_state : (K+1, 4) true target states (m, m/s).
    uav_state : (K+1, n, 5) flown UAV states (only the positions are used).
    sensors : the n UAVs' sensor models.
    target_model : the NCV model (F, Q of eq. 5).
    P0 : (4, 4) prior covariance of the filter.
    status : (K+1, n) measurement status of the run (only ``USED`` counts);
        None: every in-range measurement counts (see :func:`measurement_information`).

    Returns
    -------
    :class:`PCRB` ``(information (K+1, 4, 4), position_sigma (K+1,))``.
    Raises ValueError (one line) if the run has no finite truth.
    """
    ts = _check_truth(target_state)
    if ts.ndim != 2:
        raise ValueError(f"target_state of one run must have shape (K+1, 4), got {ts.shape}")
    J = pcrb_recursion(measurement_information(ts, uav_state, sensors, status), target_model, P0)
    return PCRB(information=J, position_sigma=position_sigma(J))


def pcrb_for_run(run: Mapping[str, np.ndarray] | object, sensors: Sequence[SensorModel],
                 target_model: TargetModel, P0: np.ndarray, *, use_status: bool = True) -> PCRB:
    """:func:`pcrb_along_run` on a run record with arrays ``target_state``,
    ``uav_state`` and ``measurement_status`` (e.g. a ``RunResult``).

    ``use_status=False`` ignores the recorded status (every in-range
    measurement counts). A run without ``target_state`` gets one clear ValueError.
    """
    def get(key):
        try:
            return run[key]
        except (KeyError, TypeError):
            return None
    truth = _check_truth(get("target_state"))
    status = get("measurement_status") if use_status else None
    if use_status and status is None:
        raise ValueError("run has no measurement_status; pass use_status=False to count every "
                         "in-range measurement")
    return pcrb_along_run(truth, get("uav_state"), sensors, target_model, P0, status)


# -------------------------------------------------------------- campaign
def pcrb_monte_carlo(target_states: np.ndarray, uav_states: np.ndarray,
                     sensors: Sequence[SensorModel], target_model: TargetModel, P0: np.ndarray,
                     statuses: np.ndarray | None = None) -> CampaignPCRB:
    """Monte Carlo PCRB of a campaign, and every run's conditional bound.

    Parameters
    ----------
    target_states : (M, K+1, 4) true target states of the M runs.
    uav_states : (M, K+1, n, 5) flown UAV states.
    statuses : (M, K+1, n) measurement status of each run, or None.

    The expectation ``E[H^T R^-1 H]`` of the recursion is the average over
    the runs at each step (the UAVs' closed-loop paths and the target track
    are both part of the random experiment), which estimates the
    unconditional bound on ``E|p - p_hat|^2`` over the campaign.
    """
    ts = _check_truth(target_states, where="campaign")
    if ts.ndim != 3:
        raise ValueError(f"target_states of a campaign must have shape (M, K+1, 4), got {ts.shape}")
    info = measurement_information(ts, uav_states, sensors, statuses)      # (M, K+1, 4, 4)
    J_cond = pcrb_recursion(info, target_model, P0)
    sig_cond = position_sigma(J_cond)
    J_mc = pcrb_recursion(np.mean(info, axis=0), target_model, P0)
    return CampaignPCRB(information=J_mc, position_sigma=position_sigma(J_mc),
                        conditional_position_sigma=sig_cond,
                        conditional_rms_sigma=np.sqrt(np.mean(sig_cond**2, axis=0)))


def pcrb_for_runs(runs: Sequence[Mapping[str, np.ndarray] | Any], sensors: Sequence[SensorModel],
                  target_model: TargetModel, P0: np.ndarray, *,
                  use_status: bool = True) -> CampaignPCRB:
    """:func:`pcrb_monte_carlo` on run records (arrays ``target_state``,
    ``uav_state``, ``measurement_status``) of equal length."""
    if len(runs) == 0:
        raise ValueError("a campaign PCRB needs at least one run")
    ts, us, st = [], [], []
    for j, run in enumerate(runs):
        try:
            t = run["target_state"]
        except (KeyError, TypeError):
            t = None
        ts.append(_check_truth(t, where=f"run {j}"))
        us.append(np.asarray(run["uav_state"]))
        if use_status:
            st.append(np.asarray(run["measurement_status"]))
    shapes = {t.shape for t in ts}
    if len(shapes) != 1:
        raise ValueError(f"runs differ in length ({sorted(s[0] for s in shapes)} steps); "
                         "a campaign PCRB needs runs of equal duration")
    return pcrb_monte_carlo(np.stack(ts), np.stack(us), sensors, target_model, P0,
                            np.stack(st) if use_status else None)


def efficiency(rmse: np.ndarray, bound_sigma: np.ndarray) -> np.ndarray:
    """Estimator efficiency ``RMSE / PCRB sigma`` (>= 1 up to sampling error; 1 is efficient)."""
    return np.asarray(rmse, dtype=float) / np.asarray(bound_sigma, dtype=float)
