"""``uavtrack bench``: the optimality-runtime front of the NMPC backends, side by side.

For every team size and every backend or setting it measures

* **time per step**: the example scenario flown for ``--steps`` sample times from
  t = 0 (warm started, as in a real run, the first step cold); the wall time of each
  whole controller call (Python included): median, 95th and 99th percentile and
  maximum of every run, and over all repeats pooled (the worst case, cold start
  included), the CPU time of each call, and the process CPU time of the run per step;
* **events** (``--events``): the same runs with a dropout of every sensor, an outlier,
  a target manoeuvre (its velocity turned 90 deg at once) and the cold start; the
  time of the step at each event and the longest of the steps just after it, against
  the run's median;
* **optimality** (``--optimality``): the stored planning instances of
  ``benchmarks/instances/<scenario>.npz`` (``benchmarks/make_instances.py``) solved
  once each, from the reference plan of the previous sample shifted one stage
  ("warm", a real-time solver's situation) and from the hold plan ("cold"); the
  fraction of ``J_hold - J_ref`` the returned plan recovers (median over instances);
* **closed-loop quality** (``--quality-seeds K``): K paired seeds of the
  ``--quality-duration`` s scenario flown by the setting and by fully converged
  ``ipopt``: the mean final entropy, the final line-of-sight angles between all UAV
  pairs seen from the target and the time-averaged position RMSE, with the
  differences to ipopt and whether they meet the criterion of equal quality
  (|dH| <= 0.02 nats, LOS within 2 deg, RMSE within 5 %).

A setting is a controller name with options, ``name:key=value:key=value``
(values parsed as TOML scalars), e.g. ``rti``, ``rti:hessian=gauss-newton``,
``ipopt:iterations=3``, ``fatrop:fatrop.tol=1e-4``, ``gradient:epsilon=0.01``.
Runs of different settings are interleaved and repeated (``--repeat``) so that a
shared, noisy machine affects all of them alike; timings are medians over the
repeats. Before it starts, the bench says what it will compile (libraries the
compiled-code cache does not hold yet) and roughly how long that takes; its
defaults (``rti``, 2 and 5 UAVs) compile in seconds. ``--figure PNG`` draws the front (ms per step against optimality, one
marker per setting, one panel per team size); ``--figure-from JSON`` redraws it
from a saved result.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import time
import tomllib
from pathlib import Path
from typing import Any

import numpy as np

from ...core.errors import ConfigError
from ..config.examples import examples_dir
from ...core.budget import SizeEstimate, Work
from ..results.io import atomic_write_json, probe_writable

_SCENARIOS = {2: "two_uavs.toml", 3: "three_uavs.toml", 4: "four_uavs.toml", 5: "five_uavs.toml",
              10: "ten_uavs.toml", 20: "twenty_uavs.toml", 50: "fifty_uavs.toml", 100: "hundred_uavs.toml"}
DEFAULT_BACKENDS, DEFAULT_UAVS, DEFAULT_STEPS = "rti", "2,5", 3000
# --events: where in the run each event falls (fractions of --steps) and how many steps after it count
EVENTS: dict[str, Any] = {"dropout": (0.20, 0.25), "outlier": 0.40, "manoeuvre": 0.60}
EVENT_WINDOW = 10
MANOEUVRE_TURN_DEG = 90.0
QUALITY_LIMITS = {"entropy_nats": 0.02, "los_deg": 2.0, "rmse_rel": 0.05}
REFERENCE = "ipopt"
_ROOT = Path(__file__).resolve().parents[2]


# ------------------------------------------------------------------ settings
def _int_list(text: str, what: str) -> list[int]:
    try:
        return [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise ConfigError(f"--{what} {text!r}: must be a comma-separated list of integers") from None


def parse_setting(text: str) -> tuple[str, dict[str, Any]]:
    """``"name:key=value:..."`` -> (controller name, options); values are TOML scalars."""
    name, *pairs = text.strip().split(":")
    options: dict[str, Any] = {}
    for pair in pairs:
        if "=" not in pair:
            raise ConfigError(f"--backends: setting {text!r}: {pair!r} is not key=value "
                              "(form: name:key=value:key=value)")
        key, value = pair.split("=", 1)
        key = key.strip()
        try:
            options[key] = tomllib.loads(f"v = {value.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            options[key] = value.strip()
    return name.strip(), options


def setting_scenario(scenario, text: str):
    """The scenario flown by setting ``text`` (controller name and its ``[nmpc.options.<name>]``)."""
    from ..config.scenario import Scenario

    name, options = parse_setting(text)
    sc = scenario.replace(controller=name)
    if options:
        raw = sc.to_dict()
        table = raw.setdefault("nmpc", {}).setdefault("options", {}).setdefault(name, {})
        table.update(options)
        sc = Scenario.from_dict(raw, source=sc.source)
    return sc


def _check_settings(settings: list[str], uavs: list[int]) -> None:
    from ..planners.registry import known_controllers

    known = known_controllers()
    for s in settings:
        name, _ = parse_setting(s)
        if name not in known:
            raise ConfigError(f"--backends: unknown backend {name!r}; known controllers: {', '.join(known)}")
    for n in uavs:
        if n not in _SCENARIOS:
            raise ConfigError(f"--uavs: no scenario for {n} UAVs; available: {', '.join(map(str, _SCENARIOS))}")


# ------------------------------------------------------------------ timing
def step_statistics(seconds) -> dict[str, float]:
    """The worst-case figures of a series of per-step times (s, in step order, the cold start first).

    ``median_ms``, ``p95_ms``, ``p99_ms`` (linear interpolation between order statistics), ``max_ms``,
    ``first_ms`` (the first step: the cold start), ``p99_over_median`` and ``max_over_median``, and
    ``steps``; NaN figures for an empty series.
    """
    x = np.asarray(seconds, dtype=float).ravel() * 1e3
    x = x[np.isfinite(x)]
    if x.size == 0:
        nan = float("nan")
        return {"median_ms": nan, "p95_ms": nan, "p99_ms": nan, "max_ms": nan, "first_ms": nan,
                "p99_over_median": nan, "max_over_median": nan, "steps": 0}
    med = float(np.median(x))
    p99, mx = float(np.percentile(x, 99)), float(np.max(x))
    return {"median_ms": med, "p95_ms": float(np.percentile(x, 95)), "p99_ms": p99, "max_ms": mx,
            "first_ms": float(x[0]), "p99_over_median": p99 / med if med > 0 else float("nan"),
            "max_over_median": mx / med if med > 0 else float("nan"), "steps": int(x.size)}


def time_setting(scenario, setting: str, steps: int, seed: int, series: dict | None = None,
                 disturb=None) -> dict[str, float]:
    """One closed-loop run of ``steps`` sample times from t = 0: the per-step figures.

    series : if given, the run's per-step wall and CPU times of the controller call (s) are
        appended to its lists ``"wall"`` and ``"cpu"``, and the run itself stored as ``"result"``.
    disturb : passed to :func:`~uavtrack.sim.closed_loop.runner.run_closed_loop`.
    """
    from ..closed_loop.runner import run_closed_loop
    from ..closed_loop.runner import build_controller

    sc = setting_scenario(scenario, setting)
    t0 = time.perf_counter()
    ctrl = build_controller(sc)
    build = time.perf_counter() - t0
    call_cpu = _count_call_cpu(ctrl)
    c0, t0 = time.process_time(), time.perf_counter()
    res = run_closed_loop(sc, ctrl, seed=seed, duration=steps * sc.Ts, progress=False, disturb=disturb)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    st = res["solve_time"]
    whole = step_statistics(st)
    if series is not None:
        series.setdefault("wall", []).append(np.asarray(st, dtype=float))
        series.setdefault("cpu", []).append(np.asarray(call_cpu, dtype=float))
        series["result"] = res
    return {
        "build_s": build, "run_wall_s": wall, "run_cpu_s": cpu,
        "step_median_ms": 1e3 * float(np.median(st)), "step_p95_ms": 1e3 * float(np.percentile(st, 95)),
        "step_p99_ms": whole["p99_ms"], "step_max_ms": whole["max_ms"], "step_first_ms": whole["first_ms"],
        "step_cpu_median_ms": 1e3 * float(np.median(call_cpu)) if call_cpu else float("nan"),
        "step_cpu_p95_ms": 1e3 * float(np.percentile(call_cpu, 95)) if call_cpu else float("nan"),
        "step_cpu_p99_ms": 1e3 * float(np.percentile(call_cpu, 99)) if call_cpu else float("nan"),
        "step_cpu_max_ms": 1e3 * float(np.max(call_cpu)) if call_cpu else float("nan"),
        "cpu_per_step_ms": 1e3 * cpu / steps,
        "fallbacks": int(res.meta["fallbacks"]), "qp_cap_hits": int(res.meta.get("qp_cap_hits", 0)),
        "iterations_median": float(np.median(res["solver_iterations"])),
        "iterations_p95": float(np.percentile(res["solver_iterations"], 95)),
        "failures": int(np.sum(~res["solver_success"])),
        "objective_median": float(np.nanmedian(res["objective"])) if np.any(np.isfinite(res["objective"]))
        else float("nan"),
        "final_entropy": float(res["entropy"][-1]),
    }


def _count_call_cpu(ctrl) -> list[float]:
    """Record the process CPU time (s) of every ``ctrl.compute`` call into the returned list.

    On a shared machine the wall time of a call includes the time the process waited for a
    core; the CPU time of the call does not (it includes the CPU of the solver's threads).
    """
    times: list[float] = []
    compute = ctrl.compute

    def timed(*args, **kwargs):
        c0 = time.process_time()
        try:
            return compute(*args, **kwargs)
        finally:
            times.append(time.process_time() - c0)

    try:
        ctrl.compute = timed
    except AttributeError:          # a controller that does not take attributes: wall time only
        return []
    return times


# ------------------------------------------------------------------ events
def event_steps(steps: int) -> dict[str, int]:
    """The step of each event of an ``--events`` run of ``steps`` steps (:data:`EVENTS`): the cold start
    (0), the first step after the dropout of every sensor, the outlier's step and the manoeuvre's."""
    lo, hi = (max(1, int(round(f * steps))) for f in EVENTS["dropout"])
    return {"cold start": 0, "dropout ends": max(hi, lo + 1), "outlier": int(round(EVENTS["outlier"] * steps)),
            "manoeuvre": int(round(EVENTS["manoeuvre"] * steps))}


def events_scenario(scenario, steps: int):
    """``scenario`` with the faults of an ``--events`` run: every sensor lost from the dropout's start
    to its end, one range reading of UAV 1 off by 50 sigma (gated by the filter)."""
    from ..config.scenario import Scenario

    at = event_steps(steps)
    Ts = scenario.Ts
    raw = scenario.to_dict()
    raw["fault"] = list(raw.get("fault", [])) + [
        {"kind": "dropout", "uavs": "all", "start": max(1, int(round(EVENTS["dropout"][0] * steps))) * Ts,
         "end": at["dropout ends"] * Ts},
        {"kind": "outlier", "uav": 1, "time": at["outlier"] * Ts, "range_offset_sigma": 50.0,
         "bearing_offset_sigma": 0.0}]
    return Scenario.from_dict(raw, source=scenario.source)


def manoeuvre(step: int, turn_deg: float = MANOEUVRE_TURN_DEG):
    """A ``disturb`` hook that turns the target's velocity by ``turn_deg`` (counter-clockwise) after
    the plant's move in ``step``: the controller sees it through the estimate from the next steps on."""
    from ...estimation.target_model import TARGET_STATE_LABELS

    c, s_ = math.cos(math.radians(turn_deg)), math.sin(math.radians(turn_deg))
    iv = [TARGET_STATE_LABELS.index("vx"), TARGET_STATE_LABELS.index("vy")]

    def disturb(k: int, plant) -> None:
        if k == step:
            x = np.array(plant.target_state, dtype=float)
            vx, vy = x[iv]
            x[iv] = (c * vx - s_ * vy, s_ * vx + c * vy)
            plant.target_state = x
    return disturb


def time_events(scenario, setting: str, steps: int, seed: int) -> dict[str, Any]:
    """One ``--events`` run: per event, the wall time of the step at it and the longest of the
    :data:`EVENT_WINDOW` steps from it (ms), against the run's median, and the QP iterations there."""
    if steps < 5 * EVENT_WINDOW:
        raise ConfigError(f"--events needs --steps >= {5 * EVENT_WINDOW}, got {steps}")
    at = event_steps(steps)
    series: dict[str, Any] = {}
    rec = time_setting(events_scenario(scenario, steps), setting, steps, seed, series=series,
                       disturb=manoeuvre(at["manoeuvre"]))
    wall, cpu = series["wall"][0], series["cpu"][0]
    res = series["result"]
    out: dict[str, Any] = {"run": rec, "whole_run": step_statistics(wall),
                           "whole_run_cpu": step_statistics(cpu) if len(cpu) else None, "events": {}}
    for name, k in at.items():
        ev: dict[str, Any] = {"step": k, "fallbacks_in_window": int(np.sum(res["fallback"][k:k + EVENT_WINDOW])),
                              "status": str(res["solver_status"][k])}
        for label, x in (("", wall), ("cpu_", cpu)):
            if not len(x):
                continue
            med, window = float(np.median(x)), x[k:k + EVENT_WINDOW]
            ev.update({f"{label}step_ms": 1e3 * float(x[k]), f"{label}window_max_ms": 1e3 * float(np.max(window)),
                       f"{label}window_max_over_median": float(np.max(window)) / med if med > 0 else float("nan")})
        out["events"][name] = ev
    return out


# ------------------------------------------------------------------ optimality
def instances_path(directory: Path, n: int) -> Path:
    return directory / (_SCENARIOS[n].replace(".toml", ".npz"))


def optimality(scenario, setting: str, path: Path) -> dict[str, Any]:
    """Fraction of ``J_hold - J_ref`` recovered on the stored instances, warm and cold (median, min)."""
    from ...ocp import prediction as pr
    from ...ocp.backends import make_backend
    from ...ocp.backends.base import PlanningInstance, WarmStart
    from ...ocp.nmpc_controller import shift_plan
    from ..planners.nmpc import build_problem

    sc = setting_scenario(scenario, setting)
    name, _ = parse_setting(setting)
    problem = build_problem(sc.planner_context(name))
    backend = make_backend(name, problem, problem.settings.backend_options(name))
    data = np.load(path)
    out: dict[str, list[float]] = {"warm": [], "cold": []}
    times: list[float] = []
    for k in range(len(data["times"])):
        x, m, Y = data["cur_uav_state"][k], data["cur_target_mean"][k], data["cur_target_information"][k]
        inst = PlanningInstance(x, m, Y)
        inst = PlanningInstance(x, m, Y, backend.normalization(inst))
        gain = float(data["cur_J_hold"][k] - data["cur_J_ref"][k])
        starts = {"warm": shift_plan(data["prev_ref_plan"][k]), "cold": problem.hold_plan(x)}
        for kind, start in starts.items():
            start = np.clip(start, problem.control_lower, problem.control_upper)
            t0 = time.perf_counter()
            sol = backend.solve(inst, WarmStart(start))
            times.append(time.perf_counter() - t0)
            plan = sol.plan if (sol.success and np.all(np.isfinite(sol.plan))) else start   # as the controller flies
            plan = np.clip(plan, problem.control_lower, problem.control_upper)
            J = pr.raw_objective(problem, x, plan, m, Y)
            out[kind].append((float(data["cur_J_hold"][k]) - J) / gain if gain > 0 else 1.0)
    return {"warm_median": float(np.median(out["warm"])), "warm_min": float(np.min(out["warm"])),
            "cold_median": float(np.median(out["cold"])), "cold_min": float(np.min(out["cold"])),
            "warm": out["warm"], "cold": out["cold"], "instances": int(len(data["times"]))}


# ------------------------------------------------------------------ closed-loop quality
def run_metrics(res) -> dict[str, Any]:
    """Final entropy, final pairwise LOS angles (deg), time-averaged position RMSE (m) of one run."""
    from ...estimation.metrics import position_error
    from ...estimation.geometry import los_angle

    tpos = res["target_state"][-1][[0, 2]]
    uav = res["uav_state"][-1][:, :2]
    n = uav.shape[0]
    los = [math.degrees(float(los_angle(uav[i], uav[j], tpos))) for i in range(n) for j in range(i + 1, n)]
    err = position_error(res["target_state"], res["target_estimate"])
    return {"final_entropy": float(res["entropy"][-1]), "final_los_deg": los,
            "rmse_m": float(np.sqrt(np.mean(err ** 2))), "failures": int(np.sum(~res["solver_success"]))}


def quality(scenario, settings: list[str], seeds: int, duration: float, echo=print,
            cache: Path | None = None) -> dict[str, Any]:
    """Paired-seed closed loops of every setting and of converged ipopt, and their differences.

    cache : directory where every run's metrics are kept (one JSON file per scenario, setting,
        seed and duration); a run found there is not flown again.
    """
    from ..closed_loop.runner import run_closed_loop
    from ..closed_loop.runner import build_controller

    runs: dict[str, list[dict]] = {}
    order = [REFERENCE] + [s for s in settings if s != REFERENCE]
    scenarios = {setting: setting_scenario(scenario, setting) for setting in order}
    controllers: dict[str, Any] = {}
    for seed in range(seeds):                 # paired: every setting flies seed k before any flies k + 1
        for setting in order:
            path = None
            if cache is not None:
                slug = "".join(ch if ch.isalnum() or ch in "-_.=" else "_" for ch in setting)
                path = cache / f"{scenario.name}_{slug}_seed{seed}_{duration:g}s.json"
            if path is not None and path.exists():
                runs.setdefault(setting, []).append(json.loads(path.read_text()))
                continue
            if setting not in controllers:
                controllers[setting] = build_controller(scenarios[setting])
            t0 = time.perf_counter()
            res = run_closed_loop(scenarios[setting], controllers[setting], seed=seed, duration=duration,
                                  progress=False)
            metrics = run_metrics(res)
            runs.setdefault(setting, []).append(metrics)
            if path is not None:
                path.parent.mkdir(parents=True, exist_ok=True)
                path.write_text(json.dumps(metrics))
            echo(f"    quality {setting:28s} seed {seed}: H {metrics['final_entropy']:.4f}, "
                 f"RMSE {metrics['rmse_m']:.2f} m ({time.perf_counter() - t0:.0f} s)")
    ref = runs[REFERENCE]
    out = {}
    for setting, rr in runs.items():
        dH = float(np.mean([r["final_entropy"] for r in rr]) - np.mean([r["final_entropy"] for r in ref]))
        dlos = float(np.max([np.max(np.abs(np.subtract(r["final_los_deg"], q["final_los_deg"])))
                             for r, q in zip(rr, ref)]))
        rm, rq = np.mean([r["rmse_m"] for r in rr]), np.mean([q["rmse_m"] for q in ref])
        drm = float(rm / rq - 1.0)
        out[setting] = {
            "mean_final_entropy": float(np.mean([r["final_entropy"] for r in rr])),
            "mean_rmse_m": float(rm), "d_entropy_nats": dH, "max_d_los_deg": dlos, "d_rmse_rel": drm,
            "failures": int(sum(r["failures"] for r in rr)),
            "equal_quality": bool(abs(dH) <= QUALITY_LIMITS["entropy_nats"] and dlos <= QUALITY_LIMITS["los_deg"]
                                  and abs(drm) <= QUALITY_LIMITS["rmse_rel"]),
            "runs": rr,
        }
    return {"seeds": seeds, "duration_s": duration, "reference": REFERENCE, "limits": QUALITY_LIMITS,
            "settings": out}


# ------------------------------------------------------------------ the whole bench
# A benchmark's closed-loop step costs at least about 1 ms with an NMPC backend (cruise: 0.01 ms; the
# tables of docs/nmpc.md), a timing record about 2 kB, a run's arrays 500 + 90 n bytes per step.
_SECONDS_PER_STEP, _RECORD_BYTES, _BYTES_PER_STEP, _BYTES_PER_STEP_PER_UAV = 1e-3, 2e3, 500.0, 90.0


def bench_size_estimate(settings: int, uavs: list[int], steps: int, repeat: int, quality_seeds: int = 0,
                        quality_uavs: list[int] | None = None, quality_duration: float = 1500.0,
                        Ts: float = 0.5) -> SizeEstimate:
    """Memory and (a lower bound of the) wall time of a benchmark of ``settings`` settings."""
    timed = float(steps) * repeat * settings * len(uavs)
    quality = float(quality_seeds) * settings * len(quality_uavs or []) * (quality_duration / Ts)
    biggest = max([*uavs, *(quality_uavs or [])] or [1])
    longest = max(steps, quality_duration / Ts if quality_seeds else 0)
    memory = 0.2 + (repeat * settings * len(uavs) * _RECORD_BYTES
                    + longest * (_BYTES_PER_STEP + _BYTES_PER_STEP_PER_UAV * biggest)) / 2**30
    return SizeEstimate(memory_gb=memory, seconds=(timed + quality) * _SECONDS_PER_STEP,
                        basis="steps x repeat x settings x team sizes, and the quality runs, at 1 ms per step",
                        time_words="for a benchmark")


def check_bench_size(settings: int, uavs: list[int], steps: int, repeat: int, quality_seeds: int = 0,
                     quality_uavs: list[int] | None = None, quality_duration: float = 1500.0) -> None:
    """ConfigError (one line) if the benchmark's estimate exceeds a limit of :mod:`uavtrack.core.budget`."""
    problem = Work(where=f"--steps {steps} --repeat {repeat}", what=f"{settings} setting(s) x {len(uavs)} team size(s)",
                   estimate=bench_size_estimate(settings, uavs, steps, repeat, quality_seeds, quality_uavs,
                                                quality_duration),
                   advice="ask for fewer steps, repeats, settings or team sizes").problem()
    if problem:
        raise ConfigError(problem)


def run_bench(backends: list[str], uavs: list[int], steps: int, repeat: int, examples: Path,
              seed: int = 0, codegen: bool = False, echo=print, optimality_dir: Path | None = None,
              quality_uavs: list[int] | None = None, quality_seeds: int = 0, quality_duration: float = 1500.0,
              quality_cache: Path | None = None, events: bool = False) -> dict:
    """Timing (interleaved, repeated), optional events, optimality and closed-loop quality; JSON-ready."""
    from ..config.scenario import load_scenario

    if codegen:
        backends = [_with_option(b, "codegen", True) for b in backends]
    _check_settings(backends, uavs + list(quality_uavs or []))
    check_bench_size(len(backends), uavs, steps, repeat, quality_seeds, quality_uavs, quality_duration)
    if events and steps < 5 * EVENT_WINDOW:
        raise ConfigError(f"--events needs --steps >= {5 * EVENT_WINDOW}, got {steps}")
    scenarios = {n: load_scenario(examples / _SCENARIOS[n]) for n in sorted(set(uavs) | set(quality_uavs or []))}
    raw: dict[str, list[dict]] = {}
    series: dict[str, dict] = {}
    width = max(map(len, backends), default=0)
    for r in range(repeat):
        for n in uavs:
            for b in backends:
                rec = time_setting(scenarios[n], b, steps, seed, series=series.setdefault(f"{b}/{n}", {}))
                series[f"{b}/{n}"].pop("result", None)
                raw.setdefault(f"{b}/{n}", []).append(rec)
                echo(f"  [{r + 1}/{repeat}] {b:{width}s} {n:3d} UAVs: median {rec['step_median_ms']:7.3f} ms, "
                     f"p99 {rec['step_p99_ms']:7.3f} ms, max {rec['step_max_ms']:7.3f} ms (first "
                     f"{rec['step_first_ms']:.3f}), call cpu {rec['step_cpu_median_ms']:7.3f} ms, "
                     f"loop cpu {rec['cpu_per_step_ms']:7.3f} ms/step, "
                     f"{rec['iterations_median']:.0f} it, {rec['failures']} failures, {rec['qp_cap_hits']} at the QP cap")
    summary = {key: {k: float(np.median([rc[k] for rc in recs])) for k in recs[0]} for key, recs in raw.items()}
    pooled = {key: {"wall": step_statistics(np.concatenate(s_["wall"])),
                    "cpu": step_statistics(np.concatenate(s_["cpu"])) if any(len(c) for c in s_["cpu"]) else None,
                    "runs": len(s_["wall"]), "qp_cap_hits": int(sum(rc["qp_cap_hits"] for rc in raw[key])),
                    "fallbacks": int(sum(rc["fallbacks"] for rc in raw[key]))}
              for key, s_ in series.items()}
    result: dict[str, Any] = {"steps": steps, "repeat": repeat, "seed": seed, "backends": backends, "uavs": uavs,
                              "median_over_repeats": summary, "whole_runs": pooled, "runs": raw}
    if events:
        result["events"] = {}
        for n in uavs:
            for b in backends:
                e = time_events(scenarios[n], b, steps, seed)
                result["events"][f"{b}/{n}"] = e
                worst = max(e["events"].values(), key=lambda v: v["window_max_over_median"])
                echo(f"  events {b:{width}s} {n:3d} UAVs: median {e['whole_run']['median_ms']:.3f} ms; "
                     + ", ".join(f"{name} {v['window_max_ms']:.3f} ms" for name, v in e["events"].items())
                     + f" (worst {worst['window_max_over_median']:.1f} x median, wall time)")
    if optimality_dir is not None:
        result["optimality"] = {}
        for n in uavs:
            path = instances_path(optimality_dir, n)
            if not path.exists():
                echo(f"  optimality: no stored instances for {n} UAVs ({path}); skipped")
                continue
            for b in backends:
                o = optimality(scenarios[n], b, path)
                result["optimality"][f"{b}/{n}"] = o
                echo(f"  optimality {b:{width}s} {n:2d} UAVs: warm {100 * o['warm_median']:8.3f} % "
                     f"(min {100 * o['warm_min']:.3f} %), cold {100 * o['cold_median']:8.3f} %")
    if quality_seeds > 0:
        result["quality"] = {}
        for n in quality_uavs or []:
            echo(f"  closed-loop quality, {n} UAVs, {quality_seeds} seeds x {quality_duration:g} s")
            q = quality(scenarios[n], backends, quality_seeds, quality_duration, echo=echo, cache=quality_cache)
            result["quality"][str(n)] = q
    result["machine"] = _machine()
    return result


def announce_compiles(backends: list[str], uavs: list[int], examples: Path, codegen: bool = False,
                      echo=print) -> float:
    """Say what the bench will compile (what the cache lacks) and roughly how long it takes; returns
    the estimate (s). Nothing is compiled."""
    from ..config.scenario import load_scenario
    from .cache import announce, planned_builds

    if codegen:
        backends = [_with_option(b, "codegen", True) for b in backends]
    builds: list[tuple[str, str]] = []
    for n in uavs:
        base = load_scenario(examples / _SCENARIOS[n])
        for b in backends:
            for item in planned_builds(setting_scenario(base, b)):
                if item not in builds:
                    builds.append(item)
    if not builds:
        echo("  nothing to compile: the compiled-code cache holds every library needed")
        return 0.0
    return announce(builds, echo)


def _with_option(setting: str, key: str, value) -> str:
    name, options = parse_setting(setting)
    if key in options:
        return setting
    try:
        from ...ocp.backends import available_backends, backend_class
        from ...ocp.backends.casadi.rti import RTIBackend
        from ...ocp.backends.casadi.solvers import CasadiNLPBackend
        if name not in available_backends() or not issubclass(backend_class(name), (CasadiNLPBackend, RTIBackend)):
            return setting
    except ConfigError:
        return setting
    return f"{setting}:{key}={json.dumps(value)}"


def _machine() -> dict:
    import platform

    import casadi
    try:
        load = os.getloadavg()
    except OSError:
        load = None
    return {"cpu_count": os.cpu_count(), "platform": platform.platform(), "python": platform.python_version(),
            "casadi": getattr(casadi, "__version__", None), "loadavg_at_end": load}


def merge_results(parts: list[dict]) -> dict:
    """Several bench results (e.g. one per group of team sizes) as one, for the tables and the figure."""
    out: dict[str, Any] = {"uavs": [], "backends": [], "median_over_repeats": {}, "optimality": {}, "quality": {}}
    for part in parts:
        out["uavs"] += [n for n in part["uavs"] if n not in out["uavs"]]
        out["backends"] += [b for b in part["backends"] if b not in out["backends"]]
        for key in ("median_over_repeats", "optimality", "quality"):
            out[key].update(part.get(key, {}))
    out["uavs"].sort()
    return out


# ------------------------------------------------------------------ figure
def draw_front(result: dict, path: Path) -> Path:
    """The optimality-runtime front: ms per step (median of the controller call) against the
    missed share of the achievable gain (warm start, median over the stored instances), one
    panel per team size; each backend's settings joined by a line, the front of the settings
    that no other beats in both (:func:`~uavtrack.sim.report.content.pareto_front`) drawn as a
    staircase. Lower left is better."""
    from matplotlib.ticker import NullFormatter

    from ..report.content import missed_share, pareto_front
    from ..report.style import colors, new_figure, save_figure, styled

    uavs = result["uavs"]
    opt = result.get("optimality", {})
    settings = result["backends"]
    # Wall time: the CPU time of the call leaves out a solve in a solver process (fatrop's default).
    key = "step_median_ms"
    xlabel = "ms per step (median wall time of the controller call)"
    backends = list(dict.fromkeys(parse_setting(s)[0] for s in settings))
    palette = dict(zip(backends, colors(len(backends))))
    markers = dict(zip(backends, "osD^vP*Xhp<>"))

    @styled
    def draw():
        fig = new_figure(max(7.0, 4.6 * len(uavs)), 4.8)
        axes = fig.subplots(1, len(uavs), squeeze=False)[0]
        for ax, n in zip(axes, uavs):
            points = []
            for s in settings:
                t, o = result["median_over_repeats"].get(f"{s}/{n}"), opt.get(f"{s}/{n}")
                if t is not None and o is not None:
                    points.append((s, parse_setting(s)[0], float(t[key]), missed_share(o["warm_median"])))
            for b in backends:
                mine = sorted((p for p in points if p[1] == b), key=lambda p: p[2])
                if mine:
                    ax.plot([p[2] for p in mine], [p[3] for p in mine], color=palette[b], lw=1.0, alpha=0.7,
                            marker=markers[b], ms=7, label=b)
                    for p in mine:
                        opts = p[0].partition(":")[2]
                        default = "1 iteration (default)" if b == "rti" else "converged"
                        ax.annotate(opts.replace("iterations=", "it ") or default, (p[2], p[3]),
                                    textcoords="offset points", xytext=(5, 4), fontsize="x-small")
            if points:
                front = pareto_front(np.array([p[2] for p in points]), np.array([p[3] for p in points]))
                fx = [points[i][2] for i in front]
                fy = [points[i][3] for i in front]
                ax.step(fx, fy, where="post", color="0.3", lw=1.2, ls="--", zorder=1, label="front")
            ax.set_xscale("log")
            ax.set_yscale("log")
            ax.xaxis.set_minor_formatter(NullFormatter())
            ax.set_xlabel(xlabel)
            ax.set_title(f"{n} UAVs")
        axes[0].set_ylabel("missed share of the achievable gain\n(warm start, median; 1: none gained)")
        handles, labels = [], []
        for ax in axes:
            for h, lab in zip(*ax.get_legend_handles_labels()):
                if lab not in labels:
                    handles.append(h)
                    labels.append(lab)
        fig.legend(handles, labels, loc="outside lower center", ncol=min(6, max(1, len(labels))), frameon=False)
        fig.suptitle("Optimality against runtime of the NMPC backends (lower left is better)")
        return fig

    path.parent.mkdir(parents=True, exist_ok=True)
    return save_figure(draw(), path)


# ------------------------------------------------------------------ command line
def setting_width(result: dict) -> int:
    """Width of the tables' setting column: the longest setting name (at least that of the heading)."""
    names = [k.rsplit("/", 1)[0] for k in (*result.get("median_over_repeats", {}), *result.get("optimality", {}))]
    names += [s for q in result.get("quality", {}).values() for s in q.get("settings", {})]
    return max([len("setting"), *map(len, names)])


def _print_tables(result: dict) -> None:
    w = setting_width(result)
    print(f"{'setting':{w}s} {'UAVs':>4s} {'median ms':>10s} {'p95 ms':>9s} {'call cpu':>9s} {'loop cpu':>9s} "
          f"{'iter':>5s} {'fail':>5s} {'objective':>11s} {'run s':>7s}")
    for key, s in result["median_over_repeats"].items():
        b, n = key.rsplit("/", 1)
        print(f"{b:{w}s} {n:>4s} {s['step_median_ms']:10.3f} {s['step_p95_ms']:9.3f} "
              f"{s.get('step_cpu_median_ms', float('nan')):9.3f} {s['cpu_per_step_ms']:9.3f} "
              f"{s['iterations_median']:5.0f} {s['failures']:5.0f} {s['objective_median']:11.4g} {s['run_wall_s']:7.2f}")
    if result.get("whole_runs"):
        print("\nworst case over whole runs (all repeats pooled, cold starts included), per controller call: "
              "wall time, and CPU time (which leaves out waiting for a core on a shared machine)")
        print(f"{'setting':{w}s} {'UAVs':>4s} {'clock':>5s} {'steps':>6s} {'median ms':>10s} {'p99 ms':>9s} "
              f"{'max ms':>9s} {'p99/med':>8s} {'max/med':>8s} {'first ms':>9s} {'QP cap':>7s}")
        for key, p in result["whole_runs"].items():
            b, n = key.rsplit("/", 1)
            for clock in ("wall", "cpu"):
                v = p.get(clock)
                if v:
                    print(f"{b:{w}s} {n:>4s} {clock:>5s} {v['steps']:6d} {v['median_ms']:10.3f} {v['p99_ms']:9.3f} "
                          f"{v['max_ms']:9.3f} {v['p99_over_median']:8.2f} {v['max_over_median']:8.2f} "
                          f"{v['first_ms']:9.3f} {p['qp_cap_hits']:7d}")
    if result.get("events"):
        names = list(next(iter(result["events"].values()))["events"])
        print(f"\nevents: longest controller call of the {EVENT_WINDOW} steps from each event, ms (x the run's median)")
        print(f"{'setting':{w}s} {'UAVs':>4s} {'clock':>5s} {'median ms':>10s} " + " ".join(f"{nm:>19s}" for nm in names))
        for key, e in result["events"].items():
            b, n = key.rsplit("/", 1)
            for clock, label, whole in (("wall", "", e["whole_run"]), ("cpu", "cpu_", e.get("whole_run_cpu"))):
                if not whole:
                    continue
                cells = " ".join(f"{v[label + 'window_max_ms']:10.3f} ({v[label + 'window_max_over_median']:5.1f}x)"
                                 for v in e["events"].values())
                print(f"{b:{w}s} {n:>4s} {clock:>5s} {whole['median_ms']:10.3f} {cells}")
    if result.get("optimality"):
        print(f"\n{'setting':{w}s} {'UAVs':>4s} {'warm %':>10s} {'warm min %':>11s} {'cold %':>10s}")
        for key, o in result["optimality"].items():
            b, n = key.rsplit("/", 1)
            print(f"{b:{w}s} {n:>4s} {100 * o['warm_median']:10.4f} {100 * o['warm_min']:11.4f} "
                  f"{100 * o['cold_median']:10.4f}")
    for n, q in result.get("quality", {}).items():
        print(f"\nclosed-loop quality, {n} UAVs, {q['seeds']} seeds x {q['duration_s']:g} s, against {q['reference']}:")
        print(f"{'setting':{w}s} {'H end':>8s} {'dH nats':>9s} {'dLOS deg':>9s} {'RMSE m':>8s} {'dRMSE':>7s} "
              f"{'fail':>5s} {'equal':>6s}")
        for s, v in q["settings"].items():
            print(f"{s:{w}s} {v['mean_final_entropy']:8.4f} {v['d_entropy_nats']:+9.4f} {v['max_d_los_deg']:9.3f} "
                  f"{v['mean_rmse_m']:8.2f} {100 * v['d_rmse_rel']:+6.1f}% {v['failures']:5d} "
                  f"{'yes' if v['equal_quality'] else 'no':>6s}")


def _cmd_bench(args: argparse.Namespace) -> int:
    from .main import UserError

    if args.figure_from:
        parts = []
        for name in args.figure_from.split(","):
            src = Path(name.strip())
            if not src.is_file():
                raise UserError(f"--figure-from {src}: no such file")
            parts.append(json.loads(src.read_text()))
        result = merge_results(parts)
        _print_tables(result)
        if args.figure:
            print(f"figure written to {draw_front(result, Path(args.figure))}")
        return 0
    backends = [b.strip() for b in args.backends.split(",") if b.strip()]
    uavs = _int_list(args.uavs, "uavs")
    quality_uavs = _int_list(args.quality_uavs, "quality-uavs") if args.quality_uavs else []
    if args.steps < 1:
        raise UserError(f"--steps {args.steps}: must be >= 1")
    if args.repeat < 1:
        raise UserError(f"--repeat {args.repeat}: must be >= 1")
    if args.quality_seeds < 0 or not (args.quality_duration > 0):
        raise UserError("--quality-seeds must be >= 0 and --quality-duration > 0")
    if args.out is not None and not args.out.strip():
        raise UserError('--out "": give the name of the results file')
    out = Path(args.out) if args.out else None
    if out is not None and out.exists() and not args.force:
        raise UserError(f"{out}: already exists; use --force to overwrite it, or choose another --out")
    if out is not None:   # checked now, not after the benchmark
        home = next(d for d in (out.parent.absolute(), *out.parent.absolute().parents) if d.exists())
        why = "it is a directory" if out.is_dir() else None
        if why is None and (not home.is_dir() or not os.access(home, os.W_OK | os.X_OK)):
            why = f"{home} is not a writable directory"
        if why:
            raise UserError(f"--out {out}: cannot be written, {why}; choose another file")
        probe_writable(home, "the benchmark results")   # a file can really be made there (not /proc)
    examples = Path(args.examples)
    if not examples.is_dir():
        raise UserError(f"--examples {examples}: not a directory")
    check_bench_size(len(backends), uavs, args.steps, args.repeat, args.quality_seeds, quality_uavs,
                     args.quality_duration)
    _check_settings(backends, uavs + quality_uavs)
    if args.events and args.steps < 5 * EVENT_WINDOW:
        raise UserError(f"--events needs --steps >= {5 * EVENT_WINDOW}, got {args.steps}")
    print(f"uavtrack bench: {args.steps} steps, {args.repeat} repeat(s), settings {', '.join(backends)}, "
          f"UAVs {', '.join(map(str, uavs))}{', with events' if args.events else ''}")
    announce_compiles(backends, sorted(set(uavs) | set(quality_uavs)), examples, codegen=args.codegen)
    result = run_bench(backends, uavs, args.steps, args.repeat, examples, seed=args.seed, codegen=args.codegen,
                       events=args.events,
                       optimality_dir=Path(args.instances) if args.optimality else None,
                       quality_uavs=quality_uavs, quality_seeds=args.quality_seeds,
                       quality_duration=args.quality_duration,
                       quality_cache=Path(args.quality_cache) if args.quality_cache else None)
    _print_tables(result)
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_json(out, result)
        print(f"results written to {out}")
    if args.figure:
        if not result.get("optimality"):
            raise UserError("--figure needs --optimality (the front's vertical axis)")
        print(f"figure written to {draw_front(result, Path(args.figure))}")
    return 0


def add_parser(subparsers) -> None:
    p = subparsers.add_parser("bench", help="time the NMPC backends per closed-loop step; draw the front",
                              description="Fly the example scenarios for --steps sample times with each "
                                          "backend setting and report the per-step controller time, iterations "
                                          "and failures; optionally the optimality on stored instances and the "
                                          "optimality-runtime front.")
    p.add_argument("--backends", default=DEFAULT_BACKENDS,
                   help=f"comma-separated settings name[:key=value...] (default: {DEFAULT_BACKENDS}, which compiles "
                        "in seconds; ipopt, sqpmethod and fatrop compile their NLP on first use, for minutes)")
    p.add_argument("--uavs", default=DEFAULT_UAVS,
                   help=f"comma-separated team sizes ({','.join(map(str, _SCENARIOS))}; default: {DEFAULT_UAVS})")
    p.add_argument("--steps", type=int, default=DEFAULT_STEPS,
                   help=f"closed-loop steps per timing run (default: {DEFAULT_STEPS})")
    p.add_argument("--events", action="store_true",
                   help="also time the steps after a sensor dropout, an outlier, a target manoeuvre and the cold "
                        f"start (needs --steps >= {5 * EVENT_WINDOW})")
    p.add_argument("--repeat", type=int, default=1, help="interleaved repetitions; medians are reported")
    p.add_argument("--seed", type=int, default=0, help="scenario seed of the timing runs (default: 0)")
    p.add_argument("--examples", default=str(examples_dir()), help="directory with the example scenarios")
    p.add_argument("--codegen", action="store_true",
                   help="set codegen = true explicitly for the CasADi backends (it is their default)")
    p.add_argument("--optimality", action="store_true", help="also solve the stored instances (--instances)")
    p.add_argument("--instances", default=str(_ROOT / "benchmarks" / "instances"),
                   help="directory of the stored instances (benchmarks/make_instances.py)")
    p.add_argument("--quality-seeds", type=int, default=0, help="paired seeds of the closed-loop quality runs")
    p.add_argument("--quality-uavs", default="", help="team sizes of the quality runs (e.g. 2,3)")
    p.add_argument("--quality-duration", type=float, default=1500.0, help="s per quality run (default: 1500)")
    p.add_argument("--quality-cache", help="directory keeping every quality run's metrics (reused when found)")
    p.add_argument("--figure", help="draw the front into this PNG (needs --optimality)")
    p.add_argument("--figure-from", help="redraw the tables and --figure from saved JSON results (comma-separated)")
    p.add_argument("--out", help="write the figures as JSON to this file")
    p.add_argument("--force", action="store_true", help="overwrite --out if it exists")
    p.set_defaults(func=_cmd_bench)
