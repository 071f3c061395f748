"""Hand-derived derivative of a sensor's measurement information with respect to the UAV position.

:meth:`estimation.sensors.SensorModel.position_information` returns the
position block ``(Ixx, Ixy, Iyy)`` of ``H^T R^-1 H`` (eq. 9). The costate
recursion of the penalty-gradient solver (eq. 32-33) needs its derivative
with respect to the UAV position ``(ux, uy)``. Here it is written out by hand
(the test suite checks it against CasADi's automatic derivative of the very
expression ``position_information`` builds).

With ``dx = tx - ux``, ``dy = ty - uy`` and ``q = max(dx^2 + dy^2, r_min^2)``:

* range part   ``c_r (dx^2, dx dy, dy^2) / q``,        ``c_r = 1 / sigma_r^2``;
* bearing part ``c_b (dy^2, -dx dy, dx^2) / q^2``,     ``c_b = 1 / sigma_b^2``.

When the floor ``r_min`` is active, ``q`` is constant (its derivative is 0).
Derivatives are taken in ``(dx, dy)`` and negated, since ``d/dux = -d/ddx``.
"""
from __future__ import annotations

import numpy as np

from ....estimation.sensors import SensorModel


def position_information_gradient(sensor: SensorModel, tx, ty, ux, uy) -> np.ndarray:
    """d(Ixx, Ixy, Iyy) / d(ux, uy) for one sensor (numpy, broadcasting).

    Parameters
    ----------
    sensor : the UAV's sensor model.
    tx, ty : target position (m), arrays broadcastable with ``ux, uy``.
    ux, uy : UAV position (m).

    Returns
    -------
    (..., 3, 2) array: row = (Ixx, Ixy, Iyy), column = (ux, uy); units 1/m^3
    for the range part (1/m^2 per m) and likewise for the bearing part.
    """
    tx, ty, ux, uy = np.broadcast_arrays(*(np.asarray(a, dtype=float) for a in (tx, ty, ux, uy)))
    dx = tx - ux
    dy = ty - uy
    r2 = dx * dx + dy * dy
    floor = sensor.planning_min_range**2   # the floor of SensorModel.position_information
    active = r2 > floor          # fmax(r2, floor) passes the derivative where r2 wins
    q = np.maximum(r2, floor)
    q_dx = np.where(active, 2.0 * dx, 0.0)
    q_dy = np.where(active, 2.0 * dy, 0.0)
    # derivatives with respect to (dx, dy): d[quantity][variable]
    gxx_dx = gxx_dy = gxy_dx = gxy_dy = gyy_dx = gyy_dy = 0.0
    if sensor.has_range:
        c = 1.0 / sensor.sigma_range**2
        q2 = q * q
        gxx_dx = gxx_dx + c * (2.0 * dx / q - dx * dx * q_dx / q2)
        gxx_dy = gxx_dy + c * (-dx * dx * q_dy / q2)
        gxy_dx = gxy_dx + c * (dy / q - dx * dy * q_dx / q2)
        gxy_dy = gxy_dy + c * (dx / q - dx * dy * q_dy / q2)
        gyy_dx = gyy_dx + c * (-dy * dy * q_dx / q2)
        gyy_dy = gyy_dy + c * (2.0 * dy / q - dy * dy * q_dy / q2)
    if sensor.has_bearing:
        c = 1.0 / sensor.sigma_bearing**2
        q2 = q * q
        q3 = q2 * q
        gxx_dx = gxx_dx + c * (-2.0 * dy * dy * q_dx / q3)
        gxx_dy = gxx_dy + c * (2.0 * dy / q2 - 2.0 * dy * dy * q_dy / q3)
        gxy_dx = gxy_dx - c * (dy / q2 - 2.0 * dx * dy * q_dx / q3)
        gxy_dy = gxy_dy - c * (dx / q2 - 2.0 * dx * dy * q_dy / q3)
        gyy_dx = gyy_dx + c * (2.0 * dx / q2 - 2.0 * dx * dx * q_dx / q3)
        gyy_dy = gyy_dy + c * (-2.0 * dx * dx * q_dy / q3)
    out = np.stack([np.broadcast_to(g, dx.shape) for g in
                    (gxx_dx, gxx_dy, gxy_dx, gxy_dy, gyy_dx, gyy_dy)], axis=-1)
    return -out.reshape(dx.shape + (3, 2))      # d/du = -d/d(t - u)
