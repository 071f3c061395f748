"""The closed loop's onboard path: one compiled call per sample for the filter and the ``rti`` step.

With ``[nmpc.options.rti] onboard = true`` a planar run with the sensors of eq. (6) evaluates
the filter update of sample k+1 and the controller's step at k+1 as one call of
:func:`~uavtrack.ocp.backends.casadi.onboard.onboard_functions` on preallocated buffers, at the
place where the loop runs its filter; the loop's next controller call returns the command
already computed. :class:`OnboardStep` is both faces: the loop's filter (``step``, as
:class:`~uavtrack.sim.closed_loop.compiled_step.CompiledFilter`) and its controller
(``compute``, as the :class:`~uavtrack.ocp.nmpc_controller.NMPCController` it wraps).

The Python path stays the reference, and takes over for a sample whenever the compiled step
cannot stand for it: the first sample of a run (no filter step before it), a filter step the
compiled filter hands to the numpy filter (then the Python controller plans from its result),
a sample whose QP fails in the compiled step (at the iteration cap ``qp_iterations`` or
otherwise: the Python path solves it again, reports its status and keeps a capped QP's
multipliers for the next QP), and a controller call whose inputs are not those of the compiled
step. The controller's memory (plan, multipliers, age, a capped QP's multipliers) moves between
the two paths, so either continues where the other stopped. ``tests/sim/test_onboard_step.py``
checks the two against each other.
"""
from __future__ import annotations

import time
from typing import cast

import casadi as ca
import numpy as np

from ...core.compile_cache import BufferedCall, cached_functions, codegen_default
from ...estimation.eif import InformationEstimate
from ...ocp.backends.casadi import onboard as _graph
from ...ocp.backends.casadi.codegen import GRAPH_SOURCES, plain_settings, problem_structure
from ...ocp.backends.casadi.rti import RTIBackend
from ...ocp.nmpc_controller import NMPCController
from ...ocp.protocol import ControlStats
from .compiled_step import SOURCES as LOOP_SOURCES

SOURCES = tuple(dict.fromkeys(GRAPH_SOURCES + LOOP_SOURCES + ("ocp/backends/casadi/onboard.py",
                                                              "ocp/backends/casadi/rti.py")))
"""The modules whose code writes the onboard step's graph (their text is part of the cache key)."""

NAMES = ("onboard_step", "onboard_fallback")
_built: dict[str, dict[str, ca.Function]] = {}


def backend_of(controller):
    """The NMPC backend of a controller built by :func:`build_controller`, or None."""
    return controller.backend if type(controller) is NMPCController else None


def unsupported(scenario, controller) -> str | None:
    """Why ``controller`` on ``scenario`` cannot fly the onboard step, or None."""
    from .compiled_step import applies

    if not applies(scenario):
        return "the onboard step covers planar runs with the sensors of eq. (6) (SensorModel) only"
    backend = backend_of(controller)
    if backend is None:
        return f"the onboard step is written for the rti controller; got {getattr(controller, 'name', '?')!r}"
    return _graph.unsupported(backend)


def structure(scenario, backend) -> dict:
    """Everything that shapes the onboard step's code."""
    o = backend.settings
    return {"problem": problem_structure(backend.problem), "line_search": o.line_search,
            "qp_iterations": o.qp_iterations,
            "qpsol_options": {k: repr(v) for k, v in sorted(o.qpsol_options.items())},
            "sensors": [plain_settings(s) for s in scenario.sensors], "gated": scenario.gate_probability is not None}


def onboard_functions(scenario, backend, compile: bool | None = None) -> dict[str, ca.Function]:
    """``onboard_step`` and ``onboard_fallback`` for ``scenario`` flown by ``backend``: compiled and
    cached (:mod:`uavtrack.core.compile_cache`) as the backend's own functions are (its ``codegen``
    option, else unless ``UAVTRACK_CODEGEN=0``); built once per process."""
    if compile is None:
        o = backend.settings
        compile = o.codegen if "codegen" in o.model_fields_set else codegen_default()
    shape = structure(scenario, backend)
    key = repr(shape) + repr(compile)
    hit = _built.get(key)
    if hit is None:
        gated = scenario.gate_probability is not None

        def build():
            return _graph.onboard_functions(backend, scenario.sensors, gated)

        hit, _ = cached_functions("onboard", shape, NAMES, build, compile=compile, sources=SOURCES,
                                  what=f"the onboard rti step of a {scenario.n_uavs}-UAV run")
        _built[key] = hit
    return hit


def wanted(controller) -> bool:
    """Whether the controller asks for the onboard path (``[nmpc.options.rti] onboard = true``)."""
    backend = backend_of(controller)
    return backend is not None and bool(getattr(backend.settings, "onboard", False))


class OnboardStep:
    """The filter and the controller of a closed loop in one compiled call per sample.

    Parameters
    ----------
    scenario : the run's scenario (planar, sensors of eq. (6)).
    controller : the :class:`NMPCController` of an ``rti`` backend (:func:`unsupported` is None).
    plant : the run's plant (its ``uav_state`` is read at every filter step).
    filter_ : the run's :class:`~uavtrack.sim.closed_loop.compiled_step.CompiledFilter`, the
        reference for the steps the compiled filter cannot take.
    functions : from :func:`onboard_functions` (default: built or loaded here).
    """

    def __init__(self, scenario, controller: NMPCController, plant, filter_, functions=None):
        why = unsupported(scenario, controller)
        if why:
            raise ValueError(why)
        self.controller = controller
        self.name = controller.name
        self._plant = plant
        self._filter = filter_
        backend = controller.backend
        f = onboard_functions(scenario, backend) if functions is None else functions
        n, N = scenario.n_uavs, backend.problem.horizon
        self._n, self._N = n, N
        self._lay = lay = _graph.memory_layout(backend)
        v = np.zeros
        self._x, self._P, self._z, self._uav, self._mem = v(4), v(16), v(2 * n), v(5 * n), v(lay.size)
        self._predict = np.ones(1)
        par = _graph.filter_parameters(filter_.eif)
        sizes = [4, 4, 16, 16, 1, n, 1, 2 * n, lay.size, _graph.N_STATS]
        self._block = v(sum(sizes))          # every output, side by side: one copy per step keeps them
        ends = np.cumsum(sizes)
        self._slices = [slice(e - k, e) for e, k in zip(ends, sizes)]
        self._out = [self._block[sl] for sl in self._slices]
        ins = [self._x, self._P, self._z, self._uav, self._mem, par, self._predict]
        self._main = BufferedCall(f["onboard_step"], ins, self._out)
        self._pending: tuple | None = None
        self._mem_current = False      # True: the controller's memory is in self._mem, not in the controller
        self.compiled_steps = 0
        """Samples whose command came from the compiled step."""
        self.qp_failures = 0
        """Samples whose QP failed in the compiled step (the Python path then takes the sample over)."""

    # ------------------------------------------------------------- memory
    def _memory_from_controller(self) -> None:
        c, lay, mem = self.controller, self._lay, self._mem
        mem.fill(0.0)
        if c._plan is not None:
            mem[lay.plan] = np.asarray(c._plan, dtype=float).ravel()
            mem[lay.has_plan] = 1.0
        data = c._warm_data
        if isinstance(data, np.ndarray) and data.shape == (self._lay.nu,):
            mem[lay.lam] = data
            mem[lay.has_lam] = 1.0
        mem[lay.age] = c._age
        carry = cast(RTIBackend, c.backend)._carry      # a capped QP's multipliers (unsupported(): rti)
        if carry is not None:
            mem[lay.carry] = carry
            mem[lay.has_carry] = 1.0

    def _memory_to_controller(self) -> None:
        c, lay, mem = self.controller, self._lay, self._mem
        c._plan = mem[lay.plan].reshape(self._N, self._n, 2).copy() if mem[lay.has_plan] > 0.5 else None
        c._warm_data = mem[lay.lam].copy() if mem[lay.has_lam] > 0.5 else None
        c._age = int(mem[lay.age])
        c._last = None
        cast(RTIBackend, c.backend)._carry = mem[lay.carry].copy() if mem[lay.has_carry] > 0.5 else None

    # ------------------------------------------------------- filter face
    @property
    def numpy_steps(self) -> int:
        """Filter steps that fell back to the numpy filter."""
        return self._filter.numpy_steps

    def step(self, est: InformationEstimate, measurements: np.ndarray,
             uav_positions: np.ndarray) -> tuple[InformationEstimate, np.ndarray, float | None]:
        """As :meth:`CompiledFilter.step`; also plans the next command (returned by :meth:`compute`)."""
        self._pending = None
        if not self._mem_current:
            self._memory_from_controller()
            self._mem_current = True
        self._x[:] = est.x if est.x is not None else est.mean
        self._P[:] = est.covariance_view.ravel()
        self._z[:] = np.asarray(measurements, dtype=float).ravel()
        uav = self._plant.uav_state
        self._uav[:] = uav.ravel()
        if uav[:, :2].tobytes() != np.asarray(uav_positions, dtype=float).tobytes():
            return self._reference_filter(est, measurements, uav_positions)
        t0 = time.perf_counter()
        if _call(self._main):
            # the QP failed (at the iteration cap or otherwise): the Python path solves this sample
            # again, for its status and, at the cap, the multipliers the next QP starts from
            self.qp_failures += 1
            return self._reference_filter(est, measurements, uav_positions)
        elapsed = time.perf_counter() - t0
        if self._out[6][0] != 1.0:
            return self._reference_filter(est, measurements, uav_positions)
        self._mem[:] = self._out[8]
        snap = self._block.copy()
        sl = self._slices
        x, Y = snap[sl[0]], snap[sl[2]].reshape(4, 4)
        post = InformationEstimate.with_covariance(snap[sl[1]], Y, x, snap[sl[3]].reshape(4, 4))
        key = (uav.tobytes(), x.tobytes(), Y.tobytes())
        self._pending = (key, snap[sl[7]].reshape(self._n, 2), _stats(snap[sl[9]], elapsed))
        return post, snap[sl[5]].astype(np.int8), float(snap[sl[4]][0])

    def _reference_filter(self, est, measurements, uav_positions):
        """The compiled (or numpy) filter alone; the next controller call runs the Python path."""
        self._memory_to_controller()
        self._mem_current = False
        return self._filter.step(est, measurements, uav_positions)

    # --------------------------------------------------- controller face
    def compute(self, t: float, uav_state: np.ndarray, target_mean: np.ndarray,
                target_information: np.ndarray) -> tuple[np.ndarray, ControlStats]:
        """The command the last filter step planned, if these are its inputs; else the Python path."""
        pending, self._pending = self._pending, None
        if pending is not None:
            key, u, stats = pending
            if key == (np.asarray(uav_state, dtype=float).tobytes(), np.asarray(target_mean, dtype=float).tobytes(),
                       np.asarray(target_information, dtype=float).tobytes()):
                self.compiled_steps += 1
                return u, stats
        if self._mem_current:
            self._memory_to_controller()
            self._mem_current = False
        return self.controller.compute(t, uav_state, target_mean, target_information)

    def reset(self) -> None:
        self.controller.reset()
        self._pending = None
        self._mem_current = False

    def describe(self) -> dict:
        return self.controller.describe()


def _call(f: BufferedCall) -> bool:
    """Evaluate; True if the step failed (compiled code returns a status, the virtual machine raises)."""
    try:
        return f() != 0
    except RuntimeError:
        return True


def _stats(stats: np.ndarray, elapsed: float) -> ControlStats:
    """The :class:`ControlStats` the Python path reports for the outcome in ``stats``."""
    code, uav, objective, step, J_hold, sigma, violation, iterations, qp_violation = stats.tolist()
    if code == 0.0:
        return ControlStats(elapsed, int(iterations), "rti", True, False, objective,
                            {"step_size": step, "J_hold": J_hold, "sigma": sigma, "qp_bound_violation": qp_violation,
                             "bound_violation": violation})
    code = int(code)
    status = _graph.OUTCOMES[code].format(uav=int(uav) + 1, violation=violation, qp_violation=qp_violation)[:120]
    extra: dict[str, float] = {}
    if code in (0, 5, 6):
        extra.update(step_size=step, J_hold=J_hold, sigma=sigma, qp_bound_violation=qp_violation)
    if code in (0, 6):
        extra["bound_violation"] = violation
    return ControlStats(solve_time=elapsed, iterations=int(iterations), status=status, success=code == 0,
                        fallback=code != 0, objective=objective, extra=extra)


def attach(scenario, controller, plant, filter_) -> tuple:
    """The loop's (controller, filter): both an :class:`OnboardStep` if the controller asks for the
    onboard path, else the two unchanged. ConfigError if it asks and the scenario cannot have it."""
    if not wanted(controller):
        return controller, filter_
    why = unsupported(scenario, controller)
    if why:
        from ...core.errors import ConfigError
        raise ConfigError(f"[nmpc.options.rti] onboard = true: {why}")
    step = OnboardStep(scenario, controller, plant, filter_)
    return step, step


def record(meta: dict, filter_) -> None:
    """Add the onboard path's counts to a run's ``meta["loop_step"]`` (nothing without it)."""
    if isinstance(filter_, OnboardStep):
        meta["loop_step"]["onboard_steps"] = filter_.compiled_steps
        meta["loop_step"]["onboard_qp_failures"] = filter_.qp_failures
