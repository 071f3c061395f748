"""Issue 12's defects, one test (or a few) each: a careless or hostile user's input, a diverging run,
data next to a run, interrupted replaces, racing campaigns, damaged result files, minor lapses.

Every test goes through what a user touches (the command line, ``Scenario``, ``RunResult``,
``run_campaign``) and checks the outcome that the issue asks for: refused at load with one line
naming the field, or stopped with one line, and nothing written or destroyed that should not be.
The property test of damaged result files is in tests/system/test_properties.py, the signal tests
in tests/system/test_interrupts.py.
"""
from __future__ import annotations

import copy
import json
import math
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from uavtrack.core.errors import ConfigError
from uavtrack.sim.cli.main import main as cli_main
from uavtrack.sim.config.scenario import Scenario, load_scenario
from uavtrack.sim.planners import registry
from uavtrack.sim.results.run_result import META_FILE, RESULTS_FILE, TIMING_FILE, ResultsError, RunResult
from tests.scenario_data import ScriptedController, close_range_raw, modified, write_toml

ROOT = Path(__file__).resolve().parents[2]
TWO_UAVS = ROOT / "examples" / "two_uavs.toml"


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    env.update(OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1")
    return env


def _tree(directory: Path) -> dict[str, bytes | None]:
    """Every path below ``directory`` with its bytes (None for a directory)."""
    return {str(p.relative_to(directory)): (None if p.is_dir() else p.read_bytes())
            for p in sorted(directory.rglob("*"))}


def cli(capsys, *argv: str) -> tuple[int, list[str], str]:
    """``uavtrack ARGV`` in this process: (exit status, stderr lines, stdout); never a traceback."""
    code = cli_main(list(argv))
    captured = capsys.readouterr()
    assert "Traceback" not in captured.err, captured.err
    return code, captured.err.splitlines(), captured.out


@pytest.fixture
def no_work(monkeypatch):
    """Fail the test if a run starts: the refusals below happen before any work."""
    def refuse(*args, **kwargs):
        pytest.fail("the run started; the input should have been refused before any work")
    monkeypatch.setattr("uavtrack.sim.closed_loop.runner.run_closed_loop", refuse)


@pytest.fixture(scope="module")
def saved_run(tmp_path_factory) -> Path:
    """A complete 10 s run of the 2-UAV scenario (cruise), saved once for the module."""
    out = tmp_path_factory.mktemp("saved") / "run"
    assert cli_main(["run", str(TWO_UAVS), "--controller", "cruise", "--duration", "10", "--out", str(out),
                     "--quiet"]) == 0
    return out


# ======================================= defect 1: silent divergence of the lag
@pytest.mark.parametrize("table, key, value", [("fleet", "tau_v", 0.2), ("fleet", "tau_v", 1e-6),
                                               ("fleet", "tau_w", 0.25)])
def test_a_lag_the_euler_step_cannot_integrate_is_refused_at_load_naming_both_values(table, key, value):
    raw = modified(close_range_raw(2), (table, key), value)
    with pytest.raises(ConfigError) as err:
        Scenario.from_dict(raw)
    line = str(err.value)
    assert "\n" not in line and f"[fleet] {key} = {value!r}" in line and "Ts" in line and "0.5" in line, line
    assert "Ts / tau > 1" in line


def test_a_lag_of_one_uav_is_checked_too_and_the_papers_deadbeat_lag_is_accepted():
    raw = close_range_raw(2)
    raw["uav"][1]["tau_v"] = 0.3
    with pytest.raises(ConfigError, match=r"\[uav\.2\] tau_v = 0\.3: Ts / tau_v = 0\.5 / 0\.3"):
        Scenario.from_dict(raw)
    raw["uav"][1]["tau_v"] = 0.5            # Ts / tau = 1: the paper's values (deadbeat), accepted
    assert Scenario.from_dict(raw).uavs[1].params.tau_v == 0.5


def _alternating(k: int, n: int) -> np.ndarray:
    """Cruise for 4 steps, then speed commands alternating between the bounds of eq. (2)."""
    v = 100.0 if k < 4 else 110.0 if k % 2 else 90.0
    return np.column_stack([np.full(n, v), np.zeros(n)])


@pytest.fixture
def unstable_lag_allowed(monkeypatch):
    """The loader's lag rule switched off, as on the code before it: tau_v = 0.2 s with Ts = 0.5 s."""
    import uavtrack.sim.config.limits as limits
    monkeypatch.setattr(limits, "lag_ratio_problem", lambda field, tau, Ts: None)
    registry.register_controller("alternating", lambda context: ScriptedController(_alternating),
                                 "test double: speed commands alternating between the bounds")
    yield Scenario.from_dict(modified(close_range_raw(2, duration=60.0), ("fleet", "tau_v"), 0.2))
    registry.unregister_controller("alternating")


def test_the_plant_watch_stops_a_diverging_run_and_keeps_the_steps_flown_marked_aborted(unstable_lag_allowed):
    from uavtrack.sim.closed_loop.runner import run_closed_loop
    from uavtrack.sim.closed_loop.watch import RunAborted

    scenario = unstable_lag_allowed
    with pytest.raises(RunAborted) as err:
        run_closed_loop(scenario, ScriptedController(_alternating))
    reason, result = err.value.reason, err.value.result
    assert "\n" not in reason and "UAV 1's speed v" in reason and "the plant diverged" in reason, reason
    # Ts / tau = 2.5: the first step away from cruise overshoots the 90 m/s command to 75 m/s
    assert result.steps == 4 and result.aborted == reason and err.value.step == 4
    speeds = result["uav_state"][:, :, 3]
    assert np.all((speeds >= 90.0 - 1e-9) & (speeds <= 110.0 + 1e-9)), "an aborted run ends at its last sane state"


def test_the_command_line_saves_an_aborted_run_marked_as_such_and_exits_1(unstable_lag_allowed, tmp_path, capsys):
    scenario = write_toml(tmp_path / "s.toml", unstable_lag_allowed.to_dict())
    out = tmp_path / "out"
    code, lines, stdout = cli(capsys, "run", str(scenario), "--controller", "alternating", "--out", str(out),
                              "--quiet")
    assert code == 1 and len(lines) == 1 and stdout == "", lines
    assert lines[0].startswith("uavtrack: error: run aborted at t = ") and "marked as aborted" in lines[0]
    loaded = RunResult.load(out)
    assert loaded.aborted and "speed v" in loaded.aborted and loaded.steps == 4
    code, lines, stdout = cli(capsys, "plot", str(out))
    assert code == 0 and "this run was aborted" in stdout      # the figures say what they show


@pytest.mark.parametrize("compiled", [False, True], ids=["numpy_filter", "compiled_step"])
def test_the_filter_watch_stops_a_run_whose_estimate_is_no_longer_finite(monkeypatch, compiled):
    from uavtrack.estimation.eif import ExtendedInformationFilter, InformationEstimate
    from uavtrack.sim.closed_loop.compiled_step import CompiledFilter
    from uavtrack.sim.closed_loop.runner import build_controller, run_closed_loop
    from uavtrack.sim.closed_loop.watch import RunAborted

    calls = []
    nan_estimate = InformationEstimate.from_moments(np.full(4, np.nan), np.eye(4))
    if compiled:             # the first update (before the loop) is the numpy filter's; then CompiledFilter.step
        real_step = CompiledFilter.step

        def poisoned(self, est, z, positions):
            calls.append(1)
            est, status, entropy = real_step(self, est, z, positions)
            return (nan_estimate, status, entropy) if len(calls) == 5 else (est, status, entropy)

        monkeypatch.setattr(CompiledFilter, "step", poisoned)
    else:
        real = ExtendedInformationFilter.update

        def poisoned(self, est, z, positions):
            calls.append(1)
            est, status = real(self, est, z, positions)
            return (nan_estimate, status) if len(calls) == 6 else (est, status)

        monkeypatch.setattr(ExtendedInformationFilter, "update", poisoned)
    scenario = Scenario.from_dict(close_range_raw(2, duration=10.0))
    with pytest.raises(RunAborted) as err:
        run_closed_loop(scenario, build_controller(scenario), compiled_step=compiled)
    assert "filter's estimate is not finite" in err.value.reason and err.value.result.steps == 4
    assert np.isfinite(err.value.result["target_estimate"]).all()


# ====================================== defect 3: --force deletes unrelated data
def test_a_foreign_file_next_to_a_runs_meta_json_survives_force(saved_run, tmp_path, capsys, no_work):
    out = Path(shutil.copytree(saved_run, tmp_path / "out"))
    (out / "thesis.tex").write_text("four years of work")
    (out / "data").mkdir()
    (out / "data" / "measurements.csv").write_text("1,2,3\n")
    before = _tree(tmp_path)
    code, lines, _ = cli(capsys, "run", str(TWO_UAVS), "--controller", "cruise", "--duration", "5",
                         "--out", str(out), "--force", "--quiet")
    assert code == 2 and len(lines) == 1 and "data/" in lines[0] and "thesis.tex" in lines[0], lines
    assert "refusing to replace it" in lines[0]
    assert _tree(tmp_path) == before
    with pytest.raises(ResultsError, match="thesis.tex"):
        RunResult.load(saved_run).save(out, force=True)     # the API refuses the same
    assert _tree(tmp_path) == before


def test_force_refuses_a_meta_json_written_by_another_program(tmp_path, capsys, no_work):
    out = tmp_path / "experiment"
    out.mkdir()
    (out / META_FILE).write_text('{"author": "someone else"}')
    (out / RESULTS_FILE).write_bytes(b"not ours")
    before = _tree(tmp_path)
    code, lines, _ = cli(capsys, "run", str(TWO_UAVS), "--out", str(out), "--force", "--quiet")
    assert code == 2 and len(lines) == 1 and "was not written by uavtrack" in lines[0], lines
    assert _tree(tmp_path) == before


def test_force_replaces_a_run_whose_figures_were_drawn(saved_run, tmp_path, capsys):
    out = Path(shutil.copytree(saved_run, tmp_path / "out"))
    assert cli(capsys, "plot", str(out))[0] == 0
    code, lines, _ = cli(capsys, "run", str(TWO_UAVS), "--controller", "cruise", "--duration", "5", "--seed", "3",
                         "--out", str(out), "--force", "--quiet")
    assert code == 0 and RunResult.load(out).meta["seed"] == 3
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


# ================================== defect 10: replacing with --force is atomic
def test_force_exchanges_the_runs_in_one_step_so_out_always_holds_a_run(saved_run, tmp_path, monkeypatch):
    import uavtrack.sim.results.run_result as run_result

    if run_result._renameat2 is None:
        pytest.skip("this system has no renameat2")
    out = Path(shutil.copytree(saved_run, tmp_path / "out"))
    seen, real = [], run_result._rename2

    def watched(src, dst, flags):
        seen.append(flags)
        assert out.is_dir() and (out / META_FILE).is_file()
        return real(src, dst, flags)

    monkeypatch.setattr(run_result, "_rename2", watched)
    monkeypatch.setattr(run_result.os, "replace", lambda *a: pytest.fail("a plain rename was used"))
    result = RunResult.load(saved_run)
    result.meta["seed"] = 77
    result.save(out, force=True)
    assert seen == [run_result._RENAME_EXCHANGE]
    assert RunResult.load(out).meta["seed"] == 77 and sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_what_a_killed_replace_left_is_recovered_by_the_next_run_there(saved_run, tmp_path, capsys, no_work):
    out = Path(shutil.copytree(saved_run, tmp_path / "out"))
    original = _tree(out)
    # The state a kill between the two renames of the fallback scheme leaves: the old run moved
    # aside, --out missing, and the new run's temporary directory half written.
    os.replace(out, tmp_path / ".out.tmp-k1ll3d-old")
    (tmp_path / ".out.tmp-n3wrun").mkdir()
    (tmp_path / ".out.tmp-n3wrun" / RESULTS_FILE).write_bytes(b"half")
    code, lines, _ = cli(capsys, "run", str(TWO_UAVS), "--out", str(out), "--quiet")
    assert code == 2 and len(lines) == 1 and "already exists" in lines[0], lines   # the old run is back
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"] and _tree(out) == original


def test_a_living_writers_temporary_directory_is_left_alone(saved_run, tmp_path):
    from uavtrack.sim.results.run_result import _lock_directory, _unlock, recover_interrupted_replace

    busy = Path(shutil.copytree(saved_run, tmp_path / ".out.tmp-busy12"))
    lock = _lock_directory(busy)
    try:
        assert recover_interrupted_replace(tmp_path / "out") == []
        assert busy.is_dir()
    finally:
        _unlock(lock)
    assert recover_interrupted_replace(tmp_path / "out") == [f"{tmp_path / 'out'}: removed .out.tmp-busy12, "
                                                            "left by an interrupted save"]


# ============================================ defect 5: unbounded problem size
def test_an_nlp_too_large_for_memory_is_refused_at_load_naming_the_limit_and_how_to_raise_it(monkeypatch):
    raw = close_range_raw(2)
    raw["controller"] = {"name": "ipopt"}
    raw["nmpc"] = {"horizon": 200, "stage_span": 100}
    monkeypatch.delenv("UAVTRACK_MAX_NLP_GB", raising=False)
    monkeypatch.delenv("UAVTRACK_MAX_BUILD_S", raising=False)
    with pytest.raises(ConfigError) as err:
        Scenario.from_dict(raw)
    line = str(err.value)
    assert "\n" not in line and "horizon = 200, stage_span = 100" in line and "GB" in line, line
    assert "UAVTRACK_MAX_NLP_GB" in line
    monkeypatch.setenv("UAVTRACK_MAX_NLP_GB", "1000")
    with pytest.raises(ConfigError, match="UAVTRACK_MAX_BUILD_S"):     # 1.9 h to build: the time limit
        Scenario.from_dict(raw)
    monkeypatch.setenv("UAVTRACK_MAX_BUILD_S", "1e5")
    assert Scenario.from_dict(raw).sections["nmpc"].horizon == 200     # the user raised the limits


def test_choosing_an_nmpc_controller_on_the_command_line_checks_the_size_too(tmp_path, capsys, no_work, monkeypatch):
    monkeypatch.delenv("UAVTRACK_MAX_NLP_GB", raising=False)
    raw = close_range_raw(2)
    raw["nmpc"] = {"horizon": 200, "stage_span": 100}      # the scenario flies cruise: accepted
    scenario = write_toml(tmp_path / "s.toml", raw)
    code, lines, _ = cli(capsys, "run", str(scenario), "--controller", "ipopt", "--out", str(tmp_path / "o"))
    assert code == 2 and len(lines) == 1 and "UAVTRACK_MAX_NLP_GB" in lines[0], lines
    assert not (tmp_path / "o").exists()


# ===================== defects 6, 8, 15: names and numbers checked at load, before any work
BAD_INPUT = [
    (("name",), "../../x", ["name = '../../x'", "path separators"]),
    (("name",), "/tmp/elsewhere", ["name = '/tmp/elsewhere'", "path separators"]),
    (("name",), "a\x00b", ["name = 'a\\x00b'", "NUL"]),
    (("name",), "x" * 300, ["is 300 characters long", "at most 100"]),
    (("name",), "..", ["'..'"]),
    (("target", "process_noise_q"), 1e300, ["[target] process_noise_q = 1e+300", "<= 1e+06"]),
    (("Ts",), 1e-9, ["sample times of Ts = 1e-09 s", "at most 1000000"]),
    (("duration",), 1e12, ["duration = 1000000000000.0", "at most 1000000"]),
    (("filter", "P0_diag"), [1e300, 1.0, 1e300, 1.0], ["[filter] P0_diag", "variances must be within"]),
    (("filter", "P0_diag"), [1e-300, 1.0, 1.0, 1.0], ["[filter] P0_diag", "variances must be within"]),
    (("target", "position"), [1e20, 0.0], ["[target] position", "within +-1e+07 m"]),
    (("uav", 0, "initial_state"), [1e20, 0.0, 0.0, 100.0, 0.0], ["initial_state", "within +-1e+07 m"]),
]


@pytest.mark.parametrize("path, value, words", BAD_INPUT, ids=[f"{'.'.join(map(str, p))}={str(v)[:12]!r}"
                                                                for p, v, _ in BAD_INPUT])
def test_names_and_extreme_numbers_are_refused_at_load_with_one_line_before_any_work(tmp_path, capsys, no_work,
                                                                                      monkeypatch, path, value, words):
    monkeypatch.chdir(tmp_path)
    raw = modified(close_range_raw(2), path, value)
    with pytest.raises(ConfigError) as err:
        Scenario.from_dict(raw)
    for w in words:
        assert w in str(err.value), (w, str(err.value))
    if "\x00" not in str(value):                 # TOML cannot hold a NUL; the API case above covers it
        scenario = write_toml(tmp_path / "s.toml", raw)
        code, lines, _ = cli(capsys, "run", str(scenario), "--quiet")
        assert code == 2 and len(lines) == 1 and words[0] in lines[0], lines
    assert sorted(p.name for p in tmp_path.iterdir()) in ([], ["s.toml"])   # no runs/ and nothing outside it
    assert not (tmp_path.parent / "x").exists()


def test_a_scenario_named_after_a_file_whose_name_cannot_be_a_directory_is_refused(tmp_path, capsys, no_work):
    raw = close_range_raw(2)
    del raw["name"]
    scenario = write_toml(tmp_path / "two\tuavs.toml", raw)
    code, lines, _ = cli(capsys, "run", str(scenario), "--out", str(tmp_path / "o"))
    assert code == 2 and len(lines) == 1 and "named after its file" in lines[0] and "name = " in lines[0], lines


@pytest.mark.parametrize("value, words", [("inf", "must be a finite number"), ("1e12", "at most 1000000"),
                                          ("nan", "at least one sample time"), ("-5", "at least one sample time")])
@pytest.mark.parametrize("command", ["run", "mc"])
def test_a_duration_on_the_command_line_is_checked_like_the_files(tmp_path, capsys, no_work, command, value, words):
    extra = ["--runs", "2", "--controller", "cruise"] if command == "mc" else []
    code, lines, _ = cli(capsys, command, str(TWO_UAVS), *extra, "--duration", value, "--out", str(tmp_path / "o"))
    assert code == 2 and len(lines) == 1 and lines[0].startswith(f"uavtrack: error: --duration {float(value):g}")
    assert words in lines[0], lines
    assert not (tmp_path / "o").exists()


# ======================= defect 13: a fault after the end of the run; run and mc agree
def test_a_duration_that_cuts_a_scheduled_fault_is_refused_up_front_by_run_mc_and_the_api(tmp_path, capsys):
    from uavtrack import simulate

    raw = close_range_raw(2, duration=30.0)
    raw["fault"] = [{"kind": "dropout", "uavs": [1], "start": 20.0, "end": 25.0}]
    scenario = write_toml(tmp_path / "s.toml", raw)
    said = []
    for command, extra in (("run", []), ("mc", ["--runs", "1", "--controller", "cruise"])):
        code, lines, _ = cli(capsys, command, str(scenario), *extra, "--duration", "10",
                             "--out", str(tmp_path / command))
        assert code == 2 and len(lines) == 1 and "[fault.1] start = 20.0" in lines[0], lines
        said.append(lines[0])
        assert not (tmp_path / command).exists()
    assert said[0] == said[1]                         # the same refusal, word for word
    with pytest.raises(ConfigError, match=r"\[fault\.1\] start = 20\.0"):
        simulate(load_scenario(scenario), "cruise", duration=10.0)


# =========================== defect 9: the loader checks shapes, dtypes and lengths
def _damage(directory: Path, name: str, value) -> None:
    """Replace (or with ``value=None`` remove) one array of a saved run, keeping the file loadable."""
    from uavtrack.sim.results.io import read_npz, write_npz
    from uavtrack.sim.results.schema import TIMING_KEYS

    file = directory / (TIMING_FILE if name in TIMING_KEYS else RESULTS_FILE)
    arrays = read_npz(file)
    if value is None:
        del arrays[name]
    else:
        arrays[name] = value(arrays[name]) if callable(value) else value
    write_npz(file, arrays)


DAMAGE = {
    "control one step short": ("control", lambda a: a[:-1], "'control' has shape"),
    "uav_state of another fleet": ("uav_state", lambda a: a[:, :1], "has shape (20, 2, 2); expected (20, 1, 2)"),
    "entropy as 2-D": ("entropy", lambda a: a[:, None], "'entropy' has shape"),
    "status as strings": ("measurement_status", lambda a: a.astype("<U3"), "'measurement_status' has dtype"),
    "estimate as strings": ("target_estimate", lambda a: a.astype("<U8"), "'target_estimate' has dtype"),
    "estimate complex": ("target_estimate", lambda a: a.astype(complex), "'target_estimate' has dtype"),
    "success as floats": ("solver_success", lambda a: a.astype(float), "'solver_success' has dtype"),
    "zero steps": ("t", lambda a: a[:1], "'t' has shape (1,)"),
    "no time axis": ("t", lambda a: np.float64(0.0), "'t' has shape ()"),
    "t not increasing": ("t", lambda a: a[::-1].copy(), "'t' must start at 0 and increase"),
    "NaN in the truth": ("target_state", lambda a: np.where(a == a[3, 0], np.nan, a), "NaN or infinite"),
    "unknown status code": ("measurement_status", lambda a: a + 9, "codes outside"),
    "timing one step long": ("solve_time", lambda a: np.append(a, 0.0), "'solve_time' has shape"),
    "solver_time two-dimensional": ("solver_time", lambda a: a[:, None], "'solver_time' has shape"),
    "control missing": ("control", None, "missing arrays control"),
}


@pytest.mark.parametrize("case", list(DAMAGE))
def test_a_damaged_but_loadable_run_is_one_line_for_load_plot_and_nothing_is_written(saved_run, tmp_path, capsys,
                                                                                    case):
    name, value, words = DAMAGE[case]
    run = Path(shutil.copytree(saved_run, tmp_path / "run"))
    _damage(run, name, value)
    before = _tree(tmp_path)
    with pytest.raises(ResultsError) as err:
        RunResult.load(run)
    assert words in str(err.value) and "\n" not in str(err.value), str(err.value)
    for out in ([], ["--out", str(tmp_path / "figures")]):
        code, lines, stdout = cli(capsys, "plot", str(run), *out)
        assert code == 2 and len(lines) == 1 and words in lines[0] and stdout == "", lines
    assert _tree(tmp_path) == before, "plot left something behind"


def _forge_header(directory: Path, header: bytes) -> None:
    """Put an array with the given npy header (and 8 bytes of data) into a run's results.npz."""
    import zipfile

    from uavtrack.sim.results.io import read_npz, write_npz

    arrays = read_npz(directory / RESULTS_FILE)
    write_npz(directory / RESULTS_FILE, arrays)
    with zipfile.ZipFile(directory / RESULTS_FILE, "a") as zf:
        zf.writestr("entropy_forged.npy", header + b"\0" * 8)


@pytest.mark.parametrize("case", ["huge header", "huge shape", "overflowing shape", "object dtype"])
def test_a_forged_npy_header_is_refused_without_reading_or_allocating_it(saved_run, tmp_path, case):
    import struct

    header = {"huge header": "{'descr': '<f8', 'fortran_order': False, 'shape': (1,), }" + " " * 200_000,
              "huge shape": "{'descr': '<f8', 'fortran_order': False, 'shape': (1000000000000,), }",
              "overflowing shape": "{'descr': '<f8', 'fortran_order': False, 'shape': (4294967296, 4294967296), }",
              "object dtype": "{'descr': '|O', 'fortran_order': False, 'shape': (1,), }"}[case] + "\n"
    head = b"\x93NUMPY\x02\x00" + struct.pack("<I", len(header)) + header.encode("latin1")
    run = Path(shutil.copytree(saved_run, tmp_path / "run"))
    _forge_header(run, head)
    with pytest.raises(ResultsError) as err:
        RunResult.load(run)
    msg = str(err.value)
    assert "\n" not in msg and "results.npz" in msg, msg
    assert {"huge header": "cannot be read", "huge shape": "larger than its data",
            "overflowing shape": "larger than its data", "object dtype": "refusing to unpickle"}[case] in msg, msg


# ================================================= minor (defect 17)
@pytest.mark.parametrize("argv", [["run", str(TWO_UAVS), "--out", ""], ["run", str(TWO_UAVS), "--out", "  "],
                                  ["mc", str(TWO_UAVS), "--runs", "1", "--out", ""],
                                  ["plot", "{run}", "--out", ""], ["report", "{run}", "--out", ""]],
                         ids=["run", "run-blank", "mc", "plot", "report"])
def test_an_empty_out_is_refused_not_replaced_by_the_default(saved_run, tmp_path, capsys, monkeypatch, no_work, argv):
    monkeypatch.chdir(tmp_path)
    before = _tree(saved_run)
    code, lines, _ = cli(capsys, *[a.replace("{run}", str(saved_run)) for a in argv])
    assert code == 2 and len(lines) == 1 and "--out" in lines[0] and "must name a directory" in lines[0], lines
    assert list(tmp_path.iterdir()) == [] and _tree(saved_run) == before


def _strict(text: str):
    def refuse(constant):
        raise ValueError(f"{constant} is not JSON")
    return json.loads(text, parse_constant=refuse)


def test_every_json_file_and_the_json_output_are_strict_json(saved_run, tmp_path, capsys):
    from uavtrack.sim.results.io import strict_json

    assert strict_json({"a": math.nan, "b": [math.inf, -math.inf], "c": np.float64("nan")}) == \
        '{"a": null, "b": [null, null], "c": null}'
    _strict((saved_run / META_FILE).read_text())         # cruise: NaN objective and no solver times
    code, _, stdout = cli(capsys, "run", str(TWO_UAVS), "--controller", "cruise", "--duration", "5", "--json",
                          "--quiet", "--out", str(tmp_path / "j"))
    assert code == 0 and isinstance(_strict(stdout), dict)


@pytest.fixture(scope="module")
def cruise_campaign(tmp_path_factory):
    """A 2-run cruise campaign on a local cluster of threads."""
    from distributed import Client, LocalCluster

    from uavtrack.sim.campaign.execute import run_campaign
    from uavtrack.sim.campaign.plan import plan_campaign

    out = tmp_path_factory.mktemp("campaign") / "c"
    plan = plan_campaign(load_scenario(TWO_UAVS), 2, ["cruise"], 5.0)
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None) as cluster, \
            Client(cluster, set_as_default=False) as client:
        outcome = run_campaign(plan, out, client=client, progress=False)
    assert len(outcome.executed) == 2
    return out


@pytest.mark.filterwarnings(r"ignore:Port \d+ is already in use")
def test_the_reports_summary_json_is_strict_json(cruise_campaign, tmp_path, capsys):
    from uavtrack.sim.report.campaign_report import SUMMARY_FILE

    code, _, _ = cli(capsys, "report", str(cruise_campaign), "--out", str(tmp_path / "r"))
    assert code == 0
    text = (tmp_path / "r" / SUMMARY_FILE).read_text()
    summary = _strict(text)
    assert summary["controllers"]["cruise"]["runs"] == 2
    assert "NaN" not in text and "Infinity" not in text


@pytest.fixture
def exploding():
    """A controller the client knows and the spawned workers do not: every run raises in its worker."""
    registry.register_controller("exploding", lambda context: ScriptedController(_alternating), "test double")
    yield
    registry.unregister_controller("exploding")


@pytest.mark.filterwarnings(r"ignore:Port \d+ is already in use")
def test_a_run_that_raises_in_mc_is_one_line_without_worker_tracebacks(exploding, tmp_path, capfd):
    code = cli_main(["mc", str(TWO_UAVS), "--runs", "1", "--controller", "exploding", "--controller", "cruise",
                     "--duration", "5", "--workers", "1", "--out", str(tmp_path / "c"), "--quiet"])
    err = capfd.readouterr().err                 # the workers' stderr too: they write to the same descriptor
    assert code == 1, err
    assert "Traceback" not in err and "Compute Failed" not in err, err
    lines = err.splitlines()
    assert len(lines) == 2 and lines[0].startswith("  FAILED runs/exploding/seed_0000: ConfigError:"), lines
    assert lines[1].startswith("uavtrack: error: 1 run failed")
    assert RunResult.load(tmp_path / "c" / "runs" / "cruise" / "seed_0000").steps == 10


# ============================================ defect 7: racing campaigns
def test_a_campaign_refused_by_the_lock_leaves_the_directory_the_other_just_created(tmp_path):
    from uavtrack.sim.campaign.execute import run_campaign
    from uavtrack.sim.campaign.manifest import LOCK_FILE, _directory_lock, create_directory
    from uavtrack.sim.campaign.plan import CampaignError, plan_campaign

    out = tmp_path / "c"
    plan = plan_campaign(load_scenario(TWO_UAVS), 2, ["cruise"], 5.0)
    assert create_directory(out) == [out]            # the other campaign made it ...
    assert create_directory(out) == []               # ... so this one did not, and may never remove it
    with _directory_lock(out):                       # ... and holds its lock, not having written its manifest yet
        with pytest.raises(CampaignError, match="another campaign is writing to this directory"):
            run_campaign(plan, out, workers=1, progress=False)
        assert out.is_dir() and sorted(p.name for p in out.iterdir()) == [LOCK_FILE]


def test_two_campaigns_started_together_on_one_new_directory_give_one_complete_campaign(tmp_path):
    from uavtrack.sim.campaign.manifest import load_verified_run, manifest_tasks, read_manifest

    out = tmp_path / "new" / "campaign"
    argv = [sys.executable, "-m", "uavtrack", "mc", str(TWO_UAVS), "--runs", "3", "--controller", "cruise",
            "--duration", "20", "--workers", "1", "--out", str(out), "--quiet"]
    procs = [subprocess.Popen(argv, cwd=ROOT, env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for _ in range(2)]
    results = [p.communicate(timeout=600) for p in procs]
    codes = [p.returncode for p in procs]
    assert 0 in codes and set(codes) <= {0, 2}, (codes, [e for _, e in results])
    for (stdout, stderr), code in zip(results, codes):
        assert "Traceback" not in stderr, stderr
        if code == 2:      # refused while the other ran: one line, and it touched nothing
            assert stderr.splitlines() == [f"uavtrack: error: {out}: another campaign is writing to this directory"]
        else:              # ran it, or found it complete after the other had finished
            assert stderr == "" and ("results in" in stdout or "already complete" in stdout), stdout
    manifest = read_manifest(out)
    tasks = manifest_tasks(manifest)
    assert len(tasks) == 3
    for task in tasks:
        load_verified_run(out / task.relative_dir, task, manifest["steps"])
    assert sorted(p.name for p in out.iterdir()) == ["campaign.json", "runs"]
    assert sorted(p.name for p in (out / "runs" / "cruise").iterdir()) == ["seed_0000", "seed_0001", "seed_0002"]
