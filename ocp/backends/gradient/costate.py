"""Costate (adjoint) recursion of the paper's penalty-gradient method, vectorized numpy (section 3.3).

The look-ahead prediction of :mod:`ocp.prediction` is re-implemented here in
vectorized form (all UAVs at once, optionally a batch of plans at once) so
that its derivative with respect to every command can be obtained by one
backward sweep, as the paper does in eq. (25)-(37):

* UAV costates ``lambda_j = dJ/dx_j`` (n, 5) obey the terminal condition
  (25) ``lambda_S = dL_S/dx_S`` and the backward recursion (26)-(27)
  ``lambda_j = dL_j/dx_j + (df/dx at x_j)^T lambda_{j+1}`` with the Euler
  Jacobian after eq. (33) (:func:`ocp.uav_model.state_jacobian`);
* the control gradient is ``dJ/du_{j-1} = (df/du)^T lambda_j``, eq. (36)-(37)
  (penalty terms are added by the backend);
* the stage-cost derivative ``dL_j/dx_j`` lives in the UAV position only and
  passes through the position block of ``H^T R^-1 H`` (eq. 32-33,
  :mod:`~uavtrack.ocp.backends.gradient.information_gradient`).

Two variants of ``dL_j/dx_j`` (the ``mode`` argument):

``"paper"``
    eq. (32): ``Y_j`` is treated as depending on stage j's measurements only,
    so ``dL_j/dp_{i,j} = <L'(Y_j), dI_{i,j}/dp>``. This omits that a UAV's
    measurement at sample j also raises the predicted information at every
    later sample (through the EIF prediction eq. 7).
``"exact"``
    the total derivative: an information adjoint ``Lambda_j = dJ/dY_j``
    (4x4) runs backwards alongside, ``Lambda_S = L'(Y_S)``,
    ``Lambda_j = L'(Y_j) + A_{j+1}^T Lambda_{j+1} A_{j+1}`` with
    ``A_{j+1} = Ypred_{j+1} F Y_j^-1`` (the derivative of eq. 7,
    ``dYpred = A dY A^T``), and ``dL/dp_{i,j} = <Lambda_j, dI_{i,j}/dp>``.

For a one-sample look-ahead the two coincide.

Shapes: n UAVs, N stages, S = N * stage_span samples, optional leading
batch axes ``...`` on plans (``(..., N, n, 2)``); index 0 of sample arrays is
the current time.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ....estimation.linalg import symmetrize
from .information_gradient import position_information_gradient
from ...problem import TrackingProblem
from ...uav_model import euler_step, state_jacobian

GRADIENT_MODES = ("paper", "exact")


@dataclass(frozen=True)
class InstanceContext:
    """Plan-independent data of one planning instance.

    uav_state : (n, 5); target_pos : (S, 2) predicted target positions at samples 1..S (m);
    Y0 : (4, 4) current information; P0 : (4, 4) its inverse;
    Y1_pred : (4, 4) the predicted information at sample 1, eq. (7) (independent of the plan).
    """

    uav_state: np.ndarray
    target_pos: np.ndarray
    Y0: np.ndarray
    P0: np.ndarray
    Y1_pred: np.ndarray


@dataclass(frozen=True)
class ForwardPass:
    """The prediction under one plan (or a batch of plans).

    uav_state : (..., S+1, n, 5); information : (..., S, 4, 4) Y_j (j = 1..S);
    predicted : (..., S, 4, 4) Ypred_j of eq. (7); covariance : (..., S+1, 4, 4) Y_j^-1 (index 0 = now);
    stage_cost : (..., S) L(Y_j); stage_derivative : (..., S, 4, 4) L'(Y_j) = dL/dY (symmetric);
    J : (...) the raw objective sum_j L(Y_j), eq. (19).
    """

    uav_state: np.ndarray
    information: np.ndarray
    predicted: np.ndarray
    covariance: np.ndarray
    stage_cost: np.ndarray
    stage_derivative: np.ndarray
    J: np.ndarray

    def select(self, b: int) -> "ForwardPass":
        """The pass of plan ``b`` of a batch evaluated along the first axis."""
        return ForwardPass(**{k: getattr(self, k)[b] for k in self.__dataclass_fields__})


class CostateModel:
    """Vectorized prediction and costate gradient for one :class:`TrackingProblem`."""

    def __init__(self, problem: TrackingProblem):
        self.problem = problem
        self.F = problem.target_model.F
        self.Q = problem.target_model.Q
        self.tau_v = problem.tau_v
        self.tau_w = problem.tau_w
        self.Bv = problem.Ts / self.tau_v          # (n,) the nonzero entries of df/du, eq. (37)
        self.Bw = problem.Ts / self.tau_w
        groups: dict = {}
        for i, s in enumerate(problem.sensors):
            groups.setdefault(s, []).append(i)
        self._groups = [(s, np.array(idx)) for s, idx in groups.items()]

    # ----------------------------------------------------------- instance
    def prepare(self, uav_state, target_mean, target_information) -> InstanceContext:
        """Propagate the target mean (eq. 4, noise-free) and invert Y0 once per solve."""
        S = self.problem.n_samples
        m = np.asarray(target_mean, dtype=float)
        means = np.empty((S, 4))
        for j in range(S):
            m = self.F @ m
            means[j] = m
        Y0 = symmetrize(np.asarray(target_information, dtype=float))
        P0 = symmetrize(np.linalg.inv(Y0))
        Y1 = symmetrize(np.linalg.inv(self.F @ P0 @ self.F.T + self.Q))
        return InstanceContext(uav_state=np.asarray(uav_state, dtype=float),
                               target_pos=means[:, [0, 2]], Y0=Y0, P0=P0, Y1_pred=Y1)

    # ------------------------------------------------------------ forward
    def expand(self, plan: np.ndarray) -> np.ndarray:
        """Per-sample commands (..., S, n, 2) from stage commands (..., N, n, 2) (move blocking)."""
        return np.repeat(plan, self.problem.stage_span, axis=-3)

    def forward(self, ctx: InstanceContext, plan: np.ndarray) -> ForwardPass:
        """Predict UAVs (eq. 3) and information (eq. 7, 9, 12) for plan(s) (..., N, n, 2)."""
        p = self.problem
        plan = np.asarray(plan, dtype=float)
        if plan.shape[-3:] != (p.horizon, p.n_uavs, 2):
            raise ValueError(f"plan must have shape (..., {p.horizon}, {p.n_uavs}, 2), got {plan.shape}")
        batch = plan.shape[:-3]
        S, n = p.n_samples, p.n_uavs
        u = self.expand(plan)
        xs = np.empty(batch + (S + 1, n, 5))
        xs[..., 0, :, :] = ctx.uav_state
        for j in range(S):
            xs[..., j + 1, :, :] = euler_step(xs[..., j, :, :], u[..., j, :, :], p.Ts, self.tau_v, self.tau_w)
        gain = self._gain(ctx, xs[..., 1:, :, :2])                # (..., S, 3)
        G = np.zeros(batch + (S, 4, 4))                            # embedded in the target state space
        G[..., 0, 0] = gain[..., 0]
        G[..., 0, 2] = G[..., 2, 0] = gain[..., 1]
        G[..., 2, 2] = gain[..., 2]
        F, FT, Q = self.F, self.F.T, self.Q
        Y = np.empty(batch + (S, 4, 4))
        Yp = np.empty(batch + (S, 4, 4))
        P = np.empty(batch + (S + 1, 4, 4))
        P[..., 0, :, :] = ctx.P0
        Ypj = ctx.Y1_pred                                          # plan-independent first prediction
        Pj: np.ndarray
        for j in range(S):
            if j > 0:
                Ypj = np.linalg.inv(F @ Pj @ FT + Q)                   # eq. (7)
                Ypj = 0.5 * (Ypj + np.swapaxes(Ypj, -1, -2))
            Yp[..., j, :, :] = Ypj
            Yj = Ypj + G[..., j, :, :]                                 # eq. (12)
            Y[..., j, :, :] = Yj
            Pj = np.linalg.inv(Yj)
            Pj = 0.5 * (Pj + np.swapaxes(Pj, -1, -2))
            P[..., j + 1, :, :] = Pj
        L, dL = self._stage(Y, P[..., 1:, :, :])
        return ForwardPass(uav_state=xs, information=Y, predicted=Yp, covariance=P,
                           stage_cost=L, stage_derivative=dL, J=L.sum(axis=-1))

    def _gain(self, ctx: InstanceContext, pos: np.ndarray) -> np.ndarray:
        """Summed position information (Ixx, Ixy, Iyy) of all UAVs, (..., S, 3); pos (..., S, n, 2)."""
        tx, ty = ctx.target_pos[:, 0, None], ctx.target_pos[:, 1, None]
        out = np.zeros(pos.shape[:-2] + (3,))
        for sensor, idx in self._groups:
            ixx, ixy, iyy = sensor.position_information(tx, ty, pos[..., idx, 0], pos[..., idx, 1])
            out[..., 0] += np.sum(ixx, axis=-1)
            out[..., 1] += np.sum(ixy, axis=-1)
            out[..., 2] += np.sum(iyy, axis=-1)
        return out

    def _stage(self, Y: np.ndarray, P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """L(Y) and L'(Y) = dL/dY for the problem's objective; P = Y^-1."""
        obj = self.problem.objective
        if obj == "logdet":
            sign, ld = np.linalg.slogdet(Y)
            if np.any(sign <= 0):
                raise FloatingPointError("predicted information matrix lost positive definiteness")
            return -ld, -P                                   # d(-log det Y) = -tr(Y^-1 dY)
        if obj == "det":
            d = np.linalg.det(Y)
            return -d, -d[..., None, None] * P               # d|Y| = |Y| tr(Y^-1 dY), eq. (29)
        if obj == "trace":
            return np.trace(P, axis1=-2, axis2=-1), -P @ P   # d tr(Y^-1) = -tr(Y^-2 dY)
        raise ValueError(f"unknown objective {obj!r}")

    # ----------------------------------------------------------- backward
    def information_adjoint(self, fwd: ForwardPass, mode: str) -> np.ndarray:
        """Lambda_j = dJ/dY_j (..., S, 4, 4): total ("exact") or stage-wise ("paper", eq. 32)."""
        if mode == "paper":
            return fwd.stage_derivative
        if mode != "exact":
            raise ValueError(f"gradient mode {mode!r} is unknown; allowed: {', '.join(GRADIENT_MODES)}")
        S = fwd.stage_cost.shape[-1]
        lam = np.empty_like(fwd.stage_derivative)
        lam[..., S - 1, :, :] = fwd.stage_derivative[..., S - 1, :, :]
        for j in range(S - 2, -1, -1):
            # array index j is sample j+1; d Ypred_{j+2} = A dY_{j+1} A^T with A = Ypred_{j+2} F Y_{j+1}^-1
            A = fwd.predicted[..., j + 1, :, :] @ self.F @ fwd.covariance[..., j + 1, :, :]
            lam[..., j, :, :] = (fwd.stage_derivative[..., j, :, :]
                                 + np.swapaxes(A, -1, -2) @ lam[..., j + 1, :, :] @ A)
        return lam

    def position_gradient(self, ctx: InstanceContext, fwd: ForwardPass, lam: np.ndarray) -> np.ndarray:
        """dJ/dp_{i,j} (..., S, n, 2) from the information adjoint, eq. (32)-(33)."""
        pos = fwd.uav_state[..., 1:, :, :2]
        tx, ty = ctx.target_pos[:, 0, None], ctx.target_pos[:, 1, None]
        # weights on (Ixx, Ixy, Iyy): Ixy enters Y twice (symmetric off-diagonal pair)
        w = np.stack([lam[..., 0, 0], lam[..., 0, 2] + lam[..., 2, 0], lam[..., 2, 2]], axis=-1)  # (..., S, 3)
        out = np.empty(pos.shape)
        for sensor, idx in self._groups:
            dI = position_information_gradient(sensor, tx, ty, pos[..., idx, 0], pos[..., idx, 1])
            out[..., idx, :] = np.einsum("...sk,...sikd->...sid", w, dI)
        return out

    def gradient(self, ctx: InstanceContext, fwd: ForwardPass, mode: str = "exact") -> np.ndarray:
        """dJ/d(plan) (..., N, n, 2) of the raw objective J by the costate recursion (25)-(27), (36)-(37)."""
        p = self.problem
        S, n = p.n_samples, p.n_uavs
        lam_Y = self.information_adjoint(fwd, mode)
        gpos = self.position_gradient(ctx, fwd, lam_Y)                # (..., S, n, 2)
        Ax = state_jacobian(fwd.uav_state[..., 1:, :, :], p.Ts, self.tau_v, self.tau_w)   # (..., S, n, 5, 5)
        batch = gpos.shape[:-3]
        lam = np.zeros(batch + (n, 5))
        grad_u = np.empty(batch + (S, n, 2))
        for j in range(S - 1, -1, -1):                                 # array index j = sample j+1
            if j < S - 1:
                lam = np.einsum("...iab,...ia->...ib", Ax[..., j, :, :, :], lam)   # (df/dx)^T lambda_{j+1}, eq. (27)
            lam[..., :2] += gpos[..., j, :, :]                          # dL_j/dx_j, eq. (25)/(27)
            grad_u[..., j, :, 0] = self.Bv * lam[..., 3]               # (df/du)^T lambda, eq. (36)-(37)
            grad_u[..., j, :, 1] = self.Bw * lam[..., 4]
        span = p.stage_span
        return grad_u.reshape(batch + (p.horizon, span, n, 2)).sum(axis=-3)
