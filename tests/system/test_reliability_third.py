"""Issue 26's defects (the third battery), one test or more per row of its table.

Each goes through what a user touches (the command line, ``Scenario``, ``simulate``,
``plan_campaign``, ``register_controller``) and checks what the issue asks for. The damaged
compiled-code cache is in tests/system/test_compile_cache.py.
"""
from __future__ import annotations

import contextlib

import errno
import json
import logging
import math
import os
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from uavtrack.core.errors import ConfigError
from uavtrack.ocp.protocol import ControlStats
from uavtrack.sim.cli.main import main as cli_main
from uavtrack.sim.config.scenario import Scenario, load_scenario
from uavtrack.sim.planners import registry
from tests.scenario_data import close_range_raw, write_toml

ROOT = Path(__file__).resolve().parents[2]
TWO_UAVS = ROOT / "examples" / "two_uavs.toml"


def cli(capsys, *argv: str) -> tuple[int, list[str], str]:
    code = cli_main(list(argv))
    captured = capsys.readouterr()
    assert "Traceback" not in captured.err, captured.err
    return code, captured.err.splitlines(), captured.out


def _tree(directory: Path) -> dict[str, bytes | None]:
    return {str(p.relative_to(directory)): (None if p.is_dir() else p.read_bytes())
            for p in sorted(directory.rglob("*"))}


@pytest.fixture
def limits_env(monkeypatch):
    for env in ("UAVTRACK_MAX_NLP_GB", "UAVTRACK_MAX_BUILD_S", "UAVTRACK_MAX_CAMPAIGN_GB"):
        monkeypatch.delenv(env, raising=False)


# ================================================ rows 1 and 9: sizes and times
def test_row1_a_campaign_of_a_billion_runs_is_refused_in_one_line_before_anything_is_allocated(limits_env, capsys,
                                                                                               tmp_path):
    from uavtrack.sim.campaign.plan import plan_campaign

    s = load_scenario(TWO_UAVS)
    with pytest.raises(ConfigError) as err:
        plan_campaign(s, runs=10**9)
    line = str(err.value)
    assert "\n" not in line and "runs = 1000000000" in line and "GB" in line and "the limit is" in line
    code, lines, _ = cli(capsys, "mc", str(TWO_UAVS), "--runs", "1000000000", "--out", str(tmp_path / "c"))
    assert code == 2 and len(lines) == 1 and "runs = 1000000000" in lines[0], lines
    assert not (tmp_path / "c").exists()


@pytest.mark.parametrize("controller, tables, words", [
    ("rti", {"nmpc": {"horizon": 200, "stage_span": 100}}, "building the rti problem"),
    ("deadline", {"deadline": {"legs": 40, "parts": 400, "fusions": 100, "max_iter": 10000}}, "long-range plan"),
    ("ipopt", {"nmpc": {"horizon": 200, "stage_span": 100}}, "building the ipopt problem"),
])
def test_row9_every_planner_that_allocates_is_held_to_its_estimate_at_load_and_in_the_api(limits_env, controller,
                                                                                          tables, words):
    from uavtrack.sim.closed_loop.runner import build_controller

    raw = close_range_raw(2)
    raw.update(tables)
    raw["controller"] = {"name": controller}
    with pytest.raises(ConfigError) as err:
        Scenario.from_dict(raw)
    line = str(err.value)
    assert "\n" not in line and words in line and "the limit is" in line, line
    raw["controller"] = {"name": "cruise"}       # accepted while cruise flies it ...
    s = Scenario.from_dict(raw)
    with pytest.raises(ConfigError, match="the limit is"):
        build_controller(s, controller)           # ... refused when the API builds the planner


def test_row9_the_build_time_limit_refuses_a_long_rti_build_and_can_be_raised(limits_env, monkeypatch):
    raw = close_range_raw(2)
    raw["nmpc"] = {"horizon": 120, "stage_span": 11}     # ~3 GB: under the memory limit, 19 min to build
    raw["controller"] = {"name": "rti"}
    with pytest.raises(ConfigError, match="to build.*UAVTRACK_MAX_BUILD_S"):
        Scenario.from_dict(raw)
    monkeypatch.setenv("UAVTRACK_MAX_BUILD_S", "1e9")
    monkeypatch.setenv("UAVTRACK_MAX_NLP_GB", "1e9")
    assert Scenario.from_dict(raw).sections["nmpc"].horizon == 120


def test_no_limit_constant_or_backend_class_is_known_to_the_loader():
    text = (ROOT / "sim" / "config" / "limits.py").read_text()
    assert "CasadiNLPBackend" not in text and "issubclass" not in text and "_NODES_A" not in text


@settings(max_examples=40, deadline=None, derandomize=True, database=None)
@given(horizon=st.integers(1, 200), span=st.integers(1, 100), n=st.integers(1, 6),
       backend=st.sampled_from(["ipopt", "sqpmethod", "fatrop", "rti"]))
def test_property_near_the_limit_the_refusal_follows_the_estimate_exactly(horizon, span, n, backend):
    """For random sizes on both sides of the limit, a scenario loads exactly when its estimate is
    within the limits, and a refusal is one line quoting the limit."""
    from uavtrack.core import budget
    from uavtrack.ocp.backends import backend_class
    from uavtrack.ocp.problem import NMPCSettings

    est = backend_class(backend).size_estimate(n, NMPCSettings(horizon=horizon, stage_span=span))
    raw = close_range_raw(1)
    raw["uav"] = [dict(raw["uav"][0], initial_state=[float(1000 * i), 0.0, 0.0, 100.0, 0.0]) for i in range(n)]
    raw["nmpc"] = {"horizon": horizon, "stage_span": span}
    raw["controller"] = {"name": backend}
    within = est.memory_gb <= budget.memory_limit_gb() and est.seconds <= budget.time_limit_s()
    try:
        Scenario.from_dict(raw)
        assert within, est
    except ConfigError as err:
        line = str(err)
        assert not within and "\n" not in line and "the limit is" in line, (est, line)


@settings(max_examples=30, deadline=None, derandomize=True, database=None)
@given(horizon=st.integers(1, 200), n=st.integers(1, 6), delta=st.integers(-2, 2),
       backend=st.sampled_from(["ipopt", "fatrop", "rti"]))
def test_property_stage_spans_just_below_and_above_the_limit_are_accepted_and_refused(horizon, n, delta, backend):
    """The largest accepted stage_span for a random horizon and team, then a span up to 2 below or above it."""
    from uavtrack.core import budget
    from uavtrack.ocp.backends import backend_class
    from uavtrack.ocp.problem import NMPCSettings

    def within(span):
        est = backend_class(backend).size_estimate(n, NMPCSettings(horizon=horizon, stage_span=span))
        return est.memory_gb <= budget.memory_limit_gb() and est.seconds <= budget.time_limit_s()

    edge = max([s for s in range(1, 101) if within(s)], default=1)
    span = min(100, max(1, edge + delta))
    raw = close_range_raw(1)
    raw["uav"] = [dict(raw["uav"][0], initial_state=[float(1000 * i), 0.0, 0.0, 100.0, 0.0]) for i in range(n)]
    raw["nmpc"] = {"horizon": horizon, "stage_span": span}
    raw["controller"] = {"name": backend}
    try:
        Scenario.from_dict(raw)
        assert within(span)
    except ConfigError as err:
        assert not within(span) and "the limit is" in str(err) and "\n" not in str(err)


@settings(max_examples=30, deadline=None, derandomize=True, database=None)
@given(runs=st.integers(1, 10**10), steps=st.integers(1, 10**6), n=st.integers(1, 20), controllers=st.integers(1, 5))
def test_property_campaign_estimates_near_the_limit(runs, steps, n, controllers):
    from uavtrack.core import budget
    from uavtrack.sim.campaign.plan import CampaignPlan

    est = CampaignPlan.size_estimate(runs, controllers, steps, n)
    work = budget.Work("runs = 1", "x", est, "ask for less")
    refused = work.problem()
    over = est.memory_gb > budget.memory_limit_gb() or est.disk_gb > budget.disk_limit_gb()
    assert (refused is not None) == over
    assert refused is None or ("\n" not in refused and "the limit is" in refused)


# ==================================================== rows 6, 13, 16: plug-ins
class _Plugin:
    name = "hostile"

    def __init__(self, context, behaviour):
        self.n, self.behaviour, self.cruise = context.n_uavs, behaviour, context.cruise_controls

    def reset(self):
        pass

    def describe(self):
        return {"name": self.name}

    def compute(self, t, uav_state, target_mean, target_information):
        k = int(round(t / 0.5))
        return self.behaviour(k, self)


@pytest.fixture
def plugin():
    names = []

    def register(behaviour, name="hostile"):
        registry.register_controller(name, lambda context: _Plugin(context, behaviour))
        names.append(name)
        return name

    yield register
    for name in names:
        registry.unregister_controller(name)


def _fly(name, duration=10.0):
    from uavtrack.sim.closed_loop.runner import simulate

    return simulate(Scenario.from_dict(close_range_raw(2)), name, duration=duration)


def _ok(k, p):
    return p.cruise.copy(), ControlStats()


BEHAVIOURS = {
    "raises": lambda k, p: (_ for _ in ()).throw(RuntimeError("plug-in bug")) if k == 3 else _ok(k, p),
    "none_stats": lambda k, p: (p.cruise.copy(), None) if k == 3 else _ok(k, p),
    "string": lambda k, p: ("fly north", ControlStats()) if k == 3 else _ok(k, p),
    "complex": lambda k, p: (p.cruise.astype(complex) + 1j, ControlStats()) if k == 3 else _ok(k, p),
    "not_a_tuple": lambda k, p: None if k == 3 else _ok(k, p),
}


@pytest.mark.parametrize("kind", sorted(BEHAVIOURS))
def test_row6_a_plugin_that_misbehaves_once_flies_cruise_that_step_recorded_as_invalid_command(plugin, kind):
    result = _fly(plugin(BEHAVIOURS[kind]))
    status = result.arrays["solver_status"]
    assert status[3].startswith("invalid_command"), status[3]
    assert not result.arrays["solver_success"][3] and result.arrays["fallback"][3]
    assert all(s == "ok" for i, s in enumerate(status) if i != 3)
    np.testing.assert_array_equal(result.arrays["control_cmd"][3], result.arrays["control_cmd"][2])   # cruise


def test_row6_a_plugin_failing_every_step_ends_the_run_aborted_with_the_steps_flown_saved(plugin, capsys, tmp_path):
    raw = close_range_raw(2)
    raw["controller"] = {"name": plugin(lambda k, p: (_ for _ in ()).throw(ValueError("always")))}
    scenario = write_toml(tmp_path / "s.toml", raw)
    code, lines, _ = cli(capsys, "run", str(scenario), "--out", str(tmp_path / "o"), "--quiet")
    assert code == 1 and len(lines) == 1 and "failed 20 steps in a row" in lines[0], lines
    meta = json.loads((tmp_path / "o" / "meta.json").read_text())
    assert "failed 20 steps in a row" in meta["aborted"] and meta["steps"] == 19


def test_row6_a_factory_that_raises_is_one_line(capsys, tmp_path):
    def factory(context):
        raise KeyError("missing")
    registry.register_controller("broken_factory", factory)
    try:
        code, lines, _ = cli(capsys, "run", str(TWO_UAVS), "--controller", "broken_factory", "--out",
                             str(tmp_path / "o"), "--quiet")
    finally:
        registry.unregister_controller("broken_factory")
    assert code == 2 and len(lines) == 1 and "its factory failed: KeyError" in lines[0], lines
    assert not (tmp_path / "o").exists()


def test_row13_out_of_bound_commands_are_recorded_as_bound_violation_and_clipped(plugin):
    def wild(k, p):
        u = p.cruise.copy()
        if k == 2:
            u[0] = [1e6, -50.0]
        return u, ControlStats()
    result = _fly(plugin(wild))
    a = result.arrays
    assert a["solver_status"][2].startswith("bound_violation") and a["fallback"][2] and not a["solver_success"][2]
    assert a["control_cmd"][2][0].tolist() == [110.0, -0.35] or np.all(np.abs(a["control_cmd"][2]) < 1e6)
    assert a["solver_status"][1] == "ok"


def test_row16_registering_a_name_that_exists_is_refused():
    with pytest.raises(ValueError, match="'rti' is taken"):
        registry.register_controller("rti", lambda context: None)
    assert registry.controller_entry("rti").trusted


def test_row14_a_broken_entry_point_is_one_line_once(monkeypatch, caplog):
    class EP:
        name, value, group = "broken", "nowhere:make", "uavtrack.controllers"

        def load(self):
            raise ImportError("No module named 'nowhere'")

    monkeypatch.setattr(registry, "_loaded", False)
    monkeypatch.setattr(registry, "entry_points", lambda group: [EP()])
    with caplog.at_level(logging.WARNING, logger="uavtrack.plugins"):
        registry.known_controllers()
        registry.known_controllers()
    lines = [r.getMessage() for r in caplog.records if r.name == "uavtrack.plugins"]
    assert len(lines) == 1 and "'broken'" in lines[0] and "\n" not in lines[0], lines


# ======================================== rows 3, 7, 10: full and read-only disks
DISK_ERRORS = [errno.ENOSPC, errno.EROFS, errno.EACCES, errno.EDQUOT]


@pytest.fixture(scope="module")
def small_run(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("small") / "run"
    assert cli_main(["run", str(TWO_UAVS), "--controller", "cruise", "--duration", "5", "--out", str(out),
                     "--quiet"]) == 0
    return out


@pytest.fixture(scope="module")
def small_campaign(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("camp") / "c"
    assert cli_main(["mc", str(TWO_UAVS), "--controller", "cruise", "--runs", "1", "--duration", "5",
                     "--workers", "1", "--out", str(out), "--quiet"]) == 0
    return out


def _refuse_writes_below(monkeypatch, root: Path, code: int) -> None:
    """Every file write below ``root`` fails with ``code`` (as on a full or read-only disk)."""
    import pathlib

    import uavtrack.sim.results.io as io_mod

    real_write_bytes, real_fdopen = pathlib.Path.write_bytes, os.fdopen

    def write_bytes(self, data):
        if str(self).startswith(str(root)):
            raise OSError(code, os.strerror(code), str(self))
        return real_write_bytes(self, data)

    class Failing:
        def __init__(self, fh):
            self.fh = fh

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            self.fh.close()

        def write(self, data):
            raise OSError(code, os.strerror(code))

    class OsProxy:
        def __getattr__(self, name):
            return getattr(os, name)

        @staticmethod
        def fdopen(fd, *args, **kwargs):
            return Failing(real_fdopen(fd, *args, **kwargs))

    monkeypatch.setattr(pathlib.Path, "write_bytes", write_bytes)
    monkeypatch.setattr(io_mod, "os", OsProxy())


@pytest.mark.parametrize("code", DISK_ERRORS)
@pytest.mark.parametrize("command", ["run", "mc", "report", "export", "plot", "animate"])
def test_row3_every_writer_meets_a_failing_disk_with_one_line_exit_1_and_nothing_partial(
        command, code, tmp_path, capsys, monkeypatch, small_run, small_campaign):
    import uavtrack.sim.report.animation as animation

    target = tmp_path / "deep" / "out"
    argv = {"run": ["run", str(TWO_UAVS), "--controller", "cruise", "--duration", "5", "--out", str(target),
                    "--quiet"],
            "mc": ["mc", str(TWO_UAVS), "--controller", "cruise", "--runs", "1", "--duration", "5", "--workers",
                   "1", "--out", str(target), "--quiet"],
            "report": ["report", str(small_campaign), "--out", str(target)],
            "export": ["export", str(small_run), "--format", "csv", "--out", str(target)],
            "plot": ["plot", str(small_run), "--out", str(target)],
            "animate": ["animate", str(small_run), "--out", str(target / "a.gif"), "--max-frames", "3"]}[command]
    _refuse_writes_below(monkeypatch, tmp_path, code)

    def failing_gif(drawing, frames, path, fps):
        raise OSError(code, os.strerror(code), path)
    monkeypatch.setattr(animation, "_write_gif", failing_gif)
    before = _tree(tmp_path)
    code_, lines, _ = cli(capsys, *argv)
    assert code_ == 1, lines
    assert len(lines) == 1 and errno.errorcode[code] in lines[0] and "nothing was written" in lines[0], lines
    assert _tree(tmp_path) == before


def test_row7_bench_and_animate_refuse_an_unwritable_target_before_any_work(capsys, tmp_path, small_run,
                                                                            monkeypatch):
    import uavtrack.sim.cli.bench as bench

    monkeypatch.setattr(bench, "run_bench", lambda *a, **k: pytest.fail("the benchmark ran"))
    code, lines, _ = cli(capsys, "bench", "--out", "/proc/x.json", "--steps", "1", "--backends", "cruise",
                         "--uavs", "2")
    assert code == 1 and len(lines) == 1 and "/proc" in lines[0], lines
    code, lines, _ = cli(capsys, "animate", str(small_run), "--out", "/proc/x.gif")
    assert code == 1 and len(lines) == 1 and "/proc" in lines[0], lines


def test_row10_animate_keeps_an_existing_file_without_force_and_refuses_a_contradicting_suffix(capsys, tmp_path,
                                                                                              small_run):
    mine = tmp_path / "existing.gif"
    mine.write_bytes(b"the user's own file")
    code, lines, _ = cli(capsys, "animate", str(small_run), "--out", str(mine), "--max-frames", "3")
    assert code == 2 and len(lines) == 1 and "--force" in lines[0] and mine.read_bytes() == b"the user's own file"
    code, lines, _ = cli(capsys, "animate", str(small_run), "--out", str(tmp_path / "a.mp4"), "--format", "gif")
    assert code == 2 and len(lines) == 1 and ".mp4" in lines[0] and "gif" in lines[0], lines
    assert sorted(p.name for p in tmp_path.iterdir()) == ["existing.gif"]
    assert cli(capsys, "animate", str(small_run), "--out", str(mine), "--max-frames", "3", "--force")[0] == 0
    assert mine.read_bytes()[:3] == b"GIF"


# ============================================= rows 4, 5: sigma, P0, a lost estimate
def _raw_with(**tables):
    raw = close_range_raw(2)
    for table, values in tables.items():
        raw.setdefault(table, {}).update(values)
    return raw


@pytest.mark.parametrize("table, key, value", [("sensor", "sigma_range", 1e-300), ("sensor", "sigma_range", 1e12),
                                               ("sensor", "sigma_bearing_deg", 1e-300),
                                               ("filter", "P0_diag", [1e12] * 4), ("filter", "P0_diag", [1e10] * 4)])
def test_row4_row5_noise_and_prior_outside_the_range_where_the_filter_holds_are_refused_at_load(table, key, value):
    with pytest.raises(ConfigError) as err:
        Scenario.from_dict(_raw_with(**{table: {key: value}}))
    line = str(err.value)
    assert "\n" not in line and f"[{table}] {key}" in line, line


@settings(max_examples=15, deadline=None, derandomize=True, database=None)
@given(log_sigma=st.floats(-7.0, 10.0), log_bearing=st.floats(-10.0, 2.0), log_p0=st.floats(-13.0, 9.0))
def test_property_every_accepted_noise_and_prior_near_the_limits_flies_without_a_numerical_error(
        log_sigma, log_bearing, log_p0):
    from uavtrack.sim.closed_loop.runner import simulate

    raw = _raw_with(sensor={"sigma_range": 10.0 ** log_sigma, "sigma_bearing_deg": 10.0 ** log_bearing},
                    filter={"P0_diag": [10.0 ** log_p0] * 4})
    try:
        scenario = Scenario.from_dict(raw)
    except ConfigError as err:
        assert log_sigma < -6 or log_sigma > 9 or log_bearing < -9 or log_p0 < -12 or log_p0 > 8, str(err)
        return
    result = simulate(scenario, "cruise", duration=5.0)
    assert np.all(np.isfinite(result.arrays["target_estimate"]))


def test_row5_a_filter_that_loses_the_target_is_flagged_in_meta_and_summary_and_can_abort(tmp_path, capsys):
    raw = _raw_with(filter={"P0_diag": [1e8] * 4}, sensor={"sigma_range": 0.01})     # loses the target at once
    scenario = write_toml(tmp_path / "s.toml", raw)
    code, lines, out = cli(capsys, "run", str(scenario), "--controller", "cruise", "--duration", "20",
                           "--out", str(tmp_path / "warn"), "--quiet")
    meta = json.loads((tmp_path / "warn" / "meta.json").read_text())
    assert code == 0 and meta["consistency"]["lost_at_s"] is not None
    assert meta["summary"]["consistency"]["lost_at_s"] is not None and "ESTIMATE LOST" in out
    raw["filter"]["on_divergence"] = "abort"
    write_toml(tmp_path / "s.toml", raw)
    code, lines, _ = cli(capsys, "run", str(scenario), "--controller", "cruise", "--duration", "20",
                         "--out", str(tmp_path / "abort"), "--quiet")
    assert code == 1 and len(lines) == 1 and "lost the target" in lines[0], lines
    meta = json.loads((tmp_path / "abort" / "meta.json").read_text())
    assert "lost the target" in meta["aborted"] and meta["steps"] < 40


def test_row5_a_consistent_run_is_never_flagged():
    from uavtrack.sim.closed_loop.runner import simulate

    for seed in range(3):
        result = simulate(Scenario.from_dict(close_range_raw(2)), "cruise", seed=seed, duration=60.0)
        assert result.meta["consistency"]["lost_at_s"] is None
        assert result.meta["summary"]["consistency"]["worst_gated_share"] < 0.2


# ========================================================= rows 11, 12, 14, 15, 16
def test_row12_qp_options_the_solver_would_fail_with_are_refused_when_the_run_is_set_up(capsys, tmp_path):
    raw = close_range_raw(2)
    raw["nmpc"] = {"options": {"rti": {"qpsol_options": {"max_iter": -1}, "codegen": False}}}
    raw["controller"] = {"name": "rti"}
    scenario = write_toml(tmp_path / "s.toml", raw)
    code, lines, _ = cli(capsys, "run", str(scenario), "--out", str(tmp_path / "o"), "--quiet")
    assert code == 2 and len(lines) == 1 and "max_iter" in lines[0] and "fails a trivial QP" in lines[0], lines
    assert not (tmp_path / "o").exists()


def test_row12_a_run_whose_every_solve_failed_exits_1_with_one_line_and_keeps_its_results(plugin, capsys,
                                                                                       tmp_path):
    raw = close_range_raw(2)
    raw["controller"] = {"name": plugin(lambda k, p: (p.cruise.copy(), ControlStats(
        status="Infeasible_Problem_Detected", success=False, fallback=True)), name="never_solves")}
    scenario = write_toml(tmp_path / "s.toml", raw)
    code, lines, out = cli(capsys, "run", str(scenario), "--duration", "5", "--out", str(tmp_path / "o"),
                           "--quiet")
    assert code == 1 and len(lines) == 1 and "all 10 solves failed" in lines[0], lines
    assert "Infeasible_Problem_Detected" in lines[0] and (tmp_path / "o" / "meta.json").is_file()


def test_row14_run_out_naming_a_file_does_not_advise_force(capsys, tmp_path):
    target = tmp_path / "a_file"
    target.write_text("mine")
    for extra in ([], ["--force"]):
        code, lines, _ = cli(capsys, "run", str(TWO_UAVS), "--out", str(target), *extra)
        assert code == 2 and len(lines) == 1 and "not a directory" in lines[0], lines
        assert "use --force" not in lines[0]
    assert target.read_text() == "mine"


def test_row14_replace_accepts_numpy_integers_and_floats():
    s = load_scenario(TWO_UAVS).replace({"nmpc.horizon": np.int64(9), "sensor.sigma_range": np.float64(15.0)})
    assert s.sections["nmpc"].horizon == 9 and type(s.sections["nmpc"].horizon) is int
    assert s.sensor.sigma_range == 15.0


def test_row14_a_rerun_of_a_tampered_record_names_the_disagreement(capsys, tmp_path, small_run):
    import shutil

    run = tmp_path / "run"
    shutil.copytree(small_run, run)
    meta = json.loads((run / "meta.json").read_text())
    meta["scenario"]["controller"]["name"] = "lvfg"          # meta's controller says cruise
    (run / "meta.json").write_text(json.dumps(meta))
    code, lines, _ = cli(capsys, "rerun", str(run), "--quiet")
    assert code == 2 and len(lines) == 1 and "record was changed" in lines[0], lines
    assert "was not registered" not in lines[0]


def test_row15_two_flights_of_one_seed_have_identical_results_and_comparable_meta():
    from uavtrack.sim.closed_loop.runner import simulate
    from uavtrack.sim.results.io import npz_bytes, strict_json
    from uavtrack.sim.results.run_result import TIMING_KEYS

    s = Scenario.from_dict(close_range_raw(2))
    a, b = (simulate(s, "cruise", seed=3, duration=5.0) for _ in range(2))
    det = [npz_bytes({k: v for k, v in r.arrays.items() if k not in TIMING_KEYS}) for r in (a, b)]
    assert det[0] == det[1]
    assert strict_json(a.comparable_meta(), sort_keys=True) == strict_json(b.comparable_meta(), sort_keys=True)
    text = (ROOT / "docs" / "reliability.md").read_text()
    assert "`results.npz` and `meta.json` are byte-identical" not in text


@pytest.mark.parametrize("seed", [1.5, "x", True, -1, 2**63, None.__class__])
def test_row16_a_seed_that_is_not_an_integer_of_the_allowed_range_is_refused_in_the_api(seed):
    from uavtrack.sim.closed_loop.runner import simulate

    with pytest.raises(ConfigError) as err:
        simulate(Scenario.from_dict(close_range_raw(2)), "cruise", seed=seed, duration=1.0)
    assert "\n" not in str(err.value) and "seed = " in str(err.value) and "integer" in str(err.value)


def test_row16_numpy_integer_seeds_are_accepted():
    from uavtrack.sim.closed_loop.runner import simulate

    r = simulate(Scenario.from_dict(close_range_raw(2)), "cruise", seed=np.int64(4), duration=1.0)
    assert r.meta["seed"] == 4 and type(r.meta["seed"]) is int


def test_row11_a_command_killed_by_the_supervisor_leaves_no_lock_file_behind(tmp_path):
    """The command names its lock file to the supervisor; when the command ignores the signal and is
    killed after the grace time, the supervisor removes the file (and nothing the command did not name)."""
    import signal
    import subprocess
    import sys

    lock, other = tmp_path / ".campaign.lock", tmp_path / "keep.txt"
    other.write_text("not named")
    script = (
        "import signal, sys, time\n"
        "import uavtrack.sim.cli.main as m\n"
        "from uavtrack.core.interrupts import remove_if_killed\n"
        "def stuck(argv):\n"
        f"    open({str(lock)!r}, 'w').close(); remove_if_killed({str(lock)!r})\n"
        "    signal.signal(signal.SIGINT, signal.SIG_IGN); print('ready', flush=True)\n"
        "    while True: time.sleep(1)\n"
        "m.main = stuck\n"
        "from uavtrack.sim.cli.entry import run\n"
        "sys.exit(run([]))\n")
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    env.pop("UAVTRACK_NO_SUPERVISOR", None)
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env=env, start_new_session=True)
    try:
        assert proc.stdout.readline().strip() == "ready"
        assert lock.exists()
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=120)
    finally:      # never leave the stuck command behind, whatever failed
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 130 and "was killed" in err
    assert not lock.exists() and other.read_text() == "not named"


def test_row1_a_benchmark_beyond_the_limits_is_refused_before_it_starts(limits_env, capsys, monkeypatch):
    import uavtrack.sim.cli.bench as bench

    monkeypatch.setattr(bench, "time_setting", lambda *a, **k: pytest.fail("the benchmark ran"))
    code, lines, out = cli(capsys, "bench", "--steps", "100", "--repeat", "1000000000", "--backends", "cruise",
                           "--uavs", "2")
    assert code == 2 and len(lines) == 1 and "--repeat 1000000000" in lines[0] and "the limit is" in lines[0]
    assert out == ""
    with pytest.raises(ConfigError, match="the limit is"):
        bench.run_bench(["cruise"], [2], 10**7, 1, ROOT / "examples")


@settings(max_examples=30, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(legs=st.integers(1, 40), parts=st.integers(1, 400), fusions=st.integers(1, 100), max_iter=st.integers(1, 10000),
       n=st.integers(1, 5))
def test_property_deadline_sizes_near_the_limit_follow_the_estimate(limits_env, legs, parts, fusions, max_iter, n):
    from uavtrack.core import budget
    from uavtrack.ocp.deadline import LongRangePlanner
    from uavtrack.sim.planners.deadline import deadline_work
    from uavtrack.sim.planners.deadline import DeadlineSettings

    parts = max(parts, legs)
    est = LongRangePlanner.size_estimate(n, parts, legs, fusions, max_iter)
    over = est.memory_gb > budget.memory_limit_gb() or est.seconds > budget.time_limit_s()
    tables = {"deadline": DeadlineSettings(legs=legs, parts=parts, fusions=fusions, max_iter=max_iter)}
    line = deadline_work(tables, n)[0].problem()
    assert (line is not None) == over
    assert line is None or ("\n" not in line and line.startswith("[deadline] legs = "))


def test_row5_with_the_gate_off_the_nees_window_flags_a_lost_estimate():
    from uavtrack.sim.closed_loop.runner import simulate

    raw = _raw_with(filter={"P0_diag": [1e8] * 4, "gating": False}, sensor={"sigma_range": 0.01})
    result = simulate(Scenario.from_dict(raw), "cruise", duration=30.0)
    c = result.meta["summary"]["consistency"]
    assert result.meta["consistency"]["lost_at_s"] is not None and c["lost_at_s"] == result.meta["consistency"]["lost_at_s"]
    assert c["worst_gated_share"] == 0.0 and c["worst_window_nees"] > 1000


@settings(max_examples=60, deadline=None, derandomize=True, database=None)
@given(steps=st.integers(1, 80), n=st.integers(1, 3), data=st.data())
def test_property_the_step_by_step_watch_flags_the_step_the_arrays_flag(steps, n, data):
    from uavtrack.estimation.consistency import LostTargetWatch, lost_target_step

    codes = st.sampled_from([0, 0, 1, 3, 3, 4])
    status = np.array(data.draw(st.lists(st.lists(codes, min_size=n, max_size=n), min_size=steps, max_size=steps)),
                      dtype=np.int8)
    values = np.array(data.draw(st.lists(st.sampled_from([0.5, 2.0, 50.0, 3000.0, math.inf]), min_size=steps,
                                         max_size=steps)))
    watch = LostTargetWatch()
    fired = [k for k in range(steps) if watch.observe(k, status[k], values[k])]
    k, _, _ = lost_target_step(status, values)
    assert fired == ([] if k is None else [k])
