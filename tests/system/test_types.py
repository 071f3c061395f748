"""The type checker on the library: mypy over the package ``uavtrack`` (its examples excluded).

Every module type-checks cleanly except those in NOT_YET_CLEAN, which still have errors. mypy runs
with pydantic's plugin (``[tool.mypy]`` in pyproject.toml), which reads the Settings models' fields
and defaults. The list only shrinks: a module that becomes
clean must leave it, and a module outside it that gains an error fails the test. The package
ships ``py.typed`` and its public names are visible to the checker."""
from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]

NOT_YET_CLEAN: frozenset[str] = frozenset()
"""Modules (relative to the package) that mypy does not pass yet."""


@pytest.fixture(scope="module")
def cache(tmp_path_factory) -> Path:
    """One mypy cache for the module's runs: the second reuses what the first checked."""
    return tmp_path_factory.mktemp("mypy_cache")


def _mypy(cache: Path, *targets: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "mypy", "--ignore-missing-imports", "--no-error-summary",
                           "--cache-dir", str(cache), *targets],
                          cwd=REPO, capture_output=True, text=True, timeout=900)


def test_mypy_passes_every_module_of_the_library_but_the_listed_ones(cache):
    pytest.importorskip("mypy")
    done = _mypy(cache, "-p", "uavtrack", "--exclude", "uavtrack/examples/")
    failing = {m.group(1) for m in re.finditer(r"^uavtrack/(\S+?\.py):\d+: error:", done.stdout, flags=re.M)}
    assert done.returncode in (0, 1) and "Traceback" not in done.stderr, done.stderr[-2000:]
    new = sorted(failing - NOT_YET_CLEAN)
    assert not new, "mypy errors in modules that passed:\n" + "\n".join(
        line for line in done.stdout.splitlines() if any(line.startswith(f"uavtrack/{m}") for m in new))
    fixed = sorted(NOT_YET_CLEAN - failing)
    assert not fixed, f"these modules pass mypy now; remove them from NOT_YET_CLEAN: {fixed}"


def test_the_public_api_type_checks_for_a_user(tmp_path, cache):
    pytest.importorskip("mypy")
    user = tmp_path / "user.py"
    user.write_text(
        "import uavtrack\n"
        "scenario = uavtrack.load_scenario('examples/two_uavs.toml')\n"
        "result: uavtrack.RunResult = uavtrack.simulate(scenario, duration=10.0, progress=True)\n"
        "try:\n"
        "    uavtrack.RunResult.load('nope')\n"
        "except uavtrack.UavtrackError as err:\n"
        "    problems: list[str] = err.problems\n"
        "n: int = uavtrack.simulate(scenario)\n")           # a RunResult is not an int
    done = _mypy(cache, str(user))
    errors = [line for line in done.stdout.splitlines() if ": error:" in line and "user.py:" in line]
    assert len(errors) == 1 and "user.py:8:" in errors[0] and "RunResult" in errors[0], "\n".join(errors)


def test_the_package_ships_py_typed():
    assert (REPO / "uavtrack" / "py.typed").is_file()
    text = (REPO / "pyproject.toml").read_text()
    assert re.search(r'^uavtrack = \["py.typed"\]', text, flags=re.M)


def test_the_written_out_exports_are_the_lazy_ones():
    import uavtrack
    assert uavtrack.__all__ == sorted(uavtrack._EXPORTS) + ["__version__"]
    for name in uavtrack._EXPORTS:
        assert getattr(uavtrack, name) is not None


def test_every_public_function_and_method_of_the_api_is_annotated():
    import inspect

    import uavtrack
    missing = []
    for name in uavtrack.__all__:
        obj = getattr(uavtrack, name) if name != "__version__" else None
        if inspect.isfunction(obj):
            functions = [(name, obj)]
        elif inspect.isclass(obj) and not getattr(obj, "_is_protocol", False):
            functions = [(f"{name}.{n}", getattr(m, "__func__", m)) for n, m in vars(obj).items()
                         if (inspect.isfunction(getattr(m, "__func__", m))) and (not n.startswith("_") or n == "__init__")]
        else:
            continue
        for qualified, f in functions:
            sig = inspect.signature(f)
            bare = [p for p, v in sig.parameters.items() if v.annotation is inspect.Parameter.empty
                    and p not in ("self", "cls") and v.kind not in (v.VAR_POSITIONAL, v.VAR_KEYWORD)]
            if bare or (sig.return_annotation is inspect.Signature.empty and f.__name__ != "__init__"):
                missing.append(f"{qualified}{sig}")
    assert not missing, "\n".join(missing)
