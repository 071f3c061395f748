"""Fly a recorded run again from its ``meta.json`` and compare the results with the recorded ones.

``meta["scenario"]`` is the scenario as flown (every default filled in, the seed, duration and
controller actually used), so it alone reproduces the run: on the same code and libraries,
:func:`rerun` gives a byte-identical ``results.npz``.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ...core.errors import ConfigError
from .model_loop import build_model_controller, run_model_loop
from .runner import build_controller, run_closed_loop
from ..config.model_scenario import model_scenario_from_dict
from ..config.scenario import Scenario
from ..planners.registry import known_controllers
from ..results.io import npz_bytes
from ..results.model_result import MODEL_RUN_KIND, ModelRunResult
from ..results.run_result import ResultsError, RunResult
from ..results.schema import RESULTS_FILE, TIMING_KEYS

def _run_kind(d: Path) -> str | None:
    """``meta["run_kind"]`` of a run directory (None where it cannot be read: the loader says why)."""
    import json
    try:
        meta = json.loads((d / "meta.json").read_text())
    except (OSError, ValueError):
        return None
    return meta.get("run_kind") if isinstance(meta, dict) else None


# Environment entries whose change can change results (set beside the recorded ones in a report).
_COMPARED_ENVIRONMENT = ("uavtrack", "git_commit", "numpy", "scipy", "casadi", "python", "platform")


@dataclass
class RerunOutcome:
    """What :func:`rerun` found.

    ``identical``: the new ``results.npz`` has the recorded bytes; ``differing``: the arrays
    whose values differ (NaN equal to NaN), or are present in only one of the two;
    ``environment_changes``: (key, recorded, now) for each compared environment entry that
    differs (toolkit version and commit, numpy, scipy, casadi, Python, platform).
    """

    result: RunResult
    identical: bool
    differing: list[str] = field(default_factory=list)
    environment_changes: list[tuple[str, Any, Any]] = field(default_factory=list)


def recorded_scenario(run: RunResult, where: str = "run") -> Scenario:
    """The scenario a run was flown with, from its ``meta.json``; ResultsError (one line) if it cannot
    be rebuilt or its controller was not a registered one."""
    scen = run.meta.get("scenario")
    if not isinstance(scen, dict):
        raise ResultsError(f"{where}: meta.json has no 'scenario'; the run cannot be flown again")
    try:
        scenario = Scenario.from_dict(scen)
    except ConfigError as err:
        raise ResultsError(f"{where}: the recorded scenario is not valid here: {err.problems[0]}") from None
    flown = (run.meta.get("controller") or {}).get("name")
    if flown is not None and flown != scenario.controller:
        if flown in known_controllers():
            raise ResultsError(f"{where}: meta.json names controller {flown!r} but its scenario names "
                               f"{scenario.controller!r}; the record was changed, so the run cannot be flown again")
        raise ResultsError(f"{where}: was flown by controller {flown!r}, which was not registered by name "
                           f"(known: {', '.join(known_controllers())}); it cannot be flown again from meta.json")
    return scenario


def rerun(directory: str | Path, progress: bool | None = False) -> RerunOutcome:
    """Fly the run saved in ``directory`` again and compare it with the recorded results.

    Nothing is written; save ``outcome.result`` to keep the new run. ResultsError (one line) if
    the directory is damaged or its scenario cannot be flown again.
    """
    d = Path(directory)
    recorded: RunResult
    result: RunResult
    if _run_kind(d) == MODEL_RUN_KIND:
        recorded = ModelRunResult.load(d)
        try:
            scenario = model_scenario_from_dict(recorded.meta.get("scenario") or {})
        except ConfigError as err:
            raise ResultsError(f"{d}: the recorded scenario is not valid here: {err.problems[0]}") from None
        result = run_model_loop(scenario, build_model_controller(scenario), progress=bool(progress))
    else:
        recorded = RunResult.load(d)
        paper = recorded_scenario(recorded, str(d))
        result = run_closed_loop(paper, build_controller(paper), progress=progress)
    new = {k: v for k, v in result.arrays.items() if k not in TIMING_KEYS}
    identical = npz_bytes(new) == (d / RESULTS_FILE).read_bytes()
    differing = []
    if not identical:
        old = {k: v for k, v in recorded.arrays.items() if k not in TIMING_KEYS}
        for name in sorted(set(new) | set(old)):
            a, b = new.get(name), old.get(name)
            if a is None or b is None or a.shape != b.shape or a.dtype != b.dtype or \
                    not np.array_equal(a, b, equal_nan=a.dtype.kind == "f"):
                differing.append(name)
    env_old, env_new = recorded.meta.get("environment") or {}, result.meta.get("environment") or {}
    changes = [(k, env_old.get(k), env_new.get(k)) for k in _COMPARED_ENVIRONMENT if env_old.get(k) != env_new.get(k)]
    return RerunOutcome(result=result, identical=identical, differing=differing, environment_changes=changes)
