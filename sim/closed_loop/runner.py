"""The closed loop: controller -> plant -> sensors -> EIF, once per sample time.

Time convention (index k, time ``t[k] = k * Ts``):

* ``uav_state[k]``, ``target_state[k]``: true states at ``t[k]``;
* ``measurement[k]``: taken at ``t[k]`` (k = 0 included);
* ``target_estimate[k]``, ``target_covariance[k]``, ``entropy[k]``: the
  EIF posterior at ``t[k]``, after fusing ``measurement[k]``;
* ``control_cmd[k]``: computed at ``t[k]`` from the posterior at ``t[k]``;
  ``control[k]``: the same after saturation, applied over ``[t[k], t[k+1])``.
"""
from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any

import numpy as np

from ...core.errors import ConfigError
from ...core.interrupts import interruptible, raise_if_interrupted
from ...estimation.consistency import LostTargetWatch, position_nees_scalar
from ...estimation.eif import ExtendedInformationFilter, InformationEstimate
from ...estimation.innovations import MeasurementStatus
from ...estimation.metrics import gaussian_entropy_from_information
from ...estimation.pcrb import pcrb_along_run
from ...ocp.protocol import ControlStats, Controller
from .plant import Plant
from . import compiled_step as _compiled
from . import onboard as _onboard
from . import three_d as _3d
from .watch import PlantWatch, RunAborted, truncate_arrays
from ..results.provenance import environment_info, invocation_info
from ..results.run_result import RunResult
from ..results.schema import allocate
from ..results.summary import run_summary
from ..config.limits import seed_problem
from ..config.model_scenario import ModelScenario
from ..config.scenario import Scenario, load_any_scenario
from ..planners.contained import ControllerGaveUp
from ..planners.registry import known_controllers, make_controller


def build_controller(scenario: Scenario, name: str | None = None) -> Controller:
    """The controller ``name`` (default: the scenario's), built from what it may know of ``scenario``."""
    name = scenario.controller if name is None else name
    if scenario.three_d is not None and name == "ipopt":   # the 3-D NMPC (the loader refuses other backends)
        from ..planners.three_d import ThreeDNMPC
        return ThreeDNMPC(scenario.planner_context(name), scenario.three_d)
    return make_controller(name, scenario.planner_context(name))


def simulate(scenario: Scenario | str | Path, controller: str | Controller | None = None, *,
             seed: int | None = None, duration: float | None = None,
             progress: bool | None = False) -> RunResult:
    """Fly a scenario once and return its results.

    Parameters
    ----------
    scenario : a :class:`Scenario`, a :class:`~uavtrack.sim.config.model_scenario.ModelScenario`
        (the user's own models; then the result is a
        :class:`~uavtrack.sim.results.model_result.ModelRunResult`), or the path of a scenario file.
    controller : a registered controller name (default: the scenario's), or a
        :class:`~uavtrack.ocp.protocol.Controller` object.
    seed : seed of the run's random streams (default: the scenario's).
    duration : simulated time (s; default: the scenario's).
    progress : show progress on stderr: a bar on a terminal, a line every few seconds
        otherwise (None: a bar on a terminal, for long runs).
    """
    if seed is not None and seed_problem(seed):    # before anything is built
        raise ConfigError(seed_problem(seed))
    if not isinstance(scenario, (Scenario, ModelScenario)):
        scenario = load_any_scenario(scenario)
    if isinstance(scenario, ModelScenario):     # a scenario of the user's own models
        from .model_loop import build_model_controller, run_model_loop
        if isinstance(controller, str):
            scenario = scenario.replace(controller=controller)
        if controller is None or isinstance(controller, str):
            controller = build_model_controller(scenario)
        return run_model_loop(scenario, controller, seed=seed, duration=duration, progress=bool(progress))
    if controller is None or isinstance(controller, str):
        if controller is not None:
            scenario = scenario.replace(controller=controller)
        if duration is not None and math.isfinite(float(duration)) and round(float(duration) / scenario.Ts) >= 1:
            # the duration's own checks (e.g. a deadline or a fault past the end) before any build
            scenario.replace(duration=round(float(duration) / scenario.Ts) * scenario.Ts)
        controller = build_controller(scenario)
    return run_closed_loop(scenario, controller, seed=seed, duration=duration, progress=progress)


def make_filter(scenario: Scenario) -> ExtendedInformationFilter:
    """The EIF every controller's closed loop uses for ``scenario``."""
    sensors = scenario.sensors if scenario.three_d is None else _3d.slant_sensors(scenario)
    return ExtendedInformationFilter(scenario.target_model, sensors, gate_probability=scenario.gate_probability)


@interruptible
def run_closed_loop(scenario: Scenario, controller: Controller, *, seed: int | None = None,
                    duration: float | None = None, progress: bool | None = None,
                    extra_meta: dict[str, Any] | None = None, compiled_step: bool = True) -> RunResult:
    """Fly ``controller`` on ``scenario`` for ``duration`` s (default: the scenario's).

    ``progress``: show a progress bar (None: only if stderr is a terminal and
    the run is long). Returns a :class:`RunResult`; see the module docstring
    for the time convention.

    ``compiled_step``: evaluate the plant and the filter as compiled functions, one call each per
    step, where the scenario allows it (:mod:`~uavtrack.sim.closed_loop.compiled_step`: planar runs
    with the sensors of eq. (6)); False: the numpy plant and filter. The two agree to round-off.

    SIGINT and SIGTERM stop the run (:class:`~uavtrack.core.interrupts.Interrupted`, nothing is
    returned), also when the controller swallowed the signal. A non-finite or absurd plant or
    filter state raises :class:`~uavtrack.sim.closed_loop.watch.RunAborted` holding the steps
    flown before it (``err.result``, marked ``meta["aborted"]``).
    """
    if seed is not None and seed_problem(seed):
        raise ConfigError(seed_problem(seed))
    seed = scenario.seed if seed is None else int(seed)
    duration = scenario.duration if duration is None else float(duration)
    if not math.isfinite(duration):
        raise ValueError(f"duration = {duration!r} s: must be a finite number of seconds (at least Ts = {scenario.Ts} s)")
    K = int(round(duration / scenario.Ts))
    if K < 1:
        raise ValueError(f"duration = {duration!r} s is shorter than one sample time Ts = {scenario.Ts} s")
    # The scenario as flown: seed, duration and controller as used (refused here, before any work,
    # if the duration cuts a scheduled fault), so that meta["scenario"] alone reproduces the run.
    name = getattr(controller, "name", None)
    flown = scenario.replace(seed=seed, duration=K * scenario.Ts,
                             controller=name if name in known_controllers() else scenario.controller)
    n = scenario.n_uavs
    Ts = scenario.Ts
    lower, upper = scenario.control_lower, scenario.control_upper
    cruise = np.array([u.params.cruise_control for u in scenario.uavs])

    three_d = scenario.three_d is not None
    eif = make_filter(scenario)
    fast = None
    if three_d:
        plant = _3d.Plant3D(scenario, seed)
    elif compiled_step and _compiled.applies(scenario):
        functions = _compiled.step_functions(scenario)
        plant, fast = _compiled.CompiledPlant(scenario, seed, functions), _compiled.CompiledFilter(eif, functions)
        controller, fast = _onboard.attach(scenario, controller, plant, fast)
    else:
        plant = Plant(scenario, seed)
    plans_altitude = three_d and getattr(controller, "plans_altitude", False)
    watch = PlantWatch(scenario)
    aborted: tuple[int, str] | None = None   # (steps flown, why) if the watch stopped the run

    arr = allocate(K, n)
    if three_d:
        arr.update(_3d.allocate_three_d(K, n))
    arr["t"][:] = np.arange(K + 1) * Ts
    extras: dict[str, np.ndarray] = {}

    est = InformationEstimate.from_moments(plant.initial_estimate, scenario.prior_covariance)

    def record_estimate(k: int, z: np.ndarray, status: np.ndarray, entropy: float | None = None) -> None:
        arr["uav_state"][k] = plant.uav_state
        arr["target_state"][k] = plant.target_state
        arr["target_estimate"][k] = est.x if est.x is not None else est.mean
        arr["target_covariance"][k] = est.covariance_view
        arr["target_information"][k] = est.Y
        arr["entropy"][k] = gaussian_entropy_from_information(est.Y) if entropy is None else entropy
        arr["measurement"][k] = z[:, :2]
        arr["measurement_status"][k] = status
        if three_d:
            _3d.record_three_d(arr, k, plant, z, status)

    z = plant.measure()
    est, status = eif.update(est, z, plant.uav_positions)
    record_estimate(0, z, status)
    lost = LostTargetWatch()
    lost.observe(0, status, position_nees_scalar(arr["target_state"][0], arr["target_estimate"][0],
                                                 arr["target_covariance"][0]))
    controller.reset()

    bar = _progress_bar(K, progress, f"{scenario.name}/{getattr(controller, 'name', '?')}")
    # a real-time controller's preparation phase runs between the command and the next estimate
    prepare = getattr(controller, "prepare", None)
    try:
        for k in range(K):
            t0 = time.perf_counter()
            x_now = plant.full_state if plans_altitude else plant.uav_state.copy()
            try:
                u_cmd, stats = controller.compute(k * Ts, x_now, est.mean, est.Y.copy())
            except ControllerGaveUp as err:   # a contained plug-in that fails every step
                aborted = (k, f"at t = {k * Ts:g} s (step {k}): {err}")
                break
            wall = time.perf_counter() - t0
            raise_if_interrupted()   # a solver that turned Ctrl-C into a failed solve: stop, record nothing
            u_cmd = np.asarray(u_cmd, dtype=float)
            if three_d:
                u_cmd, climb_cmd = _3d.split_command(u_cmd, n)
            if u_cmd.shape != (n, 2) or not np.all(np.isfinite(u_cmd)):
                # A controller bug must never reach the plant: fly cruise and say so.
                stats = ControlStats(solve_time=stats.solve_time, iterations=stats.iterations,
                                     status="invalid_command", success=False, fallback=True,
                                     objective=math.nan, extra=stats.extra)
                u_cmd = cruise.copy()
                climb_cmd = np.zeros(n)
            arr["control_cmd"][k] = u_cmd
            if three_d:
                climb_cmd = np.where(np.isfinite(climb_cmd), climb_cmd, 0.0)
                arr["control"][k] = plant.step(u_cmd, climb_cmd)
                arr["climb_cmd"][k], arr["climb"][k] = climb_cmd, plant.last_climb
            else:
                arr["control"][k] = plant.step(u_cmd)
            if not watch.plant_ok(plant.uav_state, plant.target_state):
                aborted = (k, watch.plant_problem(k + 1, plant.uav_state, plant.target_state))
                break
            if prepare is not None:
                prepare()
            arr["solve_time"][k] = wall
            arr["solver_time"][k] = stats.solve_time
            arr["solver_iterations"][k] = stats.iterations
            arr["solver_status"][k] = stats.status[:32]
            arr["solver_success"][k] = stats.success
            arr["fallback"][k] = stats.fallback
            arr["objective"][k] = stats.objective
            for key, value in stats.extra.items():
                if key not in extras:
                    extras[key] = np.full(K, np.nan)
                extras[key][k] = value

            try:
                z = plant.measure()
                if fast is not None:
                    est, status, entropy = fast.step(est, z, plant.uav_positions)
                else:
                    est, status = eif.update(eif.predict(est), z, plant.uav_positions)
                    entropy = None
                record_estimate(k + 1, z, status, entropy)
            except (ValueError, ArithmeticError, np.linalg.LinAlgError) as err:
                aborted = (k, watch.filter_problem(k + 1, est.mean, est.Y, math.nan, error=err))
                break
            if not watch.filter_ok(arr["target_estimate"][k + 1], arr["target_covariance"][k + 1],
                                   arr["entropy"][k + 1]):
                aborted = (k, watch.filter_problem(k + 1, arr["target_estimate"][k + 1],
                                                   arr["target_covariance"][k + 1], arr["entropy"][k + 1]))
                break
            if lost.observe(k + 1, status, position_nees_scalar(arr["target_state"][k + 1], arr["target_estimate"][k + 1],
                                                                arr["target_covariance"][k + 1])) \
                    and scenario.filter.on_divergence == "abort":
                aborted = (k + 1, f"at t = {(k + 1) * Ts:g} s (step {k + 1}): the estimate lost the target (most "
                                  "measurements gated, or its error far beyond its covariance, for 10 s); "
                                  "[filter] on_divergence = \"abort\"")
                break
            if bar is not None:
                bar.update(1)
    finally:
        if bar is not None:
            bar.close()

    if aborted is not None:
        K = aborted[0]
        if K < 1:                    # diverged in its first step: nothing to keep
            raise RunAborted(aborted[1], None, 0)
        arr, extras = truncate_arrays(arr, K), {key: v[:K] for key, v in extras.items()}
    assert np.all(arr["control"] >= lower - 1e-12) and np.all(arr["control"] <= upper + 1e-12)
    for key, values in extras.items():
        arr[f"stat_{key}"] = values
    try:   # the floor of the estimation error along the trajectories flown
        bound = (_3d.pcrb_three_d(arr, scenario) if three_d else
                 pcrb_along_run(arr["target_state"], arr["uav_state"], scenario.sensors, scenario.target_model,
                                scenario.prior_covariance, arr["measurement_status"]))
        arr["pcrb_information"][:] = bound.information
        arr["pcrb_position_sigma"][:] = bound.position_sigma
    except (ValueError, np.linalg.LinAlgError):
        arr["pcrb_information"][:] = np.nan
        arr["pcrb_position_sigma"][:] = np.nan
    st = arr["measurement_status"]
    meta = {
        "scenario": flown.to_dict("flown"),
        "scenario_name": scenario.name,
        "scenario_source": scenario.source,
        "controller": controller.describe(),
        "seed": seed,
        "duration": K * Ts,
        "steps": K,
        "n_uavs": n,
        "measurement_counts": {s.name.lower(): int(np.sum(st == s.value)) for s in MeasurementStatus},
        "solver_failures": int(np.sum(~arr["solver_success"])),
        "fallbacks": int(np.sum(arr["fallback"])),
        "consistency": {"lost_at_s": None if lost.lost_at is None else lost.lost_at * Ts,
                        "on_divergence": scenario.filter.on_divergence},
        "loop_step": {"compiled": fast is not None, "numpy_filter_steps": fast.numpy_steps if fast is not None else 0},
        "summary": run_summary(arr, timing=False),
        "environment": environment_info(),
        "invocation": invocation_info(),
    }
    _onboard.record(meta, fast)
    if extra_meta:
        meta.update(extra_meta)
    if aborted is not None:
        meta["aborted"] = aborted[1]
        raise RunAborted(aborted[1], RunResult(arrays=arr, meta=meta) if K >= 1 else None, K)
    return RunResult(arrays=arr, meta=meta)


def _progress_bar(total: int, progress: bool | None, desc: str):
    """A :class:`~uavtrack.core.progress.Progress` over the steps (a bar on a terminal, a line every
    few seconds otherwise), or None. ``progress=None``: only on a terminal, for long runs."""
    import sys
    if progress is None:
        progress = sys.stderr.isatty() and total > 400
    if not progress:
        return None
    from ...core.progress import Progress
    return Progress(total, desc, unit="step")
