"""The SLURM recipe of docs/campaigns.md (examples/slurm_campaign.py) with dask-jobqueue.

Its job script is checked as SLURM would receive it, and the same recipe is run end to end with
dask-jobqueue's LocalCluster, which runs the identical job scripts as local processes. The recipe
for an existing ``dask scheduler`` is tested in tests/sim/test_campaign.py.
"""
from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

dask_jobqueue = pytest.importorskip("dask_jobqueue")
from dask_jobqueue.core import JobQueueCluster  # noqa: E402
from dask_jobqueue.local import LocalJob  # noqa: E402
from tornado.process import Subprocess  # noqa: E402

REPO = Path(__file__).resolve().parents[2]


class _BashJob(LocalJob):
    """dask-jobqueue's local job, but with its job script run by bash, as a batch system runs it
    (the local job of dask-jobqueue runs the worker command alone, without the prologue)."""

    async def _submit_job(self, script_filename):
        self.process = Subprocess(["bash", script_filename], stdout=Subprocess.STREAM, stderr=Subprocess.STREAM)
        while True:
            line = await self.process.stderr.read_until(b"\n")
            if b"Registered to:" in line:
                return str(self.process.pid)
            if not line:
                raise RuntimeError("the worker job ended before it registered")


class JobScriptsLocally(JobQueueCluster):
    """A JobQueueCluster whose jobs are the recipe's job scripts run locally by bash."""

    job_cls = _BashJob
    config_name = "local"


def _recipe():
    spec = importlib.util.spec_from_file_location("slurm_campaign", REPO / "examples" / "slurm_campaign.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.filterwarnings("ignore:Port 8787 is already in use")
def test_the_slurm_job_script_runs_one_single_threaded_worker_per_core_in_the_given_environment():
    recipe = _recipe()
    with recipe.batch_cluster(partition="short", account="proj42", walltime="02:00:00", memory="3GB",
                              prologue=["source /opt/venvs/uavtrack/bin/activate"]) as cluster:
        script = cluster.job_script()
    lines = script.splitlines()
    assert "#SBATCH -p short" in lines and "#SBATCH -A proj42" in lines
    assert "#SBATCH -t 02:00:00" in lines and "#SBATCH --cpus-per-task=1" in lines
    for line in (*recipe.SINGLE_THREAD, "source /opt/venvs/uavtrack/bin/activate"):
        assert line in lines
    # the environment comes before the worker starts
    worker = next(i for i, line in enumerate(lines) if "distributed.cli.dask_worker" in line)
    assert lines.index("source /opt/venvs/uavtrack/bin/activate") < worker
    assert "--nthreads 1" in lines[worker] and sys.executable in lines[worker]


@pytest.mark.slow   # about 10 s: a scheduler and job-script workers as separate processes
@pytest.mark.filterwarnings("ignore:Port 8787 is already in use")
def test_the_recipe_runs_a_campaign_through_job_scripts_and_its_runs_reproduce(tmp_path):
    from uavtrack.sim.closed_loop.rerun import rerun

    recipe = _recipe()
    out = tmp_path / "mc"
    outcome = recipe.run(str(REPO / "examples" / "two_uavs.toml"), 2, str(out), controllers=["cruise"],
                         duration=2.0, jobs=2, wait=300, cluster_class=JobScriptsLocally,
                         prologue=[f"export PYTHONPATH={REPO}"])
    assert not outcome.failed and len(outcome.executed) == 2
    runs = sorted((out / "runs" / "cruise").iterdir())
    assert [p.name for p in runs] == ["seed_0000", "seed_0001"]
    for run_dir in runs:
        assert rerun(run_dir).identical, f"{run_dir} flown again serially differs"
    again = recipe.run(str(REPO / "examples" / "two_uavs.toml"), 2, str(out), controllers=["cruise"],
                       duration=2.0, jobs=1, wait=300, cluster_class=JobScriptsLocally,
                       prologue=[f"export PYTHONPATH={REPO}"])
    assert len(again.skipped) == 2 and not again.executed, "the same command completes, it does not redo"


def _in_process_jobs():
    """A stand-in for SLURMCluster in the recipe: records the options the recipe gives it, and runs
    ``jobs`` worker threads in this process (distributed's LocalCluster without processes)."""
    from distributed import LocalCluster

    class InProcessJobs(LocalCluster):
        made: list[dict] = []

        def __init__(self, **options):
            InProcessJobs.made.append(options)
            super().__init__(n_workers=0, processes=False, threads_per_worker=1, dashboard_address=None)

        def scale(self, n=0, jobs=0, **kw):
            super().scale(jobs or n, **kw)

    return InProcessJobs


@pytest.mark.filterwarnings("ignore:Port 8787 is already in use")
def test_the_recipes_command_line_plans_runs_and_resumes_a_campaign_on_the_cluster_it_asks_for(tmp_path, monkeypatch,
                                                                                                 capsys):
    """The recipe's main() and run() with the batch system replaced by worker threads (the job
    script itself is checked above, and run by bash in the slow test): the options reach the
    cluster, the runs are flown and saved, and the same command again only skips."""
    recipe = _recipe()
    real, InProcessJobs = recipe.batch_cluster, _in_process_jobs()
    monkeypatch.setattr(recipe, "batch_cluster", lambda **kw: real(**kw, cluster_class=InProcessJobs))
    out = tmp_path / "mc"
    argv = [str(REPO / "examples" / "two_uavs.toml"), "--runs", "2", "--controller", "cruise", "--duration", "1",
            "--jobs", "2", "--partition", "short", "--account", "proj42", "--walltime", "00:10:00",
            "--memory", "1GB", "--prologue", "source /opt/venv/bin/activate", "--wait", "60", "--out", str(out)]
    assert recipe.main(argv) == 0
    assert capsys.readouterr().out.strip() == f"{out}: 0 already complete, 2 run now, 0 failed"
    options = InProcessJobs.made[0]
    assert options["queue"] == "short" and options["account"] == "proj42"
    assert options["walltime"] == "00:10:00" and options["memory"] == "1GB"
    assert options["cores"] == 1 and options["processes"] == 1 and options["python"] == sys.executable
    assert options["job_script_prologue"] == [*recipe.SINGLE_THREAD, "source /opt/venv/bin/activate"]
    assert sorted(p.name for p in (out / "runs" / "cruise").iterdir()) == ["seed_0000", "seed_0001"]
    assert recipe.main(argv) == 0
    assert capsys.readouterr().out.strip() == f"{out}: 2 already complete, 0 run now, 0 failed"


def test_without_dask_jobqueue_the_recipe_says_what_to_install(monkeypatch):
    recipe = _recipe()
    monkeypatch.setitem(sys.modules, "dask_jobqueue", None)
    with pytest.raises(SystemExit, match=r"needs dask-jobqueue: pip install 'uavtrack\[slurm\]'"):
        recipe.batch_cluster()
