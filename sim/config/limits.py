"""Bounds of what a run may ask for: sizes and magnitudes that the arithmetic and the machine can hold.

The declared tables check each value on its own; these limits are the rules that keep a valid
looking scenario from overflowing, exhausting memory or integrating unstably. Each is one
constant here, used by the loader (a scenario beyond it is refused with one line) and, for
positions, by the runner's watch of the plant.

* :data:`MAX_STEPS`: sample times per run (``duration / Ts``); the result arrays take about
  ``500 + 90 n`` bytes per step, so 1e6 steps of 5 UAVs are about 1 GB in memory.
* :data:`MAX_POSITION`: m, largest coordinate of a starting position (10 000 km: the flat sea of
  the paper's model is meaningless far beyond); the plant watch stops a run whose UAV or target
  gets beyond :data:`WATCH_POSITION`.
* :data:`MAX_PROCESS_NOISE_Q`: (m/s^2)^2, largest target process-noise intensity (a standard
  deviation of 1000 m/s^2 per axis).
* :data:`MAX_PRIOR_VARIANCE`, :data:`MIN_PRIOR_VARIANCE`: (m, m/s)^2, range of the prior
  covariance's entries and diagonal (standard deviations from 1e-6 to 1e4 m or m/s). Below, the
  information matrix ``P0^-1`` and its determinant stop being representable; above, a prior mean
  drawn 100 km or more from the target makes the filter's linearization lose it (measured on the
  paper's geometry: 1e8 tracks, 1e10 and 1e12 end 2e6 and 1e8 m off; docs/reliability.md).
* :func:`lag_ratio_problem`: the Euler step of a first-order lag, ``x+ = x + Ts / tau (u - x)``,
  multiplies the error ``x - u`` by ``1 - Ts / tau``: ``Ts = tau`` (the paper's 0.5 s) is
  deadbeat, beyond it the step overshoots, beyond ``2`` it diverges. A lag with
  ``Ts / tau > 1`` is refused.
* :func:`planner_size_problems`: the size and time estimates of the chosen planner's builds,
  each offered by the planner or backend that allocates (``Backend.size_estimate``, the
  deadline planner's), held to the limits of :mod:`uavtrack.core.budget` (memory
  ``UAVTRACK_MAX_NLP_GB``, build time ``UAVTRACK_MAX_BUILD_S``).
"""
from __future__ import annotations

import re

MAX_STEPS = 1_000_000
MAX_POSITION = 1e7
WATCH_POSITION = 1e8
MAX_PROCESS_NOISE_Q = 1e6
MAX_PRIOR_VARIANCE = 1e8
MIN_PRIOR_VARIANCE = 1e-12
MAX_LAG_RATIO = 1.0

NAME_MAX_LENGTH = 100
_NAME_FORBIDDEN = re.compile(r"[/\\\x00-\x1f\x7f-\x9f]")


def name_problem(name: str) -> str | None:
    """Why ``name`` cannot name a scenario (it becomes a directory name), or None if it can."""
    if len(name) > NAME_MAX_LENGTH:
        return f"is {len(name)} characters long; at most {NAME_MAX_LENGTH} are allowed"
    bad = _NAME_FORBIDDEN.search(name)
    if bad:
        return (f"contains {bad.group()!r}; a scenario name becomes a directory name and may not hold "
                "path separators (/ \\), NUL or other control characters")
    if name.strip(".") == "" or name != name.strip():
        return "must not be '.', '..' or start or end with white space"
    return None


def lag_ratio_problem(field: str, tau: float, Ts: float) -> str | None:
    """Why a lag of time constant ``tau`` (s) cannot be stepped at ``Ts`` (s) by eq. (3), or None."""
    if Ts / tau <= MAX_LAG_RATIO:
        return None
    return (f"{field} = {tau!r}: Ts / {field} = {Ts:g} / {tau:g} = {Ts / tau:.3g} > 1; the Euler step of eq. (3) "
            f"overshoots for Ts / tau > 1 and diverges beyond 2, so {field} must be >= Ts = {Ts:g} s")


MAX_SEED = 2**63 - 1


def seed_problem(seed) -> str | None:
    """Why ``seed`` cannot seed a run (not an integer, or outside 0 .. 2**63 - 1), or None."""
    import numpy as np

    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        return f"seed = {seed!r}: must be an integer from 0 to {MAX_SEED} (got a {type(seed).__name__})"
    if not 0 <= int(seed) <= MAX_SEED:
        return f"seed = {seed!r}: must be an integer from 0 to {MAX_SEED}"
    return None


def steps_problem(duration: float, Ts: float) -> str | None:
    """Why ``duration / Ts`` sample times are too many (the text after ``duration = ...:``), or None."""
    steps = duration / Ts
    if steps <= MAX_STEPS:
        return None
    return (f"gives {steps:.3g} sample times of Ts = {Ts:g} s; at most {MAX_STEPS} are allowed "
            f"(duration <= {MAX_STEPS * Ts:g} s)")


# ------------------------------------------------------- rules between tables
def limits_problems(run, fleet, uav_tables, source: str = "") -> list[str]:
    """Problem lines of a parsed scenario's run table, fleet and ``[[uav]]`` tables (raw dicts).

    The lag rule (:func:`lag_ratio_problem`) for ``tau_v`` and ``tau_w`` of ``[fleet]`` and of
    every ``[[uav]]`` that sets its own; a scenario named after its file whose stem cannot be a name.
    """
    from pathlib import Path

    lines: list[str] = []
    if run is None:
        return lines
    if fleet is not None:
        for key in ("tau_v", "tau_w"):
            problem = lag_ratio_problem(key, getattr(fleet, key), run.Ts)
            if problem:
                lines.append(f"[fleet] {problem}")
    for i, entry in enumerate(uav_tables or ()):
        for key in ("tau_v", "tau_w"):
            value = entry.get(key) if isinstance(entry, dict) else None
            if isinstance(value, (int, float)) and not isinstance(value, bool) and value > 0:
                problem = lag_ratio_problem(key, float(value), run.Ts)
                if problem:
                    lines.append(f"[uav.{i + 1}] {problem}")
    if run.name is None and source:
        stem = Path(source).stem
        problem = name_problem(stem)
        if problem:
            lines.append(f"the scenario is named after its file, {stem!r}, which {problem}; "
                         "give it a name = \"...\" of its own")
    return lines


def planner_size_problems(controller: str, planner_tables, n_uavs: int) -> list[str]:
    """One line per build of ``controller`` whose estimate exceeds a limit (the planner or backend that
    allocates gives the estimate: its factory's ``size_estimate(tables, n_uavs)``)."""
    from ..planners.registry import controller_entry

    estimate = getattr(controller_entry(controller).factory, "size_estimate", None)
    if estimate is None or n_uavs < 1:
        return []
    return [line for work in estimate(planner_tables, n_uavs) if (line := work.problem()) is not None]
