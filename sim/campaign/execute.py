"""Monte Carlo campaigns: N seeded closed-loop runs per controller, executed on Dask distributed.

A campaign flies every controller on the same seeds (a paired comparison)
and keeps one results directory per run (:class:`sim.results.RunResult`)::

    DIR/campaign.json                       manifest: scenario, controllers, seeds, hashes
    DIR/runs/<controller>/seed_<NNNN>/      results.npz + timing.npz + meta.json

Execution is Dask's: a :class:`distributed.LocalCluster` of worker processes
started for the campaign, or any existing scheduler given by address. Each
task is :func:`execute_run`, a pure function of plain data (scenario dict,
controller name, seed, duration) that builds everything inside the worker
and returns plain numpy arrays, so workers need no shared filesystem. The
client gathers each finished run, writes it atomically and drops it, keeping
only a small :class:`RunSummary`, so its memory does not grow with the runs'
size.

Resuming: a run whose directory loads, has the right seed, the right number
of steps and the campaign's config hash is complete and is not run again;
anything else (missing, truncated, foreign) is run and replaced. An existing
campaign directory with a different scenario or duration is refused.
"""
from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import math
import os
import shutil
import sys
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from uavtrack.core.errors import ConfigError
from uavtrack.sim.results.io import atomic_write_json
from uavtrack.sim.results.run_result import RunResult, ResultsError
from uavtrack.sim.config.scenario import Scenario

CAMPAIGN_FILE = "campaign.json"
CAMPAIGN_SCHEMA_VERSION = 1
CAMPAIGN_KIND = "uavtrack-campaign"
RUNS_DIR = "runs"
LOCK_FILE = ".campaign.lock"
# Times the scheduler of a local cluster reschedules a task whose worker died
# before it gives up on it (KilledWorker).
ALLOWED_FAILURES = 3
# Every BLAS/OpenMP pool in a worker process gets one thread: the cluster
# already runs one task per core.
WORKER_THREAD_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1",
                     "MKL_NUM_THREADS": "1", "VECLIB_MAXIMUM_THREADS": "1",
                     "NUMEXPR_NUM_THREADS": "1"}


class CampaignError(ValueError):
    """A campaign cannot be planned, resumed or executed. ``str(err)`` is one line."""


# ------------------------------------------------------------------ hashing
def canonical_json(obj: Any) -> str:
    """JSON text with sorted keys and no whitespace: equal data gives equal text."""
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=False)


def _hashed_scenario(scenario_dict: dict[str, Any]) -> dict[str, Any]:
    """The part of a scenario dict that determines a seeded run: all but the default seed."""
    d = json.loads(canonical_json(scenario_dict))   # a deep, JSON-normalised copy
    d.pop("seed", None)
    return d


def run_scenario_dict(scenario: Scenario, controller: str, duration: float) -> dict[str, Any]:
    """The scenario dict one run of ``controller`` executes: controller and duration set."""
    return scenario.replace(controller=controller, duration=float(duration)).to_dict("flown")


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

    ``scenario`` is the user's scenario (its own controller and duration are
    overridden per run); ``duration`` is the simulated time of every run (s).
    """

    scenario: Scenario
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


def plan_campaign(scenario: Scenario, runs: int, controllers: list[str] | tuple[str, ...] | None = None,
                  duration: float | None = None, first_seed: int | None = None) -> CampaignPlan:
    """Check the request and build the plan.

    Parameters
    ----------
    scenario : the experiment; its seed is the default first seed.
    runs : seeded runs per controller (>= 1); seeds ``first_seed .. first_seed + runs - 1``.
    controllers : controller names (default: the scenario's); duplicates are dropped.
    duration : simulated time of every run in s (default: the scenario's).
    first_seed : the first seed (default: ``scenario.seed``).

    Raises ConfigError with one line on a bad value.
    """
    from uavtrack.sim.planners.registry import known_controllers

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
    for name in names:   # validates each controller's scenario (tables, duration) before any work
        scenario.replace(controller=name, duration=float(duration))
    return CampaignPlan(scenario=scenario, controllers=tuple(names),
                        seeds=tuple(range(first, first + runs)), duration=float(duration))


def _as_count(value: Any, what: str, minimum: int = 1) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise ConfigError(f"{what} = {value!r}: must be an integer >= {minimum}")
    return int(value)


# ------------------------------------------------------------ worker side
def execute_run(scenario_dict: dict[str, Any], controller: str, seed: int, duration: float,
                config_hash: str) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Run one closed loop; the function every Dask task executes.

    Takes and returns plain data only: builds the scenario and the
    controller inside the worker, and returns the run's ``(arrays, meta)``
    (numpy arrays and a JSON-able dict) for the client to save. Deterministic
    apart from the timing arrays and ``meta["campaign"]`` (``wall_time_s``: the
    run's wall time in the worker; ``worker``: the worker's address).
    """
    from uavtrack.sim.closed_loop.runner import build_controller
    from uavtrack.sim.closed_loop.runner import run_closed_loop

    t0 = time.perf_counter()
    scenario = Scenario.from_dict(scenario_dict).replace(controller=controller, duration=float(duration))
    ctrl = build_controller(scenario)
    result = run_closed_loop(scenario, ctrl, seed=seed, duration=duration, progress=False,
                             extra_meta={"campaign": {"config_hash": config_hash}})
    result.meta["campaign"]["wall_time_s"] = time.perf_counter() - t0
    result.meta["campaign"]["worker"] = _worker_address()
    return result.arrays, result.meta


def _worker_address() -> str | None:
    """Address of the Dask worker running this task (None outside a worker)."""
    try:
        from distributed import get_worker
        return str(get_worker().address)
    except (ImportError, ValueError):
        return None


# ------------------------------------------------------- checking results
@dataclass(frozen=True)
class RunSummary:
    """What the client keeps of one run (a few numbers, not the arrays)."""

    controller: str
    seed: int
    steps: int
    mean_position_error: float    # m, time average of |p - p_hat|
    final_position_error: float   # m
    final_entropy: float          # nats
    solver_failures: int
    fallbacks: int
    wall_time: float | None = None   # s, in the worker; None if unknown

    @classmethod
    def of(cls, controller: str, seed: int, result: RunResult) -> "RunSummary":
        s = result.summary()
        wall = result.meta.get("campaign", {}).get("wall_time_s")
        return cls(controller=controller, seed=seed, steps=s["steps"],
                   mean_position_error=s["position_error_m"]["mean"],
                   final_position_error=s["position_error_m"]["final"],
                   final_entropy=s["entropy_nats"]["final"], solver_failures=s["solver"]["failures"],
                   fallbacks=s["solver"]["fallbacks"], wall_time=float(wall) if wall is not None else None)


def load_verified_run(directory: str | Path, task: RunTask, steps: int) -> RunResult:
    """Load a run directory and check that it is ``task``'s complete run.

    Raises ResultsError (one line) if it is missing, truncated, or belongs to
    another seed, configuration or duration.
    """
    d = Path(directory)
    result = RunResult.load(d)
    if "solve_time" not in result:
        raise ResultsError(f"{d}: timing arrays are missing")
    if result.meta.get("seed") != task.seed:
        raise ResultsError(f"{d}: holds seed {result.meta.get('seed')!r}, expected {task.seed}")
    scen = result.meta.get("scenario")
    try:
        got = config_hash_of_dict(scen) if isinstance(scen, dict) else None
    except (TypeError, ValueError):
        got = None
    if got != task.config_hash:
        raise ResultsError(f"{d}: was run with another configuration (config hash differs)")
    if result.steps != steps:
        raise ResultsError(f"{d}: has {result.steps} steps, expected {steps}")
    return result


# ---------------------------------------------------------- the directory
def read_manifest(directory: str | Path) -> dict[str, Any]:
    """Read ``DIR/campaign.json``; CampaignError if it is not a campaign directory."""
    path = Path(directory) / CAMPAIGN_FILE
    try:
        manifest = json.loads(path.read_text())
    except FileNotFoundError:
        raise CampaignError(f"{directory}: not a campaign directory ({CAMPAIGN_FILE} is missing)") from None
    except (OSError, json.JSONDecodeError, UnicodeDecodeError) as err:
        raise CampaignError(f"{path}: cannot be read ({err})") from None
    if not isinstance(manifest, dict) or manifest.get("kind") != CAMPAIGN_KIND:
        raise CampaignError(f"{path}: not a uavtrack campaign manifest")
    if manifest.get("schema_version") != CAMPAIGN_SCHEMA_VERSION:
        raise CampaignError(f"{path}: schema_version {manifest.get('schema_version')!r} is not supported "
                            f"(this version reads {CAMPAIGN_SCHEMA_VERSION})")
    return manifest


def manifest_tasks(manifest: dict[str, Any]) -> list[RunTask]:
    """The runs a manifest lists, seed-major."""
    return [RunTask(c, int(s), v["config_hash"]) for s in manifest["seeds"]
            for c, v in manifest["controllers"].items()]


def _differences(old: Any, new: Any, prefix: str = "") -> list[str]:
    """Dotted paths where two JSON-like values differ."""
    if isinstance(old, dict) and isinstance(new, dict):
        out: list[str] = []
        for key in sorted(set(old) | set(new), key=str):
            p = f"{prefix}.{key}" if prefix else str(key)
            if key not in old or key not in new:
                out.append(p)
            else:
                out.extend(_differences(old[key], new[key], p))
        return out
    if isinstance(old, list) and isinstance(new, list) and len(old) == len(new):
        out = []
        for i, (a, b) in enumerate(zip(old, new)):
            out.extend(_differences(a, b, f"{prefix}[{i}]"))
        return out
    return [] if old == new else [prefix or "(value)"]


def merge_manifest(existing: dict[str, Any], plan: CampaignPlan, directory: Path) -> dict[str, Any]:
    """The manifest after adding ``plan`` to an existing campaign, or CampaignError.

    Seeds and controllers may be added (the campaign grows); the scenario,
    the duration and the configuration of a controller already present may
    not change.
    """
    new = plan.manifest()
    if existing.get("duration") != new["duration"]:
        raise CampaignError(f"{directory}: holds a campaign of duration {existing.get('duration')!r} s, "
                            f"this one is {new['duration']!r} s; use another --out")
    if existing.get("scenario_hash") != new["scenario_hash"]:
        old_s, new_s = _hashed_scenario(existing.get("scenario", {})), _hashed_scenario(new["scenario"])
        for d in (old_s, new_s):
            if isinstance(d.get("controller"), dict):
                d["controller"].pop("name", None)
        diff = _differences(old_s, new_s) or ["(scenario)"]
        more = f" and {len(diff) - 3} more" if len(diff) > 3 else ""
        raise CampaignError(f"{directory}: holds a campaign of a different scenario (differs in "
                            f"{', '.join(diff[:3])}{more}); use another --out")
    controllers = dict(existing["controllers"])
    for name, entry in new["controllers"].items():
        if name in controllers and controllers[name]["config_hash"] != entry["config_hash"]:
            raise CampaignError(f"{directory}: controller {name!r} has another configuration than its "
                                "runs there (config hash differs); use another --out")
        controllers.setdefault(name, entry)
    merged = dict(existing)
    merged["controllers"] = controllers
    merged["seeds"] = sorted(set(existing["seeds"]) | set(new["seeds"]))
    return merged


@contextlib.contextmanager
def _directory_lock(directory: Path) -> Iterator[None]:
    """Hold an exclusive lock on the campaign directory (one campaign writes at a time)."""
    try:
        import fcntl
    except ImportError:   # not POSIX: no lock
        yield
        return
    fh = open(directory / LOCK_FILE, "a")
    try:
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            raise CampaignError(f"{directory}: another campaign is writing to this directory") from None
        yield
    finally:
        fh.close()


def _check_usable(directory: Path) -> None:
    """Refuse a path that is a file, or a non-empty directory that is not a campaign."""
    if directory.exists() and not directory.is_dir():
        raise CampaignError(f"{directory}: exists and is not a directory")
    if directory.is_dir() and not (directory / CAMPAIGN_FILE).exists() \
            and any(p.name != LOCK_FILE for p in directory.iterdir()):
        raise CampaignError(f"{directory}: exists, is not empty and holds no {CAMPAIGN_FILE}; "
                            "choose a new or empty --out")


def _prepare_directory(plan: CampaignPlan, directory: Path) -> dict[str, Any]:
    """Check the campaign directory and write its (merged) manifest."""
    _check_usable(directory)
    manifest_path = directory / CAMPAIGN_FILE
    if manifest_path.exists():
        manifest = merge_manifest(read_manifest(directory), plan, directory)
    else:
        manifest = plan.manifest()
    atomic_write_json(manifest_path, manifest)
    # Temporary directories of runs that were being written when a campaign was killed.
    for stale in directory.glob(f"{RUNS_DIR}/*/.seed_*.tmp-*"):
        shutil.rmtree(stale, ignore_errors=True)
    return manifest


# ------------------------------------------------------------- execution
@dataclass
class CampaignOutcome:
    """What :func:`run_campaign` did.

    ``skipped``: runs already complete; ``redone``: (task, reason) of runs
    found incomplete or foreign and run again; ``executed``: summaries of
    the runs executed now; ``failed``: (task, message) of runs that raised.
    """

    directory: Path
    planned: list[RunTask]
    skipped: list[RunTask] = field(default_factory=list)
    redone: list[tuple[RunTask, str]] = field(default_factory=list)
    executed: list[RunSummary] = field(default_factory=list)
    failed: list[tuple[RunTask, str]] = field(default_factory=list)
    workers: int = 0
    wall_time: float = 0.0   # s, execution of the missing runs (cluster start included)


def find_missing_runs(plan: CampaignPlan, directory: str | Path) -> tuple[list[RunTask], list[RunTask],
                                                                              list[tuple[RunTask, str]]]:
    """Split the plan's tasks into (complete, to run, [(task, why redone)]).

    Reads one run at a time; a directory that exists but does not verify is
    listed with the reason and will be replaced.
    """
    d = Path(directory)
    complete, todo, redone = [], [], []
    for task in plan.tasks():
        run_dir = d / task.relative_dir
        if not run_dir.exists():
            todo.append(task)
            continue
        try:
            load_verified_run(run_dir, task, plan.steps)
        except ResultsError as err:
            todo.append(task)
            redone.append((task, str(err)))
        else:
            complete.append(task)
    return complete, todo, redone


@contextlib.contextmanager
def _quiet_dask_logs(verbose: bool) -> Iterator[None]:
    """Keep Dask's INFO/WARNING chatter (worker lost, comm closed...) off the terminal."""
    loggers = [logging.getLogger(n) for n in ("distributed", "tornado", "bokeh")]
    levels = [lg.level for lg in loggers]
    if not verbose:
        for lg in loggers:
            lg.setLevel(logging.ERROR)
    try:
        yield
    finally:
        for lg, lvl in zip(loggers, levels):
            lg.setLevel(lvl)


@contextlib.contextmanager
def dask_client(workers: int | None = None, scheduler: str | None = None, *,
                connect_timeout: float = 10.0, verbose: bool = False) -> Iterator[Any]:
    """A ``distributed.Client``: on ``scheduler`` if given, else on a new LocalCluster.

    ``scheduler`` is an address (``tcp://host:8786``) or the path of a
    scheduler file (``dask scheduler --scheduler-file PATH``).

    The local cluster has ``workers`` processes (default: the number of
    cores) of one thread each, with single-threaded BLAS/OpenMP, and
    reschedules the task of a dead worker up to ``ALLOWED_FAILURES`` times.
    An external cluster keeps its own settings (see docs/campaigns.md).
    CampaignError if the scheduler cannot be reached or has no worker
    within ``connect_timeout`` s.
    """
    import dask
    from distributed import Client, LocalCluster

    environ = dict(dask.config.get("distributed.nanny.pre-spawn-environ", {}))
    environ.update(WORKER_THREAD_ENV)
    settings = {"distributed.nanny.pre-spawn-environ": environ,
                "distributed.scheduler.allowed-failures": ALLOWED_FAILURES}
    with _quiet_dask_logs(verbose), dask.config.set(settings):
        if scheduler is not None:
            target = {"scheduler_file": scheduler} if Path(scheduler).is_file() else {"address": scheduler}
            try:
                client = Client(**target, timeout=connect_timeout, set_as_default=False)
            except (OSError, TimeoutError, ValueError, KeyError) as err:
                reason = str(err).splitlines()[0] if str(err) else type(err).__name__
                raise CampaignError(f"cannot reach the Dask scheduler at {scheduler!r} within "
                                    f"{connect_timeout:g} s ({reason})") from None
            try:
                try:
                    client.wait_for_workers(1, timeout=connect_timeout)
                except (TimeoutError, OSError):
                    raise CampaignError(f"the Dask scheduler at {scheduler!r} has no worker "
                                        f"(waited {connect_timeout:g} s); start some with "
                                        f"'dask worker {scheduler}'") from None
                yield client
            finally:
                client.close()
            return
        n = (os.cpu_count() or 1) if workers is None else workers
        with warnings.catch_warnings():
            # Without a dashboard the scheduler still serves HTTP, on a random port
            # when 8787 is taken (another cluster); that is not the user's concern.
            warnings.filterwarnings("ignore", message=r"Port \d+ is already in use", category=UserWarning)
            cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                                   dashboard_address=None,
                                   silence_logs=logging.INFO if verbose else logging.ERROR)
        try:
            client = Client(cluster, set_as_default=False)
            try:
                yield client
            finally:
                client.close()
        finally:
            cluster.close()


def run_campaign(plan: CampaignPlan, directory: str | Path, *, workers: int | None = None,
                 scheduler: str | None = None, client: Any = None, connect_timeout: float = 10.0,
                 progress: bool | None = None, verbose: bool = False) -> CampaignOutcome:
    """Execute the runs of ``plan`` that ``directory`` does not hold yet.

    Parameters
    ----------
    plan : from :func:`plan_campaign`.
    directory : the campaign directory (created if needed).
    workers : processes of the local cluster (default: number of cores).
    scheduler : address of an existing Dask scheduler (``tcp://host:8786``),
        or the path of its scheduler file, instead of a local cluster.
    client : an existing ``distributed.Client`` to use instead of either.
    connect_timeout : s to wait for the scheduler and its first worker.
    progress : progress bar over completed runs (None: if stderr is a terminal).
    verbose : let Dask log.

    Each finished run is saved to ``directory/runs/<controller>/seed_<NNNN>``
    (atomically) as soon as it arrives and is then dropped. A run that raises
    is listed in ``outcome.failed``; the others go on.
    """
    if workers is not None:
        workers = _as_count(workers, "workers")
    if scheduler is not None and (workers is not None or client is not None):
        raise CampaignError("give either a scheduler address or a number of workers, not both")
    out = Path(directory)
    _check_usable(out)   # before the lock file is made: a foreign directory gets nothing added
    created = not out.exists()
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise CampaignError(f"{out}: cannot create the campaign directory ({err.strerror or err})") from None
    try:
        with _directory_lock(out):
            _prepare_directory(plan, out)
            complete, todo, redone = find_missing_runs(plan, out)
            outcome = CampaignOutcome(directory=out, planned=plan.tasks(), skipped=complete, redone=redone)
            if not todo:
                return outcome
            t0 = time.perf_counter()
            if client is not None:
                _execute(plan, out, todo, client, outcome, progress)
            else:
                with dask_client(workers, scheduler, connect_timeout=connect_timeout, verbose=verbose) as c:
                    _execute(plan, out, todo, c, outcome, progress)
            outcome.wall_time = time.perf_counter() - t0
    except CampaignError:
        # Nothing ran (e.g. the scheduler is unreachable): leave no directory we created.
        if created and not (out / RUNS_DIR).exists():
            shutil.rmtree(out, ignore_errors=True)
        raise
    return outcome


def _execute(plan: CampaignPlan, out: Path, todo: list[RunTask], client: Any,
             outcome: CampaignOutcome, progress: bool | None) -> None:
    from distributed import as_completed
    from tqdm import tqdm

    outcome.workers = len(client.nthreads())
    scenario_dict = plan.scenario_dict
    by_key: dict[str, RunTask] = {}
    futures = []
    for task in todo:
        fut = client.submit(execute_run, scenario_dict, task.controller, task.seed, plan.duration,
                            task.config_hash, key=task.key, retries=0)
        by_key[fut.key] = task
        futures.append(fut)
    if progress is None:
        progress = sys.stderr.isatty()
    bar = tqdm(total=len(todo), unit="run", desc=f"{plan.scenario.name} campaign", disable=not progress,
               mininterval=0.5, smoothing=0.1)
    try:
        for fut in as_completed(futures, loop=client.loop):
            task = by_key[fut.key]
            if fut.status != "finished":
                outcome.failed.append((task, _failure_text(fut)))
            else:
                arrays, meta = fut.result()
                result = RunResult(arrays=arrays, meta=meta)
                result.save(out / task.relative_dir, force=True)
                outcome.executed.append(RunSummary.of(task.controller, task.seed, result))
                del arrays, meta, result
            fut.release()
            bar.update(1)
    finally:
        bar.close()
        for fut in futures:
            fut.release()


def _failure_text(fut: Any) -> str:
    """One line saying why a task did not finish."""
    if fut.status == "error":
        err = fut.exception()
        text = str(err).splitlines()[0] if str(err) else ""
        return f"{type(err).__name__}: {text}" if text else type(err).__name__
    return f"task {fut.status}"
