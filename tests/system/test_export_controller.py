"""``uavtrack export-controller``: the generated C library replays a recorded run of the Python loop.

The replay test builds the library with the system C compiler and flies 200 sample times of the
paper's 2-UAV run (with random dropouts, a sensor dropout and an outlier for the gate) through it;
its commands and estimates must equal the Python loop's to 1e-9 (relative to max(1, |value|)).
The two evaluate the same expressions with different round-off (the generated C against CasADi's
virtual machine), so the comparison needs a run whose QPs are well conditioned: in close-range
runs an occasional ill-conditioned QP turns round-off into a different step.
"""
from __future__ import annotations

import shutil
import subprocess
import tomllib

import numpy as np
import pytest

from uavtrack.core.compile_cache import find_compiler
from uavtrack.sim.cli.main import main
from uavtrack.sim.closed_loop.runner import build_controller, run_closed_loop
from uavtrack.sim.config.scenario import Scenario
from tests.scenario_data import write_toml
from tests.conftest import EXAMPLES

STEPS = 200


def rti_raw() -> dict:
    raw = tomllib.loads((EXAMPLES / "two_uavs.toml").read_text())
    raw["duration"] = STEPS * raw["Ts"]
    raw["fleet"]["dropout_probability"] = 0.1
    raw["fault"] = [{"kind": "dropout", "uavs": [1], "start": 20.0, "end": 40.0},
                    {"kind": "outlier", "uav": 2, "time": 50.0, "range_offset_sigma": 80.0,
                     "bearing_offset_sigma": 40.0}]
    return raw


@pytest.mark.skipif(find_compiler() is None or shutil.which("make") is None, reason="needs a C compiler and make")
def test_the_exported_c_controller_replays_the_python_loop_to_1e_9(tmp_path, capsys):
    scenario_file = write_toml(tmp_path / "close.toml", rti_raw())
    out = tmp_path / "controller"
    assert main(["export-controller", str(scenario_file), "--out", str(out)]) == 0
    assert "written to" in capsys.readouterr().out
    for name in ("uavtrack_onboard.c", "uavtrack_controller.h", "uavtrack_controller.c", "main.c", "replay.csv",
                 "Makefile"):
        assert (out / name).is_file(), name
    generated = (out / "uavtrack_onboard.c").read_text()
    assert "#include <casadi" not in generated and "Python.h" not in generated
    build = subprocess.run(["make", "-C", str(out)], capture_output=True, text=True)
    assert build.returncode == 0, build.stderr[-2000:]
    replay = subprocess.run(["./replay", "replay.csv", "replayed.csv"], cwd=out, capture_output=True, text=True)
    assert replay.returncode == 0, replay.stderr

    scenario = Scenario.from_dict(rti_raw())
    ref = run_closed_loop(scenario, build_controller(scenario), duration=STEPS * scenario.Ts)
    rows = np.genfromtxt(out / "replayed.csv", delimiter=",", names=True)
    assert len(rows) == STEPS
    n = scenario.n_uavs
    u = np.column_stack([rows[f"u{i}"] for i in range(2 * n)]).reshape(STEPS, n, 2)
    mean = np.column_stack([rows[f"mean{i}"] for i in range(4)])
    cov = np.column_stack([rows[f"cov{i}"] for i in range(16)]).reshape(STEPS, 4, 4)
    for got, want, what in ((u, ref["control_cmd"], "commands"), (mean, ref["target_estimate"][:STEPS], "mean"),
                            (cov, ref["target_covariance"][:STEPS], "covariance"),
                            (rows["entropy"], ref["entropy"][:STEPS], "entropy")):
        worst = np.max(np.abs(got - want) / np.maximum(1.0, np.abs(want)))
        assert worst <= 1e-9, (what, worst)
    st = ref["measurement_status"][:STEPS]
    assert (st == 1).any() and (st == 0).any() and (st == 3).any()     # missing, fused and gated in the replay
    planned = rows["outcome"] == 0
    np.testing.assert_array_equal(planned[1:], ~ref["fallback"][1:STEPS])


def _one_line_refusal(argv, capsys, expected: str):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and expected in err, err


@pytest.mark.parametrize("changes, expected", [
    ({"controller": {"name": "ipopt"}}, "'ipopt' cannot be generated as C"),
    ({"nmpc": {"options": {"rti": {"qpsol": "osqp"}}}}, "qpsol = 'osqp'"),
    ({"nmpc": {"options": {"rti": {"hessian": "clipped"}}}}, "hessian = 'projected'"),
])
def test_export_refuses_a_controller_it_cannot_generate_and_writes_nothing(tmp_path, capsys, changes, expected):
    raw = rti_raw()
    raw.update(changes)
    out = tmp_path / "controller"
    _one_line_refusal(["export-controller", str(write_toml(tmp_path / "s.toml", raw)), "--out", str(out)], capsys,
                      expected)
    assert not out.exists() and sorted(p.name for p in tmp_path.iterdir()) == ["s.toml"]


@pytest.mark.parametrize("scenario, expected", [
    ("three_d_two_uavs", "3-D scenario cannot be exported"),
    ("multirotor_two_uavs", "pluggable models"),
])
def test_export_refuses_scenarios_without_a_c_version(tmp_path, capsys, scenario, expected):
    out = tmp_path / "controller"
    _one_line_refusal(["export-controller", scenario, "--out", str(out)], capsys, expected)
    assert not out.exists()


def test_export_refuses_an_existing_out_and_a_missing_compiler(tmp_path, capsys, monkeypatch):
    out = tmp_path / "controller"
    out.mkdir()
    _one_line_refusal(["export-controller", "two_uavs", "--out", str(out)], capsys, "already exists")
    assert list(out.iterdir()) == []
    monkeypatch.setenv("CC", str(tmp_path / "no-such-cc"))
    _one_line_refusal(["export-controller", "two_uavs", "--out", str(tmp_path / "new")], capsys, "no C compiler")
    assert not (tmp_path / "new").exists()
