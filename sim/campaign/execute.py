"""Monte Carlo campaigns: N seeded closed-loop runs per controller, executed on Dask distributed.

A campaign flies every controller on the same seeds (a paired comparison)
and keeps one results directory per run (:class:`~uavtrack.sim.results.run_result.RunResult`)::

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
import logging
import os
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from ...core.interrupts import deferred_interrupts
from .manifest import (RunSummary, _check_usable, _directory_lock, create_directory,
                                            load_verified_run, planned_manifest, remove_created, write_manifest)
from .plan import CAMPAIGN_FILE, CampaignError, CampaignPlan, RunTask, _as_count
from ..config.scenario import Scenario
from ..results.io import WriteError
from ..results.summary import futile_run_problem
from ..results.run_result import ResultsError, RunResult

# Times the scheduler of a local cluster reschedules a task whose worker died
# before it gives up on it (KilledWorker).
ALLOWED_FAILURES = 3
# Every BLAS/OpenMP pool in a worker process gets one thread: the cluster
# already runs one task per core.
WORKER_THREAD_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1",
                     "MKL_NUM_THREADS": "1", "VECLIB_MAXIMUM_THREADS": "1",
                     "NUMEXPR_NUM_THREADS": "1"}


# ------------------------------------------------------------ worker side
def execute_run(scenario_dict: dict[str, Any], controller: str, seed: int, duration: float,
                config_hash: str) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Run one closed loop; the function every Dask task executes.

    Takes and returns plain data only: builds the scenario and the
    controller inside the worker, and returns the run's ``(arrays, meta)``
    (numpy arrays and a JSON-able dict) for the client to save. Deterministic
    apart from the timing arrays and ``meta["campaign"]`` (``wall_time_s``: the
    run's wall time in the worker; ``worker``: the worker's address). A run that diverged
    returns the steps flown with ``meta["aborted"]`` saying why.
    """
    from ..closed_loop.runner import build_controller
    from ..closed_loop.runner import run_closed_loop
    from ..closed_loop.watch import RunAborted
    from ..config.model_scenario import is_model_scenario, model_scenario_from_dict

    t0 = time.perf_counter()
    if is_model_scenario(scenario_dict):     # a team of the user's own models
        from ..closed_loop.model_loop import build_model_controller, run_model_loop

        models = model_scenario_from_dict(scenario_dict).replace(controller=controller, duration=float(duration))
        flown = run_model_loop(models, build_model_controller(models), seed=seed, duration=duration)
        flown.meta["campaign"] = {"config_hash": config_hash, "wall_time_s": time.perf_counter() - t0,
                                  "worker": _worker_address()}
        return flown.arrays, flown.meta
    scenario = Scenario.from_dict(scenario_dict).replace(controller=controller, duration=float(duration))
    ctrl = build_controller(scenario)
    try:
        result = run_closed_loop(scenario, ctrl, seed=seed, duration=duration, progress=False,
                                 extra_meta={"campaign": {"config_hash": config_hash}})
    except RunAborted as err:   # the steps flown are returned, marked meta["aborted"]; the client saves them
        if err.result is None:
            raise
        result = err.result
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


def toolkit_version() -> str:
    """The uavtrack version of this process (what a worker reports to the client)."""
    from ..results.provenance import toolkit_version as _version
    return str(_version()["version"])


def check_worker_versions(client: Any) -> None:
    """CampaignError (one line) unless every connected worker runs this client's uavtrack version."""
    mine = toolkit_version()
    try:
        found = client.run(toolkit_version)
    except Exception as err:   # e.g. a worker that cannot import uavtrack at all
        text = str(err).splitlines()[0] if str(err) else type(err).__name__
        raise CampaignError(f"cannot ask the Dask workers for their uavtrack version ({type(err).__name__}: "
                            f"{text}); is uavtrack installed on every worker?") from None
    odd = sorted((address, version) for address, version in found.items() if version != mine)
    if odd:
        address, version = odd[0]
        others = f" (and {len(odd) - 1} more)" if len(odd) > 1 else ""
        raise CampaignError(f"Dask worker {address}{others} runs uavtrack {version}, this client {mine}; "
                            "install the same uavtrack on every worker")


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
    saved: int = 0           # run directories written now (aborted runs included)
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
                connect_timeout: float = 10.0, verbose: bool = False,
                dashboard: bool = False) -> Iterator[Any]:
    """A ``distributed.Client``: on ``scheduler`` if given, else on a new LocalCluster.

    ``scheduler`` is an address (``tcp://host:8786``) or the path of a
    scheduler file (``dask scheduler --scheduler-file PATH``).

    The local cluster has ``workers`` processes (default: the number of
    cores) of one thread each, with single-threaded BLAS/OpenMP, and
    reschedules the task of a dead worker up to ``ALLOWED_FAILURES`` times.
    An external cluster keeps its own settings (see docs/campaigns.md).
    CampaignError if the scheduler cannot be reached or has no worker
    within ``connect_timeout`` s. ``dashboard``: serve the local cluster's Dask dashboard
    (port 8787, or a free one; needs bokeh); ``client.dashboard_link`` is its address.
    Without ``verbose`` the workers log nothing below CRITICAL: a failing run is reported
    by the campaign as one line, not by a worker's traceback.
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
        if dashboard:
            try:
                import bokeh  # noqa: F401
            except ImportError:
                raise CampaignError("the Dask dashboard needs bokeh: pip install 'uavtrack[dashboard]'") from None
        with warnings.catch_warnings():
            # Without a dashboard the scheduler still serves HTTP, on a random port
            # when 8787 is taken (another cluster); that is not the user's concern.
            warnings.filterwarnings("ignore", message=r"Port \d+ is already in use", category=UserWarning)
            before = _children()
            cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                                   dashboard_address=":8787" if dashboard else None,
                                   silence_logs=logging.INFO if verbose else logging.CRITICAL)
        try:
            client = Client(cluster, set_as_default=False)
            try:
                yield client
            except BaseException:
                # Interrupted (or failed): the runs in progress are abandoned anyway. Killing the
                # workers first makes the close take a fraction of a second instead of waiting for
                # each worker to finish its task and shut down.
                _kill_processes(_children() - before)
                raise
            finally:
                client.close()
        finally:
            cluster.close()


def _children() -> set:
    """The living child processes this process started through multiprocessing (Dask's workers)."""
    import multiprocessing
    return set(multiprocessing.active_children())


def _kill_processes(processes: set) -> None:
    for proc in processes:
        with contextlib.suppress(Exception):
            proc.kill()
    for proc in processes:
        with contextlib.suppress(Exception):
            proc.join(timeout=2.0)


def run_campaign(plan: CampaignPlan, directory: str | Path, *, workers: int | None = None,
                 scheduler: str | None = None, client: Any = None, connect_timeout: float = 10.0,
                 progress: bool | None = None, verbose: bool = False, dashboard: bool = False,
                 on_start: Any = None) -> CampaignOutcome:
    """Execute the runs of ``plan`` that ``directory`` does not hold yet.

    Each finished run is saved to ``directory/runs/<controller>/seed_<NNNN>``
    (atomically) as soon as it arrives and is then dropped. A run that raises, or
    that diverged and was aborted (saved, with ``meta["aborted"]``; not complete), is
    listed in ``outcome.failed``; the others go on.

    The directory is created with O_EXCL semantics and locked: of two campaigns on one
    new directory one runs, the other is refused and touches nothing. A campaign that
    fails to start (scheduler unreachable, workers of another uavtrack version, ...) or
    is stopped before its first run is saved leaves nothing behind: no directory it
    created, and an existing campaign's manifest as it was. The workers must run this
    client's uavtrack version (:func:`check_worker_versions`).

    Parameters
    ----------
    plan : from :func:`plan_campaign`.
    directory : the campaign directory (created if needed).
    workers : processes of the local cluster (default: number of cores).
    scheduler : address of an existing Dask scheduler (``tcp://host:8786``),
        or the path of its scheduler file, instead of a local cluster.
    client : an existing ``distributed.Client`` to use instead of either.
    connect_timeout : s to wait for the scheduler and its first worker.
    progress : progress over completed runs on stderr: a bar on a terminal, a line every few
        seconds otherwise (None or True; False: none).
    verbose : let Dask log.
    dashboard : serve the local cluster's Dask dashboard (see :func:`dask_client`).
    on_start : called with the client once the workers are checked, before any run is
        submitted (e.g. to print the dashboard's address).
    """
    if workers is not None:
        workers = _as_count(workers, "workers")
    if scheduler is not None and (workers is not None or client is not None):
        raise CampaignError("give either a scheduler address or a number of workers, not both")
    out = Path(directory)
    _check_usable(out)   # before the lock file is made: a foreign directory gets nothing added
    created = create_directory(out)
    outcome = CampaignOutcome(directory=out, planned=plan.tasks())
    try:
        with _directory_lock(out):
            manifest_path = out / CAMPAIGN_FILE
            before = manifest_path.read_bytes() if manifest_path.exists() else None
            try:
                manifest = planned_manifest(plan, out)   # checked again under the lock
                complete, todo, redone = find_missing_runs(plan, out)
                outcome.skipped, outcome.redone = complete, redone
                if not todo:
                    write_manifest(out, manifest)
                    return outcome
                t0 = time.perf_counter()
                if client is not None:
                    _start_and_execute(plan, out, manifest, todo, client, outcome, progress, on_start)
                else:
                    with dask_client(workers, scheduler, connect_timeout=connect_timeout, verbose=verbose,
                                     dashboard=dashboard) as c:
                        _start_and_execute(plan, out, manifest, todo, c, outcome, progress, on_start)
                outcome.wall_time = time.perf_counter() - t0
            except BaseException:
                if not outcome.saved and not outcome.failed:
                    _undo_manifest(manifest_path, before)   # nothing ran: leave the manifest as it was
                raise
    except BaseException:
        if not outcome.saved and not outcome.failed:
            remove_created(created)   # only what this campaign created, and only if it is empty
        raise
    return outcome


def _undo_manifest(path: Path, before: bytes | None) -> None:
    from ..results.io import StorageError, atomic_write_bytes

    with contextlib.suppress(OSError, StorageError):
        if before is None:
            path.unlink(missing_ok=True)
        elif not path.exists() or path.read_bytes() != before:
            atomic_write_bytes(path, before)


def _start_and_execute(plan: CampaignPlan, out: Path, manifest: dict[str, Any], todo: list[RunTask], client: Any,
                       outcome: CampaignOutcome, progress: bool | None, on_start: Any) -> None:
    check_worker_versions(client)
    if on_start is not None:
        on_start(client)
    write_manifest(out, manifest)
    _execute(plan, out, todo, client, outcome, progress)


def _execute(plan: CampaignPlan, out: Path, todo: list[RunTask], client: Any,
             outcome: CampaignOutcome, progress: bool | None) -> None:
    from distributed import as_completed

    from ...core.progress import Progress

    outcome.workers = len(client.nthreads())
    scenario_dict = plan.scenario_dict
    by_key: dict[str, RunTask] = {}
    futures = []
    for task in todo:
        fut = client.submit(execute_run, scenario_dict, task.controller, task.seed, plan.duration,
                            task.config_hash, key=task.key, retries=0)
        by_key[fut.key] = task
        futures.append(fut)
    # A bar on a terminal, a line every few seconds otherwise (progress=False: nothing); the
    # campaign's duration (cluster start included) is reported once, by the caller.
    bar = Progress(len(todo), f"{plan.scenario.name} campaign", unit="run", enabled=progress is not False,
                   time_on_close=False)
    try:
        for fut in as_completed(futures, loop=client.loop):
            task = by_key[fut.key]
            if fut.status != "finished":
                outcome.failed.append((task, _failure_text(fut)))
            else:
                arrays, meta = fut.result()
                result = result_class(meta)(arrays=arrays, meta=meta)
                try:
                    with deferred_interrupts():   # saved and counted, or neither: the manifest stays if it is
                        result.save(out / task.relative_dir, force=True)
                        outcome.saved += 1
                except WriteError:            # the disk is full or read-only: no later run can be saved
                    raise
                except ResultsError as err:   # e.g. a foreign file in that run's directory
                    outcome.failed.append((task, str(err)))
                else:
                    futile = run_futility(result)
                    if result.aborted:
                        outcome.failed.append((task, f"aborted {result.aborted}"))
                    elif futile:                  # saved, but no planned command was flown
                        outcome.failed.append((task, futile))
                    else:
                        outcome.executed.append(RunSummary.of(task.controller, task.seed, result))
                del arrays, meta, result
            fut.release()
            bar.update(1)
    finally:
        bar.close()
        for fut in futures:
            fut.release()


def result_class(meta: dict[str, Any]) -> type[RunResult]:
    """:class:`RunResult`, or :class:`~uavtrack.sim.results.model_result.ModelRunResult` for a run of
    user models (``meta["run_kind"]``)."""
    from ..results.model_result import MODEL_RUN_KIND, ModelRunResult

    return ModelRunResult if meta.get("run_kind") == MODEL_RUN_KIND else RunResult


def run_futility(result: RunResult) -> str | None:
    """Why a finished run flew no planned command (every solve failed, or every command was a
    fallback), or None; for runs of the paper's models and of user models alike."""
    summary = result.meta.get("summary")
    if summary is None:           # a run of user models keeps its record in its arrays
        s = result.summary()
        summary = {"steps": s["steps"], "solver": {"failures": s["solver_failures"], "fallbacks": s["fallbacks"],
                                                   "status_counts": {}}}
    return futile_run_problem(summary)


def _failure_text(fut: Any) -> str:
    """One line saying why a task did not finish."""
    if fut.status == "error":
        err = fut.exception()
        text = str(err).splitlines()[0] if str(err) else ""
        return f"{type(err).__name__}: {text}" if text else type(err).__name__
    return f"task {fut.status}"
