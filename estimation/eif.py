"""Extended information filter, paper eq. (7)-(14).

The estimate is carried as the information vector ``y = P^-1 x`` and the
information matrix ``Y = P^-1``. Each UAV contributes
``I_i = H_i^T R_i^-1 H_i`` (eq. 9) and ``i_i`` (eq. 10); fusion is their sum
(eq. 12-13), which is what makes the information form natural for teams.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from typing import Sequence

import numpy as np

from .innovations import linearize_measurements
from .linalg import spd_inverse, spd_solve, symmetrize
from .sensors import SensorModel
from .target_model import TargetModel


@dataclass(frozen=True)
class InformationEstimate:
    """Target estimate in information form: ``y`` (4,), ``Y`` (4, 4).

    ``x`` (4,), optional, is the state estimate ``Y^-1 y`` carried alongside
    when the filter knows it. Recovering the mean from ``y`` costs about
    ``cond(Y) * eps * |x|``: with positions of 1e5 m and a badly conditioned
    ``Y`` that is a visible fraction of a standard deviation, so the filter
    keeps the mean it computed (in increment form) and :attr:`mean` returns it.
    """

    y: np.ndarray
    Y: np.ndarray
    x: np.ndarray | None = field(default=None, repr=False, compare=False)

    @classmethod
    def from_moments(cls, mean: np.ndarray, covariance: np.ndarray) -> "InformationEstimate":
        Y = spd_inverse(np.asarray(covariance, dtype=float))
        x = np.array(mean, dtype=float)
        return cls(y=Y @ x, Y=Y, x=x)

    @classmethod
    def with_covariance(cls, y: np.ndarray, Y: np.ndarray, x: np.ndarray, P: np.ndarray) -> "InformationEstimate":
        """An estimate whose covariance ``P = Y^-1`` (4, 4) the caller has already computed (a
        compiled filter step does); ``P`` is taken as it is, not recomputed."""
        est = cls(y=y, Y=Y, x=x)
        est.__dict__["_covariance"] = P     # the slot of the cached property below
        return est

    @property
    def mean(self) -> np.ndarray:
        """State estimate x = Y^-1 y, eq. (11)/(14), shape (4,)."""
        if self.x is not None:
            return self.x.copy()
        return spd_solve(self.Y, self.y)

    @property
    def covariance(self) -> np.ndarray:
        """Covariance P = Y^-1, shape (4, 4) (a copy)."""
        return self._covariance.copy()

    @property
    def covariance_view(self) -> np.ndarray:
        """Covariance P = Y^-1, shape (4, 4), without a copy: a read-only view of the array the
        estimate keeps (for the closed loop's hot path, which only reads it)."""
        view = self._covariance.view()
        view.flags.writeable = False
        return view

    @cached_property
    def _covariance(self) -> np.ndarray:
        """``spd_inverse(Y)``, computed once per estimate (Y is never changed in place)."""
        return spd_inverse(self.Y)


class ExtendedInformationFilter:
    """EIF for the NCV target observed by ``n`` UAVs.

    Parameters
    ----------
    model : the target motion model (F, Q of eq. 4-5).
    sensors : one :class:`SensorModel` per UAV.
    gate_probability : chi-square innovation gate per UAV measurement
        (default 0.9999, i.e. a 2-D innovation is rejected beyond
        Mahalanobis distance^2 = 18.4); ``None`` disables gating.
    """

    def __init__(self, model: TargetModel, sensors: Sequence[SensorModel],
                 gate_probability: float | None = 0.9999):
        self.model = model
        self.sensors = tuple(sensors)
        self.gate_probability = gate_probability
        self._F = model.F
        self._Q = model.Q

    def predict(self, est: InformationEstimate) -> InformationEstimate:
        """Time update, eq. (7)-(8)."""
        x = est.x if est.x is not None else est.mean
        P_pred = symmetrize(self._F @ est._covariance @ self._F.T + self._Q)
        Y_pred = spd_inverse(P_pred)                           # eq. (7)
        x_pred = self._F @ x
        return InformationEstimate(y=Y_pred @ x_pred, Y=Y_pred, x=x_pred)   # eq. (8)

    def update(self, est: InformationEstimate, measurements: np.ndarray,
               uav_positions: np.ndarray) -> tuple[InformationEstimate, np.ndarray]:
        """Measurement update, eq. (9)-(14).

        measurements : (n, 2) ``[range, bearing]`` with NaN where absent.
        uav_positions : (n, 2) UAV positions (m).
        Returns the posterior and the (n,) :class:`MeasurementStatus` codes.
        """
        x_pred = est.x if est.x is not None else est.mean      # eq. (11)
        accepted, status = linearize_measurements(
            self.sensors, measurements, uav_positions, x_pred,
            est._covariance, self.gate_probability)
        if not accepted:
            return InformationEstimate(y=est.y.copy(), Y=est.Y.copy(), x=x_pred), status
        # sum_i H_i^T R_i^-1 H_i (eq. 9, 12) and sum_i H_i^T R_i^-1 nu_i, on the position block
        # (H_i has no velocity columns), in Python floats
        ixx = ixy = iyy = bx = by = 0.0
        for m in accepted:
            rows, Ri, nu = m.rows, m.R_inverse_rows, m.innovation.tolist()
            for j, (aj, bj) in enumerate(rows):
                for l, (al, bl) in enumerate(rows):
                    r = Ri[j][l]
                    if r:
                        ixx += aj * r * al
                        ixy += aj * r * bl
                        iyy += bj * r * bl
                        bx += aj * r * nu[l]
                        by += bj * r * nu[l]
        Y = est.Y.copy()
        Y[0, 0] += ixx
        Y[0, 2] += ixy
        Y[2, 0] += ixy
        Y[2, 2] += iyy
        Y = symmetrize(Y)
        px, py = float(x_pred[0]), float(x_pred[2])
        y = est.y.copy()                                       # eq. (10), (13): + H^T R^-1 (nu + H x_pred)
        y[0] += bx + ixx * px + ixy * py
        y[2] += by + ixy * px + iyy * py
        # eq. (14) in increment form: Y^-1 y = x_pred + Y^-1 sum_i H_i^T R_i^-1 nu_i,
        # which never subtracts large coordinates.
        x_post = x_pred + spd_solve(Y, np.array([bx, 0.0, by, 0.0]))
        return InformationEstimate(y=y, Y=Y, x=x_post), status
