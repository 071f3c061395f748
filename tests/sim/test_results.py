"""Run directories: lossless round trip, byte-identical reruns, no silent overwrite, one clear line on damaged files."""
from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import uavtrack.sim.results.run_result as results_mod
from uavtrack.sim.cli.main import main as cli_main
from uavtrack.sim.closed_loop.runner import build_controller
from uavtrack.sim.results.io import read_npz, write_npz
from uavtrack.sim.results.run_result import (META_FILE, REQUIRED_ARRAYS, RESULTS_FILE, SCHEMA_VERSION, TIMING_FILE,
                                             TIMING_KEYS, ResultsError, RunResult)
from uavtrack.sim.closed_loop.runner import run_closed_loop
from uavtrack.sim.config.scenario import load_scenario

REPO = Path(__file__).resolve().parents[2]
TWO_UAVS = REPO / "examples" / "two_uavs.toml"


def short_run(seed: int = 0, duration: float = 10.0) -> RunResult:
    s = load_scenario(TWO_UAVS)
    return run_closed_loop(s, build_controller(s), seed=seed, duration=duration)


@pytest.fixture(scope="module")
def fresh_run() -> RunResult:
    """A 10 s run of the two-UAV example (seed 0), flown once per module."""
    return short_run()


@pytest.fixture(scope="module")
def saved_run(fresh_run, tmp_path_factory) -> Path:
    return fresh_run.save(tmp_path_factory.mktemp("runs") / "run")


@pytest.fixture
def run_copy(saved_run, tmp_path) -> Path:
    """A fresh copy of a complete run directory to damage."""
    return Path(shutil.copytree(saved_run, tmp_path / "copy"))


def _snapshot(directory):
    return {p.name: p.read_bytes() for p in sorted(directory.iterdir())}


def load_error(directory: Path) -> str:
    with pytest.raises(ResultsError) as err:
        RunResult.load(directory)
    msg = str(err.value)
    assert "\n" not in msg and "Traceback" not in msg
    return msg


# ------------------------------------------------------------ round trip
def test_a_saved_run_loads_back_with_every_array_and_the_metadata(fresh_run, saved_run):
    original = fresh_run
    loaded = RunResult.load(saved_run)
    assert set(loaded.arrays) == set(original.arrays)
    for key, value in original.arrays.items():
        if key not in TIMING_KEYS:
            np.testing.assert_array_equal(loaded[key], value, err_msg=key)
            assert loaded[key].dtype == value.dtype, key
    assert loaded.meta["schema_version"] == SCHEMA_VERSION
    assert loaded.meta["seed"] == 0 and loaded.meta["scenario"] == original.meta["scenario"]


def test_timing_arrays_live_in_their_own_file(saved_run):
    assert set(read_npz(saved_run / TIMING_FILE)) == set(TIMING_KEYS)
    assert not set(read_npz(saved_run / RESULTS_FILE)) & set(TIMING_KEYS)


# ------------------------------------------------------- reproducibility
def test_the_same_seed_gives_byte_identical_results_and_meta(tmp_path):
    from uavtrack.sim.results.provenance import deterministic_meta

    a = short_run(seed=5).save(tmp_path / "a")
    b = short_run(seed=5).save(tmp_path / "b")
    assert (a / RESULTS_FILE).read_bytes() == (b / RESULTS_FILE).read_bytes()
    # meta.json differs only in when, where and how the run was started ("invocation").
    meta_a, meta_b = (json.loads((d / META_FILE).read_text()) for d in (a, b))
    assert deterministic_meta(meta_a) == deterministic_meta(meta_b)
    assert set(meta_a) - set(deterministic_meta(meta_a)) == {"invocation"}


def test_a_different_seed_gives_different_results_bytes(tmp_path):
    a = short_run(seed=5).save(tmp_path / "a")
    c = short_run(seed=6).save(tmp_path / "c")
    assert (a / RESULTS_FILE).read_bytes() != (c / RESULTS_FILE).read_bytes()


def test_the_cli_twice_with_one_seed_writes_identical_results(tmp_path):
    for name in ("one", "two"):
        assert cli_main(["run", str(TWO_UAVS), "--seed", "3", "--duration", "5", "--quiet",
                         "--out", str(tmp_path / name)]) == 0
    assert (tmp_path / "one" / RESULTS_FILE).read_bytes() == (tmp_path / "two" / RESULTS_FILE).read_bytes()


# -------------------------------------------------------- damaged files
def test_a_truncated_results_file_is_one_clear_line(run_copy):
    data = (run_copy / RESULTS_FILE).read_bytes()
    (run_copy / RESULTS_FILE).write_bytes(data[: len(data) // 2])
    msg = load_error(run_copy)
    assert RESULTS_FILE in msg and "truncated or corrupt" in msg


@pytest.mark.parametrize("damage", ["empty", "last_bytes", "flipped_byte", "directory"])
def test_other_damage_to_the_results_file_is_one_clear_line(run_copy, damage):
    path = run_copy / RESULTS_FILE
    data = bytearray(path.read_bytes())
    if damage == "empty":
        path.write_bytes(b"")
    elif damage == "last_bytes":
        path.write_bytes(bytes(data[:-10]))
    elif damage == "flipped_byte":    # inside the stored bytes of the largest array (a flip in a local
        import zipfile                   # header's copy of a size is harmless: zip reads the central one)
        info = max(zipfile.ZipFile(path).infolist(), key=lambda i: i.compress_size)
        start = info.header_offset + 30 + len(info.filename.encode()) + len(info.extra)
        data[start + info.compress_size // 2] ^= 0xFF
        path.write_bytes(bytes(data))
    else:
        path.unlink()
        path.mkdir()
    msg = load_error(run_copy)
    assert RESULTS_FILE in msg


def test_damage_to_a_members_local_header_sizes_or_crc_is_one_clear_line(run_copy):
    """zipfile reads a member with the central directory's sizes and checks only the data's CRC:
    a byte flipped in a local header's CRC, compressed or uncompressed size must not pass."""
    import zipfile

    path = run_copy / RESULTS_FILE
    clean = path.read_bytes()
    with zipfile.ZipFile(path) as zf:
        offsets = [i.header_offset for i in zf.infolist()]
    for offset in (offsets[0], offsets[len(offsets) // 2], offsets[-1]):
        for field in (14, 18, 22):                  # CRC-32, compressed size, uncompressed size
            data = bytearray(clean)
            data[offset + field] ^= 0x01
            path.write_bytes(bytes(data))
            msg = load_error(run_copy)
            assert RESULTS_FILE in msg and "disagrees with the zip directory" in msg, (offset, field, msg)
    path.write_bytes(clean)
    assert RunResult.load(run_copy) is not None


def test_a_missing_results_file_is_named(run_copy):
    (run_copy / RESULTS_FILE).unlink()
    assert "results.npz: file is missing" in load_error(run_copy)


def test_a_missing_meta_file_is_named(run_copy):
    (run_copy / META_FILE).unlink()
    assert "meta.json is missing" in load_error(run_copy)


@pytest.mark.parametrize("content, words", [(b'{"seed": ', "not valid JSON"), (b"[1, 2]", "JSON object"),
                                            (b"\xff\xfe\x00", "not valid JSON")])
def test_a_corrupt_meta_file_is_one_clear_line(run_copy, content, words):
    (run_copy / META_FILE).write_bytes(content)
    msg = load_error(run_copy)
    assert META_FILE in msg and words in msg


@pytest.mark.parametrize("version", [0, 2, "1", None, True, 1.0], ids=["0", "2", "str", "missing", "true", "float"])
def test_a_wrong_schema_version_says_which_versions_are_read(run_copy, version):
    """JSON ``true`` and ``1.0`` compare equal to 1 in Python; neither is the integer version 1."""
    meta = json.loads((run_copy / META_FILE).read_text())
    if version is None:
        del meta["schema_version"]
    else:
        meta["schema_version"] = version
    (run_copy / META_FILE).write_text(json.dumps(meta))
    msg = load_error(run_copy)
    assert META_FILE in msg and "schema_version" in msg and f"reads {SCHEMA_VERSION}" in msg \
        or f"reads schema_version {SCHEMA_VERSION}" in msg, msg
    if version is None:
        assert "has no schema_version" in msg
    else:
        assert repr(version) in msg


def test_missing_arrays_are_listed_by_name(run_copy):
    arrays = read_npz(run_copy / RESULTS_FILE)
    del arrays["entropy"], arrays["control"]
    write_npz(run_copy / RESULTS_FILE, arrays)
    msg = load_error(run_copy)
    assert "missing arrays" in msg and "control" in msg and "entropy" in msg


def test_every_required_array_is_checked(run_copy):
    arrays = read_npz(run_copy / RESULTS_FILE)
    for key in REQUIRED_ARRAYS:
        if key in TIMING_KEYS:
            continue
        partial = {k: v for k, v in arrays.items() if k != key}
        write_npz(run_copy / RESULTS_FILE, partial)
        assert key in load_error(run_copy)


def test_pickled_arrays_are_refused_on_load_and_on_save(run_copy):
    np.savez(run_copy / RESULTS_FILE, t=np.array([object(), 1], dtype=object))
    assert "refusing to unpickle" in load_error(run_copy)
    bad = RunResult(arrays={"t": np.array([object()], dtype=object)})
    with pytest.raises(ResultsError, match="dtype object; refusing to pickle"):
        bad.save(run_copy.parent / "pickled")
    assert not (run_copy.parent / "pickled").exists()


def test_a_corrupt_timing_file_is_named(run_copy):
    (run_copy / TIMING_FILE).write_bytes(b"xx")
    assert TIMING_FILE in load_error(run_copy)


def test_not_a_directory_is_one_clear_line(tmp_path):
    assert "no such results directory" in load_error(tmp_path / "nowhere")


# -------------------------------------------------------------- writing
def test_save_refuses_to_overwrite_without_force_and_replaces_with_it(saved_run, tmp_path):
    out = Path(shutil.copytree(saved_run, tmp_path / "out"))
    before = (out / RESULTS_FILE).read_bytes()
    with pytest.raises(ResultsError, match="already exists; pass --force"):
        short_run(seed=9, duration=1.0).save(out)
    assert (out / RESULTS_FILE).read_bytes() == before
    short_run(seed=9, duration=1.0).save(out, force=True)
    assert RunResult.load(out).meta["seed"] == 9
    assert [p.name for p in tmp_path.iterdir()] == ["out"]        # no temporary directories left


def test_force_never_replaces_a_directory_that_is_not_a_run(tmp_path):
    precious = tmp_path / "precious"
    precious.mkdir()
    (precious / "thesis.tex").write_text("do not delete")
    with pytest.raises(ResultsError, match="not a results directory"):
        short_run(duration=1.0).save(precious, force=True)
    assert (precious / "thesis.tex").read_text() == "do not delete"


def test_an_interrupted_save_leaves_neither_a_partial_run_nor_the_old_one_damaged(saved_run, tmp_path, monkeypatch):
    out = Path(shutil.copytree(saved_run, tmp_path / "out"))
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    calls = []

    real = results_mod.npz_bytes

    def failing_write(arrays):
        calls.append(sorted(arrays))
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(arrays)

    monkeypatch.setattr(results_mod, "npz_bytes", failing_write)
    with pytest.raises(KeyboardInterrupt):
        short_run(seed=9, duration=1.0).save(out, force=True)
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert [p.name for p in tmp_path.iterdir()] == ["out"]
    calls.clear()
    with pytest.raises(KeyboardInterrupt):
        short_run(seed=9, duration=1.0).save(tmp_path / "new")
    assert not (tmp_path / "new").exists()


def test_a_failure_while_swapping_in_the_new_run_restores_the_old_one(saved_run, tmp_path, monkeypatch):
    out = Path(shutil.copytree(saved_run, tmp_path / "out"))
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    real_replace, calls = results_mod.os.replace, []

    def failing_replace(src, dst):
        calls.append((src, dst))
        if len(calls) == 2:                      # old -> backup done; new -> out fails
            raise OSError(28, "No space left on device")
        return real_replace(src, dst)

    monkeypatch.setattr(results_mod, "_renameat2", None)   # the two-rename scheme of systems without RENAME_EXCHANGE
    monkeypatch.setattr(results_mod.os, "replace", failing_replace)
    with pytest.raises(OSError):
        short_run(seed=9, duration=1.0).save(out, force=True)
    monkeypatch.undo()
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert [p.name for p in tmp_path.iterdir()] == ["out"]


# ------------------------------------------------------ paths on the CLI
def run_cli(capsys, *argv) -> tuple[int, list[str]]:
    code = cli_main(["run", *argv, "--quiet"])
    err = capsys.readouterr().err
    assert "Traceback" not in err
    return code, err.splitlines()


def test_run_on_an_existing_out_dir_needs_force(saved_run, tmp_path, capsys):
    out = Path(shutil.copytree(saved_run, tmp_path / "out"))
    before = (out / RESULTS_FILE).read_bytes()
    code, lines = run_cli(capsys, str(TWO_UAVS), "--duration", "1", "--out", str(out))
    assert code == 2 and len(lines) == 1 and "already exists; use --force" in lines[0]
    assert (out / RESULTS_FILE).read_bytes() == before
    code, _ = run_cli(capsys, str(TWO_UAVS), "--duration", "1", "--seed", "4", "--out", str(out), "--force")
    assert code == 0 and RunResult.load(out).meta["seed"] == 4


@pytest.mark.parametrize("case", ["missing", "directory", "not_toml", "binary"])
def test_a_bad_scenario_path_is_one_line_before_any_work(tmp_path, capsys, case):
    path = tmp_path / "s.toml"
    if case == "directory":
        path.mkdir()
    elif case == "not_toml":
        path.write_text("Ts = = 0.5\n")
    elif case == "binary":
        path.write_bytes(b"\xff\xfe\x00\x01")
    code, lines = run_cli(capsys, str(path), "--out", str(tmp_path / "out"))
    assert code == 2 and len(lines) == 1 and str(path) in lines[0]
    assert {"missing": "not found", "directory": "is not a file", "not_toml": "not valid TOML",
            "binary": "not a text"}[case] in lines[0]
    assert not (tmp_path / "out").exists()


def test_an_out_dir_below_a_file_is_refused_before_any_work(tmp_path, capsys, monkeypatch):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    monkeypatch.setattr("uavtrack.sim.closed_loop.runner.run_closed_loop", lambda *a, **k: pytest.fail("work started"))
    code, lines = run_cli(capsys, str(TWO_UAVS), "--out", str(blocker / "run"))
    assert code == 2 and len(lines) == 1 and "is not a directory" in lines[0]
    code, lines = run_cli(capsys, str(TWO_UAVS), "--out", str(blocker), "--force")
    assert code == 2 and len(lines) == 1 and "not a directory" in lines[0]
    assert blocker.read_text() == "x"


def test_force_on_a_foreign_directory_is_refused_before_any_work(tmp_path, capsys, monkeypatch):
    (tmp_path / "notes.txt").write_text("keep")
    monkeypatch.setattr("uavtrack.sim.closed_loop.runner.run_closed_loop", lambda *a, **k: pytest.fail("work started"))
    code, lines = run_cli(capsys, str(TWO_UAVS), "--out", str(tmp_path), "--force")
    assert code == 2 and len(lines) == 1 and "not a results directory" in lines[0]
    assert (tmp_path / "notes.txt").read_text() == "keep"


def test_bad_numbers_on_the_command_line_are_one_line(tmp_path, capsys):
    code, lines = run_cli(capsys, str(TWO_UAVS), "--duration", "0.1", "--out", str(tmp_path / "o"))
    assert code == 2 and len(lines) == 1 and "--duration" in lines[0]
    code, lines = run_cli(capsys, str(TWO_UAVS), "--seed", "-1", "--out", str(tmp_path / "o"))
    assert code == 2 and len(lines) == 1 and "--seed" in lines[0]
    code, lines = run_cli(capsys, str(TWO_UAVS), "--controller", "warp", "--out", str(tmp_path / "o"))
    assert code == 2 and len(lines) == 1 and "'warp'" in lines[0] and "cruise" in lines[0]
    assert not (tmp_path / "o").exists()


def test_python_m_sim_run_refuses_an_existing_out_dir_in_a_subprocess(saved_run, tmp_path):
    out = Path(shutil.copytree(saved_run, tmp_path / "out"))
    proc = subprocess.run([sys.executable, "-m", "uavtrack", "run", str(TWO_UAVS), "--out", str(out)],
                          cwd=REPO, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert len(proc.stderr.splitlines()) == 1 and "already exists" in proc.stderr
    assert "Traceback" not in proc.stderr



# ---------------------------------------------------------- saving
def test_save_refuses_an_existing_directory_and_leaves_it_untouched(saved_run, tmp_path):
    result = RunResult.load(saved_run)
    out = result.save(tmp_path / "run")
    before = _snapshot(out)
    other = RunResult(arrays={**result.arrays, "entropy": result["entropy"] + 1.0}, meta=result.meta)
    with pytest.raises(ResultsError, match="already exists"):
        other.save(out)
    assert _snapshot(out) == before
    assert not [p for p in tmp_path.iterdir() if p.name != "run"], "no temporary directory left behind"
    other.save(out, force=True)
    np.testing.assert_array_equal(RunResult.load(out)["entropy"], result["entropy"] + 1.0)


def test_object_arrays_are_refused_not_pickled(saved_run, tmp_path):
    result = RunResult.load(saved_run)
    bad = RunResult(arrays={**result.arrays, "junk": np.array([{"a": 1}], dtype=object)}, meta={})
    with pytest.raises(ResultsError, match="pickle"):
        bad.save(tmp_path / "run")
    assert not (tmp_path / "run").exists()
    assert list(tmp_path.iterdir()) == []


def test_results_file_loads_with_plain_numpy_without_pickle(saved_run, tmp_path):
    result = RunResult.load(saved_run)
    out = result.save(tmp_path / "run")
    with np.load(out / RESULTS_FILE, allow_pickle=False) as data:
        assert "solve_time" not in data.files      # wall-clock times live in timing.npz
        np.testing.assert_array_equal(data["target_state"], result["target_state"])


def test_run_directory_is_readable_by_others(saved_run, tmp_path):
    result = RunResult.load(saved_run)
    out = result.save(tmp_path / "run")
    assert out.stat().st_mode & 0o777 == 0o755


def test_the_records_page_table_of_result_arrays_is_written_from_the_schema():
    from uavtrack.sim.results.schema import markdown_table
    text = (REPO / "docs" / "records.md").read_text()
    begin = text.index("<!-- result schema: written from uavtrack.sim.results.schema.markdown_table() -->\n")
    end = text.index("\n<!-- end of result schema -->")
    assert text[begin:end].split("\n", 1)[1] == markdown_table()


@pytest.mark.parametrize("duration", [float("nan"), float("inf"), -float("inf")])
def test_a_non_finite_duration_is_refused_in_one_line_before_anything_is_flown(two_uavs, duration):
    from uavtrack.sim.closed_loop.runner import simulate
    with pytest.raises(ValueError, match=r"must be a finite number of seconds"):
        simulate(two_uavs, "cruise", duration=duration)
