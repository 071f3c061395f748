"""The compiled-code cache heals: damaged or foreign libraries are rebuilt, an unusable cache falls back."""
from __future__ import annotations

import itertools
import logging
import os
import shutil

import casadi as ca
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from uavtrack.core import compile_cache

pytestmark = pytest.mark.skipif(compile_cache.find_compiler() is None, reason="no C compiler on this machine")


def _square(scale: float):
    x = ca.SX.sym("x", 3)
    return [ca.Function("sq", [x], [scale * x ** 2])]


def _get(scale: float = 2.0, structure: dict | None = None):
    return compile_cache.cached_functions("t", structure or {"scale": scale}, ["sq"], lambda: _square(scale),
                                          what="a test function")


def _value(fns) -> np.ndarray:
    return np.asarray(fns["sq"](np.array([1.0, 2.0, 3.0]))).ravel()


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("UAVTRACK_CACHE", str(tmp_path / "cache"))
    monkeypatch.setattr(compile_cache, "_loaded", {})
    monkeypatch.setattr(compile_cache, "_warned", set())
    return tmp_path / "cache" / "codegen"


def _fresh(monkeypatch):
    monkeypatch.setattr(compile_cache, "_loaded", {})
    monkeypatch.setattr(compile_cache, "_warned", set())


def _lines(caplog) -> list[str]:
    return [r.getMessage() for r in caplog.records if r.name == "uavtrack.codegen"]


def test_a_library_is_stored_with_its_record_and_loaded_without_a_build(cache, monkeypatch, caplog):
    fns, compiled = _get()
    assert compiled and _value(fns).tolist() == [2.0, 8.0, 18.0]
    (lib,) = cache.glob("t_*.so")
    assert lib.with_suffix(".json").is_file()
    _fresh(monkeypatch)
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="uavtrack.codegen"):
        fns, compiled = compile_cache.cached_functions("t", {"scale": 2.0}, ["sq"], lambda: pytest.fail("rebuilt"))
    assert compiled and not _lines(caplog)


_COUNTER = itertools.count()
DAMAGES = ("truncate", "random", "flip", "empty", "directory", "foreign", "no_record", "bad_record", "symlink")


def _damage(lib, kind: str, rng: np.random.Generator, foreign) -> None:
    data = lib.read_bytes()
    lib.unlink()                       # a new file: the loaded library's pages stay as they were
    lib.write_bytes(data)
    if kind == "truncate":
        lib.write_bytes(data[: int(rng.integers(1, len(data)))])
    elif kind == "random":
        lib.write_bytes(rng.bytes(int(rng.integers(1, 20000))))
    elif kind == "flip":
        i = int(rng.integers(0, len(data)))
        lib.write_bytes(data[:i] + bytes([data[i] ^ 0xFF]) + data[i + 1:])
    elif kind == "empty":
        lib.write_bytes(b"")
    elif kind == "directory":
        lib.unlink()
        lib.mkdir()
        (lib / "keep.txt").write_text("mine")
    elif kind == "foreign":       # a library (and its record) of another structure copied in
        shutil.copy(foreign, lib)
        shutil.copy(foreign.with_suffix(".json"), lib.with_suffix(".json"))
    elif kind == "no_record":
        lib.with_suffix(".json").unlink()
    elif kind == "bad_record":
        lib.with_suffix(".json").write_bytes(rng.bytes(30))
    elif kind == "symlink":
        lib.unlink()
        lib.symlink_to(foreign)


@settings(max_examples=18, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(kind=st.sampled_from(DAMAGES), seed=st.integers(0, 2**32 - 1))
def test_a_damaged_or_foreign_cached_library_is_rebuilt_or_bypassed_with_one_line(tmp_path, monkeypatch, caplog,
                                                                                 kind, seed):
    root = tmp_path / f"cache{next(_COUNTER)}"          # a path of its own: nothing loaded from it yet
    monkeypatch.setenv("UAVTRACK_CACHE", str(root))
    cache = root / "codegen"
    _fresh(monkeypatch)
    _get(3.0)
    (foreign,) = cache.glob("t_*.so")
    _get(2.0)
    lib = next(p for p in cache.glob("t_*.so") if p != foreign)
    _damage(lib, kind, np.random.default_rng(seed), foreign)
    _fresh(monkeypatch)
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="uavtrack.codegen"):
        fns, compiled = _get(2.0)
    assert _value(fns).tolist() == [2.0, 8.0, 18.0]          # never the foreign functions
    lines = _lines(caplog)
    assert lines and all("\n" not in line for line in lines)
    if kind in ("directory", "symlink"):                     # not ours to replace: uncompiled, the entry kept
        assert not compiled and len(lines) == 1 and "not a regular file" in lines[0]
        assert lib.is_symlink() or (lib / "keep.txt").read_text() == "mine"
    else:
        assert compiled and len(lines) == 1 and "again" in lines[0]
        assert compile_cache.library_problem(lib, lib.stem.split("_", 1)[1]) is None


@pytest.mark.parametrize("kind", ["file", "readonly"])
def test_an_unusable_cache_location_falls_back_to_uncompiled_functions_with_one_line(tmp_path, monkeypatch,
                                                                                   caplog, kind):
    target = tmp_path / "c"
    if kind == "file":
        target.write_text("not a directory")
    else:
        target.mkdir()
        target.chmod(0o555)
        if os.geteuid() == 0:
            pytest.skip("root writes to read-only directories")
    monkeypatch.setenv("UAVTRACK_CACHE", str(target))
    _fresh(monkeypatch)
    with caplog.at_level(logging.WARNING, logger="uavtrack.codegen"):
        fns, compiled = _get(2.0)
        _fresh(monkeypatch)
    assert not compiled and _value(fns).tolist() == [2.0, 8.0, 18.0]
    lines = _lines(caplog)
    assert len(lines) == 1 and "cannot be used" in lines[0] and "run uncompiled" in lines[0]


def test_a_read_only_cache_directory_falls_back_even_for_root(tmp_path, monkeypatch, caplog):
    """EROFS/EACCES seen by the build: simulated by a compiler step that cannot write its output."""
    monkeypatch.setenv("UAVTRACK_CACHE", str(tmp_path / "c"))
    _fresh(monkeypatch)

    def refuse(*args, **kwargs):
        raise OSError(30, "Read-only file system")

    monkeypatch.setattr(compile_cache, "compile_source", refuse)
    with caplog.at_level(logging.WARNING, logger="uavtrack.codegen"):
        fns, compiled = _get(2.0)
    assert not compiled and _value(fns).tolist() == [2.0, 8.0, 18.0]
    assert any("Read-only file system" in line for line in _lines(caplog))


def test_the_cache_follows_xdg_cache_home(tmp_path, monkeypatch):
    monkeypatch.delenv("UAVTRACK_CACHE", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert compile_cache.cache_dir() == tmp_path / "xdg" / "uavtrack" / "codegen"
    monkeypatch.setenv("UAVTRACK_CACHE", str(tmp_path / "mine"))
    assert compile_cache.cache_dir() == tmp_path / "mine" / "codegen"


def test_two_builders_at_once_leave_one_sound_library(cache):
    """Two processes build the same structure at once: both get working functions, the library checks."""
    import subprocess
    import sys

    code = ("import casadi as ca, numpy as np\n"
            "from uavtrack.core import compile_cache as c\n"
            "x = ca.SX.sym('x', 3)\n"
            "f, ok = c.cached_functions('t', {'scale': 5.0}, ['sq'], lambda: [ca.Function('sq', [x], [5.0 * x**2])])\n"
            "print(ok, float(f['sq']([1, 1, 1])[0]))\n")
    env = {**os.environ, "UAVTRACK_CACHE": str(cache.parent)}
    procs = [subprocess.Popen([sys.executable, "-c", code], env=env, stdout=subprocess.PIPE, text=True)
             for _ in range(2)]
    outs = [p.communicate()[0].split() for p in procs]
    assert all(o == ["True", "5.0"] for o in outs)
    (lib,) = cache.glob("t_*.so")
    assert compile_cache.library_problem(lib, lib.stem.split("_", 1)[1]) is None
    assert not list(cache.glob(".*part"))


def test_the_nmpc_cache_key_covers_every_declared_setting_that_shapes_the_nlp():
    """A setting added to [nmpc] enters the key unless it is declared solve-time only."""
    from uavtrack.ocp.problem import NMPCSettings

    fields = set(NMPCSettings.model_fields)
    keyed = set(NMPCSettings().problem_fields())
    assert keyed == fields - {"time_limit", "options"}
    assert set(NMPCSettings().described()) == fields - {"options"}
