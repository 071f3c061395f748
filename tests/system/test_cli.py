"""The ``uavtrack`` command line: user errors are one line and exit 2; runs are never overwritten silently."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from uavtrack.sim.cli.main import main
from uavtrack.sim.results.run_result import META_FILE, RESULTS_FILE, RunResult
from tests.scenario_data import close_range_raw, modified, write_toml

ROOT = Path(__file__).resolve().parents[2]


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "uavtrack", *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=120)


def _scenario_file(tmp_path: Path, **changes) -> Path:
    raw = close_range_raw(2, duration=5.0)
    for key, value in changes.items():
        raw = modified(raw, tuple(key.split("__")), value)
    return write_toml(tmp_path / "scenario.toml", raw)


def _snapshot(directory: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(directory.iterdir())}


@pytest.mark.parametrize("changes, expected", [
    (dict(Ts=-0.5), "Ts = -0.5: must be a finite number > 0"),
    (dict(fleet__w_max=0.0), "[fleet] w_max = 0.0: must be a finite number > 0"),
])
def test_bad_scenario_exits_2_with_one_line_and_no_traceback(tmp_path, changes, expected):
    f = _scenario_file(tmp_path, **changes)
    out = tmp_path / "run"
    proc = _cli("run", str(f), "--out", str(out), "--quiet")
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert "Traceback" not in proc.stderr
    assert lines[0].startswith("uavtrack: error: ") and str(f) in lines[0] and expected in lines[0]
    assert not out.exists(), "nothing may be written for a refused scenario"


@pytest.mark.parametrize("argv, expected", [
    (["run", "{tmp}/none.toml"], "scenario file not found"),
    (["run", "{scenario}", "--duration", "0.1"], "--duration 0.1: must be at least one sample time"),
    (["run", "{scenario}", "--seed", "-3"], "--seed -3: must be >= 0"),
    (["run", "{scenario}", "--controller", "warp"], "name = 'warp': unknown; allowed: "),
    (["plot", "{tmp}/no_such_run"], "no such results directory"),
])
def test_user_errors_are_one_line_with_exit_status_2(tmp_path, capsys, argv, expected):
    scenario = _scenario_file(tmp_path)
    argv = [a.format(tmp=tmp_path, scenario=scenario) for a in argv]
    assert main(argv + (["--out", str(tmp_path / "r"), "--quiet"] if argv[0] == "run" else [])) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("uavtrack: error: ") and expected in err, err
    assert not (tmp_path / "r").exists()


def test_existing_out_is_refused_without_force_and_left_untouched(tmp_path, capsys):
    scenario = _scenario_file(tmp_path)
    out = tmp_path / "run"
    assert main(["run", str(scenario), "--out", str(out), "--seed", "1", "--quiet"]) == 0
    before = _snapshot(out)
    assert main(["run", str(scenario), "--out", str(out), "--seed", "2", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "already exists; use --force" in err and err.count("\n") == 1
    assert _snapshot(out) == before
    assert RunResult.load(out).meta["seed"] == 1
    assert main(["run", str(scenario), "--out", str(out), "--seed", "2", "--quiet", "--force"]) == 0
    assert RunResult.load(out).meta["seed"] == 2


def test_run_writes_a_complete_run_and_prints_a_summary(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["run", str(_scenario_file(tmp_path)), "--out", str(out), "--quiet"]) == 0
    text = capsys.readouterr().out
    assert "final position error" in text and f"results written to {out}" in text
    assert (out / RESULTS_FILE).is_file() and (out / META_FILE).is_file()
    assert RunResult.load(out).steps == 10


def test_controllers_lists_cruise(capsys):
    assert main(["controllers"]) == 0
    assert "cruise" in capsys.readouterr().out


def test_corrupt_run_directory_for_plot_exits_2_in_a_subprocess(tmp_path):
    d = tmp_path / "run"
    d.mkdir()
    (d / META_FILE).write_text('{"schema_version": 1}')
    proc = _cli("plot", str(d))
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and "Traceback" not in proc.stderr
    assert "results.npz" in proc.stderr
