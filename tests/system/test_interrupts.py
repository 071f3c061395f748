"""SIGINT and SIGTERM stop a run or a campaign: one line, exit 130 / 143, complete results or none.

The subprocess tests send the signal to a real ``uavtrack`` process in the middle of its run. The
process is the ordinary program (:func:`uavtrack.sim.cli.entry.run`, the command line under its
signal supervisor), started through a small driver that only adds a marker file once the run
has flown a few steps, so that the signal arrives mid-run and not during start-up.
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from uavtrack.core.interrupts import (Interrupted, deferred_interrupts, handle_interrupts, interrupt_requested,
                                      raise_if_interrupted)
from uavtrack.ocp.protocol import ControlStats
from uavtrack.sim.cli.main import main as cli_main
from uavtrack.sim.closed_loop.runner import run_closed_loop
from uavtrack.sim.config.scenario import Scenario, load_scenario
from uavtrack.sim.planners import registry
from tests.scenario_data import close_range_raw, write_toml

ROOT = Path(__file__).resolve().parents[2]
TWO_UAVS = ROOT / "examples" / "two_uavs.toml"
EXIT = {signal.SIGINT: 130, signal.SIGTERM: 143}

# The program, plus a marker file (holding the process id) written when the plant reaches step
# ``at``, and a controller "hanger" that gets stuck in C code holding the interpreter at its 3rd
# step, as a hung solver does (summing an endless iterator: a C loop that never checks for signals).
DRIVER = textwrap.dedent("""
    import itertools, os, sys
    from pathlib import Path
    import numpy as np
    import uavtrack.sim.closed_loop.plant as plant
    from uavtrack.ocp.protocol import ControlStats
    from uavtrack.sim.planners.registry import register_controller
    marker, at = Path(sys.argv[1]), int(sys.argv[2])
    def mark():                    # atomically: the test reads the process id as soon as the file exists
        partial = marker.with_name(".marker.tmp")
        partial.write_text(str(os.getpid()))
        os.replace(partial, marker)
    import uavtrack.sim.closed_loop.compiled_step as compiled
    for cls in (plant.Plant, compiled.CompiledPlant):      # the numpy plant and the compiled one
        def marked(self, u, step=cls.step):
            if self.step_index == at:
                mark()
            return step(self, u)
        cls.step = marked
    class Hanger:
        name = "hanger"
        def __init__(self, context):
            self.u, self.calls = context.cruise_controls, 0
        def reset(self):
            self.calls = 0
        def compute(self, t, x, m, Y):
            self.calls += 1
            if self.calls == 3:
                mark()
                sum(itertools.repeat(0))
            return self.u.copy(), ControlStats()
        def describe(self):
            return {"name": self.name}
    register_controller("hanger", Hanger, "stuck in C code at its third step")
    from uavtrack.sim.cli.entry import run
    sys.exit(run(sys.argv[3:]))
""")


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    env.update(OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1")
    return env


def _start(tmp_path: Path, argv: list[str], at: int = 5) -> tuple[subprocess.Popen, Path]:
    marker = tmp_path / "marker"
    proc = subprocess.Popen([sys.executable, "-c", DRIVER, str(marker), str(at), *argv], cwd=ROOT, env=_env(),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    return proc, marker


def _wait_for(path: Path, proc: subprocess.Popen, timeout: float = 240.0) -> None:
    deadline = time.monotonic() + timeout
    while not path.exists():
        if proc.poll() is not None:
            out, err = proc.communicate()
            pytest.fail(f"the process ended before the marker (rc {proc.returncode}): {err[-2000:]}")
        if time.monotonic() > deadline:
            proc.kill()
            pytest.fail("the run did not reach the marker step in time")
        time.sleep(0.02)


def _stop(proc: subprocess.Popen, sig: int) -> tuple[float, str, str]:
    t0 = time.monotonic()
    proc.send_signal(sig)
    try:
        out, err = proc.communicate(timeout=60)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate()
        pytest.fail(f"the process ignored {signal.Signals(sig).name} for 60 s")
    return time.monotonic() - t0, out, err


def _leftovers(directory: Path) -> list[str]:
    return sorted(p.name for p in directory.iterdir() if p.name not in ("marker", "s.toml"))


# ------------------------------------------------------------- the API
class _SwallowingController:
    """Sends itself SIGINT during 'its solve', catches the KeyboardInterrupt and reports a failed solve,
    as CasADi's solvers do with Ctrl-C."""

    name = "swallower"

    def __init__(self, context, at: int = 3, sig: int = signal.SIGINT):
        self.cruise = context.cruise_controls
        self.at, self.sig, self.calls = at, sig, 0

    def reset(self):
        self.calls = 0

    def compute(self, t, uav_state, target_mean, target_information):
        self.calls += 1
        if self.calls == self.at:
            try:
                os.kill(os.getpid(), self.sig)
                time.sleep(1.0)            # the signal arrives here ("inside the solver")
            except KeyboardInterrupt:
                pass                       # ... and the solver turns it into a failure
            return self.cruise.copy(), ControlStats(status="User_Requested_Stop", success=False, fallback=True)
        return self.cruise.copy(), ControlStats()

    def describe(self):
        return {"name": self.name}


@pytest.fixture
def swallower():
    made = []

    def factory(context):
        made.append(_SwallowingController(context))
        return made[-1]

    registry.register_controller("swallower", factory, "test double that swallows SIGINT")
    try:
        yield made
    finally:
        registry.unregister_controller("swallower")


def test_a_signal_swallowed_by_the_solver_still_stops_the_run_and_is_no_solver_failure(swallower):
    scenario = Scenario.from_dict(close_range_raw(2, duration=10.0)).replace(controller="swallower")
    controller = registry.make_controller("swallower", scenario.planner_context())
    before = signal.getsignal(signal.SIGINT)   # whatever the test session installed (e.g. Dask's)
    with pytest.raises(Interrupted) as err:
        run_closed_loop(scenario, controller)
    assert err.value.signum == signal.SIGINT and err.value.exit_status == 130
    assert controller.calls == 3          # stopped right after the interrupted call, nothing further flown
    assert not interrupt_requested()      # leaving the run forgets the request
    assert signal.getsignal(signal.SIGINT) is before   # the run's handler is removed again


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_the_command_line_exits_130_or_143_with_one_line_and_writes_nothing(swallower, tmp_path, capsys,
                                                                              monkeypatch, sig):
    monkeypatch.setattr(_SwallowingController.__init__, "__defaults__", (3, sig))
    scenario = write_toml(tmp_path / "s.toml", close_range_raw(2, duration=10.0))
    out = tmp_path / "out"
    code = cli_main(["run", str(scenario), "--controller", "swallower", "--out", str(out), "--quiet"])
    err = capsys.readouterr().err
    assert code == EXIT[sig]
    assert err.count("\n") == 1 and f"interrupted by {signal.Signals(sig).name}" in err, err
    assert not out.exists() and sorted(p.name for p in tmp_path.iterdir()) == ["s.toml"]


def test_a_signal_in_a_critical_section_takes_effect_at_its_end():
    done = []
    with handle_interrupts():
        with pytest.raises(Interrupted):
            with deferred_interrupts():
                os.kill(os.getpid(), signal.SIGTERM)
                time.sleep(0.2)
                done.append("the whole section ran")
        assert done == ["the whole section ran"]
        with pytest.raises(Interrupted):
            raise_if_interrupted()     # the request stays until the handled block is left
    assert not interrupt_requested()
    raise_if_interrupted()             # nothing pending any more


def test_outside_the_main_thread_the_helpers_are_no_ops():
    import threading
    seen = []

    def work():
        with handle_interrupts():
            seen.append((interrupt_requested(), signal.getsignal(signal.SIGINT)))
            raise_if_interrupted()

    main_handler = signal.getsignal(signal.SIGINT)
    t = threading.Thread(target=work)
    t.start()
    t.join()
    assert seen == [(False, main_handler)]   # nothing installed from a thread
    assert signal.getsignal(signal.SIGINT) is main_handler


# ----------------------------------------------------- real subprocesses
CASES = [("cruise", signal.SIGINT), ("cruise", signal.SIGTERM), ("lvfg", signal.SIGINT),
         ("lvfg", signal.SIGTERM), ("ipopt", signal.SIGINT), ("ipopt", signal.SIGTERM), ("fatrop", signal.SIGINT)]


@pytest.mark.parametrize("controller, sig", CASES, ids=[f"{c}-{signal.Signals(s).name}" for c, s in CASES])
def test_a_signal_mid_run_stops_uavtrack_run_by_itself_and_writes_nothing(tmp_path, controller, sig):
    out = tmp_path / "out"
    # long enough that no run can finish on its own in the test's time; cruise and lvfg are fast
    duration = "5000" if controller != "ipopt" else "600"
    proc, marker = _start(tmp_path, ["run", str(TWO_UAVS), "--controller", controller, "--duration", duration,
                                     "--out", str(out), "--quiet"], at=40 if controller != "ipopt" else 8)
    _wait_for(marker, proc)
    took, stdout, stderr = _stop(proc, sig)
    assert proc.returncode == EXIT[sig], stderr
    lines = stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"uavtrack: interrupted by {signal.Signals(sig).name}"), stderr
    assert "was killed" not in stderr, "the command itself must stop; the supervisor's kill is the last resort"
    assert "Traceback" not in stderr and stdout == ""
    assert _leftovers(tmp_path) == [], "no run directory and no temporary directory may be left"


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_command_stuck_in_c_code_is_killed_by_the_supervisor_after_its_grace_time(tmp_path, sig):
    from uavtrack.sim.cli.entry import GRACE

    scenario = write_toml(tmp_path / "s.toml", close_range_raw(2, duration=100.0))
    proc, marker = _start(tmp_path, ["run", str(scenario), "--controller", "hanger", "--out", str(tmp_path / "out"),
                                     "--quiet"], at=10**9)
    _wait_for(marker, proc)
    child = int(marker.read_text())
    assert child != proc.pid                       # the command runs in a child of the program
    time.sleep(0.5)                                # well inside the stuck call
    took, stdout, stderr = _stop(proc, sig)
    assert proc.returncode == EXIT[sig]
    lines = stderr.splitlines()
    assert len(lines) == 1 and f"interrupted by {signal.Signals(sig).name}" in lines[0] and "killed" in lines[0], stderr
    assert took >= GRACE, f"killed after {took:.2f} s, before its grace time of {GRACE} s"
    with pytest.raises(ProcessLookupError):
        os.kill(child, 0)                          # the stuck process is gone, not orphaned
    assert sorted(p.name for p in tmp_path.iterdir()) == ["marker", "s.toml"]


@pytest.mark.slow
def test_a_signal_stops_a_fatrop_run_even_in_the_fly_over(tmp_path):
    """A UAV flying straight through the target: where fatrop was seen to hang (docs/nmpc.md)."""
    raw = dict(name="flyover", Ts=0.5, duration=600.0, seed=0, controller={"name": "fatrop"},
               target=dict(position=[5000.0, 0.0], speed=0.0, process_noise_q=1e-12),
               filter=dict(P0_diag=[100.0, 1.0, 100.0, 1.0], initial_estimate="truth"),
               uav=[dict(initial_state=[0.0, 0.0, 0.0, 100.0, 0.0])])
    scenario = write_toml(tmp_path / "s.toml", raw)
    proc, marker = _start(tmp_path, ["run", str(scenario), "--out", str(tmp_path / "out"), "--quiet"], at=100)
    _wait_for(marker, proc, timeout=600)
    time.sleep(2.0)
    took, stdout, stderr = _stop(proc, signal.SIGINT)
    assert proc.returncode == 130 and len(stderr.splitlines()) == 1, stderr
    assert "was killed" not in stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["marker", "s.toml"]


def test_a_signal_mid_campaign_stops_uavtrack_mc_keeping_only_complete_runs(tmp_path):
    from uavtrack.sim.campaign.manifest import load_verified_run, manifest_tasks, read_manifest

    out = tmp_path / "campaign"
    proc = subprocess.Popen([sys.executable, "-m", "uavtrack", "mc", str(TWO_UAVS), "--runs", "40",
                             "--controller", "cruise", "--duration", "300", "--workers", "1", "--out", str(out),
                             "--quiet"], cwd=ROOT, env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    deadline = time.monotonic() + 240
    while not list(out.glob("runs/cruise/seed_*")):
        if proc.poll() is not None or time.monotonic() > deadline:
            proc.kill()
            pytest.fail(f"no run was saved: {proc.communicate()[1][-2000:]}")
        time.sleep(0.05)
    took, stdout, stderr = _stop(proc, signal.SIGINT)
    assert proc.returncode == 130, stderr
    lines = stderr.splitlines()
    assert len(lines) == 1 and "interrupted by SIGINT" in lines[0] and "Traceback" not in stderr, stderr
    # Normally the campaign stops by itself (its workers killed, its cluster closed, its lock removed).
    # On a heavily loaded machine closing the cluster can outlast the grace time; the supervisor then
    # kills the process group, which leaves at most a hidden temporary directory of the run being
    # saved, removed when the campaign resumes.
    killed = "was killed" in stderr
    manifest = read_manifest(out)          # kept: the saved runs belong to it and the campaign can resume
    saved = sorted(p for p in out.glob("runs/cruise/*") if not (killed and p.name.startswith(".")))
    assert saved and all(not p.name.startswith(".") for p in saved), "a half-written run was left"
    tasks = {t.relative_dir.name: t for t in manifest_tasks(manifest)}
    for run_dir in saved:                  # every run directory left is a complete, verified run
        load_verified_run(run_dir, tasks[run_dir.name], manifest["steps"])
    assert len(saved) < 40
    assert killed or not (out / ".campaign.lock").exists()


@pytest.mark.filterwarnings("error::pytest.PytestUnraisableExceptionWarning")
def test_a_signal_inside_a_gc_callback_is_not_printed_and_still_stops_the_command(capsys):
    """Raised inside a garbage-collector callback, the interrupt cannot propagate (Python calls it
    unraisable); it is not printed, and the next check raises it."""
    import gc
    from uavtrack.core.interrupts import Interrupted, handle_interrupts, raise_if_interrupted

    def callback(phase, info):
        if phase == "start":
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.05)          # the handler runs here, inside the callback

    with handle_interrupts():
        gc.callbacks.append(callback)
        try:
            gc.collect()
        except Interrupted:
            pass                       # delivered outside the callback: also fine
        finally:
            gc.callbacks.remove(callback)
        with pytest.raises(Interrupted):
            raise_if_interrupted()
    assert "Exception ignored" not in capsys.readouterr().err
