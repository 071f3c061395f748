"""The three model protocols: a vehicle, a target's motion and a sensor.

A model is a frozen :class:`~uavtrack.core.settings.Settings` table: its parameters are its
fields, declared once with their units and bounds, so a scenario table, a Python constructor
and the docs all check and describe them the same way. Its physics is written once, as
arithmetic on the components of its inputs (:mod:`uavtrack.estimation.mathns`), and so it
evaluates on numpy arrays (the plant, the filter) and on CasADi symbols (the planners) from the
same code. Jacobians come from CasADi's automatic differentiation, built once per model and
sample time as CasADi functions, unless a model overrides the method that returns them.

Conventions (every built-in and every plug-in):

* positions are metres in a local east-north frame; angles are radians, counter-clockwise
  from +x; a target sits on the sea surface (height 0);
* a vehicle reports its **pose** ``[x, y, h, heading]`` (m, m, m, rad): what a sensor needs to
  know of it (``h`` is 0 for planar vehicles, ``heading`` is 0 for a vehicle without one and
  ``has_heading`` says which);
* a target reports its **position** ``[x, y]`` (m);
* a sensor maps (target position (2,), pose (4,)) to a measurement vector; which of its
  components are angles (wrapped to [-pi, pi) in innovations) is declared in ``angles``.
"""
from __future__ import annotations

import abc
from functools import lru_cache
from typing import Any, ClassVar

import casadi as ca
import numpy as np

from ...core.settings import Settings

POSE_LABELS = ("x", "y", "h", "heading")
POSE_UNITS = ("m", "m", "m", "rad")


class Model(Settings, abc.ABC):
    """What every model has: a registry name, a family, and labelled components."""

    family: ClassVar[str] = ""
    """``"vehicle"``, ``"target"`` or ``"sensor"``."""
    model_name: ClassVar[str] = ""
    """The name a scenario uses for a built-in (``model = "coordinated_turn"``)."""

    def describe(self) -> dict[str, Any]:
        """The model as plain data: its class and every parameter (for records and cache keys)."""
        cls = type(self)
        return {"model": self.model_name or f"{cls.__module__}:{cls.__qualname__}", **self.to_table()}


class VehicleModel(Model):
    """A UAV: discrete dynamics ``x+ = f(x, u, Ts)`` with bounded commands.

    Subclasses set ``state_names``, ``state_units``, ``control_names`` and ``control_units``, and
    implement :meth:`step`, :meth:`pose`, :meth:`control_bounds` and :meth:`hold_control`.
    """

    family: ClassVar[str] = "vehicle"
    state_names: ClassVar[tuple[str, ...]] = ()
    state_units: ClassVar[tuple[str, ...]] = ()
    control_names: ClassVar[tuple[str, ...]] = ()
    control_units: ClassVar[tuple[str, ...]] = ()
    has_heading: ClassVar[bool] = False
    three_d: ClassVar[bool] = False
    """The vehicle changes its altitude (its pose's ``h`` is a state, not a constant)."""

    @property
    def nx(self) -> int:
        return len(self.state_names)

    @property
    def nu(self) -> int:
        return len(self.control_names)

    @abc.abstractmethod
    def step(self, x, u, Ts: float):
        """The state one sample later: x (..., nx), u (..., nu) -> (..., nx) (CasADi: columns)."""

    @abc.abstractmethod
    def pose(self, x):
        """``[x, y, h, heading]`` of state x: (..., nx) -> (..., 4) (CasADi: a 4-column)."""

    @abc.abstractmethod
    def control_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper command bounds, each (nu,)."""

    def state_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper state bounds, each (nx,) (+-inf where there is none)."""
        return np.full(self.nx, -np.inf), np.full(self.nx, np.inf)

    def path_constraints(self, x) -> list:
        """Smooth constraints ``g(x) <= 0`` beyond the box bounds (for example a speed norm); CasADi."""
        return []

    @abc.abstractmethod
    def hold_control(self, x) -> np.ndarray:
        """A safe command that keeps the vehicle flying as it is (the fallback), (nu,)."""

    def admissible_control(self, x: np.ndarray, u: np.ndarray, Ts: float) -> np.ndarray:
        """The command the autopilot applies over the next Ts seconds for command u at state x:
        u clipped to its bounds (a model with state limits narrows it further). numpy, (nu,) -> (nu,)."""
        lo, hi = self.control_bounds()
        return np.minimum(np.maximum(np.asarray(u, dtype=float), lo), hi)

    # --------------------------------------------------------------- derived
    def functions(self, Ts: float) -> dict[str, ca.Function]:
        """CasADi functions of the model at sample time Ts: ``step(x, u)``, ``A(x, u) = df/dx``,
        ``B(x, u) = df/du`` and ``pose(x)`` (built once per Ts)."""
        return _vehicle_functions(self, float(Ts))

    def jacobians(self, x: np.ndarray, u: np.ndarray, Ts: float) -> tuple[np.ndarray, np.ndarray]:
        """(A (nx, nx), B (nx, nu)) of the step at (x, u)."""
        f = self.functions(Ts)
        return np.array(f["A"](x, u)), np.array(f["B"](x, u))


class TargetMotionModel(Model):
    """A target: ``x+ = f(x, Ts) + w``, ``w ~ N(0, Q(x, Ts))``.

    Subclasses set ``state_names`` and ``state_units`` and implement :meth:`transition`,
    :meth:`process_noise`, :meth:`position` and :meth:`initial_state`. A linear model sets
    ``linear = True``; its :meth:`transition_matrix` is then the same at every state.
    """

    family: ClassVar[str] = "target"
    state_names: ClassVar[tuple[str, ...]] = ()
    state_units: ClassVar[tuple[str, ...]] = ()
    linear: ClassVar[bool] = False

    @property
    def nx(self) -> int:
        return len(self.state_names)

    @abc.abstractmethod
    def transition(self, x, Ts: float):
        """The noise-free state one sample later: (..., nx) -> (..., nx) (CasADi: a column)."""

    @abc.abstractmethod
    def process_noise(self, x: np.ndarray, Ts: float) -> np.ndarray:
        """Q (nx, nx) of the step from state x (numpy)."""

    @abc.abstractmethod
    def position(self, x):
        """``[x, y]`` of state x (m): (..., nx) -> (..., 2) (CasADi: a 2-column)."""

    @abc.abstractmethod
    def initial_state(self, position, speed: float, heading: float) -> np.ndarray:
        """The state (nx,) of a target at ``position`` (2,) m moving at ``speed`` m/s on course
        ``heading`` rad, with the model's own further states (e.g. a turn rate) at their defaults."""

    def sample_noise(self, x: np.ndarray, Ts: float, rng: np.random.Generator) -> np.ndarray:
        """One draw of w (nx,) (a Cholesky factor of Q times standard normals; Q may be singular)."""
        Q = self.process_noise(x, Ts)
        w, V = np.linalg.eigh(0.5 * (Q + Q.T))
        return V @ (np.sqrt(np.maximum(w, 0.0)) * rng.standard_normal(self.nx))

    # --------------------------------------------------------------- derived
    def functions(self, Ts: float) -> dict[str, ca.Function]:
        """CasADi functions at sample time Ts: ``f(x)``, ``F(x) = df/dx``, ``position(x)`` and
        ``P(x) = d position / dx`` (built once per Ts)."""
        return _target_functions(self, float(Ts))

    def transition_matrix(self, x: np.ndarray, Ts: float) -> np.ndarray:
        """F = df/dx at state x, (nx, nx)."""
        return np.array(self.functions(Ts)["F"](x))


class SensorModel(Model):
    """A sensor: ``z = h(p, pose) + v``, ``v ~ N(0, R)``, taken only where it is valid.

    Subclasses set ``measurement_names``, ``measurement_units`` and ``angles`` and implement
    :meth:`measure`, :meth:`noise_covariance`, :meth:`valid` (exact, for the plant and the filter)
    and :meth:`visibility` (smooth in [0, 1], for the planner). A sensor that needs the vehicle's
    heading (a camera) sets ``needs_heading``.
    """

    family: ClassVar[str] = "sensor"
    measurement_names: ClassVar[tuple[str, ...]] = ()
    measurement_units: ClassVar[tuple[str, ...]] = ()
    angles: ClassVar[tuple[bool, ...]] = ()
    needs_heading: ClassVar[bool] = False
    needs_altitude: ClassVar[bool] = False

    @property
    def dim(self) -> int:
        return len(self.measurement_names)

    @abc.abstractmethod
    def measure(self, p, pose):
        """Noise-free h: target position p (..., 2), pose (..., 4) -> (..., dim) (CasADi: columns)."""

    @abc.abstractmethod
    def noise_covariance(self) -> np.ndarray:
        """R (dim, dim)."""

    @abc.abstractmethod
    def valid(self, p: np.ndarray, pose: np.ndarray) -> np.ndarray:
        """Where a measurement exists (numpy bool, broadcasting (..., 2), (..., 4) -> (...))."""

    def visibility(self, p, pose):
        """Smooth weight in [0, 1] of a predicted measurement for the planner (default 1)."""
        return 1.0

    def planning_floor(self) -> float:
        """m: the planner evaluates information no closer than this ground range."""
        return 1.0

    def wrap(self, residual: np.ndarray) -> np.ndarray:
        """``residual`` (..., dim) with its angle components wrapped to [-pi, pi)."""
        from ...estimation.geometry import wrap_angle

        d = np.array(residual, dtype=float, copy=True)
        for i, is_angle in enumerate(self.angles):
            if is_angle:
                d[..., i] = wrap_angle(d[..., i])
        return d

    @property
    def R_inverse(self) -> np.ndarray:
        """R^-1 (dim, dim), read-only (computed once per sensor)."""
        return _noise_inverse(self)

    def functions(self, target: TargetMotionModel) -> dict[str, ca.Function]:
        """CasADi functions of this sensor observing ``target``: ``h(x, pose)`` and
        ``H(x, pose) = dh/dx`` for a target state x (built once per target model)."""
        return _sensor_functions(self, target)


# ------------------------------------------------------------------ caches
@lru_cache(maxsize=256)
def _noise_inverse(sensor: "SensorModel") -> np.ndarray:
    inv = np.linalg.inv(sensor.noise_covariance())
    inv.setflags(write=False)
    return inv


_FUNCTIONS: dict[tuple, dict[str, ca.Function]] = {}


def _cached(key: tuple, build) -> dict[str, ca.Function]:
    hit = _FUNCTIONS.get(key)
    if hit is None:
        if len(_FUNCTIONS) > 256:
            _FUNCTIONS.clear()
        hit = _FUNCTIONS[key] = build()
    return hit


def _vehicle_functions(model: VehicleModel, Ts: float) -> dict[str, ca.Function]:
    def build():
        x, u = ca.SX.sym("x", model.nx), ca.SX.sym("u", model.nu)
        nxt = ca.vertcat(model.step(x, u, Ts))
        pose = ca.vertcat(model.pose(x))
        return {"step": ca.Function("step", [x, u], [nxt]),
                "A": ca.Function("A", [x, u], [ca.jacobian(nxt, x)]),
                "B": ca.Function("B", [x, u], [ca.jacobian(nxt, u)]),
                "pose": ca.Function("pose", [x], [pose])}
    return _cached(("vehicle", model, Ts), build)


def _target_functions(model: TargetMotionModel, Ts: float) -> dict[str, ca.Function]:
    def build():
        x = ca.SX.sym("x", model.nx)
        nxt = ca.vertcat(model.transition(x, Ts))
        pos = ca.vertcat(model.position(x))
        return {"f": ca.Function("f", [x], [nxt]), "F": ca.Function("F", [x], [ca.jacobian(nxt, x)]),
                "position": ca.Function("position", [x], [pos]),
                "P": ca.Function("P", [x], [ca.jacobian(pos, x)])}
    return _cached(("target", model, Ts), build)


def _sensor_functions(sensor: SensorModel, target: TargetMotionModel) -> dict[str, ca.Function]:
    def build():
        x, pose = ca.SX.sym("x", target.nx), ca.SX.sym("pose", 4)
        h = ca.vertcat(sensor.measure(ca.vertcat(target.position(x)), pose))
        return {"h": ca.Function("h", [x, pose], [h]), "H": ca.Function("H", [x, pose], [ca.jacobian(h, x)])}
    return _cached(("sensor", sensor, target), build)
