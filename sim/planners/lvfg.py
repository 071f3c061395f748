"""Lyapunov vector-field guidance (LVFG) for standoff tracking, paper eq. (38)-(40).

The baseline the paper compares its NMPC with (section 4.2), after Frew,
Lawrence and Morris (2008). Each UAV steers along a planar vector field that
is defined around the *estimated* target position (the EIF mean passed to
:meth:`LVFGController.compute`; the true target is never seen) and whose
integral curves spiral onto the circle of radius ``R0`` about it.

Geometry (relative position ``p = (x_r, y_r)`` of a UAV from the estimated
target, ``r = |p|``, ``s = r / R0``):

* the field of eq. (38) has constant magnitude ``v`` and, in the polar frame
  at the UAV, components ``(1 - s^2) / (1 + s^2)`` (radial) and
  ``2 s / (1 + s^2)`` (tangential, counter-clockwise). These are the cosine
  and sine of ``2 atan(s)``, so the field's heading is
  ``phi_d = theta + 2 atan(r / R0)`` with ``theta = atan2(y_r, x_r)``:
  pointing inward far away, outward near the centre, tangent on the circle.
  The field circulates counter-clockwise (positive phase rate).
* along the field's own flow at speed ``v`` the heading changes at
  ``dphi_d/dt = 4 v R0^3 / (r^2 + R0^2)^2`` (derived in docs/lvfg.md);
  the paper prints ``4 v_d R0 r^2 / (r^2 + R0^2)^2`` in eq. (40), which
  equals it only on the circle ``r = R0``.
* the yaw-rate command is ``u_omega = dphi_d/dt + k wrap(phi_d - psi)``,
  eq. (40) with the sign that makes the heading loop stable.

Options (the ``[lvfg]`` scenario table, :class:`LVFGSettings`) select the
printed or the derived feed-forward term, the paper's fixed speed or Frew's
phase-coordinated speeds, and whether the estimated target velocity is fed
forward. Commands are always clipped to the actuator bounds of eq. (2).
"""
from __future__ import annotations

import math

import time
from typing import Any, Literal, cast

import numpy as np
from pydantic import Field

from ...core.settings import Settings
from ...estimation.geometry import wrap_angle
from ...ocp.protocol import ControlStats
from ...ocp.uav_model import saturate
from .registry import PlannerContext, register_controller, register_section

SECTION = "lvfg"
_TINY_RANGE = 1e-9   # m; keeps the field finite exactly at the centre


# ------------------------------------------------------------------ settings
class LVFGSettings(Settings):
    """The LVFG baseline: Lyapunov vector-field standoff guidance (eq. 38-40).

    Each field's one-line doc is with the field; the choices, in more words:

    * ``desired_speed``: the paper's 110 m/s is exactly the upper speed bound v0 + dv_max of
      Table 2; it must lie within every UAV's speed bounds.
    * ``heading_gain``: the paper does not give k; 0.2 1/s is well damped with the 0.5 s
      yaw-rate lag (``tau s^2 + s + k`` has damping ratio 1.6).
    * ``feed_forward``: ``"derived"`` is ``4 v R0^3 / (r^2 + R0^2)^2`` with ``v`` the UAV's
      current speed (the rate of the field's heading along its own flow); ``"paper"`` is
      eq. (40) as printed, ``4 v_d R0 r^2 / (r^2 + R0^2)^2``, equal to it only on the circle.
    * ``coordination = "phase"``: each UAV's speed is ``phase_nominal_speed + phase_gain * R0 *
      (gap_ahead - gap_behind)`` (clipped), with the gaps (rad) the phase differences to its
      neighbours on the circle; this drives n UAVs to equal phase separation 2 pi / n. The
      nominal speed defaults to each UAV's v0, the middle of its speed range (110 m/s would
      leave no room to speed up).
    * ``target_velocity_feedforward``: true, the field lives in the target's frame: the UAV
      takes the inertial heading whose velocity (at its current speed) minus the estimated
      target velocity lies along the field, and the feed-forward is the rate of that heading; a
      UAV not faster than the target falls back to false for that step (counted in the stats).
      False is eq. (38)-(40) literally: the field is steered in the inertial frame around the
      moving estimate, and the standoff distance oscillates by about ``R0 |v_T| / v`` (6 % at
      8.5 m/s).
    """

    standoff_radius: float = Field(20000.0, gt=0, description="m, R0, radius of the loiter circle (paper: 20 km)")
    desired_speed: float = Field(110.0, gt=0, description="m/s, v_d, every UAV's speed command without "
                                                          "coordination (paper: 110)")
    heading_gain: float = Field(0.2, gt=0, description="1/s, k, gain on the wrapped heading error in eq. (40)")
    feed_forward: Literal["derived", "paper"] = Field("derived", description="yaw-rate feed-forward: the "
                                                      "field heading's rate, or eq. (40) as printed")
    coordination: Literal["none", "phase"] = Field("none", description="fixed speed (the paper), or Frew's "
                                                   "phase-coordinated speeds")
    phase_gain: float = Field(0.002, gt=0, description="1/s, k_phase of the phase-coordination speed law")
    phase_nominal_speed: float | None = Field(None, gt=0, description="m/s, speed about which phase "
                                              "coordination adjusts (default: each UAV's v0)")
    target_velocity_feedforward: bool = Field(True, description="steer the field in the estimated target's frame")


def check_speeds(settings: LVFGSettings, context: PlannerContext):
    """Problems of ``[lvfg]`` speeds that some UAV cannot fly (one line each)."""
    lo, hi = float(np.max(context.control_lower[:, 0])), float(np.min(context.control_upper[:, 0]))
    for name in ("desired_speed", "phase_nominal_speed"):
        value = getattr(settings, name)
        if value is not None and not (lo <= value <= hi):
            yield (f"[lvfg] {name} = {value!r}: must lie within every UAV's speed bounds [{lo:g}, {hi:g}] m/s "
                   "(v0 - dv_max, v0 + dv_max)")


# ------------------------------------------------------------------ geometry
def guidance_field(rel_position: np.ndarray, standoff_radius: float, speed) -> np.ndarray:
    """The Lyapunov guidance vector field g(x_r, y_r), eq. (38).

    Parameters
    ----------
    rel_position : (..., 2) UAV position minus target position (m).
    standoff_radius : R0 (m).
    speed : field magnitude v (m/s), scalar or broadcastable to (...).

    Returns
    -------
    (..., 2) desired velocity (m/s), of magnitude ``speed`` everywhere
    (zero exactly at the centre).
    """
    p = np.asarray(rel_position, dtype=float)
    x, y = p[..., 0], p[..., 1]
    r = np.maximum(np.hypot(x, y), _TINY_RANGE)
    R0 = float(standoff_radius)
    c = np.asarray(speed, dtype=float) / (r * (r**2 + R0**2))
    gx = c * (-x * (r**2 - R0**2) - y * (2.0 * r * R0))
    gy = c * (-y * (r**2 - R0**2) + x * (2.0 * r * R0))
    return np.stack([gx, gy], axis=-1)


def field_heading(rel_position: np.ndarray, standoff_radius: float) -> np.ndarray:
    """The field's heading phi_d = atan2(g_y, g_x) (rad), eq. (39); (..., 2) -> (...)."""
    g = guidance_field(rel_position, standoff_radius, 1.0)
    return np.arctan2(g[..., 1], g[..., 0])


def field_heading_rate(r, standoff_radius: float, speed) -> np.ndarray:
    """Rate of the field's heading along its own flow, ``4 v R0^3 / (r^2 + R0^2)^2`` (rad/s).

    Derived: with ``phi_d = theta + 2 atan(r / R0)`` and the flow
    ``dr/dt = v (R0^2 - r^2) / (r^2 + R0^2)``,
    ``dtheta/dt = 2 v R0 / (r^2 + R0^2)``. ``r`` (m) and ``speed`` v (m/s)
    broadcast.
    """
    r = np.asarray(r, dtype=float)
    R0 = float(standoff_radius)
    return 4.0 * np.asarray(speed, dtype=float) * R0**3 / (r**2 + R0**2) ** 2


def paper_heading_rate(r, standoff_radius: float, desired_speed: float) -> np.ndarray:
    """The feed-forward term of eq. (40) as printed, ``4 v_d R0 r^2 / (r^2 + R0^2)^2`` (rad/s).

    Equal to :func:`field_heading_rate` only on the circle ``r = R0``.
    """
    r = np.asarray(r, dtype=float)
    R0 = float(standoff_radius)
    return 4.0 * float(desired_speed) * R0 * r**2 / (r**2 + R0**2) ** 2


def moving_frame_heading(rel_position: np.ndarray, target_velocity: np.ndarray, speed,
                         standoff_radius: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Inertial heading that makes the velocity relative to the target follow the field.

    The UAV flies at ``speed`` s; its inertial velocity ``w = v_T + lam d``
    (``d`` the field's unit direction at ``rel_position``) with the unique
    ``lam > 0`` for which ``|w| = s``. Needs ``|v_T| < s``.

    Parameters
    ----------
    rel_position : (n, 2) m; target_velocity : (2,) m/s; speed : (n,) m/s.

    Returns
    -------
    heading : (n,) rad, ``atan2(w)``;
    heading_rate : (n,) rad/s, its rate when the relative position moves
        along the field at ``lam`` and ``v_T`` is constant;
    lam : (n,) m/s, the relative speed along the field.
    """
    p = np.asarray(rel_position, dtype=float)
    vT = np.asarray(target_velocity, dtype=float)
    s = np.asarray(speed, dtype=float)
    d = guidance_field(p, standoff_radius, 1.0)
    c = d @ vT                                   # component of v_T along the field
    e = d[..., 0] * vT[1] - d[..., 1] * vT[0]    # component across it (d rotated by +90 deg, dot v_T)
    root = np.sqrt(c**2 - vT @ vT + s**2)
    lam = -c + root
    w = vT + lam[..., None] * d
    heading = np.arctan2(w[..., 1], w[..., 0])
    rel_rate = field_heading_rate(np.hypot(p[..., 0], p[..., 1]), standoff_radius, lam)
    dlam_dc = -1.0 + c / root
    heading_rate = rel_rate * (lam**2 + lam * c - dlam_dc * e**2) / s**2
    return heading, heading_rate, lam


def phase_gaps(phase: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Phase gaps (rad) of each UAV to its neighbours on the circle.

    ``phase`` (n,) rad, counter-clockwise. Returns ``(ahead, behind)``, each
    (n,) in [0, 2 pi]: the phase from UAV i to the next UAV counter-clockwise,
    and from the previous one to UAV i. The gaps of all UAVs sum to 2 pi.
    """
    phase = np.mod(np.asarray(phase, dtype=float), 2.0 * np.pi)
    n = phase.shape[0]
    order = np.argsort(phase, kind="stable")
    sorted_phase = phase[order]
    gap_sorted = np.diff(np.concatenate([sorted_phase, sorted_phase[:1] + 2.0 * np.pi]))
    ahead = np.empty(n)
    ahead[order] = gap_sorted
    behind = np.empty(n)
    behind[order] = np.roll(gap_sorted, 1)
    return ahead, behind


# ---------------------------------------------------------------- controller
class LVFGController:
    """Lyapunov vector-field guidance for a team of UAVs (see module docstring).

    Parameters
    ----------
    settings : LVFGSettings
    control_lower, control_upper : (n, 2) actuator bounds of eq. (2).
    cruise_speed : (n,) v0 of each UAV (m/s), the default nominal speed of
        phase coordination.
    """

    name = "lvfg"

    def __init__(self, settings: LVFGSettings, control_lower: np.ndarray, control_upper: np.ndarray,
                 cruise_speed: np.ndarray):
        self.settings = settings
        self._lower = np.array(control_lower, dtype=float)
        self._upper = np.array(control_upper, dtype=float)
        self._cruise = np.array(cruise_speed, dtype=float)
        n = self._lower.shape[0]
        if self._lower.shape != (n, 2) or self._upper.shape != (n, 2) or self._cruise.shape != (n,):
            raise ValueError("control bounds must be (n, 2) and cruise speeds (n,)")

    def reset(self) -> None:
        """Stateless: nothing to forget."""

    def _speed_command(self, rel: np.ndarray) -> np.ndarray:
        st = self.settings
        n = rel.shape[0]
        if st.coordination == "none":
            return np.full(n, st.desired_speed)
        nominal = self._cruise if st.phase_nominal_speed is None else np.full(n, st.phase_nominal_speed)
        if n < 2:
            return nominal.copy()
        ahead, behind = phase_gaps(np.arctan2(rel[:, 1], rel[:, 0]))
        return nominal + st.phase_gain * st.standoff_radius * (ahead - behind)

    def commands(self, uav_state: np.ndarray, target_mean: np.ndarray) -> tuple[np.ndarray, dict[str, float]]:
        """Raw (unclipped) commands (n, 2) and diagnostics; see :meth:`compute`."""
        st = self.settings
        R0 = st.standoff_radius
        uav_state = np.asarray(uav_state, dtype=float)
        target_mean = np.asarray(target_mean, dtype=float)
        rel = uav_state[:, :2] - target_mean[[0, 2]]
        r = np.hypot(rel[:, 0], rel[:, 1])
        psi, speed = uav_state[:, 2], uav_state[:, 3]
        speed = np.maximum(speed, 1e-6)

        n = len(r)
        vT = target_mean[[1, 3]]
        ok = speed > math.hypot(float(vT[0]), float(vT[1])) if st.target_velocity_feedforward else None
        everywhere = ok is not None and bool(ok.all())
        if everywhere:                # the usual case: every UAV flies the moving-frame heading
            heading, rate_mf, _ = moving_frame_heading(rel, vT, speed, R0)
        else:
            heading = field_heading(rel, R0)                              # eq. (39)
        if st.feed_forward == "derived":
            rate = rate_mf if everywhere else field_heading_rate(r, R0, speed)
        else:
            rate = paper_heading_rate(r, R0, st.desired_speed)            # eq. (40) as printed
        if ok is not None and not everywhere and ok.any():
            h, hr, _ = moving_frame_heading(rel[ok], vT, speed[ok], R0)
            heading[ok] = h
            if st.feed_forward == "derived":
                rate[ok] = hr
        fallback = 0 if ok is None else n - int(np.count_nonzero(ok))
        err = wrap_angle(heading - psi)
        u = np.empty((n, 2))
        u[:, 0] = self._speed_command(rel)
        u[:, 1] = rate + st.heading_gain * err                            # eq. (40), stable sign
        diag = {
            "standoff_error_max": float(np.max(np.abs(r - R0))),
            "heading_error_max": float(np.max(np.abs(err))),
            "feedforward_fallback": fallback / n,
        }
        return u, diag

    def compute(self, t: float, uav_state: np.ndarray, target_mean: np.ndarray,
                target_information: np.ndarray) -> tuple[np.ndarray, ControlStats]:
        """Commands for all UAVs from the estimated target (never the truth).

        Parameters
        ----------
        t : s (unused: the law is time invariant).
        uav_state : (n, 5) ``[x, y, psi, v, omega]``.
        target_mean : (4,) estimated ``[x, vx, y, vy]``.
        target_information : (4, 4) (unused).

        Returns
        -------
        u : (n, 2) ``[u_v, u_omega]`` clipped to eq. (2).
        stats : ``extra`` holds ``saturated`` (fraction of the 2n command
            entries that were clipped), ``saturated_speed`` and
            ``saturated_yaw_rate`` (fraction of UAVs), ``standoff_error_max``
            (m, max |r - R0| about the estimate), ``heading_error_max`` (rad)
            and ``feedforward_fallback`` (fraction of UAVs too slow for the
            target-velocity feed-forward).
        """
        t0 = time.perf_counter()
        raw, diag = self.commands(uav_state, target_mean)
        u = saturate(raw, self._lower, self._upper)
        clipped = (u != raw).tolist()
        n = len(clipped)
        speed_clipped = sum(row[0] for row in clipped)
        rate_clipped = sum(row[1] for row in clipped)
        extra = {"saturated": (speed_clipped + rate_clipped) / (2 * n), "saturated_speed": speed_clipped / n,
                 "saturated_yaw_rate": rate_clipped / n, **diag}
        return u, ControlStats(solve_time=time.perf_counter() - t0, iterations=0, status="ok",
                               extra=extra)

    def describe(self) -> dict[str, Any]:
        return {"name": self.name, **self.settings.to_table()}


def make_lvfg(context: PlannerContext) -> LVFGController:
    """Lyapunov vector-field standoff guidance, eq. (38)-(40) (options: [lvfg])"""
    settings = cast(LVFGSettings, context.settings if context.settings is not None
                    else LVFGSettings.model_validate({}))      # the [lvfg] table, or its defaults
    return LVFGController(settings, context.control_lower, context.control_upper,
                          np.array([p.v0 for p in context.uav_params]))


register_section(SECTION, LVFGSettings, check_speeds)
register_controller(SECTION, make_lvfg, section=SECTION, vehicle_models=("unicycle_lag", "unicycle_lag_3d"))

__all__ = ["LVFGSettings", "LVFGController", "check_speeds", "guidance_field", "field_heading",
           "field_heading_rate", "paper_heading_rate", "moving_frame_heading", "phase_gaps"]
