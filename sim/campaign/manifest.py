"""The campaign directory: its manifest, its lock, and the check that a run directory is a task's complete run.

::

    DIR/campaign.json                       manifest: scenario, controllers, seeds, hashes
    DIR/runs/<controller>/seed_<NNNN>/      results.npz + timing.npz + meta.json

Resuming: a run whose directory loads, has the right seed, the right number of steps and the
campaign's config hash is complete and is not run again; anything else (missing, truncated,
foreign) is run and replaced. An existing campaign directory with a different scenario or
duration is refused.
"""
from __future__ import annotations

import contextlib
import json
import os
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator


from .plan import (CAMPAIGN_FILE, CAMPAIGN_KIND, CAMPAIGN_SCHEMA_VERSION, RUNS_DIR, CampaignError,
                                        CampaignNotFoundError, CampaignPlan, RunTask, _hashed_scenario,
                                        config_hash_of_dict)
from ...core.interrupts import remove_if_killed, removed
from ..results.io import FILE_MODE, atomic_write_json, make_dirs, remove_empty_dirs, write_error
from ..results.run_result import ResultsError, RunResult

LOCK_FILE = ".campaign.lock"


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
        if "position_error_m" not in s:     # a run of user models: its summary's flat keys
            return cls(controller=controller, seed=seed, steps=s["steps"], mean_position_error=s["mean_position_error_m"],
                       final_position_error=s["final_position_error_m"], final_entropy=s["entropy_final"],
                       solver_failures=s["solver_failures"], fallbacks=s["fallbacks"],
                       wall_time=float(wall) if wall is not None else None)
        return cls(controller=controller, seed=seed, steps=s["steps"],
                   mean_position_error=s["position_error_m"]["mean"],
                   final_position_error=s["position_error_m"]["final"],
                   final_entropy=s["entropy_nats"]["final"], solver_failures=s["solver"]["failures"],
                   fallbacks=s["solver"]["fallbacks"], wall_time=float(wall) if wall is not None else None)


def load_any_run(directory: Path) -> RunResult:
    """A run directory as a :class:`RunResult`, or as a ``ModelRunResult`` if it holds a run of user models."""
    from ..results.model_result import ModelRunResult

    try:
        return RunResult.load(directory)
    except ResultsError as err:
        if "ModelRunResult" not in str(err):
            raise
    return ModelRunResult.load(directory)


def load_verified_run(directory: str | Path, task: RunTask, steps: int) -> RunResult:
    """Load a run directory and check that it is ``task``'s complete run.

    Raises ResultsError (one line) if it is missing, truncated, or belongs to
    another seed, configuration or duration.
    """
    d = Path(directory)
    result = load_any_run(d)
    if result.aborted:
        raise ResultsError(f"{d}: was aborted ({result.aborted})")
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
        raise CampaignNotFoundError(f"{directory}: not a campaign directory ({CAMPAIGN_FILE} is missing)") from None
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
    """Hold an exclusive lock on the campaign directory (one campaign writes at a time).

    The lock is ``flock`` on ``DIR/.campaign.lock``, released by the kernel if the process dies.
    The holder removes the file when it is done; a campaign that locked a file which meanwhile
    was removed (its holder finished) locks the new one instead, so two campaigns never both
    hold "the" lock.
    """
    try:
        import fcntl
    except ImportError:   # not POSIX: no lock
        yield
        return
    path = directory / LOCK_FILE
    while True:
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT, FILE_MODE)
            with contextlib.suppress(OSError):
                os.chmod(fd, FILE_MODE)   # the toolkit's one file mode, whatever the umask
        except OSError as err:
            raise write_error(err, directory / LOCK_FILE, "the campaign's lock file") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            raise CampaignError(f"{directory}: another campaign is writing to this directory") from None
        try:
            same = os.stat(path).st_ino == os.fstat(fd).st_ino
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)
    remove_if_killed(path)        # the supervisor removes it if it has to kill the campaign
    try:
        yield
    finally:
        with contextlib.suppress(OSError):
            os.unlink(path)
        removed(path)
        os.close(fd)


def create_directory(directory: Path) -> list[Path]:
    """Create ``directory`` (and missing parents, mode 0755) with O_EXCL semantics.

    Returns the directories this call created, outermost first: empty if ``directory`` already
    existed, so that only the campaign that really created it may remove it again
    (:func:`remove_created`). Two campaigns racing for a new directory: exactly one gets it.
    """
    try:
        created = make_dirs(directory)
    except OSError as err:
        raise write_error(err, directory, "the campaign directory") from None
    return created if created and created[-1] == directory else []


def remove_created(created: list[Path]) -> None:
    """Remove the directories :func:`create_directory` made, innermost first, each only if it is empty."""
    remove_empty_dirs(created)


def _check_usable(directory: Path) -> None:
    """Refuse a path that is a file, or a non-empty directory that is not a campaign."""
    if directory.exists() and not directory.is_dir():
        raise CampaignError(f"{directory}: exists and is not a directory")
    if directory.is_dir() and not (directory / CAMPAIGN_FILE).exists() \
            and any(p.name != LOCK_FILE for p in directory.iterdir()):
        raise CampaignError(f"{directory}: exists, is not empty and holds no {CAMPAIGN_FILE}; "
                            "choose a new or empty --out")


def planned_manifest(plan: CampaignPlan, directory: Path) -> dict[str, Any]:
    """Check the campaign directory; the manifest it will hold with ``plan`` added (not written yet)."""
    _check_usable(directory)
    if (directory / CAMPAIGN_FILE).exists():
        return merge_manifest(read_manifest(directory), plan, directory)
    return plan.manifest()


def write_manifest(directory: Path, manifest: dict[str, Any]) -> None:
    """Write the manifest and remove what runs that were being written when a campaign was killed left."""
    atomic_write_json(directory / CAMPAIGN_FILE, manifest)
    for stale in directory.glob(f"{RUNS_DIR}/*/.seed_*.tmp-*"):
        shutil.rmtree(stale, ignore_errors=True)
