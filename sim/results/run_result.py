"""Closed-loop results: one self-describing directory per run, readable with plain numpy.

A run directory holds

* ``results.npz`` — every deterministic array (see docs/records.md, "The arrays");
  identical bytes for identical seeds and code;
* ``timing.npz`` — wall-clock arrays (``solve_time``, ``solver_time``),
  which differ between otherwise identical runs;
* ``meta.json`` — the scenario as flown, controller and its options, seed, the run's summary,
  package and solver versions, git commit, command line, time stamp, host, schema version
  (:mod:`uavtrack.sim.results.provenance`).

No pickles: arrays are loaded with ``allow_pickle=False``. A run is written
to a temporary directory and renamed into place, so an interrupted write
never leaves a directory that looks complete.

Replacing a run (``--force``) never loses data:

* only a directory that is recognisably a run of this toolkit is replaced: its ``meta.json``
  has this toolkit's schema, and it holds nothing but a run's own files (:data:`RUN_FILES`);
  anything else is refused, naming what was found (:func:`check_replaceable`);
* the new run is swapped in atomically with ``renameat2(RENAME_EXCHANGE)`` where the system
  has it (Linux), so that ``--out`` always holds either the old or the new run; elsewhere the
  old run is moved aside, the new one renamed in, and the old one removed;
* what an interrupted replace leaves next to ``--out`` (``.NAME.tmp-*``) is recovered (an old
  run moved aside while ``--out`` is missing is moved back) or removed on the next save there
  (:func:`recover_interrupted_replace`). A temporary directory is locked (``flock``) while its
  writer lives, so a concurrent writer's is never touched.

A run that diverged and was stopped by the runner is stored with ``meta["aborted"]`` (one line
saying why) and the arrays of the steps flown before it (:attr:`RunResult.aborted`).
"""
from __future__ import annotations

import contextlib
import ctypes
import errno
import json
import os
import re
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar

if TYPE_CHECKING:   # the optional extra uavtrack[data], for the annotations only
    import pandas
    import xarray

import numpy as np

from .io import (DIR_MODE, FILE_MODE, StorageError, make_dirs, npz_bytes, read_npz, remove_empty_dirs, strict_json,
                 write_error)
from .schema import (REQUIRED, RESULTS_FILE, TIMING_FILE, TIMING_KEYS, SchemaError,
                                         check_arrays)
from .summary import run_summary

SCHEMA_VERSION = 1
META_FILE = "meta.json"
REQUIRED_ARRAYS = REQUIRED
FIGURE_FILES = ("trajectories.png", "los_angles.png", "speed_yaw_rate.png", "error_entropy.png")
"""The figures ``uavtrack plot`` (and ``run --plot``) draws into a run directory."""
RUN_FILES = (META_FILE, RESULTS_FILE, TIMING_FILE) + FIGURE_FILES
"""Every file a run directory of this toolkit may hold; ``--force`` replaces nothing else."""
_TMP_MARK = ".tmp-"


RUN_KIND = "paper"


class ResultsError(StorageError):
    """A results directory cannot be written or read. ``str(err)`` is one line."""


class ResultsNotFoundError(FileNotFoundError, ResultsError):
    """A results directory that does not exist. ``str(err)`` is one line."""


@dataclass
class RunResult:
    """Arrays of one closed-loop run and its metadata (docs/records.md lists names and shapes)."""

    arrays: dict[str, np.ndarray]
    meta: dict[str, Any] = field(default_factory=dict)
    run_kind: ClassVar[str] = "paper"
    """``meta["run_kind"]`` of the runs this class reads (absent: a run of the paper's models)."""

    def __getitem__(self, key: str) -> np.ndarray:
        return self.arrays[key]

    def __contains__(self, key: str) -> bool:
        return key in self.arrays

    @property
    def steps(self) -> int:
        return int(self.arrays["control"].shape[0])

    @property
    def aborted(self) -> str | None:
        """Why the run was stopped before its end (one line), or None for a complete run."""
        return self.meta.get("aborted")

    def comparable_meta(self) -> dict[str, Any]:
        """``meta`` without what differs between two flights of the same seed (``invocation``: when and
        by which command line the run was started; a campaign's wall time and worker), see
        :func:`~uavtrack.sim.results.provenance.deterministic_meta`. Its strict JSON text is
        byte-identical for two runs of one scenario, controller and seed."""
        from .provenance import deterministic_meta
        return deterministic_meta(self.meta)

    def summary(self) -> dict[str, Any]:
        """The run's summary numbers (:func:`~uavtrack.sim.results.summary.run_summary`)."""
        return run_summary(self.arrays)

    # ------------------------------------------------------ interop
    def to_xarray(self) -> "xarray.Dataset":
        """The run as an ``xarray.Dataset`` with named dimensions, units and metadata
        (:func:`~uavtrack.sim.results.interop.to_xarray`; needs ``uavtrack[data]``)."""
        from .interop import to_xarray
        return to_xarray(self)

    def to_dataframe(self, per: str = "time") -> "pandas.DataFrame":
        """The run as a tidy ``pandas.DataFrame``, one row per sample time (``per="time"``) or per
        sample time and UAV (``per="uav"``) (:func:`~uavtrack.sim.results.interop.to_dataframe`;
        needs ``uavtrack[data]``)."""
        from .interop import to_dataframe
        return to_dataframe(self, per)

    # ------------------------------------------------------------- saving
    def save(self, directory: str | Path, force: bool = False) -> Path:
        """Write the run to ``directory`` atomically.

        Refuses (ResultsError) to replace an existing directory unless ``force``,
        and even with ``force`` refuses to replace anything but a run of this
        toolkit (see :func:`check_replaceable`). The old run is exchanged for the
        complete new one in one step (see the module docstring); a SIGINT or SIGTERM
        during the exchange takes effect once it is done.
        """
        from ...core.interrupts import deferred_interrupts

        out = Path(directory)
        recover_interrupted_replace(out)
        if (out.exists() or out.is_symlink()) and not force:
            raise ResultsError(f"{out}: already exists; pass --force (force=True) to overwrite it")
        check_replaceable(out)
        parent = out.parent if str(out.parent) else Path(".")
        self.check_schema(self.arrays, str(out))
        if "aborted" in self.meta and not isinstance(self.meta["aborted"], str):
            raise ResultsError(f"{out}: meta['aborted'] must be a one-line reason (str)")
        try:
            created = make_dirs(parent)
        except OSError as err:
            raise write_error(err, out, "the run") from None
        try:
            tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}{_TMP_MARK}", dir=parent))
            tmp.chmod(DIR_MODE)   # mkdtemp makes it private (0700); a run directory is for sharing
        except OSError as err:
            remove_empty_dirs(created)
            raise write_error(err, out, "the run") from None
        lock = _lock_directory(tmp)
        try:
            det = {k: v for k, v in self.arrays.items() if k not in TIMING_KEYS}
            timing = {k: v for k, v in self.arrays.items() if k in TIMING_KEYS}
            meta = dict(self.meta)
            meta["schema_version"] = SCHEMA_VERSION
            try:
                files = ((RESULTS_FILE, npz_bytes(det)), (TIMING_FILE, npz_bytes(timing)),
                         (META_FILE, (strict_json(meta, indent=2, sort_keys=True) + "\n").encode()))
            except (StorageError, TypeError) as err:
                raise ResultsError(f"{out}: {err}") from None
            try:
                for name, data in files:
                    (tmp / name).write_bytes(data)
                    (tmp / name).chmod(FILE_MODE)
            except OSError as err:
                raise write_error(err, out, "the run") from None
            with deferred_interrupts():
                _swap_in(tmp, out)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            remove_empty_dirs(created)
            raise
        finally:
            _unlock(lock)
        return out

    @classmethod
    def load(cls, directory: str | Path) -> "RunResult":
        """Read a run directory; ResultsError with one clear line if it is incomplete or corrupt."""
        d = Path(directory)
        if not d.is_dir():
            raise ResultsNotFoundError(f"{d}: no such results directory")
        meta_path = d / META_FILE
        try:
            meta = json.loads(meta_path.read_text())
        except FileNotFoundError:
            raise ResultsError(f"{d}: {META_FILE} is missing; not a complete run directory") from None
        except (json.JSONDecodeError, UnicodeDecodeError) as err:
            raise ResultsError(f"{meta_path}: not valid JSON ({err})") from None
        if not isinstance(meta, dict):
            raise ResultsError(f"{meta_path}: must hold a JSON object, got a {type(meta).__name__}")
        if "schema_version" not in meta:
            raise ResultsError(f"{meta_path}: has no schema_version, so it was not written by uavtrack "
                               f"(this version reads schema_version {SCHEMA_VERSION})")
        version = meta["schema_version"]
        if type(version) is not int or version != SCHEMA_VERSION:
            raise ResultsError(f"{meta_path}: schema_version {version!r} is not supported "
                               f"(this version reads {SCHEMA_VERSION})")
        if "aborted" in meta and not (isinstance(meta["aborted"], str) and meta["aborted"]):
            raise ResultsError(f"{meta_path}: 'aborted' must be the one-line reason the run was stopped, "
                               f"got {meta['aborted']!r}")
        if meta.get("run_kind", RUN_KIND) != cls.run_kind:
            raise ResultsError(f"{d}: holds a run of kind {meta.get('run_kind')!r}; "
                               f"read it with {'ModelRunResult' if cls.run_kind == RUN_KIND else 'RunResult'}.load")
        try:
            arrays = read_npz(d / RESULTS_FILE)
            if (d / TIMING_FILE).exists():
                timing = read_npz(d / TIMING_FILE)
                foreign = sorted(set(timing) - set(TIMING_KEYS))
                if foreign:
                    raise ResultsError(f"{d / TIMING_FILE}: holds arrays that belong elsewhere: {', '.join(foreign)}")
                arrays.update(timing)
            cls.check_schema(arrays, str(d))
        except StorageError as err:
            raise ResultsError(str(err)) from None
        return cls(arrays=arrays, meta=meta)

    @classmethod
    def check_schema(cls, arrays: dict[str, np.ndarray], where: str) -> None:
        """ResultsError (one line) unless ``arrays`` fit this kind of run's schema."""
        try:
            check_arrays(arrays, where)
        except SchemaError as err:
            raise ResultsError(str(err)) from None


def _is_run_file(entry: Path) -> bool:
    """A file a run directory may hold: one of :data:`RUN_FILES`, or an atomic write's leftover of one."""
    if entry.is_symlink() or not entry.is_file():
        return False
    name = entry.name
    return name in RUN_FILES or any(name.startswith(f".{own}{_TMP_MARK}") for own in RUN_FILES)


def check_replaceable(out: Path) -> None:
    """ResultsError unless ``out`` is absent, an empty directory or a run directory of this toolkit.

    Guards ``--force``: it may replace an earlier run, never an unrelated directory. A run
    directory has a ``meta.json`` with this toolkit's ``schema_version`` and holds nothing but
    :data:`RUN_FILES`; anything else (a symbolic link, a foreign file or folder, a ``meta.json``
    of another program) is refused, naming what was found.
    """
    if out.is_symlink():
        raise ResultsError(f"{out}: is a symbolic link; refusing to replace it (give the directory itself)")
    if not out.exists():
        return
    if not out.is_dir():
        raise ResultsError(f"{out}: exists and is not a directory")
    try:
        entries = sorted(out.iterdir())
    except OSError as err:
        raise ResultsError(f"{out}: cannot be read ({err.strerror or err}); refusing to replace it") from None
    if not entries:
        return
    refuse = "refusing to replace it even with --force"
    meta_path = out / META_FILE
    if not meta_path.is_file() or meta_path.is_symlink():
        raise ResultsError(f"{out}: is a non-empty directory without {META_FILE}, not a results directory; {refuse}")
    try:
        meta = json.loads(meta_path.read_bytes())
    except (OSError, ValueError):
        meta = None
    version = meta.get("schema_version") if isinstance(meta, dict) else None
    if type(version) is not int or version != SCHEMA_VERSION:
        raise ResultsError(f"{out}: its {META_FILE} was not written by uavtrack (no schema_version "
                           f"{SCHEMA_VERSION}), so it is not a results directory; {refuse}")
    foreign = [e.name + ("/" if e.is_dir() and not e.is_symlink() else "") for e in entries if not _is_run_file(e)]
    if foreign:
        shown = ", ".join(foreign[:3]) + (f" and {len(foreign) - 3} more" if len(foreign) > 3 else "")
        raise ResultsError(f"{out}: holds {shown} besides the run's own files; {refuse} "
                           "(move them elsewhere first)")


# --------------------------------------------------------- atomic replace
_AT_FDCWD = -100
_RENAME_NOREPLACE, _RENAME_EXCHANGE = 1, 2


def _load_renameat2():
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        fn = libc.renameat2
    except (OSError, AttributeError):
        return None
    fn.argtypes = (ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint)
    fn.restype = ctypes.c_int
    return fn


_renameat2 = _load_renameat2()


def _rename2(src: Path, dst: Path, flags: int) -> bool:
    """renameat2(src, dst, flags); False if the system or file system does not offer it."""
    if _renameat2 is None:
        return False
    if _renameat2(_AT_FDCWD, os.fsencode(src), _AT_FDCWD, os.fsencode(dst), flags) == 0:
        return True
    code = ctypes.get_errno()
    if code in (errno.ENOSYS, errno.EINVAL, errno.ENOTSUP, errno.EOPNOTSUPP):
        return False
    raise OSError(code, os.strerror(code), str(dst))


def _swap_in(tmp: Path, out: Path) -> None:
    """Put the complete run ``tmp`` at ``out``; an old run there is exchanged atomically and removed."""
    if not out.exists():
        if not _rename2(tmp, out, _RENAME_NOREPLACE):
            os.replace(tmp, out)
        return
    if _rename2(tmp, out, _RENAME_EXCHANGE):
        shutil.rmtree(tmp, ignore_errors=True)   # tmp now holds the old run
        return
    # No exchange here: move the old run aside (locked, so nothing else takes it), rename the
    # new one in, remove the old. A kill in between is recovered by the next save.
    old = tmp.with_name(tmp.name + "-old")
    lock = _lock_directory(out)
    try:
        os.replace(out, old)
        try:
            os.replace(tmp, out)
        except BaseException:
            os.replace(old, out)
            raise
        shutil.rmtree(old, ignore_errors=True)
    finally:
        _unlock(lock)


def _lock_directory(path: Path):
    """An exclusive ``flock`` on a directory (None where there is none); released by :func:`_unlock`."""
    try:
        import fcntl
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    except (ImportError, OSError):
        return None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        os.close(fd)
        return False
    return fd


def _unlock(lock) -> None:
    if isinstance(lock, int) and not isinstance(lock, bool):
        with contextlib.suppress(OSError):
            os.close(lock)


def recover_interrupted_replace(out: str | Path) -> list[str]:
    """Clean up after a save to ``out`` that was killed; returns what was done (one line each).

    Temporary directories ``.NAME.tmp-*`` next to ``out`` that no living writer holds: an old
    run moved aside (``-old``) goes back to ``out`` if ``out`` is missing, everything else is
    removed. A directory holding anything but a run's own files is left alone.
    """
    out = Path(out)
    parent = out.parent if str(out.parent) else Path(".")
    done: list[str] = []
    try:
        candidates = sorted(parent.glob(f".{glob_escape(out.name)}{_TMP_MARK}*"))
    except OSError:
        return done
    pattern = re.compile(re.escape(f".{out.name}{_TMP_MARK}") + r"[A-Za-z0-9_]+(-old)?$")
    for c in candidates:
        if not pattern.match(c.name) or c.is_symlink() or not c.is_dir():
            continue
        lock = _lock_directory(c)
        if lock is False:
            continue   # a living writer's
        try:
            try:
                entries = list(c.iterdir())
            except OSError:
                continue
            if not all(_is_run_file(e) for e in entries):
                continue
            if c.name.endswith("-old") and not out.exists() and not out.is_symlink() and \
                    (c / META_FILE).is_file():
                os.replace(c, out)
                done.append(f"{out}: restored the run an interrupted replace had moved to {c.name}")
            else:
                shutil.rmtree(c, ignore_errors=True)
                done.append(f"{out}: removed {c.name}, left by an interrupted save")
        finally:
            _unlock(lock)
    return done


def glob_escape(name: str) -> str:
    """``name`` with glob's special characters escaped."""
    return re.sub(r"([*?\[])", r"[\1]", name)
