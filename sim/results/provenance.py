"""Where a run came from: the toolkit's version and commit, library and solver versions, the
command line, the time and the host.

``meta.json`` records two blocks from here:

* ``"environment"`` (:func:`environment_info`): the same for every run made with one installation
  (toolkit version and git commit, Python, platform, the versions of casadi, numpy, scipy, dask,
  distributed, matplotlib, pydantic and of the solvers bundled with CasADi);
* ``"invocation"`` (:func:`invocation_info`): what differs between two otherwise identical runs
  (command line, working directory, UTC time stamp, host name).

:func:`deterministic_meta` drops what differs between identical runs, so that two runs of the same
seed and code compare equal on everything else.

The toolkit's version comes from setuptools-scm: an installed copy reads the version and the commit
written into ``uavtrack/_version.py`` when it was built; a source checkout asks git.
"""
from __future__ import annotations

import datetime
import functools
import importlib
import os
import platform
import re
import shlex
import socket
import subprocess
import sys
from importlib import metadata
from pathlib import Path
from typing import Any, Mapping

LIBRARIES = ("numpy", "scipy", "casadi", "dask", "distributed", "matplotlib", "pydantic", "tqdm")
"""Distributions whose versions every run records."""

NONDETERMINISTIC_META = ("invocation",)
"""Top-level ``meta.json`` keys that differ between otherwise identical runs."""

NONDETERMINISTIC_CAMPAIGN_META = ("wall_time_s", "worker")
"""Keys of ``meta["campaign"]`` that differ between otherwise identical runs."""


def _package_root() -> Path:
    """The directory that holds the ``uavtrack`` package's sub-packages: the installed
    ``uavtrack/`` folder, or the root of a source checkout (where ``sim/`` sits beside
    ``uavtrack/``). ``_checkout_root`` looks for ``pyproject.toml`` and ``.git`` there."""
    return Path(__file__).resolve().parents[2]


def _git(args: list[str], cwd: Path) -> str | None:
    try:
        out = subprocess.run(["git", *args], cwd=cwd, capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() if out.returncode == 0 else None


def source_checkout() -> Path | None:
    """The root of the source checkout the running code is imported from, or None if installed.

    A checkout is recognised by its ``pyproject.toml`` naming the ``uavtrack`` project beside the
    ``uavtrack`` package folder, with git metadata (a ``.git`` directory or file).
    """
    root = _package_root()
    pyproject = root / "pyproject.toml"
    if not (root / ".git").exists() or not pyproject.is_file():
        return None
    try:
        if not re.search(r'^name\s*=\s*"uavtrack"', pyproject.read_text(), flags=re.M):
            return None
    except OSError:
        return None
    return root


@functools.lru_cache(maxsize=1)
def toolkit_version() -> dict[str, Any]:
    """``{"version", "git_commit", "git_dirty"}`` of the running toolkit.

    ``version`` is the setuptools-scm version (``0.1.1.dev88+g47c655b38``: 88 commits after the
    last release, at that commit); ``git_commit`` the full commit hash (None if the copy was built
    without git metadata, e.g. from an sdist); ``git_dirty`` whether the working tree had changes
    the commit does not hold.
    """
    root = source_checkout()
    if root is not None:
        commit = _git(["rev-parse", "HEAD"], root)
        status = _git(["status", "--porcelain", "--untracked-files=no"], root)
        version = None
        try:
            from setuptools_scm import get_version
            version = get_version(root=str(root), fallback_version="0.1.0")
        except Exception:   # setuptools-scm missing or failing: the version of the install, if any
            version = _installed_version()
        return {"version": version, "git_commit": commit or None,
                "git_dirty": None if status is None else bool(status)}
    try:
        _version = importlib.import_module("uavtrack._version")
    except ImportError:
        return {"version": _installed_version(), "git_commit": None, "git_dirty": None}
    commit = getattr(_version, "commit", None)
    if isinstance(commit, str) and commit.startswith("g") and len(commit) > 7:
        commit = commit[1:]   # setuptools-scm's node ids of git carry a "g" prefix
    return {"version": _version.version, "git_commit": commit, "git_dirty": getattr(_version, "dirty", None)}


def toolkit_version_text() -> str:
    """``uavtrack 0.1.1.dev88+g47c655b38 (commit 47c655b38a2e..., Python 3.11.7)``: what ``--version`` prints."""
    v = toolkit_version()
    commit = f"commit {v['git_commit']}{' with local changes' if v['git_dirty'] else ''}, " if v["git_commit"] else ""
    return f"uavtrack {v['version']} ({commit}Python {platform.python_version()})"


def _installed_version() -> str:
    try:
        return metadata.version("uavtrack")
    except metadata.PackageNotFoundError:
        return "0+unknown"


def library_versions(names: tuple[str, ...] = LIBRARIES) -> dict[str, str | None]:
    """Installed version of each distribution in ``names`` (None where one is not installed); read
    once per process (about 10 ms for the default list, which every run's meta holds)."""
    return dict(_library_versions(tuple(names)))


@functools.lru_cache(maxsize=8)
def _library_versions(names: tuple[str, ...]) -> tuple[tuple[str, str | None], ...]:
    out: list[tuple[str, str | None]] = []
    for name in names:
        try:
            out.append((name, metadata.version(name)))
        except metadata.PackageNotFoundError:
            out.append((name, None))
    return tuple(out)


@functools.lru_cache(maxsize=1)
def solver_versions() -> dict[str, str | None]:
    """Versions of the solvers the CasADi backends call.

    IPOPT, fatrop and MUMPS ship as shared libraries inside the casadi package; their versions are
    read from the library file names (``libipopt.so.3.14.19``). ``sqpmethod`` and ``qrqp`` are
    part of CasADi itself; ``gradient`` is this toolkit's.
    """
    try:
        import casadi
    except ImportError:
        return {}
    folder = Path(casadi.__file__).resolve().parent
    files = [p.name for p in folder.iterdir()] if folder.is_dir() else []

    def version_of(stem: str) -> str | None:
        best: tuple[int, ...] | None = None
        for name in files:
            m = re.fullmatch(rf"{stem}\.so\.(\d+(?:\.\d+)+)|{stem}\.(\d+(?:\.\d+)+)\.dylib", name)
            if m:
                v = tuple(int(x) for x in (m.group(1) or m.group(2)).split("."))
                best = v if best is None or len(v) > len(best) else best
        return ".".join(map(str, best)) if best else None

    cv = getattr(casadi, "__version__")          # not in CasADi's type stubs
    return {"ipopt": version_of("libipopt"), "fatrop": version_of("libfatrop"),
            "mumps": version_of("libcoinmumps"), "sqpmethod": f"casadi {cv}", "qrqp": f"casadi {cv}"}


def environment_info() -> dict[str, Any]:
    """What a run was made with: toolkit version and commit, Python, platform, libraries, solvers.

    Flat keys ``uavtrack`` (version), ``git_commit``, ``git_dirty``, ``python``, ``platform`` and
    one per library of :data:`LIBRARIES`; ``solvers`` maps solver names to versions
    (:func:`solver_versions`).
    """
    tk = toolkit_version()
    info: dict[str, Any] = {"uavtrack": tk["version"], "git_commit": tk["git_commit"], "git_dirty": tk["git_dirty"],
                            "python": platform.python_version(), "platform": platform.platform()}
    info.update(library_versions())
    info["solvers"] = solver_versions()
    return info


def invocation_info(argv: list[str] | None = None) -> dict[str, Any]:
    """How and when a run was started: ``command_line`` (as typed, shell-quoted; the program as
    its file name), ``working_directory``, ``utc`` (ISO 8601 time stamp, seconds) and ``host``."""
    argv = list(sys.argv if argv is None else argv)
    if argv:
        argv[0] = Path(argv[0]).name or argv[0]
    return {"command_line": shlex.join(argv), "working_directory": os.getcwd(),
            "utc": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds").replace("+00:00", "Z"),
            "host": socket.gethostname()}


def deterministic_meta(meta: Mapping[str, Any]) -> dict[str, Any]:
    """``meta`` without the entries that differ between otherwise identical runs.

    Drops :data:`NONDETERMINISTIC_META` and, inside ``meta["campaign"]``,
    :data:`NONDETERMINISTIC_CAMPAIGN_META`. Two runs of the same scenario, seed and installation
    give equal deterministic metadata.
    """
    out = {k: v for k, v in meta.items() if k not in NONDETERMINISTIC_META}
    if isinstance(out.get("campaign"), Mapping):
        out["campaign"] = {k: v for k, v in out["campaign"].items() if k not in NONDETERMINISTIC_CAMPAIGN_META}
    return out
