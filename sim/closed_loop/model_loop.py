"""The closed loop of a scenario of user models: plan, apply, move, measure, fuse, once per sample.

The same time convention as :mod:`~uavtrack.sim.closed_loop.runner`: states and measurements at
``t[k] = k Ts``; the posterior at ``t[k]`` has fused ``measurement[k]``; ``control[k]`` is planned
from it and applied over ``[t[k], t[k+1])``. The truth moves with ``scenario.target`` and is
estimated with ``scenario.filter_model`` (they differ in a study of model mismatch). Every
vehicle applies its ``admissible_control`` of the planned command, every sensor measures only
where its exact ``valid`` rule holds, and the filter is :class:`~uavtrack.estimation.model_filter.ModelEIF`.

Random streams (one per purpose, from the seed): the prior draw, the target's noise, the
measurement noise and the dropouts; a fixed number of draws per step, so a seed reproduces a run
bit for bit whatever the planner does.
"""
from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from ...core.errors import ConfigError
from ...core.interrupts import interruptible, raise_if_interrupted
from ...core.progress import Progress
from ...estimation.innovations import MeasurementStatus
from ...estimation.linalg import spd_solve
from ...estimation.metrics import gaussian_entropy
from ...estimation.model_filter import ModelEIF, model_pcrb
from ...ocp.model_nmpc import ModelNMPC
from ...ocp.protocol import ControlStats
from ..config.model_scenario import ModelScenario, lvfg_problem
from ..planners.lvfg import LVFGController, LVFGSettings
from ..results.model_result import MODEL_RUN_KIND, ModelRunResult
from ..results.provenance import environment_info, invocation_info


class HoldController:
    """Every vehicle holds its ``hold_control`` (the model runs' cruise baseline)."""

    name = "cruise"

    def __init__(self, vehicles):
        self.vehicles = tuple(vehicles)

    def reset(self) -> None:
        pass

    def describe(self) -> dict[str, Any]:
        return {"name": "cruise"}

    def compute(self, t, states, mean, covariance):
        return [v.hold_control(x) for v, x in zip(self.vehicles, states)], ControlStats(status="hold")


class ModelLVFG:
    """LVFG standoff guidance (:class:`~uavtrack.sim.planners.lvfg.LVFGController`, eq. (38)-(40)) for
    unicycle vehicle models: it steers ``[u_v, u_omega]`` from the first five state components
    ``[x, y, psi, v, omega]`` and the estimate's ``[x, vx, y, vy]``, and holds the climb rate at 0 for a
    vehicle with an altitude channel. ``settings``: the ``[lvfg]`` table (default values)."""

    name = "lvfg"

    def __init__(self, vehicles, settings: LVFGSettings | None = None):
        self.vehicles = tuple(vehicles)
        lower = np.array([v.control_lower for v in self.vehicles])
        upper = np.array([v.control_upper for v in self.vehicles])
        self.law = LVFGController(settings or LVFGSettings.model_validate({}), lower, upper, np.array([v.v0 for v in self.vehicles]))

    def reset(self) -> None:
        self.law.reset()

    def describe(self) -> dict[str, Any]:
        return self.law.describe()

    def compute(self, t, states, mean, covariance):
        x = np.array([np.asarray(s, dtype=float)[:5] for s in states])
        u, stats = self.law.compute(t, x, np.asarray(mean, dtype=float)[:4], np.eye(4))
        return [np.concatenate([u[i], np.zeros(v.nu - 2)]) for i, v in enumerate(self.vehicles)], stats


def build_model_controller(scenario: ModelScenario, name: str | None = None):
    """The controller ``name`` (default the scenario's) for a model scenario."""
    name = scenario.controller if name is None else name
    if name == "cruise":
        return HoldController(scenario.vehicles)
    if name == "lvfg":
        problem = lvfg_problem(scenario.vehicles, scenario.filter_model)
        if problem:
            raise ConfigError(problem)
        return ModelLVFG(scenario.vehicles)
    return ModelNMPC(scenario.vehicles, scenario.sensors, scenario.filter_model, scenario.Ts, scenario.nmpc,
                     method=name)


def _padded(rows, width: int) -> np.ndarray:
    out = np.full((len(rows), width), np.nan)
    for i, r in enumerate(rows):
        r = np.asarray(r, dtype=float).ravel()
        out[i, :r.size] = r
    return out


@interruptible
def run_model_loop(scenario: ModelScenario, controller=None, *, seed: int | None = None,
                   duration: float | None = None, progress: bool = False) -> ModelRunResult:
    """Fly a :class:`~uavtrack.sim.config.model_scenario.ModelScenario` and return its results.

    controller : an object with ``compute(t, states, mean, covariance) -> (commands, ControlStats)``
    (default: the scenario's, :func:`build_model_controller`). SIGINT and SIGTERM stop the run.
    """
    seed = scenario.seed if seed is None else seed
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed = {seed!r}: must be an integer >= 0")
    seed = int(seed)
    duration = scenario.duration if duration is None else float(duration)
    if not math.isfinite(duration) or duration < scenario.Ts:
        raise ValueError(f"duration = {duration!r} s: must be a finite time of at least Ts = {scenario.Ts} s")
    from ..config import limits
    too_many = limits.steps_problem(duration, scenario.Ts)
    if too_many:
        raise ValueError(f"duration = {duration!r} s: {too_many}")
    K = int(round(duration / scenario.Ts))
    controller = build_model_controller(scenario) if controller is None else controller
    controller.reset()
    Ts, n = scenario.Ts, scenario.n_uavs
    truth_model, filt = scenario.target, scenario.filter_model
    vehicles, sensors = scenario.vehicles, scenario.sensors

    root = np.random.default_rng(seed)
    init_rng, target_rng, noise_rng, drop_rng = root.spawn(4)
    x_true = scenario.initial_target_state.copy()
    states = [x.copy() for x in scenario.initial_states]
    P = scenario.prior_covariance.copy()
    x_hat = filt.initial_state(scenario.position, scenario.speed, math.radians(scenario.heading_deg))
    draw = init_rng.standard_normal(filt.nx)
    if scenario.initial_estimate == "sampled":
        x_hat = x_hat + np.linalg.cholesky(P) @ draw
    eif = ModelEIF(filt, sensors, Ts, gate_probability=scenario.gate_probability)
    dims = [s.dim for s in sensors]
    chol_R = [np.linalg.cholesky(s.noise_covariance()) for s in sensors]
    drops = scenario.dropouts
    pos_fn = filt.functions(Ts)["P"]
    max_nx, max_nu, max_dim = max(v.nx for v in vehicles), max(v.nu for v in vehicles), max(dims)

    rec: dict[str, list] = {k: [] for k in ("pose", "uav_state", "target_state", "target_position",
                                            "target_estimate", "target_covariance", "estimate_position",
                                            "position_covariance", "measurement", "measurement_status", "in_view",
                                            "control_cmd", "control", "solver_success", "fallback",
                                            "solver_iterations", "solver_status", "objective", "solve_time",
                                            "solver_time")}

    def measure():
        poses = np.array([np.asarray(v.pose(x), dtype=float) for v, x in zip(vehicles, states)])
        p = np.asarray(truth_model.position(x_true), dtype=float)
        noise = noise_rng.standard_normal((n, max_dim))
        dropped = drop_rng.random(n) < drops
        zs, seen = [], []
        for i, s in enumerate(sensors):
            ok = bool(s.valid(p, poses[i]))
            seen.append(ok)
            if ok and not dropped[i]:
                zs.append(s.wrap(np.asarray(s.measure(p, poses[i]), dtype=float) + chol_R[i] @ noise[i, :dims[i]]))
            else:
                zs.append(np.full(dims[i], np.nan))
        return poses, p, zs, np.array(seen)

    def record_state(poses, p, zs, seen, status):
        Pm = np.asarray(pos_fn(x_hat))
        rec["pose"].append(poses)
        rec["uav_state"].append(_padded(states, max_nx))
        rec["target_state"].append(x_true.copy())
        rec["target_position"].append(p)
        rec["target_estimate"].append(x_hat.copy())
        rec["target_covariance"].append(P.copy())
        rec["estimate_position"].append(np.asarray(filt.position(x_hat), dtype=float))
        rec["position_covariance"].append(Pm @ P @ Pm.T)
        rec["measurement"].append(_padded(zs, max_dim))
        rec["measurement_status"].append(status)
        rec["in_view"].append(seen)

    poses, p, zs, seen = measure()
    x_pred, P_pred = x_hat, P
    accepted, status = eif.linearize(x_pred, P_pred, zs, poses)
    x_hat, P = eif.fuse(x_pred, P_pred, accepted)
    record_state(poses, p, zs, seen, status)
    bar = Progress(K, f"{scenario.name}/{getattr(controller, 'name', 'controller')}", enabled=bool(progress))
    try:
        for k in range(K):
            raise_if_interrupted()
            t0 = time.perf_counter()
            cmds, stats = controller.compute(k * Ts, [x.copy() for x in states], x_hat.copy(), P.copy())
            wall = time.perf_counter() - t0
            applied = []
            for i, (v, x) in enumerate(zip(vehicles, states)):
                u = np.asarray(cmds[i], dtype=float).reshape(-1)
                if u.shape != (v.nu,) or not np.all(np.isfinite(u)):
                    u, stats = v.hold_control(x), ControlStats(status="invalid_command", success=False, fallback=True)
                applied.append(v.admissible_control(x, u, Ts))
            rec["control_cmd"].append(_padded(cmds, max_nu))
            rec["control"].append(_padded(applied, max_nu))
            rec["solver_success"].append(bool(stats.success))
            rec["fallback"].append(bool(stats.fallback))
            rec["solver_iterations"].append(int(stats.iterations))
            rec["solver_status"].append(str(stats.status)[:32])
            rec["objective"].append(float(stats.objective))
            rec["solve_time"].append(wall)
            rec["solver_time"].append(float(stats.solve_time))
            states = [np.asarray(v.step(x, u, Ts), dtype=float) for v, x, u in zip(vehicles, states, applied)]
            x_true = np.asarray(truth_model.transition(x_true, Ts), dtype=float) + truth_model.sample_noise(x_true, Ts, target_rng)
            poses, p, zs, seen = measure()
            x_hat, P, _, status = eif.step(x_hat, P, zs, poses)
            record_state(poses, p, zs, seen, status)
            bar.update(1)
    finally:
        bar.close()
    from ..config.model_scenario import MODEL_CONTROLLERS
    name = getattr(controller, "name", None)
    flown = scenario.replace(seed=seed, duration=K * Ts,
                             controller=name if name in MODEL_CONTROLLERS else scenario.controller)
    return _result(flown, controller, rec, K, seed)


def _result(scenario: ModelScenario, controller, rec, K: int, seed: int) -> ModelRunResult:
    Ts = scenario.Ts
    arrays = {k: np.asarray(v) for k, v in rec.items()}
    arrays["measurement_status"] = arrays["measurement_status"].astype(np.int8)
    arrays["in_view"] = arrays["in_view"].astype(bool)
    arrays["solver_status"] = arrays["solver_status"].astype("<U32")
    arrays["t"] = np.arange(K + 1) * Ts
    err = arrays["estimate_position"] - arrays["target_position"]
    arrays["position_error"] = np.hypot(err[:, 0], err[:, 1])
    arrays["entropy"] = np.array([gaussian_entropy(P) for P in arrays["target_covariance"]])
    arrays["nees"] = np.array([float(e @ spd_solve(Pp, e)) for e, Pp in zip(err, arrays["position_covariance"])])
    if not scenario.mismatched:
        used = arrays["measurement_status"] == MeasurementStatus.USED
        J = model_pcrb(scenario.target, scenario.sensors, Ts, arrays["target_state"], arrays["pose"], used,
                       np.linalg.inv(scenario.prior_covariance))
        pos = scenario.target.functions(Ts)["P"]
        arrays["pcrb_position_sigma"] = np.array([math.sqrt(np.trace(np.asarray(pos(x)) @ np.linalg.inv(j) @
                                                                     np.asarray(pos(x)).T))
                                                  for x, j in zip(arrays["target_state"], J)])
    meta = {"run_kind": MODEL_RUN_KIND, "seed": seed, "steps": K, "Ts": Ts, "controller": controller.describe(),
            "scenario": scenario.to_dict(), "environment": environment_info(), "invocation": invocation_info(),
            "models": {"uav_state": [list(v.state_names) for v in scenario.vehicles],
                       "control": [list(v.control_names) for v in scenario.vehicles],
                       "measurement": [list(s.measurement_names) for s in scenario.sensors],
                       "target_state": list(scenario.target.state_names),
                       "target_estimate": list(scenario.filter_model.state_names)}}
    return ModelRunResult(arrays=arrays, meta=meta)
