"""Run directories: lossless round trip, no silent overwrite, clear errors on damaged files."""
from __future__ import annotations

import json

import numpy as np
import pytest

from uavtrack.sim.planners.registry import build_controller
from uavtrack.sim.results.run_result import META_FILE, RESULTS_FILE, SCHEMA_VERSION, TIMING_FILE, ResultsError, RunResult
from uavtrack.sim.closed_loop.runner import run_closed_loop
from uavtrack.sim.config.scenario import Scenario
from tests.scenario_data import close_range_raw


@pytest.fixture(scope="module")
def result() -> RunResult:
    sc = Scenario.from_dict(close_range_raw(2, duration=10.0))
    return run_closed_loop(sc, build_controller(sc), seed=2, progress=False)


def _snapshot(directory):
    return {p.name: p.read_bytes() for p in sorted(directory.iterdir())}


def test_save_then_load_gives_identical_arrays_and_metadata(result, tmp_path):
    out = result.save(tmp_path / "run")
    assert sorted(p.name for p in out.iterdir()) == sorted([RESULTS_FILE, TIMING_FILE, META_FILE])
    back = RunResult.load(out)
    assert sorted(back.arrays) == sorted(result.arrays)
    for key, value in result.arrays.items():
        got = back.arrays[key]
        assert got.dtype == value.dtype and got.shape == value.shape, key
        assert got.tobytes() == value.tobytes(), key
    expected_meta = json.loads(json.dumps(result.meta))
    assert {k: v for k, v in back.meta.items() if k != "schema_version"} == expected_meta
    assert back.meta["schema_version"] == SCHEMA_VERSION
    # The stored scenario rebuilds the very scenario that was run.
    assert Scenario.from_dict(back.meta["scenario"]) == Scenario.from_dict(result.meta["scenario"])


def test_save_refuses_an_existing_directory_and_leaves_it_untouched(result, tmp_path):
    out = result.save(tmp_path / "run")
    before = _snapshot(out)
    other = RunResult(arrays={**result.arrays, "entropy": result["entropy"] + 1.0}, meta=result.meta)
    with pytest.raises(ResultsError, match="already exists"):
        other.save(out)
    assert _snapshot(out) == before
    assert not [p for p in tmp_path.iterdir() if p.name != "run"], "no temporary directory left behind"
    other.save(out, force=True)
    np.testing.assert_array_equal(RunResult.load(out)["entropy"], result["entropy"] + 1.0)


def test_object_arrays_are_refused_not_pickled(result, tmp_path):
    bad = RunResult(arrays={**result.arrays, "junk": np.array([{"a": 1}], dtype=object)}, meta={})
    with pytest.raises(ResultsError, match="pickle"):
        bad.save(tmp_path / "run")
    assert not (tmp_path / "run").exists()
    assert list(tmp_path.iterdir()) == []


def test_missing_directory_is_a_clear_error(tmp_path):
    with pytest.raises(ResultsError, match="no such results directory"):
        RunResult.load(tmp_path / "nothing")


@pytest.mark.parametrize("damage, message", [
    (lambda d: (d / META_FILE).unlink(), "meta.json is missing"),
    (lambda d: (d / META_FILE).write_text("{not json"), "not valid JSON"),
    (lambda d: (d / META_FILE).write_text(json.dumps({"schema_version": 99})), "schema_version 99"),
    (lambda d: (d / RESULTS_FILE).write_bytes((d / RESULTS_FILE).read_bytes()[:500]), "truncated or corrupt"),
    (lambda d: (d / RESULTS_FILE).unlink(), "file is missing"),
])
def test_damaged_run_directory_gives_one_line(result, tmp_path, damage, message):
    out = result.save(tmp_path / "run")
    damage(out)
    with pytest.raises(ResultsError, match=message) as err:
        RunResult.load(out)
    assert "\n" not in str(err.value)


def test_missing_required_array_is_named(result, tmp_path):
    arrays = {k: v for k, v in result.arrays.items() if k != "entropy"}
    out = RunResult(arrays=arrays, meta=result.meta).save(tmp_path / "run")
    with pytest.raises(ResultsError, match="missing arrays entropy"):
        RunResult.load(out)


def test_results_file_loads_with_plain_numpy_without_pickle(result, tmp_path):
    out = result.save(tmp_path / "run")
    with np.load(out / RESULTS_FILE, allow_pickle=False) as data:
        assert "solve_time" not in data.files      # wall-clock times live in timing.npz
        np.testing.assert_array_equal(data["target_state"], result["target_state"])


def test_run_directory_is_readable_by_others(result, tmp_path):
    out = result.save(tmp_path / "run")
    assert out.stat().st_mode & 0o777 == 0o755
