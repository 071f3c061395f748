"""An installed plug-in package (examples/plugin) adds a controller and a backend everywhere:
the CLI, a campaign on a local cluster, and a campaign on an external Dask scheduler."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import tomli_w

from tests.dask_cluster import external_cluster, without_interpreter_bin

REPO = Path(__file__).resolve().parents[2]
PLUGIN = REPO / "examples" / "plugin"


@pytest.fixture(scope="module")
def plugin_env(tmp_path_factory) -> dict[str, str]:
    """An environment in which the example plug-in is pip-installed (into a directory of its own)."""
    target = tmp_path_factory.mktemp("site")
    proc = subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps",
                           "--target", str(target), str(PLUGIN)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert list(target.glob("uavtrack_greedy-*.dist-info")), "the entry points come with the dist-info"
    env = without_interpreter_bin(dict(os.environ))
    env["PYTHONPATH"] = os.pathsep.join([str(REPO), str(target)] + [p for p in [env.get("PYTHONPATH")] if p])
    env.update(OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1")
    return env


@pytest.fixture(scope="module")
def scenario_file(tmp_path_factory) -> Path:
    """The paper's 2-UAV scenario with the plug-ins' own tables."""
    import tomllib
    raw = tomllib.loads((REPO / "examples" / "two_uavs.toml").read_text())
    raw["greedy"] = {"lookahead": 20.0, "yaw_choices": 3}
    raw.setdefault("nmpc", {})["options"] = {"random_search": {"samples": 4}}
    path = tmp_path_factory.mktemp("scenario") / "two_uavs_plugin.toml"
    path.write_text(tomli_w.dumps(raw))
    return path


def uavtrack(args, env, cwd, timeout=300):
    return subprocess.run([sys.executable, "-m", "uavtrack", *args], cwd=cwd, env=env, capture_output=True,
                          text=True, timeout=timeout)


def test_the_plugin_controller_and_backend_are_listed(plugin_env, tmp_path):
    proc = uavtrack(["controllers"], plugin_env, tmp_path)
    assert proc.returncode == 0, proc.stderr
    names = [line.split()[0] for line in proc.stdout.splitlines()]
    assert "greedy" in names and "random_search" in names


def test_without_the_plugin_its_controller_is_refused_in_one_line(tmp_path, scenario_file):
    env = {**without_interpreter_bin(dict(os.environ)), "PYTHONPATH": str(REPO)}
    proc = uavtrack(["run", str(scenario_file), "--controller", "greedy", "--out", str(tmp_path / "o")], env, tmp_path)
    assert proc.returncode == 2 and len(proc.stderr.splitlines()) >= 1
    assert "greedy" in proc.stderr and "Traceback" not in proc.stderr


@pytest.mark.parametrize("controller", ["greedy", "random_search"])
def test_uavtrack_run_flies_a_plugin(plugin_env, tmp_path, scenario_file, controller):
    out = tmp_path / "run"
    proc = uavtrack(["run", str(scenario_file), "--controller", controller, "--duration", "10", "--out", str(out)],
                    plugin_env, tmp_path)
    assert proc.returncode == 0, proc.stderr
    meta = json.loads((out / "meta.json").read_text())
    assert meta["scenario"]["controller"]["name"] == controller
    if controller == "greedy":
        assert meta["controller"]["lookahead"] == 20.0 and meta["scenario"]["greedy"]["yaw_choices"] == 3
    else:
        assert meta["controller"]["backend"]["options"] == {"samples": 4, "seed": 0}


def test_a_local_cluster_campaign_flies_both_plugins(plugin_env, tmp_path, scenario_file):
    out = tmp_path / "campaign"
    proc = uavtrack(["mc", str(scenario_file), "--controller", "greedy", "--controller", "random_search",
                     "--runs", "2", "--duration", "5", "--workers", "1", "--quiet", "--out", str(out)],
                    plugin_env, tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert sorted(p.name for p in (out / "runs").iterdir()) == ["greedy", "random_search"]
    assert len(list((out / "runs").glob("*/seed_*"))) == 4


def test_an_external_scheduler_campaign_flies_the_plugin(plugin_env, tmp_path, scenario_file):
    with external_cluster(tmp_path, plugin_env, workers=1) as sched_file:
        out = tmp_path / "campaign"
        proc = uavtrack(["mc", str(scenario_file), "--controller", "greedy", "--runs", "2", "--duration", "5",
                         "--scheduler", str(sched_file), "--quiet", "--out", str(out)], plugin_env, tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert len(list((out / "runs" / "greedy").glob("seed_*"))) == 2


def test_a_plugin_sensor_model_is_found_by_its_entry_point_and_flown(plugin_env, tmp_path):
    raw = {"Ts": 0.5, "duration": 5.0,
           "target": {"position": [6000.0, 4000.0], "speed": 5.0},
           "sensor": {"model": "direction_finder", "sigma_bearing_deg": 0.5},
           "uav": [{"initial_state": [0.0, 0.0, 0.0, 100.0, 0.0]},
                   {"initial_state": [1000.0, 0.0, 0.0, 100.0, 0.0]}]}
    path = tmp_path / "df.toml"
    path.write_text(tomli_w.dumps(raw))
    proc = uavtrack(["run", str(path), "--out", str(tmp_path / "out"), "--quiet", "--json"], plugin_env, tmp_path)
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout)
    assert summary["steps"] == 10 and summary["measurements_used"] > 0
    meta = json.loads((tmp_path / "out" / "meta.json").read_text())
    assert meta["scenario"]["uav"][0]["sensor"]["model"] == "direction_finder"


def test_without_the_plugin_its_sensor_model_is_refused_in_one_line(tmp_path):
    raw = {"Ts": 0.5, "duration": 5.0, "target": {"position": [6000.0, 4000.0], "speed": 5.0},
           "sensor": {"model": "direction_finder"}, "uav": [{"initial_state": [0.0, 0.0, 0.0, 100.0, 0.0]}]}
    path = tmp_path / "df.toml"
    path.write_text(tomli_w.dumps(raw))
    proc = subprocess.run([sys.executable, "-m", "uavtrack", "run", str(path), "--out", str(tmp_path / "o")],
                          cwd=REPO, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines()[-1].endswith(
        "[uav.1] sensor model = 'direction_finder' is not a known sensor model; known: bearing, camera, "
        "range, range_bearing, slant_radar, or \"package.module:Class\"")
    assert not (tmp_path / "o").exists()
