"""Campaign plans: which controller flies which seed, and the config hashes that identify a run.

A campaign flies every controller on the same seeds (a paired comparison). Two runs with equal
config hashes and equal seeds give identical results: the hash covers the resolved scenario as
flown (every default filled in, only the flown controller's planner table), the controller and
the duration, not the scenario's default seed.
"""
from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ...core.budget import SizeEstimate, Work
from ...core.errors import ConfigError, UavtrackError
from ..config.model_scenario import ModelScenario
from ..config.scenario import Scenario

CAMPAIGN_FILE = "campaign.json"
CAMPAIGN_SCHEMA_VERSION = 1
CAMPAIGN_KIND = "uavtrack-campaign"
RUNS_DIR = "runs"
MAX_SEED = 2**63 - 1


class CampaignError(UavtrackError, ValueError):
    """A campaign cannot be planned, resumed or executed. ``str(err)`` is one line."""


class CampaignNotFoundError(FileNotFoundError, CampaignError):
    """A campaign directory (its campaign.json) that does not exist. ``str(err)`` is one line."""


# ------------------------------------------------------------------ hashing
def canonical_json(obj: Any) -> str:
    """JSON text with sorted keys and no whitespace: equal data gives equal text."""
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=False)


def _hashed_scenario(scenario_dict: dict[str, Any]) -> dict[str, Any]:
    """The part of a scenario dict that determines a seeded run: all but the default seed."""
    d = json.loads(canonical_json(scenario_dict))   # a deep, JSON-normalised copy
    d.pop("seed", None)
    return d


def run_scenario_dict(scenario: Any, controller: str, duration: float) -> dict[str, Any]:
    """The scenario dict one run of ``controller`` executes: controller and duration set (a
    :class:`Scenario` resolved as flown; a model scenario with every model written out)."""
    flown = scenario.replace(controller=controller, duration=float(duration))
    return flown.to_dict("flown") if isinstance(flown, Scenario) else flown.to_dict()


def config_hash_of_dict(run_scenario: dict[str, Any]) -> str:
    """SHA-256 (hex) of a run's scenario dict (controller and duration included, seed excluded)."""
    return hashlib.sha256(canonical_json(_hashed_scenario(run_scenario)).encode()).hexdigest()


def config_hash(scenario: Scenario, controller: str, duration: float) -> str:
    """The config hash of the runs of ``controller`` on ``scenario`` for ``duration`` s.

    Two runs with equal hashes and equal seeds give identical results: the
    hash covers every scenario table (so every controller family's settings),
    the controller name and the duration; not the scenario's default seed.
    """
    return config_hash_of_dict(run_scenario_dict(scenario, controller, duration))


# --------------------------------------------------------------------- plan
@dataclass(frozen=True)
class RunTask:
    """One run of a campaign: a controller flown with one seed."""

    controller: str
    seed: int
    config_hash: str

    @property
    def relative_dir(self) -> Path:
        """Where the run lives inside the campaign directory."""
        return Path(RUNS_DIR) / self.controller / f"seed_{self.seed:04d}"

    @property
    def key(self) -> str:
        """The Dask key: equal for equal work, so a resubmitted task is not duplicated."""
        return f"uavtrack-run-{self.controller}-seed{self.seed}-{self.config_hash[:16]}"


@dataclass(frozen=True)
class CampaignPlan:
    """Scenario, controllers, seeds and duration of a campaign.

    ``scenario`` is the user's scenario, a :class:`Scenario` or a
    :class:`~uavtrack.sim.config.model_scenario.ModelScenario` (its own controller and duration
    are overridden per run); ``duration`` is the simulated time of every run (s).
    """

    scenario: Any
    controllers: tuple[str, ...]
    seeds: tuple[int, ...]
    duration: float

    @property
    def steps(self) -> int:
        """Control steps per run, K = duration / Ts."""
        return int(round(self.duration / self.scenario.Ts))

    @property
    def config_hashes(self) -> dict[str, str]:
        return {c: config_hash(self.scenario, c, self.duration) for c in self.controllers}

    @property
    def scenario_dict(self) -> dict[str, Any]:
        """The scenario every run starts from (duration set; controller set per run)."""
        return self.scenario.replace(duration=self.duration).to_dict()

    # Results of one run: about 500 + 90 n bytes per step (sim/results/schema.py) plus 30 kB of
    # meta.json and npz headers; a task held by the scheduler costs about 10 kB of memory.
    _BYTES_PER_STEP, _BYTES_PER_STEP_PER_UAV, _BYTES_PER_RUN = 500.0, 90.0, 30e3
    _TASK_MEMORY_BYTES = 10e3

    @classmethod
    def size_estimate(cls, runs: int, controllers: int, steps: int, n_uavs: int) -> SizeEstimate:
        """Memory of the task graph and disk of the results of ``runs x controllers`` runs of ``steps`` steps."""
        total = float(runs) * controllers
        per_run = cls._BYTES_PER_RUN + steps * (cls._BYTES_PER_STEP + cls._BYTES_PER_STEP_PER_UAV * n_uavs)
        return SizeEstimate(memory_gb=0.2 + total * cls._TASK_MEMORY_BYTES / 2**30, seconds=math.nan,
                            basis="runs x controllers x steps x UAVs", disk_gb=total * per_run / 2**30)

    def tasks(self) -> list[RunTask]:
        """All runs, seed-major (every controller of a seed before the next seed)."""
        hashes = self.config_hashes
        return [RunTask(c, s, hashes[c]) for s in self.seeds for c in self.controllers]

    def manifest(self) -> dict[str, Any]:
        """The content of ``campaign.json`` for this plan."""
        hashes = self.config_hashes
        return {
            "kind": CAMPAIGN_KIND,
            "schema_version": CAMPAIGN_SCHEMA_VERSION,
            "scenario_name": self.scenario.name,
            "scenario_source": self.scenario.source,
            "scenario": self.scenario_dict,
            "scenario_hash": scenario_hash(self.scenario_dict),
            "duration": self.duration,
            "steps": self.steps,
            "Ts": self.scenario.Ts,
            "n_uavs": self.scenario.n_uavs,
            "controllers": {c: {"config_hash": hashes[c]} for c in self.controllers},
            "seeds": list(self.seeds),
        }


def scenario_hash(scenario_dict: dict[str, Any]) -> str:
    """SHA-256 of a scenario dict with the controller choice and default seed left out."""
    d = _hashed_scenario(scenario_dict)
    ctrl = d.get("controller")
    if isinstance(ctrl, dict):
        ctrl.pop("name", None)
        if not ctrl:
            d.pop("controller")
    return hashlib.sha256(canonical_json(d).encode()).hexdigest()


def plan_campaign(scenario: Scenario | ModelScenario, runs: int,
                  controllers: list[str] | tuple[str, ...] | None = None,
                  duration: float | None = None, first_seed: int | None = None) -> CampaignPlan:
    """Check the request and build the plan.

    Parameters
    ----------
    scenario : the experiment (a :class:`Scenario` or a model scenario); its seed is the default
        first seed.
    runs : seeded runs per controller (>= 1); seeds ``first_seed .. first_seed + runs - 1``.
    controllers : controller names (default: the scenario's); duplicates are dropped.
    duration : simulated time of every run in s (default: the scenario's).
    first_seed : the first seed (default: ``scenario.seed``).

    Raises
    ------
    ConfigError
        one line on a bad value.
    """
    from ..planners.registry import known_controllers

    runs = _as_count(runs, "runs")
    first = scenario.seed if first_seed is None else _as_count(first_seed, "first seed", minimum=0)
    names = list(dict.fromkeys(controllers or [scenario.controller]))
    known = known_controllers()
    for name in names:
        if name not in known:
            raise ConfigError(f"unknown controller {name!r}; known controllers: {', '.join(known)}")
    if duration is None:
        duration = scenario.duration
    if isinstance(duration, bool) or not isinstance(duration, (int, float)) or not math.isfinite(duration) \
            or duration < scenario.Ts:
        raise ConfigError(f"duration {duration!r}: must be a number of seconds >= one sample time "
                          f"Ts = {scenario.Ts:g} s")
    steps = int(round(float(duration) / scenario.Ts))
    too_big = Work(where=f"runs = {runs}", what=f"{len(names)} controller(s) x {runs} runs x {steps} steps x "
                                                 f"{scenario.n_uavs} UAV(s)",
                   estimate=CampaignPlan.size_estimate(runs, len(names), steps, scenario.n_uavs),
                   advice="ask for fewer runs or a shorter duration").problem()
    if too_big:
        raise ConfigError(too_big)
    if first + runs - 1 > MAX_SEED:
        raise ConfigError(f"runs = {runs}: the seeds {first} .. {first + runs - 1} go beyond the largest seed "
                          f"{MAX_SEED}")
    for name in names:   # validates each controller's scenario (tables, duration) before any work
        scenario.replace(controller=name, duration=float(duration))
    return CampaignPlan(scenario=scenario, controllers=tuple(names),
                        seeds=tuple(range(first, first + runs)), duration=float(duration))


def _as_count(value: Any, what: str, minimum: int = 1) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise ConfigError(f"{what} = {value!r}: must be an integer >= {minimum}")
    return int(value)


