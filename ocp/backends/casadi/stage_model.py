"""The scaled stage model shared by the CasADi transcriptions (lifted NLP and condensed RTI).

Every piece is written once on SX scalars, in the scaled coordinates of
:mod:`ocp.backends.casadi.transcription`:

* UAV states relative to their current position / heading, positions in units
  of L = one cruise step, speed and yaw rate scaled like the commands
  (``u = c + h * u_hat``, ``u_hat in [-1, 1]``); the Euler step is eq. (3) of
  the shared :mod:`ocp.uav_model`;
* the summed position information of all UAVs (eq. 9, 12), the shared
  :meth:`SensorModel.position_information`, scaled by ``D_pp``;
* the target covariance ``P~ = D^-1 P D^-1`` (D = square roots of the current
  covariance's diagonal): prediction (eq. 7) and fused update in the 2x2
  position block (Woodbury), and the stage costs of eq. (17)-(19).
"""
from __future__ import annotations

from dataclasses import dataclass

from typing import Any

import casadi as ca
import numpy as np

from ....estimation.target_model import POSITION_INDEX
from ...problem import TrackingProblem
from ...uav_model import euler_step

# Unique entries of a symmetric 4x4 matrix, row-major upper triangle.
SYM_INDEX = tuple((i, j) for i in range(4) for j in range(i, 4))
NP_ = len(SYM_INDEX)   # 10


def sym_to_vec(A: np.ndarray) -> np.ndarray:
    """(..., 4, 4) symmetric -> (..., 10) unique entries (order ``SYM_INDEX``)."""
    return np.stack([A[..., i, j] for i, j in SYM_INDEX], axis=-1)


def vec_to_sym(v: np.ndarray) -> np.ndarray:
    """(..., 10) -> (..., 4, 4) symmetric."""
    v = np.asarray(v, dtype=float)
    A = np.empty(v.shape[:-1] + (4, 4))
    for k, (i, j) in enumerate(SYM_INDEX):
        A[..., i, j] = v[..., k]
        A[..., j, i] = v[..., k]
    return A


def _sym_entries(v) -> list[list]:
    """SX 10-vector -> 4x4 nested list of SX scalars (symmetric)."""
    M = [[None] * 4 for _ in range(4)]
    for k, (i, j) in enumerate(SYM_INDEX):
        M[i][j] = v[k]
        M[j][i] = v[k]
    return M


def _det4(P) -> ca.SX:
    """Determinant of a 4x4 nested list (Laplace expansion by 2x2 minors)."""
    def m2(r0, r1, c0, c1):
        return P[r0][c0] * P[r1][c1] - P[r0][c1] * P[r1][c0]
    # expansion along rows (0,1) x (2,3)
    pairs = [(0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3)]
    sign = {(0, 1): 1, (0, 2): -1, (0, 3): 1, (1, 2): 1, (1, 3): -1, (2, 3): 1}
    out: Any = 0
    for c in pairs:
        rest = tuple(x for x in range(4) if x not in c)
        out = out + sign[c] * m2(0, 1, c[0], c[1]) * m2(2, 3, rest[0], rest[1])
    return out


@dataclass(frozen=True)
class ScaledTarget:
    """The target model in the scaled covariance coordinates of one instance (SX).

    Ft, Qt : 4x4 nested lists of ``D^-1 F D`` and ``D^-1 Q D^-1`` (None for structural zeros).
    log_scale : ``log det D^2``; det_scale : ``det D^2``; d2 : the four ``D_ii^2``.
    """

    Ft: list
    Qt: list
    log_scale: Any
    det_scale: Any
    d2: list

    @classmethod
    def build(cls, problem: TrackingProblem, d: list) -> "ScaledTarget":
        F, Q = problem.target_model.F, problem.target_model.Q
        Ft = [[(F[i, j] if i == j else F[i, j] * d[j] / d[i]) if F[i, j] != 0 else None
               for j in range(4)] for i in range(4)]
        Qt = [[Q[i, j] / (d[i] * d[j]) if Q[i, j] != 0 else None for j in range(4)] for i in range(4)]
        log_scale = 2 * sum(ca.log(di) for di in d)
        det_scale = d[0] * d[0] * d[1] * d[1] * d[2] * d[2] * d[3] * d[3]
        return cls(Ft=Ft, Qt=Qt, log_scale=log_scale, det_scale=det_scale, d2=[di * di for di in d])


class ScaledModel:
    """UAV step, sensor information, covariance step and stage cost of one problem (SX).

    Attributes
    ----------
    n : UAVs.  u_centre, u_half : (n, 2) centre and half-width of the command bounds of eq. (2).
    L : (n,) m per cruise step (position unit of UAV i).
    """

    def __init__(self, problem: TrackingProblem):
        self.problem = problem
        self.n = problem.n_uavs
        lo, hi = problem.control_lower, problem.control_upper
        self.u_centre = 0.5 * (lo + hi)           # (n, 2)
        self.u_half = 0.5 * (hi - lo)             # (n, 2)
        self.L = np.array([max(p.v0, 1e-3) * problem.Ts for p in problem.uavs])   # m per step

    def uav_step_one(self, i: int, xi, ui, psi0):
        """One Euler step (eq. 3) of UAV i in scaled coordinates: list of 5 SX."""
        p = self.problem
        L = self.L[i]
        c, h = self.u_centre[i], self.u_half[i]
        phys = ca.vertcat(L * xi[0], L * xi[1], psi0 + xi[2], c[0] + h[0] * xi[3], c[1] + h[1] * xi[4])
        u = ca.vertcat(c[0] + h[0] * ui[0], c[1] + h[1] * ui[1])
        nxt = euler_step(phys, u, p.Ts, p.uavs[i].tau_v, p.uavs[i].tau_w)      # eq. (3)
        return [nxt[0] / L, nxt[1] / L, xi[2] + (nxt[2] - phys[2]), (nxt[3] - c[0]) / h[0],
                (nxt[4] - c[1]) / h[1]]

    def uav_step(self, x_hat, u_hat, psi0):
        """One Euler step of every UAV: lists of SX (n x 5)."""
        return [self.uav_step_one(i, x_hat[i], u_hat[i], psi0[i]) for i in range(self.n)]

    def information_one(self, i: int, xi, target_rel_i):
        """UAV i's position information (Ixx, Ixy, Iyy) (eq. 9, unscaled), at scaled position xi."""
        L = self.L[i]
        tx, ty = target_rel_i
        return self.problem.sensors[i].position_information(tx, ty, L * xi[0], L * xi[1])

    def gain(self, x_hat, target_rel, d):
        """Summed position information of all UAVs (eq. 9, 12), scaled by D_pp: (Sxx, Sxy, Syy)."""
        sxx = sxy = syy = 0
        for i in range(self.n):
            ixx, ixy, iyy = self.information_one(i, x_hat[i], target_rel[i])
            sxx, sxy, syy = sxx + ixx, sxy + ixy, syy + iyy
        return d[0] * d[0] * sxx, d[0] * d[2] * sxy, d[2] * d[2] * syy

    @staticmethod
    def cov_step(P, gain, Ft, Qt):
        """Covariance prediction (eq. 7) and fused update with the scaled gain (eq. 9, 12)."""
        # M = F~ P~ F~^T + Q~
        FP = [[sum(Ft[i][k] * P[k][j] for k in range(4) if Ft[i][k] is not None) for j in range(4)]
              for i in range(4)]
        M = [[None] * 4 for _ in range(4)]
        for i, j in SYM_INDEX:
            v = sum(FP[i][k] * Ft[j][k] for k in range(4) if Ft[j][k] is not None)
            if Qt[i][j] is not None:
                v = v + Qt[i][j]
            M[i][j] = M[j][i] = v
        a, b = POSITION_INDEX
        sxx, sxy, syy = gain
        A00, A01, A11 = M[a][a], M[a][b], M[b][b]
        # C = I + A S, K = S C^-1
        c00 = 1 + A00 * sxx + A01 * sxy
        c01 = A00 * sxy + A01 * syy
        c10 = A01 * sxx + A11 * sxy
        c11 = 1 + A01 * sxy + A11 * syy
        inv_det = 1 / (c00 * c11 - c01 * c10)
        k00 = (sxx * c11 - sxy * c10) * inv_det
        k01 = (-sxx * c01 + sxy * c00) * inv_det
        k10 = (sxy * c11 - syy * c10) * inv_det
        k11 = (-sxy * c01 + syy * c00) * inv_det
        k01 = 0.5 * (k01 + k10)
        G = [[M[i][a], M[i][b]] for i in range(4)]
        KG = [[k00 * G[j][0] + k01 * G[j][1], k01 * G[j][0] + k11 * G[j][1]] for j in range(4)]
        Pn = [[None] * 4 for _ in range(4)]
        for i, j in SYM_INDEX:
            Pn[i][j] = Pn[j][i] = M[i][j] - (G[i][0] * KG[j][0] + G[i][1] * KG[j][1])
        return Pn

    def stage_cost(self, P, target: ScaledTarget):
        """L of eq. (17)-(19) at a scaled covariance P~ (4x4 nested list of SX)."""
        obj = self.problem.objective
        if obj == "logdet":
            return ca.log(_det4(P)) + target.log_scale           # log det P = -log det Y, eq. (17)
        if obj == "det":
            return -1 / (_det4(P) * target.det_scale)             # -det Y, eq. (18)
        return sum(target.d2[i] * P[i][i] for i in range(4))     # trace P
