"""The NMPC problem description shared unchanged by every solver backend (paper section 3).

At time k the planner chooses, for every UAV i, the commands
``u_{i,k}, ..., u_{i,k+N-1}`` (N = ``horizon`` stages of ``stage_span``
sample times each) that minimize the predicted uncertainty of the fused
target estimate over the look-ahead (eq. 19-20):

* UAV states follow the Euler model (eq. 3) under each stage's constant command;
* the target mean is propagated by F (eq. 4) from the current estimate;
* the information matrix follows the EIF prediction (eq. 7) and gains every
  UAV's predicted measurement information ``H^T R^-1 H`` at its predicted
  position (eq. 9, 12), at every sample time of the look-ahead;
* the stage cost L(Y_j) is summed over all ``horizon * stage_span`` samples.

Objectives (``objective``):

``logdet`` (default)
    ``L = -log det Y``: the Gaussian entropy of eq. (17) up to constants.
    Additive over UAVs' information in the right way, scale-free (a factor
    on Y shifts L by a constant), and numerically tame over the whole
    mission, while ``det Y`` spans some eight orders of magnitude.
``det``
    ``L = -det Y``: the paper's literal eq. (18)-(19).
``trace``
    ``L = trace(Y^-1)``: A-optimal design, the summed variances.

Backends minimize the *normalized* objective of :func:`ocp.prediction.normalized_objective`:
``Phi = (J - J_hold) / sigma + rho * sum ||W (u_m - u_{m-1})||^2`` where
``J_hold`` is the value of holding the current speed and yaw rate for the whole
look-ahead, ``sigma = objective_scale * spread``, ``spread`` the largest change
of J that holding one command of every UAV at one of its bounds causes (four
probe plans, :func:`ocp.prediction.probe_plans`), W divides each control by its
bound range and ``u_{-1}`` is the current ``[v, omega]``.

Why this scale: J's value says nothing about what steering can gain. At the
start of the paper's scenario any plan changes J by about 1e-8 of its value
(at 113 km the geometry turns by a fraction of a degree within the horizon),
later by 1e-4; J = sum(-log det Y) crosses zero during the mission, and
``det Y`` spans eight orders of magnitude. Scaling by the probe spread makes
Phi's optimum O(1 / objective_scale) at every instance, for every objective,
so a solver's default tolerances mean the same thing throughout a mission.
It is redone at every solve. The small smoothing term ``rho`` keeps the
trailing controls, which cannot influence J (with Ts = tau the speed and
yaw-rate lags are pure one-step delays), well defined.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal, Sequence, get_args

import math

import numpy as np
from pydantic import Field

from ..estimation.sensors import SensorModel
from ..estimation.target_model import TargetModel
from .uav_model import FIRST_STEERED_SAMPLE, UAVParams, fleet_bounds
from ..core.errors import ConfigError
from ..core.settings import Settings

MIN_OBJECTIVE_SCALE = 1e-8
"""The smallest ``objective_scale`` accepted: below it the normalized objective is too steep for the
solvers (measured on examples/two_uavs.toml: every ipopt solve fails from 1e-30 down, most rti QPs
from 1e-12 down; 1e-8 solves everywhere; docs/reliability.md)."""

SOLVE_TIME_ONLY: dict[str, Any] = {"solve_time_only": True}
"""Marks an ``[nmpc]`` field that acts only when solving (a time limit, options): it does not shape
the NLP, so it stays out of the compiled-code cache key. Every other field is in the key."""


class NMPCSettings(Settings):
    """The NMPC problem of eq. (19)-(20), shared by every backend (every key optional).

    ``stage_span > 1`` looks ``horizon * stage_span`` samples ahead with the same number of
    decision variables (move blocking: the command is held over a stage). ``options`` holds one
    table per backend, e.g. ``{"ipopt": {"ipopt.max_iter": 200}}``; each backend checks its own.
    """

    horizon: int = Field(9, ge=1, le=200, description="prediction stages N (paper: Np = 9)")
    stage_span: int | None = Field(
        None, ge=1, le=100, description="sample times per stage (1: the paper); unset: 1, or with a bearing-only "
                                        "sensor on a standoff enough stages to look one radian of the standoff "
                                        "circle ahead (ocp.problem.close_range_stage_span)")
    objective: Literal["logdet", "det", "trace"] = Field(
        "logdet", description="stage cost: -log det Y (entropy, eq. 17), -det Y (eq. 18-19) or trace Y^-1")
    objective_scale: float = Field(1e-2, ge=MIN_OBJECTIVE_SCALE,
                                   description="sigma / spread of the per-solve normalization of Phi")
    smoothing: float = Field(1e-4, ge=0, description="weight rho of the control-change penalty, normalized units")
    min_standoff: float | None = Field(
        None, ge=0, description="m, every predicted UAV keeps this distance from the predicted target mean (hard "
                                "constraint from the third predicted sample, the first the yaw command moves; "
                                "0 = off); unset: the sensors' default, with a bearing-only sensor the radius it "
                                "circles at full speed on a third of its yaw-rate limit "
                                "(ocp.problem.close_range_standoff), else 0")
    min_separation: float = Field(0.0, ge=0, description="m, every pair of UAVs keeps this distance from the third "
                                                         "predicted sample on (0 = off)")
    state_bounds: bool = Field(False, description="the predicted speed and yaw-rate states also obey eq. (2)")
    time_limit: float = Field(0.0, ge=0, description="s of wall time per solve (0 = none); over it the step falls back",
                              json_schema_extra=SOLVE_TIME_ONLY)
    options: dict[str, dict[str, Any]] = Field(default_factory=dict, json_schema_extra=SOLVE_TIME_ONLY,
                                               description="per-backend option tables [nmpc.options.<backend>]")

    @property
    def span(self) -> int:
        """``stage_span``, with 1 where it is unset (before :meth:`TrackingProblem.build` resolves it;
        for size estimates made without the sensors)."""
        return self.stage_span if self.stage_span is not None else 1

    def backend_options(self, backend: str) -> dict[str, Any]:
        """The option table for ``backend`` (a copy; {} if none)."""
        return dict(self.options.get(backend, {}))

    def problem_fields(self) -> dict[str, Any]:
        """Every declared setting that shapes the NLP (all but those marked :data:`SOLVE_TIME_ONLY`):
        the part of a compiled-code cache key that comes from ``[nmpc]``."""
        return {k: getattr(self, k) for k, f in type(self).model_fields.items()
                if not (isinstance(f.json_schema_extra, dict) and f.json_schema_extra.get("solve_time_only"))}

    def described(self) -> dict[str, Any]:
        """Every declared setting but the backend option tables (each backend describes its own)."""
        return {k: getattr(self, k) for k in type(self).model_fields if k != "options"}


OBJECTIVES: tuple[str, ...] = get_args(NMPCSettings.model_fields["objective"].annotation)

CLOSE_RANGE_KINDS: frozenset[str] = frozenset({"bearing"})
"""Sensor kinds whose information has no range-independent part and grows without bound as the
range shrinks, so that the planner's optimum is always closer: they get a default standoff."""


CLOSE_RANGE_TURN_SHARE = 1.0 / 3.0
"""The share of its yaw-rate limit a bearing-only UAV needs to circle the target on its
default standoff at full speed; the rest is left for moving along the circle."""


def close_range_standoff(uavs: Sequence[UAVParams], sensors: Sequence[SensorModel]) -> float:
    """The default ``min_standoff`` (m) of a fleet: its close-range rule.

    A bearing-only sensor's information, ``u u^T / (r^2 sigma_b^2)`` with u perpendicular to the
    line of sight (eq. 9 without its range row), has no range-independent part and grows without
    bound as r shrinks, so without a floor the planner closes in until it flies over the ship.
    The floor is the radius ``r = (v0 + dv_max) / (w_max * CLOSE_RANGE_TURN_SHARE)`` of the
    circle a UAV flies at full speed with that share of its turn rate (942.9 m for the paper's
    UAVs), which leaves the rest of the turn rate for keeping in step with its partner; the
    fleet takes the largest value of its bearing-only UAVs, and range or range-bearing sensors
    keep 0 (a range's information does not depend on distance). The runs that chose this rule
    are in docs/reproduction.md, "Sensor kinds".

    uavs, sensors : the n UAVs and their sensors.
    """
    values = [(u.v0 + u.dv_max) / (CLOSE_RANGE_TURN_SHARE * u.w_max)
              for u, s in zip(uavs, sensors) if s.kind in CLOSE_RANGE_KINDS]
    return float(max(values, default=0.0))


def close_range_stage_span(uavs: Sequence[UAVParams], sensors: Sequence[SensorModel], standoff: float,
                           horizon: int, Ts: float) -> int:
    """The default ``stage_span`` of a fleet: enough to look one radian of the standoff circle ahead.

    A bearing-only UAV on its standoff ``r`` keeps its line of sight at 90 degrees from its partner's
    only by circling in step with it, and what holds the step is a second-order term of the
    determinant (flat at 90 degrees). Over a look-ahead much shorter than the time it takes to fly
    one radian of the circle, ``r / (v0 + dv_max)`` (8.6 s for the paper's UAVs on 942.9 m), the
    plan cannot see that term, and the UAVs lock in step short of 90 degrees. The default therefore
    spans ``ceil(r / (v0 + dv_max) / (horizon * Ts))`` sample times per stage (2 for the paper's
    UAVs, a look-ahead of 9 s; the slowest bearing-only UAV of the fleet sets it); without a
    bearing-only sensor, or without a standoff, it is 1 (the paper). The runs behind the rule are in
    docs/reproduction.md, "Sensor kinds".

    uavs, sensors : the n UAVs and their sensors; standoff : m, the ``min_standoff`` in force;
    horizon : stages N; Ts : s, the sample time.
    """
    speeds = [u.v0 + u.dv_max for u, s in zip(uavs, sensors) if s.kind in CLOSE_RANGE_KINDS]
    if standoff <= 0 or not speeds:
        return 1
    one_radian = standoff / min(speeds)
    return int(min(100, max(1, math.ceil(one_radian / (horizon * Ts) - 1e-9))))


@dataclass(frozen=True)
class TrackingProblem:
    """Everything a backend needs to build its solver, frozen once built.

    Attributes
    ----------
    Ts : sample time (s).
    uavs : per-UAV performance parameters (n entries).
    sensors : per-UAV sensor models (n entries).
    target_model : NCV model with F, Q of eq. (4)-(5) at ``Ts``.
    settings : the validated :class:`NMPCSettings`.
    """

    Ts: float
    uavs: tuple[UAVParams, ...]
    sensors: tuple[SensorModel, ...]
    target_model: TargetModel
    settings: NMPCSettings

    def __post_init__(self):
        if self.settings.min_standoff is None or self.settings.stage_span is None:
            raise ConfigError("min_standoff or stage_span is unset; build the problem with TrackingProblem.build, "
                              "which applies the sensors' close-range rules")
        if not (np.isfinite(self.Ts) and self.Ts > 0):
            raise ConfigError(f"Ts = {self.Ts!r}: must be a finite number > 0")
        if len(self.uavs) == 0 or len(self.uavs) != len(self.sensors):
            raise ConfigError(f"need one sensor per UAV and at least one UAV; got {len(self.uavs)} UAVs "
                              f"and {len(self.sensors)} sensors")
        if abs(self.target_model.Ts - self.Ts) > 1e-12:
            raise ConfigError(f"target model Ts = {self.target_model.Ts!r} differs from the problem's Ts = {self.Ts!r}")
        s = self.settings
        if (s.min_standoff > 0 or s.min_separation > 0) and s.horizon * s.stage_span < FIRST_STEERED_SAMPLE:
            raise ConfigError(f"nmpc: a look-ahead of horizon * stage_span = {s.horizon * s.stage_span} sample(s) "
                              f"is too short for min_standoff / min_separation, which hold from sample "
                              f"{FIRST_STEERED_SAMPLE} on; allowed: horizon * stage_span >= {FIRST_STEERED_SAMPLE}, "
                              f"or both 0")
        lo, hi = self.control_lower, self.control_upper
        if np.any(lo >= hi):         # an empty range would divide the scaled commands by zero
            raise ConfigError(f"control bounds must have lower < upper: lower {lo.tolist()}, upper {hi.tolist()}")

    @classmethod
    def build(cls, Ts: float, uavs: Sequence[UAVParams], sensors: Sequence[SensorModel],
              target_model: TargetModel, settings: NMPCSettings | None = None) -> "TrackingProblem":
        """The problem; an unset ``min_standoff`` becomes :func:`close_range_standoff` of the fleet, an
        unset ``stage_span`` :func:`close_range_stage_span`."""
        settings = settings or NMPCSettings()
        if settings.min_standoff is None:
            settings = settings.model_copy(update={"min_standoff": close_range_standoff(uavs, sensors)})
        if settings.stage_span is None:
            standoff = settings.min_standoff
            assert standoff is not None            # resolved just above
            span = close_range_stage_span(uavs, sensors, standoff, settings.horizon, float(Ts))
            settings = settings.model_copy(update={"stage_span": span})
        return cls(Ts=float(Ts), uavs=tuple(uavs), sensors=tuple(sensors), target_model=target_model,
                   settings=settings)

    # --------------------------------------------------------------- sizes
    @property
    def n_uavs(self) -> int:
        return len(self.uavs)

    @property
    def horizon(self) -> int:
        """Number of stages N (= number of distinct commands per UAV in a plan)."""
        return self.settings.horizon

    @property
    def stage_span(self) -> int:
        return self.settings.span          # resolved by build (the constructor refuses it unset)

    @property
    def n_samples(self) -> int:
        """Sample times in the look-ahead: ``horizon * stage_span``."""
        return self.settings.horizon * self.settings.span

    @property
    def lookahead(self) -> float:
        """Look-ahead time (s)."""
        return self.n_samples * self.Ts

    @property
    def objective(self) -> str:
        return self.settings.objective

    # -------------------------------------------------------------- bounds
    @property
    def control_lower(self) -> np.ndarray:
        """(n, 2) lower command bounds, eq. (2)."""
        return fleet_bounds(self.uavs)[0]

    @property
    def control_upper(self) -> np.ndarray:
        """(n, 2) upper command bounds, eq. (2)."""
        return fleet_bounds(self.uavs)[1]

    @property
    def control_range(self) -> np.ndarray:
        """(n, 2) ``upper - lower``: the scale W^-1 of the smoothing term."""
        return self.control_upper - self.control_lower

    @property
    def tau_v(self) -> np.ndarray:
        return np.array([u.tau_v for u in self.uavs])

    @property
    def tau_w(self) -> np.ndarray:
        return np.array([u.tau_w for u in self.uavs])

    def plan_in_bounds(self, plan: np.ndarray, tol: float = 1e-9) -> bool:
        """True if a plan (N, n, 2) satisfies eq. (2) to ``tol``."""
        plan = np.asarray(plan)
        return bool(np.all(plan >= self.control_lower - tol) and np.all(plan <= self.control_upper + tol))

    def hold_plan(self, uav_state: np.ndarray) -> np.ndarray:
        """The plan (N, n, 2) that holds each UAV's current speed and yaw rate (clipped to bounds)."""
        u = np.clip(np.asarray(uav_state)[:, 3:5], self.control_lower, self.control_upper)
        return np.broadcast_to(u, (self.horizon,) + u.shape).copy()

    def cruise_plan(self) -> np.ndarray:
        """The plan (N, n, 2) of cruise commands ``[v0, 0]`` (the paper's U0)."""
        u = np.array([p.cruise_control for p in self.uavs])
        return np.broadcast_to(u, (self.horizon,) + u.shape).copy()

    def check_instance(self, uav_state: np.ndarray, target_mean: np.ndarray,
                       target_information: np.ndarray) -> None:
        """Refuse a planning instance with wrong shapes or non-finite / non-SPD data (ConfigError)."""
        from ..estimation.linalg import is_spd

        n = self.n_uavs
        x = np.asarray(uav_state, dtype=float)
        if x.shape != (n, 5) or not np.all(np.isfinite(x)):
            raise ConfigError(f"uav_state must be a finite ({n}, 5) array; got shape {x.shape}"
                              + ("" if x.shape != (n, 5) else " with non-finite entries"))
        m = np.asarray(target_mean, dtype=float)
        if m.shape != (4,) or not np.all(np.isfinite(m)):
            raise ConfigError(f"target_mean must be a finite (4,) array; got {m!r}")
        Y = np.asarray(target_information, dtype=float)
        if Y.shape != (4, 4) or not is_spd(Y):
            raise ConfigError("target_information must be a symmetric positive-definite (4, 4) matrix; "
                              f"got {Y.tolist()!r}")
