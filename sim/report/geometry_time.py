"""How fast a campaign's planners open the geometry, against the kinematic optimum; and the deadline criterion.

**Time to the geometry.** A run reaches ``g`` deg at the first sample time at which the equivalent
line-of-sight separation seen from the true target (:func:`~uavtrack.ocp.min_time.equivalent_separation_deg`;
for two UAVs the angle between their lines of sight, folded into [0, 90] deg) reaches ``g``
(:data:`GEOMETRY_GOALS_DEG`: 89 and 90 deg; 90 counts as 89.99 deg, :data:`~uavtrack.ocp.min_time.SAMPLED_PEAK_DEG`).
The optimum is the least time of :class:`~uavtrack.ocp.min_time.MinTimeGeometry` from the
scenario's initial UAV states against the ship's noise-free constant-velocity track (the runs'
ship follows a noisy track, so a run can beat it by a few seconds). The summary gives, per
controller, the spread over seeds (:func:`~uavtrack.sim.report.time_to_accuracy.spread`) and the
median over the optimum.

**The deadline criterion.** When the campaign's scenario has a ``[deadline]`` table with an accuracy
``eps`` (m) and a deadline ``T`` (s), every controller's runs are scored on it: the time to
``sigma_p <= eps`` and the share of the samples of ``[T, T + hold]`` with ``sigma_p <= eps``
(:func:`~uavtrack.ocp.deadline.hold_fraction`).
"""
from __future__ import annotations

from typing import Any, Mapping, Sequence

import numpy as np

from ...ocp.deadline import hold_fraction
from ...ocp.min_time import MinTimeGeometry, constant_velocity_track, time_to_separation
from .time_to_accuracy import position_sigma, spread, time_to_accuracy

GEOMETRY_GOALS_DEG: tuple[float, ...] = (89.0, 90.0)


def geometry_key(goal: float) -> str:
    """The runs.csv column of the time to a geometry goal, e.g. ``time_to_89deg_s``."""
    return f"time_to_{goal:g}deg_s"


def geometry_row(t: np.ndarray, uav_state: np.ndarray, target_state: np.ndarray) -> dict[str, float | None]:
    """One run's times (s) to every goal of :data:`GEOMETRY_GOALS_DEG` (None: never); empty for one UAV."""
    uav = np.asarray(uav_state)
    if uav.shape[1] < 2:
        return {}
    tp = np.asarray(target_state)[:, [0, 2]]
    return {geometry_key(g): time_to_separation(t, uav[:, :, :2], tp, g) for g in GEOMETRY_GOALS_DEG}


def geometry_optimum(scenario, duration: float | None = None) -> dict[str, Any]:
    """The least time (s) to every goal from the scenario's start within ``duration`` s (default:
    the scenario's; None: not within it). Solved once per process for the same start and limits."""
    if scenario.n_uavs < 2:
        return {"note": "one UAV: no geometry"}
    steps = scenario.steps if duration is None else int(round(duration / scenario.Ts))
    key = (scenario.initial_uav_state.tobytes(), np.asarray(scenario.target.initial_state, float).tobytes(),
           repr([sorted(p.to_table().items()) for p in scenario.uav_params]), float(scenario.Ts), steps)
    if key not in _OPTIMA:
        _OPTIMA[key] = _solve_optimum(scenario, steps)
    return dict(_OPTIMA[key])


_OPTIMA: dict[tuple, dict[str, Any]] = {}


def _solve_optimum(scenario, steps: int) -> dict[str, Any]:
    solver = MinTimeGeometry(scenario.uav_params, scenario.Ts)
    track = constant_velocity_track(scenario.target.initial_state, scenario.Ts, steps)
    out: dict[str, Any] = {"definition": "least time of ocp.min_time.MinTimeGeometry (eq. 1-3) from the initial "
                                         "UAV states against the ship's noise-free constant-velocity track"}
    for g in GEOMETRY_GOALS_DEG:
        r = solver.solve(scenario.initial_uav_state, track, g)
        out[f"{g:g}"] = {"time_s": r.time_s,
                         "turn_then_straight_s": None if r.turn_then_straight_steps is None
                         else r.turn_then_straight_steps * scenario.Ts}
    return out


def geometry_statistics(rows: Sequence[Mapping[str, Any]], optimum: Mapping[str, Any] | None) -> dict[str, Any]:
    """Per goal: the spread over runs of the time to it and the median over the optimum."""
    out: dict[str, Any] = {}
    for g in GEOMETRY_GOALS_DEG:
        values = [r.get(geometry_key(g)) for r in rows]
        if not rows or geometry_key(g) not in rows[0]:
            continue
        s = spread(values)
        best = (optimum or {}).get(f"{g:g}", {}).get("time_s") if optimum else None
        s["optimum_s"] = best
        s["median_over_optimum"] = (s["median"] / best) if (s["median"] is not None and best) else None
        out[f"{g:g}"] = s
    return out


def deadline_criterion(scenario) -> dict[str, float] | None:
    """``{"accuracy_m", "deadline_s", "hold_s"}`` of a scenario's ``[deadline]`` table, or None."""
    if "deadline" not in getattr(scenario, "sections", {}):
        return None
    s = scenario.sections["deadline"]
    if s.accuracy is None or s.deadline is None:
        return None
    return {"accuracy_m": float(s.accuracy), "deadline_s": float(s.deadline), "hold_s": float(s.hold)}


def deadline_row(t: np.ndarray, covariance: np.ndarray, criterion: Mapping[str, float]) -> dict[str, float | None]:
    """One run's time (s) to the accuracy and its hold fraction (0-1) on the criterion."""
    sigma = position_sigma(covariance)
    return {"time_to_accuracy_eps_s": time_to_accuracy(t, sigma, criterion["accuracy_m"]),
            "hold_fraction": hold_fraction(t, sigma, criterion["accuracy_m"], criterion["deadline_s"],
                                           criterion["hold_s"])}


def deadline_statistics(rows: Sequence[Mapping[str, Any]], criterion: Mapping[str, float]) -> dict[str, Any]:
    """The criterion, the spread of the time to the accuracy, and of the hold fraction (with its mean)."""
    fractions = [r.get("hold_fraction") for r in rows if r.get("hold_fraction") is not None]
    f = np.array(fractions, dtype=float)
    return {**criterion,
            "time_to_accuracy_s": spread([r.get("time_to_accuracy_eps_s") for r in rows]),
            "hold_fraction": {"runs": int(f.size),
                              "mean": float(np.mean(f)) if f.size else None,
                              "median": float(np.median(f)) if f.size else None,
                              "p25": float(np.percentile(f, 25)) if f.size else None,
                              "p75": float(np.percentile(f, 75)) if f.size else None,
                              "min": float(np.min(f)) if f.size else None,
                              "max": float(np.max(f)) if f.size else None,
                              "runs_held_fully": int(np.sum(f >= 1.0))}}


def _s(x) -> str:
    return "never" if x is None else f"{x:.1f} s"


def summary_lines(geometry: Mapping[str, Any], deadline: Mapping[str, Any] | None) -> list[str]:
    """Terminal lines: time to each geometry goal against the optimum; the deadline criterion."""
    lines = []
    for g, s in geometry.items():
        ratio = s.get("median_over_optimum")
        lines.append(f"{f'time to {g} deg':<18}median {_s(s['median'])} (min-max {_s(s['min'])} to {_s(s['max'])}; "
                     f"reached in {s['runs_reached']} of {s['runs']} runs); optimum {_s(s.get('optimum_s'))}"
                     + (f", median {100 * (ratio - 1):+.1f} %" if ratio is not None else ""))
    if deadline:
        t, h = deadline["time_to_accuracy_s"], deadline["hold_fraction"]
        lines.append(f"{'deadline':<18}{deadline['accuracy_m']:g} m by {deadline['deadline_s']:g} s, kept "
                     f"{deadline['hold_s']:g} s: time to it median {_s(t['median'])} (reached in "
                     f"{t['runs_reached']} of {t['runs']} runs)")
        if h["runs"]:
            lines.append(f"{'':<18}hold fraction mean {h['mean']:.2f}, median {h['median']:.2f} "
                         f"(25-75 % {h['p25']:.2f}-{h['p75']:.2f}, min-max {h['min']:.2f}-{h['max']:.2f}); "
                         f"held fully in {h['runs_held_fully']} of {h['runs']} runs")
    return lines
