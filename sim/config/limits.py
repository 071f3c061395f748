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
  covariance's entries and diagonal (standard deviations from 1e-6 to 1e6 m or m/s), so that
  the information matrix ``P0^-1`` and its determinant stay representable.
* :func:`lag_ratio_problem`: the Euler step of a first-order lag, ``x+ = x + Ts / tau (u - x)``,
  multiplies the error ``x - u`` by ``1 - Ts / tau``: ``Ts = tau`` (the paper's 0.5 s) is
  deadbeat, beyond it the step overshoots, beyond ``2`` it diverges. A lag with
  ``Ts / tau > 1`` is refused.
* :func:`nlp_build_estimate`: memory and time to build a CasADi NLP of the NMPC (exact Hessian)
  from ``horizon x stage_span x n``, fitted to measured builds (the constants below). Above
  :func:`nlp_memory_limit_gb` (default :data:`DEFAULT_NLP_MEMORY_GB`, environment variable
  :data:`NLP_MEMORY_ENV`) the scenario is refused before anything is built.
"""
from __future__ import annotations

import math
import os
import re

MAX_STEPS = 1_000_000
MAX_POSITION = 1e7
WATCH_POSITION = 1e8
MAX_PROCESS_NOISE_Q = 1e6
MAX_PRIOR_VARIANCE = 1e12
MIN_PRIOR_VARIANCE = 1e-12
MAX_LAG_RATIO = 1.0

NAME_MAX_LENGTH = 100
_NAME_FORBIDDEN = re.compile(r"[/\\\x00-\x1f\x7f-\x9f]")

DEFAULT_NLP_MEMORY_GB = 4.0
NLP_MEMORY_ENV = "UAVTRACK_MAX_NLP_GB"

# Fit of the NLP build (CasADi, exact Hessian) to 19 measured sizes, 1-10 UAVs, horizon 9-144,
# stage_span 1-32: expression nodes of the Hessian of the Lagrangian
#   nodes = S (a + b n) span / (span + c),   S = horizon * stage_span,
# peak memory 100 MB + 130 B per node, build time 0.1 s per sample plus 8 us per node.
_NODES_A, _NODES_B, _NODES_C = 11829.0, 10297.0, 3.43
_BYTES_PER_NODE = 130.0
_BASE_MEMORY_GB = 0.1
_SECONDS_PER_SAMPLE, _SECONDS_PER_NODE = 0.1, 8e-6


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


def nlp_build_estimate(n_uavs: int, horizon: int, stage_span: int) -> tuple[float, float]:
    """(memory in GB, time in s) to build the NMPC's CasADi NLP with its exact Hessian (a fit, +-30 %)."""
    samples = horizon * stage_span
    nodes = samples * (_NODES_A + _NODES_B * n_uavs) * stage_span / (stage_span + _NODES_C)
    memory = _BASE_MEMORY_GB + nodes * _BYTES_PER_NODE / 2**30
    seconds = samples * _SECONDS_PER_SAMPLE + nodes * _SECONDS_PER_NODE
    return memory, seconds


def nlp_memory_limit_gb() -> float:
    """The largest estimated NLP build memory accepted (GB): $UAVTRACK_MAX_NLP_GB, default 4."""
    text = os.environ.get(NLP_MEMORY_ENV, "").strip()
    if not text:
        return DEFAULT_NLP_MEMORY_GB
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value > 0):
        return DEFAULT_NLP_MEMORY_GB
    return value


def nlp_size_problem(n_uavs: int, horizon: int, stage_span: int) -> str | None:
    """Why an NMPC of this size cannot be built here (one line naming the limit), or None."""
    memory, seconds = nlp_build_estimate(n_uavs, horizon, stage_span)
    limit = nlp_memory_limit_gb()
    if memory <= limit:
        return None
    took = f"{seconds / 3600:.1f} h" if seconds >= 3600 else f"{seconds / 60:.0f} min" if seconds >= 120 \
        else f"{seconds:.0f} s"
    return (f"[nmpc] horizon = {horizon}, stage_span = {stage_span}: with {n_uavs} UAV(s) building the NLP would "
            f"take about {memory:.1f} GB of memory and {took} (estimated from horizon x stage_span x n); the limit "
            f"is {limit:g} GB: shorten the look-ahead, or raise the limit with the environment variable "
            f"{NLP_MEMORY_ENV}=<GB>")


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

    lines = []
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
    """The NLP size rule (:func:`nlp_size_problem`) for a controller that builds a CasADi NLP."""
    from ...ocp.backends import available_backends, backend_class
    from ...ocp.backends.casadi.solvers import CasadiNLPBackend
    from ...ocp.problem import NMPCSettings
    from ..planners.registry import controller_entry

    entry = controller_entry(controller)
    if entry.section != "nmpc" or controller not in available_backends() \
            or not issubclass(backend_class(controller), CasadiNLPBackend) or n_uavs < 1:
        return []
    settings = planner_tables.get("nmpc") or NMPCSettings()
    problem = nlp_size_problem(n_uavs, settings.horizon, settings.stage_span)
    return [problem] if problem else []
