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
from typing import Any, Callable

import numpy as np

from ...core.errors import ConfigError
from ...core.interrupts import interruptible, raise_if_interrupted
from ...estimation.consistency import LostTargetWatch, position_nees_scalar
from ...estimation.eif import ExtendedInformationFilter, InformationEstimate
from ...estimation.innovations import MeasurementStatus
from ...ocp.protocol import ControlStats, Controller
from .flight import FLIGHTS, PlanarFlight, flight_for
from .plant import Plant
from . import onboard as _onboard
from .watch import PlantWatch, RunAborted, truncate_arrays
from ..results.provenance import environment_info, invocation_info
from ..results.run_result import RunResult
from ..results.summary import qp_cap_hits, run_summary
from ..config.limits import seed_problem
from ..config.model_scenario import ModelScenario
from ..config.scenario import Scenario, load_any_scenario
from ..planners.contained import ControllerGaveUp
from ..planners.registry import known_controllers, make_controller


def build_controller(scenario: Scenario, name: str | None = None) -> Controller:
    """The controller ``name`` (default: the scenario's), built from what it may know of ``scenario``."""
    name = scenario.controller if name is None else name
    return make_controller(name, scenario.planner_context(name))


def simulate(scenario: Scenario | ModelScenario | str | Path, controller: str | Controller | None = None, *,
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
    loaded = scenario if isinstance(scenario, (Scenario, ModelScenario)) else load_any_scenario(scenario)
    if isinstance(loaded, ModelScenario):     # a scenario of the user's own models
        from .model_loop import build_model_controller, run_model_loop
        if isinstance(controller, str):
            loaded = loaded.replace(controller=controller)
        model_controller = build_model_controller(loaded) if controller is None or isinstance(controller, str) \
            else controller
        return run_model_loop(loaded, model_controller, seed=seed, duration=duration, progress=bool(progress))
    paper: Scenario = loaded
    if controller is None or isinstance(controller, str):
        if controller is not None:
            paper = paper.replace(controller=controller)
        if duration is not None and math.isfinite(float(duration)) and round(float(duration) / paper.Ts) >= 1:
            # the duration's own checks (e.g. a deadline or a fault past the end) before any build
            paper.replace(duration=round(float(duration) / paper.Ts) * paper.Ts)
        controller = build_controller(paper)
    return run_closed_loop(paper, controller, seed=seed, duration=duration, progress=progress)


def make_filter(scenario: Scenario) -> ExtendedInformationFilter:
    """The EIF every controller's closed loop uses for ``scenario``."""
    flight = FLIGHTS.get(scenario.vehicle_models[0].model_name, PlanarFlight)
    return ExtendedInformationFilter(scenario.target_model, flight.filter_sensors(scenario),
                                     gate_probability=scenario.gate_probability)


@interruptible
def run_closed_loop(scenario: Scenario, controller: Controller, *, seed: int | None = None,
                    duration: float | None = None, progress: bool | None = None,
                    extra_meta: dict[str, Any] | None = None, compiled_step: bool = True,
                    disturb: Callable[[int, Plant], None] | None = None) -> RunResult:
    """Fly ``controller`` on ``scenario`` for ``duration`` s (default: the scenario's).

    ``progress``: show a progress bar (None: only if stderr is a terminal and
    the run is long). Returns a :class:`RunResult`; see the module docstring
    for the time convention.

    ``compiled_step``: evaluate the plant and the filter as compiled functions, one call each per
    step, where the scenario allows it (:mod:`~uavtrack.sim.closed_loop.compiled_step`: planar runs
    with the sensors of eq. (6)); False: the numpy plant and filter. The two agree to round-off.

    ``disturb(k, plant)``: called after the plant has moved in step k, before it measures; it may
    change ``plant.target_state`` (``uavtrack bench --events`` turns the target with it).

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
    flight = flight_for(scenario, seed, compiled_step)
    controller = flight.attach(controller)       # the onboard step, if the controller asks for it
    watch = PlantWatch(scenario)
    aborted: tuple[int, str] | None = None   # (steps flown, why) if the watch stopped the run

    arr = flight.allocate(K)
    arr["t"][:] = np.arange(K + 1) * Ts
    extras: dict[str, np.ndarray] = {}

    plant = flight.plant
    est = InformationEstimate.from_moments(plant.initial_estimate, scenario.prior_covariance)
    est, z, status, entropy = flight.first_estimate(est)
    flight.record(arr, 0, est, z, status, entropy)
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
            x_now = flight.controller_state(controller)
            try:
                u_cmd, stats = controller.compute(k * Ts, x_now, est.mean, est.Y.copy())
            except ControllerGaveUp as err:   # a contained plug-in that fails every step
                aborted = (k, f"at t = {k * Ts:g} s (step {k}): {err}")
                break
            wall = time.perf_counter() - t0
            raise_if_interrupted()   # a solver that turned Ctrl-C into a failed solve: stop, record nothing
            command = flight.accept(u_cmd)
            if command is None:
                # A controller bug must never reach the plant: fly the fallback and say so.
                stats = ControlStats(solve_time=stats.solve_time, iterations=stats.iterations,
                                     status="invalid_command", success=False, fallback=True,
                                     objective=math.nan, extra=stats.extra)
                command = flight.fallback_command()
            flight.apply(arr, k, command)
            if disturb is not None:
                disturb(k, plant)
            if not watch.plant_ok(plant.uav_state, plant.target_state):
                aborted = (k, watch.plant_problem(k + 1, plant.uav_state, plant.target_state))
                break
            if prepare is not None:
                prepare()
            _record_stats(arr, extras, k, K, wall, stats)
            try:
                est, z, status, entropy = flight.next_estimate(est)
                flight.record(arr, k + 1, est, z, status, entropy)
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
        bound = flight.pcrb(arr)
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
        "qp_cap_hits": qp_cap_hits(arr["solver_status"]),
        "consistency": {"lost_at_s": None if lost.lost_at is None else lost.lost_at * Ts,
                        "on_divergence": scenario.filter.on_divergence},
        "loop_step": flight.loop_step(),
        "summary": run_summary(arr, timing=False),
        "environment": environment_info(),
        "invocation": invocation_info(),
    }
    _onboard.record(meta, flight.fast)
    if extra_meta:
        meta.update(extra_meta)
    if aborted is not None:
        meta["aborted"] = aborted[1]
        raise RunAborted(aborted[1], RunResult(arrays=arr, meta=meta) if K >= 1 else None, K)
    return RunResult(arrays=arr, meta=meta)


def _record_stats(arr: dict, extras: dict[str, np.ndarray], k: int, K: int, wall: float, stats: ControlStats) -> None:
    """Store step k's controller statistics (``extras``: the controller's own, one array each)."""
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
