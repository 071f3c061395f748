"""A release builds and installs: ``python -m build`` makes the wheel and the sdist from a fresh
clone without tags (its version comes from setuptools-scm all the same), each installs into a
fresh virtual environment, and the README's quick start runs from an empty directory.

The clone is of the committed HEAD. Slow (about a minute): pip's isolated build environment
fetches setuptools and setuptools-scm from the package index.
"""
from __future__ import annotations

import os
import re
import subprocess
import sys
import sysconfig
import tarfile
import venv
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
PEP440 = re.compile(r"^\d+(\.\d+)*(\.dev\d+)?(\+[0-9a-z.]+)?$")


def _env() -> dict[str, str]:
    return {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV", "PYTHONHOME")}


def _run(cmd: list[str], cwd: Path, timeout: float = 1200, env: dict[str, str] | None = None) -> subprocess.CompletedProcess:
    done = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=timeout,
                          env=_env() if env is None else env)
    assert done.returncode == 0, f"{' '.join(cmd)}:\n{done.stdout[-3000:]}\n{done.stderr[-3000:]}"
    return done


def _venv(where: Path) -> Path:
    """A fresh venv that sees this environment's packages (the dependencies) after its own."""
    venv.EnvBuilder(with_pip=True).create(where)
    py = where / ("Scripts" if os.name == "nt" else "bin") / "python"
    purelib = _run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"], where).stdout.strip()
    Path(purelib, "parent_env.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    return py


@pytest.fixture(scope="module")
def dist(tmp_path_factory) -> tuple[Path, Path, str]:
    """(wheel, sdist, the clone's short commit) built from a fresh clone of HEAD without tags."""
    pytest.importorskip("build")
    tmp = tmp_path_factory.mktemp("release")
    clone = tmp / "clone"
    _run(["git", "clone", "--quiet", "--no-tags", str(REPO), str(clone)], tmp)
    head = _run(["git", "rev-parse", "HEAD"], REPO).stdout.strip()
    _run(["git", "checkout", "--quiet", head], clone)
    assert _run(["git", "tag"], clone).stdout.strip() == ""
    # the frontend runs where this test runs (with its path); the backend in pip's isolated environment
    _run([sys.executable, "-m", "build", "--outdir", str(tmp / "dist"), str(clone)], clone, env=dict(os.environ))
    wheels, sdists = list((tmp / "dist").glob("*.whl")), list((tmp / "dist").glob("*.tar.gz"))
    assert len(wheels) == 1 and len(sdists) == 1
    return wheels[0], sdists[0], head[:7]


@pytest.mark.slow
def test_the_wheel_and_the_sdist_carry_the_version_the_types_and_the_examples(dist):
    wheel, sdist, short = dist
    version = wheel.name.split("-")[1]
    assert PEP440.match(version) and short in version, version       # a development version of this commit
    names = zipfile.ZipFile(wheel).namelist()
    assert "uavtrack/py.typed" in names and "uavtrack/examples/two_uavs.toml" in names
    assert "uavtrack/_version.py" in names
    with tarfile.open(sdist) as tar:
        members = {Path(m).relative_to(Path(m).parts[0]).as_posix() for m in tar.getnames() if "/" in m}
    assert {"CHANGELOG.md", "README.md", "uavtrack/py.typed", "examples/two_uavs.toml"} <= members


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["wheel", "sdist"])
def test_each_installs_into_a_fresh_venv_and_the_quick_start_runs(dist, kind, tmp_path):
    wheel, sdist, short = dist
    py = _venv(tmp_path / "venv")
    _run([str(py), "-m", "pip", "install", "--quiet", "--disable-pip-version-check", "--no-deps",
          str(wheel if kind == "wheel" else sdist)], tmp_path)
    empty = tmp_path / "empty"
    empty.mkdir()
    uavtrack = str(py.parent / "uavtrack")
    assert short in _run([uavtrack, "--version"], empty).stdout
    _run([uavtrack, "run", "two_uavs", "--plot"], empty)                   # the README's quick start
    run_dir = empty / "runs" / "two_uavs-rti-seed0"
    assert {"results.npz", "meta.json", "trajectories.png"} <= {p.name for p in run_dir.iterdir()}
    assert "byte-identical" in _run([uavtrack, "rerun", str(run_dir)], empty).stdout
