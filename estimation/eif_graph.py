"""One EIF step, time update and measurement update (eq. 7-14), as a CasADi function.

:class:`~uavtrack.estimation.eif.ExtendedInformationFilter` runs the filter in numpy, a few
microseconds per small-array call; a closed loop of 3000 steps spends most of its time there.
:func:`eif_step_function` writes the same step, with the same checks and the same gate, as one
expression graph that a closed loop evaluates (compiled, or on CasADi's virtual machine) in a few
microseconds per step. It covers the planar sensors of eq. (6) (:class:`SensorModel`, all three
kinds); other sensor models use the numpy filter.

The arithmetic follows the numpy filter operation by operation (the same formulas from
:mod:`estimation.sensors`, the same order of the fused sums, Cholesky factorizations in place of
LAPACK's), so the two agree to round-off, and every accept/reject decision is the same except one
within round-off of its threshold. When a Cholesky factorization of the step fails, or a result
is not finite, the function says so (output ``ok`` = 0) and the caller runs the numpy filter, with
its fall-backs and errors, on the same inputs.
"""
from __future__ import annotations

import math
from typing import Any, Sequence

import casadi as ca
import numpy as np

from .innovations import MeasurementStatus, gate_threshold
from .sensors import SensorModel
from .target_model import TargetModel

N_SENSOR_PARAMETERS = 7
"""Per sensor in the parameter vector: the diagonals of R and of R^-1 (range, bearing; 0 where the
kind lacks one), the effective minimum range (m), and the gate thresholds of a range-bearing pair
and of a single component (inf without a gate)."""

_BIG = float(np.finfo(float).max)


def _is_finite(v):
    """1 where ``v`` is finite (NaN and inf fail ``|v| <= max float``)."""
    return ca.fabs(v) <= _BIG


def _is_nan(v):
    """1 where ``v`` is NaN (every comparison with NaN is false; ``v != v`` would be simplified away)."""
    return ca.logic_not(v <= math.inf)


def cholesky(A: ca.SX) -> tuple[list[list], ca.SX]:
    """Lower Cholesky factor of the symmetric (n, n) ``A`` (its lower triangle is read), as rows of
    expressions, and a flag that is 1 when every pivot is positive (0 for NaN or a failure)."""
    n = A.shape[0]
    L: list[list[Any]] = [[0.0] * n for _ in range(n)]
    ok = ca.SX(1)
    for j in range(n):
        d = A[j, j]
        for k in range(j):
            d = d - L[j][k] * L[j][k]
        ok = ca.logic_and(ok, d > 0)
        L[j][j] = ca.sqrt(d)
        for i in range(j + 1, n):
            s = A[i, j]
            for k in range(j):
                s = s - L[i][k] * L[j][k]
            L[i][j] = s / L[j][j]
    return L, ok


def cholesky_solve(L: list[list], b: list) -> list:
    """``x`` with ``L L^T x = b``: forward then backward substitution (what LAPACK's potrs does)."""
    n = len(L)
    w = [None] * n
    for i in range(n):
        s = b[i]
        for k in range(i):
            s = s - L[i][k] * w[k]
        w[i] = s / L[i][i]
    x = [None] * n
    for i in reversed(range(n)):
        s = w[i]
        for k in range(i + 1, n):
            s = s - L[k][i] * x[k]
        x[i] = s / L[i][i]
    return x


def cholesky_inverse(L: list[list]) -> ca.SX:
    """``(L L^T)^-1``, column by column from the identity, symmetrized as :func:`~estimation.linalg.spd_inverse`."""
    n = len(L)
    cols = [cholesky_solve(L, [1.0 if i == j else 0.0 for i in range(n)]) for j in range(n)]
    inv = ca.horzcat(*[ca.vertcat(*c) for c in cols])
    return 0.5 * (inv + inv.T)


def eif_step_parameters(model: TargetModel, sensors: Sequence[SensorModel],
                        gate_probability: float | None) -> np.ndarray:
    """The parameter vector ``par`` of :func:`eif_step_function`: ``Ts``, ``Q`` (16, row-major),
    then :data:`N_SENSOR_PARAMETERS` numbers per sensor. The values are the numpy filter's own
    (``TargetModel.Q``, R^-1 as :class:`~estimation.innovations.Linearized` computes it)."""
    par = [float(model.Ts), *np.asarray(model.Q, dtype=float).ravel().tolist()]
    for s in sensors:
        R = np.array(s.R, dtype=float)
        for diag in (np.diag(R).tolist(), np.diag(np.linalg.inv(R)).tolist()):
            it = iter(diag)
            par += [next(it) if s.has_range else 0.0, next(it) if s.has_bearing else 0.0]
        par += [s.effective_min_range, gate_threshold(gate_probability, 2), gate_threshold(gate_probability, 1)]
    return np.array(par, dtype=float)


def eif_step_function(sensors: Sequence[SensorModel], gated: bool, name: str = "eif_step") -> ca.Function:
    """``name(x, P, z, pos, par) -> (x_post, y_post, Y_post, P_post, entropy, status, ok)``.

    Inputs: ``x`` (4,) the posterior mean at step k; ``P`` (16,) its covariance ``Y^-1``,
    row-major; ``z`` (2n,) the measurements of step k+1, row-major ``[range (m), bearing (rad)]``
    per UAV, NaN where absent; ``pos`` (2n,) the UAV positions (m), row-major; ``par``, see
    :func:`eif_step_parameters`. ``gated``: whether the gate is on (then ``par`` carries its
    thresholds).

    Outputs: the posterior of step k+1 (mean (4,), information vector (4,), information matrix and
    covariance (16,) row-major), its entropy (nats, eq. 17), the (n,) status codes of
    :class:`~estimation.innovations.MeasurementStatus` as floats, and ``ok``: 1 if every Cholesky
    factorization succeeded and every output number is finite.
    """
    if not all(type(s) is SensorModel for s in sensors):
        raise TypeError("eif_step_function covers the planar sensors of eq. (6) (SensorModel) only")
    n = len(sensors)
    x = ca.SX.sym("x", 4)
    p = ca.SX.sym("P", 16)
    z = ca.SX.sym("z", 2 * n)
    pos = ca.SX.sym("pos", 2 * n)
    par = ca.SX.sym("par", 1 + 16 + N_SENSOR_PARAMETERS * n)
    Ts = par[0]
    Q = ca.reshape(par[1:17], 4, 4).T
    P = ca.reshape(p, 4, 4).T
    F = ca.SX.eye(4)
    F[0, 1] = Ts
    F[2, 3] = Ts

    # time update, eq. (7)-(8)
    FP = ca.mtimes(F, P)
    P_pred = ca.mtimes(FP, F.T) + Q
    P_pred = 0.5 * (P_pred + P_pred.T)
    L_pred, ok = cholesky(P_pred)
    Y_pred = cholesky_inverse(L_pred)
    x_pred = ca.mtimes(F, x)
    y_pred = ca.mtimes(Y_pred, x_pred)

    # measurement update, eq. (9)-(14), with the checks and the gate of linearize_measurements
    tx, ty = x_pred[0], x_pred[2]
    pxx, pxy, pyy = P_pred[0, 0], 0.5 * (P_pred[0, 2] + P_pred[2, 0]), P_pred[2, 2]
    ixx = ixy = iyy = bx = by = ca.SX(0)
    status = []
    for i, s in enumerate(sensors):
        base = 17 + N_SENSOR_PARAMETERS * i
        kept = [s.has_range, s.has_bearing]
        r_var = [v for v, on in zip((par[base], par[base + 1]), kept) if on]
        r_inv = [v for v, on in zip((par[base + 2], par[base + 3]), kept) if on]
        min_range, threshold = par[base + 4], par[base + 5] if s.dim == 2 else par[base + 6]
        zi = [z[2 * i + c] for c in s.columns]
        ux, uy = pos[2 * i], pos[2 * i + 1]
        all_nan, all_finite = ca.SX(1), ca.SX(1)
        for v in zi:
            all_nan = ca.logic_and(all_nan, _is_nan(v))
            all_finite = ca.logic_and(all_finite, _is_finite(v))
        in_range = ca.hypot(tx - ux, ty - uy) >= min_range
        rows = s.jacobian_rows(tx, ty, ux, uy)
        pred = s.predict_components(tx, ty, ux, uy)
        nu = [zj - pj for zj, pj in zip(zi, pred)]
        if s.has_bearing:        # wrap_angle on a float: Python's floored modulo, from C's fmod
            m = ca.fmod(nu[-1] + math.pi, 2.0 * math.pi)
            nu[-1] = ca.if_else(m < 0, m + 2.0 * math.pi, m) - math.pi
        if gated:
            hp = [(a * pxx + b * pxy, a * pxy + b * pyy) for a, b in rows]
            S = [[hp[j][0] * rows[l][0] + hp[j][1] * rows[l][1] + (r_var[j] if j == l else 0.0)
                  for l in range(s.dim)] for j in range(s.dim)]
            if s.dim == 2:
                a, b, c, d = S[0][0], S[0][1], S[1][0], S[1][1]
                d2 = (d * nu[0] * nu[0] - (b + c) * nu[0] * nu[1] + a * nu[1] * nu[1]) / (a * d - b * c)
            else:
                d2 = nu[0] ** 2 / S[0][0]
            passes = d2 <= threshold
        else:
            passes = ca.SX(1)
        used = ca.logic_and(ca.logic_and(all_finite, in_range), passes)
        status.append(ca.if_else(all_nan, float(MeasurementStatus.MISSING),
                      ca.if_else(ca.logic_not(all_finite), float(MeasurementStatus.NON_FINITE),
                      ca.if_else(ca.logic_not(in_range), float(MeasurementStatus.TOO_CLOSE),
                      ca.if_else(ca.logic_not(passes), float(MeasurementStatus.GATED),
                                 float(MeasurementStatus.USED))))))
        for j, (aj, bj) in enumerate(rows):        # R is diagonal: only the j == l terms of eq. (9)-(10)
            r = r_inv[j]
            ixx = ixx + ca.if_else(used, aj * r * aj, 0.0)
            ixy = ixy + ca.if_else(used, aj * r * bj, 0.0)
            iyy = iyy + ca.if_else(used, bj * r * bj, 0.0)
            bx = bx + ca.if_else(used, aj * r * nu[j], 0.0)
            by = by + ca.if_else(used, bj * r * nu[j], 0.0)
    Y = ca.SX(Y_pred)
    Y[0, 0] = Y[0, 0] + ixx
    Y[0, 2] = Y[0, 2] + ixy
    Y[2, 0] = Y[2, 0] + ixy
    Y[2, 2] = Y[2, 2] + iyy
    Y = 0.5 * (Y + Y.T)                                   # eq. (12)
    px, py = x_pred[0], x_pred[2]
    y = ca.SX(y_pred)                                     # eq. (13)
    y[0] = y[0] + (bx + ixx * px + ixy * py)
    y[2] = y[2] + (by + ixy * px + iyy * py)
    L_post, ok_post = cholesky(Y)
    dx = cholesky_solve(L_post, [bx, 0.0, by, 0.0])       # eq. (14) in increment form, as the numpy filter
    x_post = x_pred + ca.vertcat(*dx)
    P_post = cholesky_inverse(L_post)
    logdet = 2.0 * (ca.log(L_post[0][0]) + ca.log(L_post[1][1]) + ca.log(L_post[2][2]) + ca.log(L_post[3][3]))
    entropy = 0.5 * (4 * float(np.log(2.0 * np.pi * np.e)) - logdet)      # eq. (17)
    every_output = ca.vertcat(x_post, y, ca.vec(Y), ca.vec(P_post), entropy)
    finite = ca.mmin(_is_finite(every_output))            # 1 only if each of the 41 numbers is finite
    ok = ca.logic_and(ca.logic_and(ok, ok_post), finite)
    return ca.Function(name, [x, p, z, pos, par],
                       [x_post, y, ca.reshape(Y.T, 16, 1), ca.reshape(P_post.T, 16, 1), entropy,
                        ca.vertcat(*status), ok],
                       ["x", "P", "z", "pos", "par"],
                       ["x_post", "y_post", "Y_post", "P_post", "entropy", "status", "ok"])
