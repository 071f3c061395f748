"""An installed copy works with no checkout: bundled examples, bench, --version, the commit in meta.json.

Two variants, both in the slow set (``pytest -m slow``; CI's own fresh ``pip install ".[test]"``
makes the same build before every run of the default suite):

* about 30 s: a fresh virtual environment that sees this environment's packages through a
  ``.pth`` file, and ``pip install --no-deps .`` of the checkout (a real build with
  setuptools-scm in pip's isolated build environment);
* several minutes: a plain ``pip install .`` in a fresh virtual environment, dependencies
  included, then the full default ``uavtrack bench --steps 5``.

Both run the installed command from an empty directory, with nothing of the checkout on the
path. The build needs the build requirements (setuptools, setuptools-scm) from the package index.
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sysconfig
import venv
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


def _git_head() -> str:
    return subprocess.run(["git", "rev-parse", "HEAD"], cwd=REPO, capture_output=True, text=True,
                          check=True).stdout.strip()


def _install(tmp: Path, *, with_deps: bool) -> Path:
    """A new venv with the checkout installed by pip; returns its bin directory."""
    env_dir = tmp / "venv"
    venv.EnvBuilder(with_pip=True).create(env_dir)
    bin_dir = env_dir / ("Scripts" if os.name == "nt" else "bin")
    py = bin_dir / "python"
    if not with_deps:
        purelib = subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                                 capture_output=True, text=True, check=True).stdout.strip()
        # This environment's packages, after the new venv's own (a path line: no .pth of it is run).
        Path(purelib, "parent_env.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    had_build = (REPO / "build").exists()
    cmd = [str(py), "-m", "pip", "install", "--quiet", "--disable-pip-version-check"]
    cmd += ([] if with_deps else ["--no-deps"]) + ["."]
    try:
        done = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=1500, env=_clean_env())
    finally:
        if not had_build:
            shutil.rmtree(REPO / "build", ignore_errors=True)
    if done.returncode != 0:
        pytest.fail(f"pip install failed:\n{done.stdout[-3000:]}\n{done.stderr[-3000:]}")
    return bin_dir


def _clean_env() -> dict[str, str]:
    return {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV", "PYTHONHOME")}


def _uavtrack(bin_dir: Path, cwd: Path, *args: str, timeout: float = 900) -> subprocess.CompletedProcess:
    return subprocess.run([str(bin_dir / "uavtrack"), *args], cwd=cwd, capture_output=True, text=True,
                          timeout=timeout, env=_clean_env())


def _check_installed_copy(bin_dir: Path, empty: Path, bench_args: list[str]) -> None:
    where = subprocess.run([str(bin_dir / "python"), "-c", "import uavtrack; print(uavtrack.__file__)"],
                           cwd=empty, capture_output=True, text=True, env=_clean_env())
    assert str(REPO) not in where.stdout and "site-packages" in where.stdout, where.stdout + where.stderr

    version = _uavtrack(bin_dir, empty, "--version")
    head = _git_head()
    assert version.returncode == 0 and version.stdout.startswith("uavtrack ") and head in version.stdout, \
        version.stdout + version.stderr
    meta_version = subprocess.run([str(bin_dir / "python"), "-c",
                                   "from importlib.metadata import version; print(version('uavtrack'))"],
                                  cwd=empty, capture_output=True, text=True, env=_clean_env()).stdout.strip()
    assert version.stdout.split()[1] == meta_version

    run = _uavtrack(bin_dir, empty, "run", "two_uavs", "--controller", "cruise", "--duration", "2",
                    "--out", "r", "--json")
    assert run.returncode == 0, run.stderr
    meta = json.loads((empty / "r" / "meta.json").read_text())
    assert meta["environment"]["git_commit"] == head, "an installed copy knows its commit"
    assert meta["environment"]["uavtrack"] == meta_version

    bench = _uavtrack(bin_dir, empty, "bench", "--steps", "5", *bench_args)
    assert bench.returncode == 0, bench.stdout[-2000:] + bench.stderr[-2000:]
    assert "ipopt" in bench.stdout and "median ms" in bench.stdout
    assert sorted(p.name for p in empty.iterdir()) == ["r"], "bench writes nothing without --out"


@pytest.mark.slow
def test_an_installed_copy_runs_bundled_examples_and_bench_from_an_empty_directory(tmp_path):
    bin_dir = _install(tmp_path, with_deps=False)
    empty = tmp_path / "empty"
    empty.mkdir()
    _check_installed_copy(bin_dir, empty, ["--backends", "ipopt", "--uavs", "2"])


@pytest.mark.slow
def test_a_plain_pip_install_in_a_fresh_venv_runs_the_default_bench(tmp_path):
    bin_dir = _install(tmp_path, with_deps=True)
    empty = tmp_path / "empty"
    empty.mkdir()
    _check_installed_copy(bin_dir, empty, [])
