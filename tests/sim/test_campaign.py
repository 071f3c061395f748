"""Monte Carlo campaigns on Dask distributed (sim/campaign.py) and their reports (sim/report.py).

The four properties of the campaign issue run on real Dask clusters: a local
cluster of 2 worker processes, a campaign process killed with SIGKILL and
resumed, a `dask scheduler` with two `dask worker` processes one of which is
killed mid-task, and a truncated results file.
"""
from __future__ import annotations

import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from uavtrack.estimation.metrics import position_rmse
from uavtrack.core.errors import ConfigError
from uavtrack.sim.campaign.plan import CampaignError, RUNS_DIR, config_hash, plan_campaign
from uavtrack.sim.campaign.manifest import _directory_lock, load_verified_run, merge_manifest, read_manifest
from uavtrack.sim.campaign.execute import dask_client, run_campaign
from uavtrack.sim.cli.main import main as cli_main
from uavtrack.sim.closed_loop.runner import build_controller
from uavtrack.estimation.geometry import pairwise_los_angles
from uavtrack.sim.report.campaign_report import (SUMMARY_FILE, TIMESERIES_FILE, aggregate_campaign,
                                                 strip_timing, write_report)
from uavtrack.sim.results.run_result import RESULTS_FILE, RunResult
from uavtrack.sim.closed_loop.runner import run_closed_loop
from uavtrack.sim.config.scenario import load_scenario
from tests.dask_cluster import start_scheduler, start_worker, stop, without_interpreter_bin

ROOT = Path(__file__).resolve().parents[2]
SCENARIO = ROOT / "examples" / "two_uavs.toml"
RUNS = 4
# Simulated seconds per run: long enough (about 0.5 s of computing with the
# cruise controller) that a campaign can be killed between runs.
DURATION = 300.0


def _env() -> dict[str, str]:
    """The subprocesses' environment: this checkout importable, one BLAS thread, and no virtual
    environment on PATH (every command is started from sys.executable)."""
    env = without_interpreter_bin(dict(os.environ))
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    env.update(OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1")
    return env


def _complete_run_dirs(directory: Path) -> list[Path]:
    """Run directories that have been renamed into place (a run is complete once its directory exists)."""
    return sorted(p for p in (directory / RUNS_DIR).glob("*/seed_*") if p.is_dir())


@pytest.fixture(scope="module")
def scenario():
    return load_scenario(SCENARIO)


@pytest.fixture(scope="module")
def plan(scenario):
    return plan_campaign(scenario, RUNS, ["cruise"], DURATION)


@pytest.fixture(scope="module")
def local_client():
    with dask_client(workers=2) as client:
        yield client


@pytest.fixture(scope="module")
def reference_campaign(tmp_path_factory, plan, local_client):
    """An uninterrupted 4-run campaign on a local cluster of 2 worker processes."""
    out = tmp_path_factory.mktemp("reference") / "campaign"
    outcome = run_campaign(plan, out, client=local_client, progress=False)
    assert not outcome.failed and len(outcome.executed) == RUNS and outcome.workers == 2
    return out


# ------------------------------------------------------- the four properties
def test_local_cluster_campaign_is_bit_identical_to_serial_runs(reference_campaign, plan, scenario, tmp_path):
    for task in plan.tasks():
        s = scenario.replace(controller=task.controller)
        serial = run_closed_loop(s, build_controller(s), seed=task.seed, duration=DURATION, progress=False,
                                 extra_meta={"campaign": {"config_hash": task.config_hash}})
        serial_dir = serial.save(tmp_path / f"serial_{task.seed}")
        campaign_dir = reference_campaign / task.relative_dir
        # results.npz holds every deterministic array, written byte-reproducibly.
        assert (campaign_dir / RESULTS_FILE).read_bytes() == (serial_dir / RESULTS_FILE).read_bytes()
        loaded = load_verified_run(campaign_dir, task, plan.steps)
        assert loaded.meta["seed"] == task.seed
        assert loaded.meta["scenario"]["duration"] == DURATION


def test_killed_campaign_reruns_exactly_the_missing_runs_and_reports_the_same(reference_campaign, tmp_path):
    out = tmp_path / "campaign"
    cmd = [sys.executable, "-m", "uavtrack", "mc", str(SCENARIO), "--controller", "cruise", "--runs", str(RUNS), "--duration", str(DURATION),
           "--workers", "1", "--quiet", "--out", str(out)]
    # One process group for the command and its cluster, so that one SIGKILL takes them all, as a
    # power cut would: without the signal supervisor, which runs the command in a group of its own.
    proc = subprocess.Popen(cmd, cwd=ROOT, env={**_env(), "UAVTRACK_NO_SUPERVISOR": "1"}, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, start_new_session=True)
    try:
        deadline = time.monotonic() + 240   # generous: a loaded machine starts the cluster slowly
        while len(_complete_run_dirs(out)) < 2:
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline, "campaign did not produce 2 runs within 240 s"
            time.sleep(0.01)
        os.killpg(proc.pid, signal.SIGKILL)   # the command and its local cluster, mid-campaign
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
        proc.stdout.close()
        proc.stderr.close()
    done_before = _complete_run_dirs(out)
    assert 2 <= len(done_before) < RUNS, "the kill did not land mid-campaign"
    stamps = {p: ((p / RESULTS_FILE).stat().st_ino, (p / RESULTS_FILE).stat().st_mtime_ns) for p in done_before}

    rerun = subprocess.run(cmd, cwd=ROOT, env=_env(), capture_output=True, text=True, timeout=120)
    assert rerun.returncode == 0, rerun.stderr
    missing = RUNS - len(done_before)
    assert f"{len(done_before)} of {RUNS} runs already complete; ran {missing} " in rerun.stdout
    for p, stamp in stamps.items():   # the complete runs were not rewritten
        assert ((p / RESULTS_FILE).stat().st_ino, (p / RESULTS_FILE).stat().st_mtime_ns) == stamp
    assert len(_complete_run_dirs(out)) == RUNS
    assert not list((out / RUNS_DIR).glob("*/.seed_*")), "a temporary run directory was left behind"

    resumed, _ = write_report(out, tmp_path / "report_resumed")
    reference, _ = write_report(reference_campaign, tmp_path / "report_reference")
    assert strip_timing(resumed.summary) == strip_timing(reference.summary)
    assert (tmp_path / "report_resumed" / TIMESERIES_FILE).read_bytes() == \
        (tmp_path / "report_reference" / TIMESERIES_FILE).read_bytes()


@pytest.mark.slow   # about 25 s: a scheduler, two workers and two campaign processes
def test_campaign_survives_a_worker_killed_mid_task(plan, tmp_path):
    from distributed import Client

    procs: dict[str, subprocess.Popen] = {}
    observer = None
    try:
        procs["scheduler"], sched_file = start_scheduler(tmp_path, _env())
        for name in ("w0", "w1"):
            procs[name] = start_worker(tmp_path, sched_file, _env(), name)
        observer = Client(scheduler_file=str(sched_file), timeout=30, set_as_default=False)
        observer.wait_for_workers(2, timeout=60)
        address = observer.scheduler.address
        by_name = {w["name"]: addr for addr, w in observer.scheduler_info(n_workers=-1)["workers"].items()}

        out = tmp_path / "campaign"
        campaign = subprocess.Popen(
            [sys.executable, "-m", "uavtrack", "mc", str(SCENARIO), "--controller", "cruise", "--runs", str(RUNS), "--duration", "600",
             "--scheduler", address, "--quiet", "--out", str(out)],
            cwd=ROOT, env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        procs["campaign"] = campaign
        victim = by_name["w0"]
        deadline = time.monotonic() + 240   # generous: a loaded machine starts the campaign slowly
        while not any(k.startswith("uavtrack-run") for k in observer.processing([victim]).get(victim, ())):
            assert campaign.poll() is None, campaign.communicate()
            assert time.monotonic() < deadline, "worker w0 never received a run"
            time.sleep(0.02)
        held = [k for k in observer.processing([victim]).get(victim, ()) if k.startswith("uavtrack-run")]
        procs["w0"].send_signal(signal.SIGKILL)   # dies holding a run
        procs["w0"].wait(timeout=30)
        stdout, stderr = campaign.communicate(timeout=120)
        assert campaign.returncode == 0, stderr
        assert len(observer.nthreads()) == 1
        # The same cluster reached through its scheduler file grows the campaign by one seed.
        grow = subprocess.run(
            [sys.executable, "-m", "uavtrack", "mc", str(SCENARIO), "--controller", "cruise", "--runs", str(RUNS + 1), "--duration", "600",
             "--scheduler", str(sched_file), "--quiet", "--out", str(out)],
            cwd=ROOT, env=_env(), capture_output=True, text=True, timeout=120)
        assert grow.returncode == 0, grow.stderr
        assert f"{RUNS} of {RUNS + 1} runs already complete; ran 1 " in grow.stdout
    finally:
        if observer is not None:
            observer.close()
        stop(procs.values())
    plan600 = plan_campaign(plan.scenario, RUNS, ["cruise"], 600.0)
    assert len(_complete_run_dirs(out)) == RUNS + 1
    for task in plan600.tasks():
        load_verified_run(out / task.relative_dir, task, plan600.steps)
    assert f"0 of {RUNS} runs already complete; ran {RUNS} " in stdout
    # The runs w0 held when it died were rescheduled on w1 and completed there.
    held_seeds = [int(re.search(r"-seed(\d+)-", k).group(1)) for k in held]
    workers_of_held = [RunResult.load(out / t.relative_dir).meta["campaign"]["worker"]
                       for t in plan600.tasks() if t.seed in held_seeds]
    assert held_seeds and by_name["w1"] in workers_of_held


def test_truncated_results_file_is_detected_and_that_run_redone(reference_campaign, plan, local_client, tmp_path):
    out = tmp_path / "campaign"
    shutil.copytree(reference_campaign, out)
    victim = plan.tasks()[1]
    npz = out / victim.relative_dir / RESULTS_FILE
    original = npz.read_bytes()
    npz.write_bytes(original[: len(original) // 2])
    stale = out / RUNS_DIR / "cruise" / ".seed_0003.tmp-killed"   # what a killed save leaves
    stale.mkdir()
    (stale / RESULTS_FILE).write_bytes(b"partial")

    outcome = run_campaign(plan, out, client=local_client, progress=False)
    assert [t for t, _ in outcome.redone] == [victim]
    assert "truncated or corrupt" in outcome.redone[0][1]
    assert [(s.controller, s.seed) for s in outcome.executed] == [(victim.controller, victim.seed)]
    assert len(outcome.skipped) == RUNS - 1 and not outcome.failed
    assert npz.read_bytes() == original
    assert not stale.exists()


# ------------------------------------------------------ plan and directory
def test_config_hash_covers_scenario_controller_and_duration_but_not_default_seed(scenario):
    h = config_hash(scenario, "cruise", 100.0)
    assert h == config_hash(scenario.replace(seed=17), "cruise", 100.0)
    assert h != config_hash(scenario, "cruise", 100.5)
    assert h != config_hash(scenario.replace(target={**scenario.to_dict()["target"], "speed": 9.0}),
                            "cruise", 100.0)


def test_changed_scenario_or_duration_in_existing_directory_is_refused(reference_campaign, plan, scenario):
    existing = read_manifest(reference_campaign)
    faster = scenario.replace(target={**scenario.to_dict()["target"], "speed": 9.0})
    with pytest.raises(CampaignError, match=r"different scenario \(differs in target\.speed\)"):
        merge_manifest(existing, plan_campaign(faster, RUNS, ["cruise"], DURATION), reference_campaign)
    with pytest.raises(CampaignError, match="duration 300.0 s, this one is 200.0 s"):
        merge_manifest(existing, plan_campaign(scenario, RUNS, ["cruise"], 200.0), reference_campaign)
    # More seeds grow the campaign; the scenario's own default seed does not matter.
    grown = merge_manifest(existing, plan_campaign(scenario.replace(seed=5), 2, ["cruise"], DURATION),
                           reference_campaign)
    assert grown["seeds"] == [0, 1, 2, 3, 5, 6]


@pytest.mark.filterwarnings(r"ignore:Port \d+ is already in use")
def test_a_run_that_raises_is_reported_and_the_others_are_saved(scenario, tmp_path):
    from distributed import Client, LocalCluster

    from uavtrack.sim.planners import registry as controllers

    def exploding(context):   # a plug-in's step that raises is contained (it flies cruise): its factory raises
        raise RuntimeError("solver blew up")

    controllers.register_controller("exploding", exploding)
    try:
        plan = plan_campaign(scenario, 3, ["exploding", "cruise"], 5.0)
        # Threads, not processes: the workers must see the controller registered here.
        with LocalCluster(n_workers=1, threads_per_worker=2, processes=False, dashboard_address=None) as cluster, \
                Client(cluster, set_as_default=False) as client:
            first = run_campaign(plan, tmp_path / "c", client=client, progress=False)
            assert sorted((t.controller, t.seed) for t, _ in first.failed) == [("exploding", s) for s in range(3)]
            assert all(msg == "ConfigError: controller 'exploding': its factory failed: RuntimeError: solver blew up"
                       for _, msg in first.failed)
            assert sorted((r.controller, r.seed) for r in first.executed) == [("cruise", s) for s in range(3)]
            assert [p.parent.name for p in _complete_run_dirs(tmp_path / "c")] == ["cruise"] * 3
            again = run_campaign(plan, tmp_path / "c", client=client, progress=False)
            assert sorted((t.controller, t.seed) for t in again.skipped) == [("cruise", s) for s in range(3)]
            assert len(again.failed) == 3 and not again.executed
    finally:
        controllers._CONTROLLERS.pop("exploding")
    assert cli_main(["report", str(tmp_path / "c")]) == 0   # the report says which runs are missing
    summary = json.loads((tmp_path / "c" / "report" / SUMMARY_FILE).read_text())
    assert summary["controllers"]["exploding"]["runs"] == 0
    assert summary["controllers"]["exploding"]["seeds_missing"] == [0, 1, 2]
    assert summary["controllers"]["cruise"]["runs"] == 3


def test_second_campaign_on_a_locked_directory_is_refused(reference_campaign, plan):
    with _directory_lock(reference_campaign):
        with pytest.raises(CampaignError, match="another campaign is writing to this directory"):
            run_campaign(plan, reference_campaign, workers=1)


def test_bad_campaign_requests_give_one_line_and_exit_2(tmp_path, capsys):
    with socket.socket() as s:      # a port on which nothing listens
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    (tmp_path / "junk").mkdir()
    (tmp_path / "junk" / "notes.txt").write_text("mine")
    cases = [
        (["--runs", "2", "--controller", "nope"], "unknown controller 'nope'"),
        (["--runs", "0"], "--runs 0: must be >= 1"),
        (["--runs", "2", "--workers", "0"], "--workers 0: must be >= 1"),
        (["--runs", "2", "--duration", "0.1"], "--duration 0.1: must be at least one sample time"),
        (["--runs", "2", "--scheduler", f"tcp://127.0.0.1:{port}", "--connect-timeout", "0.5"],
         f"cannot reach the Dask scheduler at 'tcp://127.0.0.1:{port}' within 0.5 s"),
    ]
    for extra, message in cases:
        out = tmp_path / "new"
        assert cli_main(["mc", str(SCENARIO), *extra, "--out", str(out)]) == 2
        err = capsys.readouterr().err
        assert message in err and err.count("\n") == 1, err
        assert not out.exists()
    assert cli_main(["mc", str(tmp_path / "missing.toml"), "--runs", "2", "--out", str(tmp_path / "x")]) == 2
    assert "scenario file not found" in capsys.readouterr().err
    assert cli_main(["mc", str(SCENARIO), "--controller", "cruise", "--runs", "2", "--out", str(tmp_path / "junk")]) == 2
    assert "holds no campaign.json" in capsys.readouterr().err
    assert sorted(p.name for p in (tmp_path / "junk").iterdir()) == ["notes.txt"]   # nothing added
    assert cli_main(["report", str(tmp_path / "junk")]) == 2
    assert "not a campaign directory" in capsys.readouterr().err
    with pytest.raises(ConfigError, match="runs = 0"):
        plan_campaign(load_scenario(SCENARIO), 0)


# ----------------------------------------------------------------- report
def test_report_statistics_match_metrics_on_stacked_runs(reference_campaign, plan):
    report = aggregate_campaign(reference_campaign)
    runs = [RunResult.load(reference_campaign / t.relative_dir) for t in plan.tasks()]
    truth = np.array([r["target_state"] for r in runs])
    est = np.array([r["target_estimate"] for r in runs])
    rmse = position_rmse(truth, est, axis=0)
    np.testing.assert_allclose(report.position_rmse["cruise"], rmse, rtol=1e-12)
    np.testing.assert_allclose(report.entropy_mean["cruise"], np.mean([r["entropy"] for r in runs], axis=0),
                               rtol=1e-12)
    errors = np.sqrt((truth[..., 0] - est[..., 0]) ** 2 + (truth[..., 2] - est[..., 2]) ** 2)   # (runs, K+1)
    lo, hi = report.position_error_band["cruise"]
    np.testing.assert_allclose(lo, np.percentile(errors, 5, axis=0), rtol=1e-12)
    np.testing.assert_allclose(hi, np.percentile(errors, 95, axis=0), rtol=1e-12)
    assert np.all(lo <= report.position_error_mean["cruise"]) and np.all(report.position_error_mean["cruise"] <= hi)
    assert [r["seed"] for r in report.runs["cruise"]] == [t.seed for t in plan.tasks()]
    c = report.summary["controllers"]["cruise"]
    assert c["runs"] == RUNS and c["runs_missing"] == 0
    assert c["position_rmse_m"]["time_average"] == pytest.approx(np.mean(rmse), rel=1e-12)
    angles = [np.degrees(pairwise_los_angles(r["uav_state"][-1, :, :2], r["target_state"][-1, [0, 2]])) for r in runs]
    assert c["final_line_of_sight_angles_deg"]["pairs"] == [[1, 2]]
    assert c["final_line_of_sight_angles_deg"]["mean"] == pytest.approx(np.mean(angles, axis=0).tolist())
    solve_ms = np.concatenate([r["solve_time"] for r in runs]) * 1e3
    assert c["timing"]["controller_time_ms"]["median"] == pytest.approx(np.median(solve_ms))
    assert c["timing"]["controller_time_ms"]["max"] == pytest.approx(np.max(solve_ms))
    assert c["solver"] == {"failures": 0, "fallbacks": 0, "runs_with_failures": 0, "steps": RUNS * plan.steps}


def test_report_files_are_written_and_deterministic(reference_campaign, tmp_path, capsys):
    assert cli_main(["report", str(reference_campaign), "--out", str(tmp_path / "a")]) == 0
    assert "position RMSE" in capsys.readouterr().out
    _, written = write_report(reference_campaign, tmp_path / "b")
    assert sorted(p.name for p in written) == sorted(["summary.json", "timeseries.csv", "runs.csv",
                                                      "position_rmse.png", "entropy.png", "pcrb.png", "nees.png"])
    a = json.loads((tmp_path / "a" / SUMMARY_FILE).read_text())
    b = json.loads((tmp_path / "b" / SUMMARY_FILE).read_text())
    assert strip_timing(a) == strip_timing(b)
    assert (tmp_path / "a" / TIMESERIES_FILE).read_bytes() == (tmp_path / "b" / TIMESERIES_FILE).read_bytes()
    lines = (tmp_path / "a" / TIMESERIES_FILE).read_text().splitlines()
    assert lines[0] == ("controller,t_s,position_rmse_m,entropy_mean_nats,position_error_mean_m,"
                        "position_error_p05_m,position_error_p95_m,entropy_p05_nats,entropy_p95_nats,"
                        "pcrb_sigma_m,anees,anees_band_low,anees_band_high")
    assert len(lines) == 1 + int(DURATION / 0.5) + 1
    runs = (tmp_path / "a" / "runs.csv").read_text().splitlines()
    assert runs[0].startswith("controller,seed,position_error_final_m,") and len(runs) == 1 + RUNS
    for png in ("position_rmse.png", "entropy.png"):
        assert (tmp_path / "a" / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_comparison_report_lists_each_campaign_as_its_own_report(reference_campaign, tmp_path, capsys):
    other = tmp_path / "other"
    shutil.copytree(reference_campaign, other)
    shutil.rmtree(other / RUNS_DIR / "cruise" / "seed_0000")
    assert cli_main(["report", str(reference_campaign), str(other)]) == 2
    assert "give --out" in capsys.readouterr().err
    assert cli_main(["report", str(reference_campaign), str(other), "--out", str(tmp_path / "cmp")]) == 0
    summary = json.loads((tmp_path / "cmp" / SUMMARY_FILE).read_text())
    assert [c["label"] for c in summary["campaigns"]] == ["campaign", "other"]   # same scenario: dir names
    for campaign, d in zip(summary["campaigns"], (reference_campaign, other)):
        alone = aggregate_campaign(d).summary
        assert strip_timing({k: v for k, v in campaign.items() if k != "label"}) == strip_timing(alone)
    rows = (tmp_path / "cmp" / TIMESERIES_FILE).read_text().splitlines()
    assert rows[0].startswith("campaign,controller,t_s,position_rmse_m,entropy_mean_nats,")
    assert len(rows) == 1 + 2 * (int(DURATION / 0.5) + 1)
    assert rows[1].startswith("campaign,cruise,0.0,") and rows[-1].startswith(f"other,cruise,{DURATION},")


def test_report_leaves_out_missing_runs_and_counts_them(reference_campaign, tmp_path):
    out = tmp_path / "campaign"
    shutil.copytree(reference_campaign, out)
    shutil.rmtree(out / RUNS_DIR / "cruise" / "seed_0002")
    c = aggregate_campaign(out).summary["controllers"]["cruise"]
    assert c["runs"] == RUNS - 1 and c["seeds_missing"] == [2]
