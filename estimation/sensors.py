"""Range / bearing sensor models, paper eq. (6), with their Jacobians.

A UAV at ``(ux, uy)`` observes a target at ``(tx, ty)`` (m). With
``dx = tx - ux``, ``dy = ty - uy`` and ``r = hypot(dx, dy)``:

* range    ``r`` (m)
* bearing  ``atan2(dy, dx)`` (rad, in (-pi, pi], measured from +x toward +y)

Three sensor kinds are supported: ``"range_bearing"`` (the paper's),
``"range"`` and ``"bearing"``. The measurement vector keeps that order.

Every formula is written once on scalar components (see
:mod:`estimation.mathns`) and serves both numpy and CasADi callers.
"""
from __future__ import annotations

import math
from typing import Literal, get_args

import numpy as np
from pydantic import Field

from ..core.settings import Settings
from .geometry import wrap_angle
from .mathns import components, namespace

RANGE_FLOOR = 1e-9
"""m: the smallest range at which the geometry counts as defined, whatever
``min_range`` says (``min_range = 0`` means "measure down to this floor")."""

PLANNING_RANGE_FLOOR = 1.0
"""m: the planner never predicts information from closer than this. The
bearing information grows like 1/r^2; floored at 1e-9 m it reaches 1e22 m^-2,
the predicted covariance becomes numerically singular and log det Y turns
into NaN inside the solvers (fatrop then never returns)."""


def _geometry(tx, ty, ux, uy):
    ns = namespace(tx, ty, ux, uy)
    dx = tx - ux
    dy = ty - uy
    r2 = dx * dx + dy * dy
    return ns, dx, dy, r2, ns.sqrt(r2)


MIN_SIGMA_RANGE, MAX_SIGMA_RANGE = 1e-6, 1e9
"""m: the range noise accepted. The filter's numerics hold from 1e-150 to 1e100 m (measured; below,
sigma^2 underflows and the information 1/sigma^2 overflows); the limits leave a wide margin."""
MIN_SIGMA_BEARING_DEG = 1e-9
"""deg: the smallest bearing noise accepted (the numerics hold down to 1e-100 deg, measured)."""


class SensorModel(Settings):
    """One UAV's sensor (the scenario's ``[sensor]`` table; paper Table 2).

    ``min_range``: below this range (m) no measurement is taken or fused, and the planner's
    predicted information is capped at its value at this range (the geometry is singular at
    r = 0). Values below ``RANGE_FLOOR`` act as ``RANGE_FLOOR``.
    """

    kind: Literal["range_bearing", "range", "bearing"] = Field(
        "range_bearing", description="what the sensor measures")
    sigma_range: float = Field(20.0, ge=MIN_SIGMA_RANGE, le=MAX_SIGMA_RANGE,
                               description="m, standard deviation of the range noise")
    sigma_bearing_deg: float = Field(0.3, ge=MIN_SIGMA_BEARING_DEG, lt=180,
                                     description="deg, standard deviation of the bearing noise")
    min_range: float = Field(1.0, ge=0, description="m, no measurement closer than this")

    @property
    def sigma_bearing(self) -> float:
        """Standard deviation of the bearing noise (rad)."""
        return math.radians(self.sigma_bearing_deg)

    # ------------------------------------------------------------------ layout
    @property
    def effective_min_range(self) -> float:
        """``max(min_range, RANGE_FLOOR)`` (m): the range below which nothing is measured."""
        return max(self.min_range, RANGE_FLOOR)

    @property
    def planning_min_range(self) -> float:
        """``max(min_range, PLANNING_RANGE_FLOOR)`` (m): the floor of the predicted geometry."""
        return max(self.min_range, PLANNING_RANGE_FLOOR)

    @property
    def has_range(self) -> bool:
        return self.kind in ("range_bearing", "range")

    @property
    def has_bearing(self) -> bool:
        return self.kind in ("range_bearing", "bearing")

    @property
    def dim(self) -> int:
        """Length of one measurement vector."""
        return int(self.has_range) + int(self.has_bearing)

    @property
    def columns(self) -> tuple[int, ...]:
        """Which of the columns ``(range, bearing)`` this sensor fills."""
        return tuple(i for i, on in ((0, self.has_range), (1, self.has_bearing)) if on)

    @property
    def R(self) -> np.ndarray:
        """Measurement noise covariance R, eq. (6), shape (dim, dim)."""
        var = []
        if self.has_range:
            var.append(self.sigma_range**2)
        if self.has_bearing:
            var.append(self.sigma_bearing**2)
        return np.diag(var)

    # ------------------------------------------------------------ generic core
    def predict_components(self, tx, ty, ux, uy) -> list:
        """Noise-free measurement h, eq. (6), as a list of components."""
        ns, dx, dy, _, r = _geometry(tx, ty, ux, uy)
        out = []
        if self.has_range:
            out.append(r)
        if self.has_bearing:
            out.append(ns.atan2(dy, dx))
        return out

    def jacobian_rows(self, tx, ty, ux, uy) -> list[list]:
        """Rows of dh/d(tx, ty): list of ``dim`` rows of 2 components.

        The Jacobian with respect to the UAV position is the negative.
        """
        _, dx, dy, r2, r = _geometry(tx, ty, ux, uy)
        rows = []
        if self.has_range:
            rows.append([dx / r, dy / r])
        if self.has_bearing:
            rows.append([-dy / r2, dx / r2])
        return rows

    def position_information(self, tx, ty, ux, uy) -> tuple:
        """Position block ``(Ixx, Ixy, Iyy)`` of ``H^T R^-1 H``, eq. (9).

        The contribution lives entirely in the position sub-space of the
        target state; these three numbers are its 2x2 symmetric block.
        For planning, the squared range is floored at ``planning_min_range**2``
        so the expression stays finite (and smooth away from the floor) when a
        predicted UAV position passes over the target.
        """
        ns, dx, dy, r2, _ = _geometry(tx, ty, ux, uy)
        r2 = ns.fmax(r2, self.planning_min_range**2)
        ixx = ixy = iyy = 0.0
        if self.has_range:
            a = 1.0 / (self.sigma_range**2 * r2)
            ixx, ixy, iyy = ixx + a * dx * dx, ixy + a * dx * dy, iyy + a * dy * dy
        if self.has_bearing:
            b = 1.0 / (self.sigma_bearing**2 * r2 * r2)
            ixx, ixy, iyy = ixx + b * dy * dy, ixy - b * dx * dy, iyy + b * dx * dx
        return ixx, ixy, iyy

    # ----------------------------------------------------------- numpy helpers
    def measure(self, target_pos, uav_pos) -> np.ndarray:
        """h(target, uav): target_pos, uav_pos shape (..., 2) -> (..., dim)."""
        tx, ty = components(target_pos, 2)
        ux, uy = components(uav_pos, 2)
        return namespace(tx, ux).stack(self.predict_components(tx, ty, ux, uy))

    def jacobian_target(self, target_state, uav_pos) -> np.ndarray:
        """H = dh/d(target state [x, vx, y, vy]), shape (..., dim, 4)."""
        tx, _, ty, _ = components(target_state, 4)
        ux, uy = components(uav_pos, 2)
        rows = self.jacobian_rows(tx, ty, ux, uy)
        zero = 0.0 * tx
        return namespace(tx, ux).matrix([[a, zero, b, zero] for a, b in rows])

    def jacobian_uav(self, target_pos, uav_pos) -> np.ndarray:
        """dh/d(UAV position [x, y]), shape (..., dim, 2)."""
        tx, ty = components(target_pos, 2)
        ux, uy = components(uav_pos, 2)
        rows = self.jacobian_rows(tx, ty, ux, uy)
        return namespace(tx, ux).matrix([[-a, -b] for a, b in rows])

    def information(self, target_pos, uav_pos) -> np.ndarray:
        """H^T R^-1 H embedded in the 4x4 target state space, shape (..., 4, 4)."""
        tx, ty = components(target_pos, 2)
        ux, uy = components(uav_pos, 2)
        ixx, ixy, iyy = self.position_information(tx, ty, ux, uy)
        z = 0.0 * tx
        return namespace(tx, ux).matrix([[ixx, z, ixy, z], [z, z, z, z],
                                         [ixy, z, iyy, z], [z, z, z, z]])

    def residual(self, z, z_pred):
        """Innovation ``z - z_pred`` with the bearing component wrapped to [-pi, pi)."""
        d = np.asarray(z, dtype=float) - np.asarray(z_pred, dtype=float)
        if self.has_bearing:
            d = d.copy()
            d[..., -1] = wrap_angle(d[..., -1])
        return d

    def in_range(self, target_pos, uav_pos) -> np.ndarray:
        """True where the range is at least ``min_range`` (and the geometry is defined)."""
        d = np.asarray(target_pos, dtype=float) - np.asarray(uav_pos, dtype=float)
        return np.hypot(d[..., 0], d[..., 1]) >= self.effective_min_range


SENSOR_KINDS: tuple[str, ...] = get_args(SensorModel.model_fields["kind"].annotation)
