"""``uavtrack cache info|warm|clear`` and what they stand on: the cache's listing, its clearing (never a
file it did not write) and the plan of what a build would compile."""
from __future__ import annotations

import json

import casadi as ca
import pytest

from uavtrack.core import compile_cache as cc
from uavtrack.estimation import pcrb
from uavtrack.sim.closed_loop import compiled_step
from uavtrack.sim.cli.cache import build_estimate, planned_builds
from uavtrack.sim.cli.main import main
from tests.conftest import EXAMPLES


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv(cc.CACHE_ENV, str(tmp_path / "cache"))
    monkeypatch.setenv("UAVTRACK_CODEGEN", "1")         # the suite runs uncompiled by default
    monkeypatch.setattr(cc, "_loaded", {})
    monkeypatch.setattr(compiled_step, "_built", {})     # the closed loop's per-process memo
    monkeypatch.setattr(pcrb, "_buffered", {})
    if cc.find_compiler() is None:
        pytest.skip("no C compiler")
    return tmp_path / "cache" / "codegen"


def _tiny(tag: str, scale: float) -> None:
    x = ca.SX.sym("x")
    fns, compiled = cc.cached_functions(tag, {"scale": scale}, ["f"], lambda: [ca.Function("f", [x], [scale * x])])
    assert compiled and float(fns["f"](2.0)) == 2.0 * scale


def test_info_lists_the_libraries_with_their_records(cache, capsys):
    assert main(["cache", "info"]) == 0
    assert "no compiled libraries" in capsys.readouterr().out
    _tiny("tiny", 3.0)
    entries = cc.cache_entries()
    assert [e.tag for e in entries] == ["tiny"] and entries[0].ours
    record = entries[0].record
    assert record["tag"] == "tiny" and record["build_s"] >= 0
    assert main(["cache", "info"]) == 0
    out = capsys.readouterr().out
    assert entries[0].path.name in out and ": ok" in out and "1 library" in out
    assert build_estimate("tiny") == pytest.approx(record["build_s"])


def test_clear_removes_what_the_cache_wrote_and_nothing_else(cache, tmp_path, capsys):
    _tiny("tiny", 3.0)
    _tiny("tiny", 5.0)
    ours = [e.path for e in cc.cache_entries()]
    assert len(ours) == 2
    # what the cache cannot tell it wrote: a library without a record, one whose bytes are not those
    # recorded, a record without its library, any other file, and a link to a file outside the cache
    (cache / "foreign.so").write_bytes(b"\x7fELF not ours")
    tampered = cache / "tiny_0123456789abcdef0123.so"
    tampered.write_bytes(b"changed")
    (cache / "tiny_0123456789abcdef0123.json").write_text(json.dumps(
        {"version": cc.RECORD_VERSION, "key": "0123456789abcdef0123", "sha256": "0" * 64}))
    (cache / "orphan_aaaaaaaaaaaaaaaaaaaa.json").write_text("{}")
    (cache / "notes.txt").write_text("mine")
    outside = tmp_path / "outside.so"
    outside.write_bytes(b"user's library")
    (cache / "link_bbbbbbbbbbbbbbbbbbbb.so").symlink_to(outside)
    foreign = sorted(p.name for p in cache.iterdir() if p not in ours and p.suffix not in (".lock",)
                     and p.with_suffix(".so") not in ours)
    assert main(["cache", "clear"]) == 0
    out = capsys.readouterr().out
    assert "removed 2 libraries (6 files)" in out and "left 6 file(s)" in out
    assert sorted(p.name for p in cache.iterdir()) == foreign
    assert outside.read_bytes() == b"user's library" and tampered.read_bytes() == b"changed"
    assert (cache / "notes.txt").read_text() == "mine"
    # with only its own files the directory goes too; clearing an empty cache is no error
    for name in foreign:
        (cache / name).unlink()
    _tiny("tiny", 7.0)
    removed, kept = cc.clear_cache()
    assert kept == [] and not cache.exists() and len(removed) == 3
    assert main(["cache", "clear"]) == 0 and "removed 0 libraries" in capsys.readouterr().out


def test_planning_names_what_a_run_compiles_and_compiles_nothing(cache, two_uavs):
    builds = planned_builds(two_uavs)
    assert [tag for tag, _ in builds] == ["rti", "loop", "pcrb"], builds
    assert "2-UAV" in builds[0][1]
    assert not cache.exists() or not any(cache.glob("*.so"))


def test_warm_compiles_what_the_first_run_would_and_then_nothing(cache, capsys):
    scenario = str(EXAMPLES / "two_uavs.toml")
    assert main(["cache", "warm", scenario, "--controller", "cruise"]) == 0
    out = capsys.readouterr().out
    assert "2 libraries to compile" in out and "to compile: the plant and filter step of a 2-UAV run" in out
    assert sorted(e.tag for e in cc.cache_entries()) == ["loop", "pcrb"]
    assert main(["cache", "warm", scenario, "--controller", "cruise"]) == 0
    assert "everything is compiled already" in capsys.readouterr().out


def test_bench_says_what_it_will_compile_before_it_starts(cache):
    from uavtrack.sim.cli.bench import announce_compiles

    lines: list[str] = []
    total = announce_compiles(["rti", "cruise"], [2], EXAMPLES, echo=lines.append)
    assert lines[0] == "  to compile: the RTI functions of a 2-UAV problem (about 10 s)", lines
    assert lines[1].startswith("  to compile: the plant and filter step of a 2-UAV run")
    assert lines[2] == "  to compile: the PCRB recursion (about 2 s)"
    assert "in all" in lines[-1] and total == pytest.approx(build_estimate("rti") + build_estimate("loop")
                                                            + build_estimate("pcrb"))
    assert not any(cache.glob("*.so")) if cache.exists() else True
