"""The plant and the filter of a planar run as compiled functions: one call each per step.

A 1500 s run has 3000 steps; in numpy the plant (eq. 1-6) and the EIF (eq. 7-14) cost about
1 ms per step in small-array calls, more than a real-time NMPC step. Here they are three CasADi
functions evaluated through CasADi's buffer interface on preallocated arrays:

* ``plant_step``: saturation (eq. 2), the Euler step of every UAV (eq. 3), the target's step (eq. 4);
* ``plant_measure``: every UAV's noisy range and bearing (eq. 6), with dropouts and the minimum range;
* ``eif_step``: the filter's time and measurement update (:mod:`estimation.eif_graph`).

The random draws stay in numpy, from the same streams in the same order as
:class:`~uavtrack.sim.closed_loop.plant.Plant`, and scheduled faults are applied between the
measurement and the filter as there. So a run agrees with the numpy plant and filter to round-off
(``tests/sim/test_compiled_step.py`` flies both), and a seeded run reproduces bit for bit.

The functions are compiled once per machine and structure (team size, sensor kinds, gate on or
off: everything else is a parameter), like the solvers' (:mod:`uavtrack.ocp.backends.casadi.codegen`);
with ``UAVTRACK_CODEGEN=0`` or without a C compiler they run on CasADi's virtual machine, which
costs a few microseconds more per step. 3-D runs and sensor models other than
:class:`~uavtrack.estimation.sensors.SensorModel` use the numpy plant and filter.
"""
from __future__ import annotations

import casadi as ca
import numpy as np

from ...estimation.eif import ExtendedInformationFilter, InformationEstimate
from ...estimation.eif_graph import eif_step_function, eif_step_parameters
from ...estimation.sensors import SensorModel
from ...core.compile_cache import BufferedCall, cached_functions, codegen_default
from ...ocp.uav_model import NX, euler_step
from .plant import Plant

SOURCES = ("estimation/eif_graph.py", "estimation/innovations.py", "estimation/sensors.py",
           "estimation/mathns.py", "ocp/uav_model.py", "sim/closed_loop/compiled_step.py")
"""The modules whose code writes these functions' graphs (their text is part of the cache key)."""

NAMES = ("plant_step", "plant_measure", "eif_step")
_built: dict[str, dict[str, ca.Function]] = {}


def applies(scenario) -> bool:
    """Whether a run of ``scenario`` can use the compiled step: planar, with :class:`SensorModel` sensors."""
    return scenario.three_d is None and all(type(s) is SensorModel for s in scenario.sensors)


def structure(scenario) -> dict:
    """What shapes the functions' code: the team size, the sensor kinds and whether the gate is on."""
    return {"n": scenario.n_uavs, "kinds": [s.kind for s in scenario.sensors],
            "gated": scenario.gate_probability is not None}


def plant_functions(sensors) -> list[ca.Function]:
    """``plant_step(uav, u, target, w, par) -> (u_sat, uav_next, target_next)`` and
    ``plant_measure(uav, target, noise, draw, par) -> z``.

    Shapes (all flat, row-major): ``uav`` (5n,) states ``[x, y, psi, v, omega]``; ``u`` (2n,)
    commands; ``target`` (4,) ``[x, vx, y, vy]``; ``w`` (2,) standard normal draws of the target's
    acceleration noise; ``noise`` (2n,) standard normal draws of the measurement noise; ``draw``
    (n,) uniform draws of the dropouts. ``par`` of ``plant_step``: ``Ts``, ``sqrt(q)``, F (16), G
    (8), then per UAV ``tau_v, tau_w`` and the command bounds ``lo_v, lo_w, hi_v, hi_w``; of
    ``plant_measure``: per UAV ``sigma_range, sigma_bearing`` (m, rad), the effective minimum
    range (m) and the dropout probability. See :func:`plant_parameters`.
    """
    n = len(sensors)
    uav = ca.SX.sym("uav", NX * n)
    u = ca.SX.sym("u", 2 * n)
    target = ca.SX.sym("target", 4)
    w = ca.SX.sym("w", 2)
    par = ca.SX.sym("par", 2 + 16 + 8 + 6 * n)
    Ts, sqrt_q = par[0], par[1]
    F = ca.reshape(par[2:18], 4, 4).T
    G = ca.reshape(par[18:26], 2, 4).T
    u_sat, uav_next = [], []
    for i in range(n):
        tau_v, tau_w, lo_v, lo_w, hi_v, hi_w = [par[26 + 6 * i + j] for j in range(6)]
        ui = ca.vertcat(ca.fmin(ca.fmax(u[2 * i], lo_v), hi_v), ca.fmin(ca.fmax(u[2 * i + 1], lo_w), hi_w))
        u_sat.append(ui)
        uav_next.append(euler_step(uav[NX * i:NX * (i + 1)], ui, Ts, tau_v, tau_w))    # eq. (3)
    target_next = ca.mtimes(F, target) + ca.mtimes(G, w * sqrt_q)                          # eq. (4)
    step = ca.Function("plant_step", [uav, u, target, w, par], [ca.vertcat(*u_sat), ca.vertcat(*uav_next), target_next],
                       ["uav", "u", "target", "w", "par"], ["u_sat", "uav_next", "target_next"])

    noise = ca.SX.sym("noise", 2 * n)
    draw = ca.SX.sym("draw", n)
    mpar = ca.SX.sym("par", 4 * n)
    tx, ty = target[0], target[2]
    z = []
    for i, s in enumerate(sensors):
        sigma = (mpar[4 * i], mpar[4 * i + 1])
        min_range, dropout = mpar[4 * i + 2], mpar[4 * i + 3]
        ux, uy = uav[NX * i], uav[NX * i + 1]
        valid = ca.logic_and(ca.logic_not(draw[i] < dropout), ca.hypot(tx - ux, ty - uy) >= min_range)
        clean = iter(s.predict_components(tx, ty, ux, uy))
        row = []
        for c in (0, 1):
            value = next(clean) + noise[2 * i + c] * sigma[c] if c in s.columns else np.nan
            row.append(ca.if_else(valid, value, np.nan))
        m = ca.fmod(row[1] + np.pi, 2.0 * np.pi)          # wrap_angle: numpy's floored modulo, from C's fmod
        row[1] = ca.if_else(m < 0, m + 2.0 * np.pi, m) - np.pi
        z += row
    measure = ca.Function("plant_measure", [uav, target, noise, draw, mpar], [ca.vertcat(*z)],
                          ["uav", "target", "noise", "draw", "par"], ["z"])
    return [step, measure]


def plant_parameters(scenario) -> tuple[np.ndarray, np.ndarray]:
    """The ``par`` vectors of ``plant_step`` and ``plant_measure`` for ``scenario`` (see :func:`plant_functions`)."""
    model = scenario.target_model
    lower, upper = scenario.control_lower, scenario.control_upper
    step = [scenario.Ts, float(np.sqrt(model.q)), *model.F.ravel().tolist(), *model.G.ravel().tolist()]
    measure = []
    for i, u in enumerate(scenario.uavs):
        step += [u.params.tau_v, u.params.tau_w, lower[i, 0], lower[i, 1], upper[i, 0], upper[i, 1]]
        s = u.sensor
        measure += [s.sigma_range, s.sigma_bearing, s.effective_min_range, u.dropout_probability]
    return np.array(step, dtype=float), np.array(measure, dtype=float)


def step_functions(scenario) -> dict[str, ca.Function]:
    """The three functions for ``scenario``'s structure: compiled (and cached) unless
    ``UAVTRACK_CODEGEN=0``; built once per process either way."""
    key = repr(sorted(structure(scenario).items())) + repr(codegen_default())
    hit = _built.get(key)
    if hit is None:
        sensors = scenario.sensors
        gated = scenario.gate_probability is not None

        def build():
            return [*plant_functions(sensors), eif_step_function(sensors, gated)]

        hit, _ = cached_functions("loop", structure(scenario), NAMES, build, compile=codegen_default(),
                                  what=f"the plant and filter step of a {scenario.n_uavs}-UAV run",
                                  sources=SOURCES)
        _built[key] = hit
    return hit


def _vector(size: int) -> np.ndarray:
    return np.zeros(size)


class CompiledPlant(Plant):
    """:class:`Plant` with its step and measurements evaluated by the compiled functions.

    The same random streams, draws and order as :class:`Plant`; ``uav_state`` and ``target_state``
    are fresh arrays after every step, as there.
    """

    def __init__(self, scenario, seed: int, functions: dict[str, ca.Function] | None = None):
        super().__init__(scenario, seed)
        f = step_functions(scenario) if functions is None else functions
        n = self.uav_state.shape[0]
        self._n = n
        step_par, measure_par = plant_parameters(scenario)
        self._uav, self._u, self._target, self._w = _vector(NX * n), _vector(2 * n), _vector(4), _vector(2)
        self._u_sat, self._uav_next, self._target_next = _vector(2 * n), _vector(NX * n), _vector(4)
        self._step = BufferedCall(f["plant_step"], [self._uav, self._u, self._target, self._w, step_par],
                                  [self._u_sat, self._uav_next, self._target_next])
        self._noise, self._draw, self._z = _vector(2 * n), _vector(n), _vector(2 * n)
        self._measure = BufferedCall(f["plant_measure"], [self._uav, self._target, self._noise, self._draw, measure_par],
                                     [self._z])

    def measure(self) -> np.ndarray:
        """As :meth:`Plant.measure`: (n, 2) ``[range (m), bearing (rad)]``, NaN where absent."""
        self._noise_rng.standard_normal(out=self._noise)
        self._drop_rng.random(out=self._draw)
        self._uav[:] = self.uav_state.ravel()
        self._target[:] = self.target_state
        self._measure()
        z = self._z.reshape(self._n, 2).copy()
        if self._faults:
            z = self._faults.apply(self.step_index, z)
        return z

    def step(self, control_cmd: np.ndarray) -> np.ndarray:
        """As :meth:`Plant.step`: apply (n, 2) commands for one sample; returns the saturated controls."""
        self._u[:] = np.asarray(control_cmd, dtype=float).ravel()
        self._uav[:] = self.uav_state.ravel()
        self._target[:] = self.target_state
        self._target_rng.standard_normal(out=self._w)
        self._step()
        self.uav_state = self._uav_next.reshape(self._n, NX).copy()
        self.target_state = self._target_next.copy()
        self.step_index += 1
        return self._u_sat.reshape(self._n, 2).copy()


class CompiledFilter:
    """The EIF's time and measurement update in one compiled call per step.

    :meth:`step` returns what ``eif.update(eif.predict(est), z, positions)`` returns, and the
    posterior's entropy. Where the compiled step reports a failed factorization or a non-finite
    result, the numpy filter ``eif`` runs the step instead (with its fall-backs and errors).
    """

    def __init__(self, eif: ExtendedInformationFilter, functions: dict[str, ca.Function]):
        n = len(eif.sensors)
        self.eif = eif
        self._x, self._P, self._z, self._pos = _vector(4), _vector(16), _vector(2 * n), _vector(2 * n)
        self._out = [_vector(4), _vector(4), _vector(16), _vector(16), _vector(1), _vector(n), _vector(1)]
        par = eif_step_parameters(eif.model, eif.sensors, eif.gate_probability)
        self._call = BufferedCall(functions["eif_step"], [self._x, self._P, self._z, self._pos, par], self._out)
        self.numpy_steps = 0
        """How many steps fell back to the numpy filter."""

    def step(self, est: InformationEstimate, measurements: np.ndarray,
             uav_positions: np.ndarray) -> tuple[InformationEstimate, np.ndarray, float | None]:
        """Predict and update ``est`` with ``measurements`` (n, 2) taken from ``uav_positions`` (n, 2).

        Returns the posterior, the (n,) int8 status codes and its entropy (nats; None after a
        numpy step, whose caller computes it). ``est``'s covariance is used as stored: positive
        definite for every posterior and for a scenario's prior (the scenario checks it); the numpy
        filter would floor the eigenvalues of an indefinite one, this step does not look."""
        self._x[:] = est.x if est.x is not None else est.mean
        self._P[:] = est.covariance_view.ravel()
        self._z[:] = np.asarray(measurements, dtype=float).ravel()
        self._pos[:] = np.asarray(uav_positions, dtype=float).ravel()
        self._call()
        x, y, Y, P, entropy, status, ok = self._out
        if ok[0] != 1.0:
            self.numpy_steps += 1
            post, st = self.eif.update(self.eif.predict(est), measurements, uav_positions)
            return post, st, None
        post = InformationEstimate.with_covariance(y.copy(), Y.reshape(4, 4).copy(), x.copy(), P.reshape(4, 4).copy())
        return post, status.astype(np.int8), float(entropy[0])
