"""``uavtrack bench``'s worst-case figures: the statistics of a per-step series, and the events mode's
dropout, outlier, manoeuvre and cold start placed where it says."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from uavtrack.estimation.innovations import MeasurementStatus
from uavtrack.sim.cli.bench import (EVENT_WINDOW, MANOEUVRE_TURN_DEG, event_steps, events_scenario, manoeuvre,
                                    step_statistics)
from uavtrack.sim.cli.main import main
from uavtrack.sim.closed_loop.runner import build_controller, run_closed_loop
from tests.conftest import EXAMPLES


def test_step_statistics_of_a_synthetic_series():
    # 1000 steps: a cold first step of 9 ms, then 0.2 ms, except 20 steps of 0.5 ms (2 %) and one of 3 ms
    x = np.full(1000, 0.2e-3)
    x[0] = 9e-3
    x[100:120] = 0.5e-3
    x[500] = 3e-3
    s = step_statistics(x)
    assert s["steps"] == 1000 and s["first_ms"] == pytest.approx(9.0)
    assert s["median_ms"] == pytest.approx(0.2) and s["max_ms"] == pytest.approx(9.0)
    assert s["p99_ms"] == pytest.approx(0.5)       # the 22 largest are >= 0.5 ms: the 99th percentile is 0.5
    assert s["p95_ms"] == pytest.approx(0.2)
    assert s["p99_over_median"] == pytest.approx(2.5) and s["max_over_median"] == pytest.approx(45.0)
    # order statistics interpolate linearly, as numpy's default percentile
    y = np.arange(1, 101) * 1e-3
    t = step_statistics(y)
    assert t["p99_ms"] == pytest.approx(99.01) and t["median_ms"] == pytest.approx(50.5)
    assert t["first_ms"] == pytest.approx(1.0)
    # non-finite entries are left out; an empty series gives NaN figures
    z = step_statistics([np.nan, 1e-3, 2e-3, np.inf])
    assert z["steps"] == 2 and z["median_ms"] == pytest.approx(1.5) and z["first_ms"] == pytest.approx(1.0)
    e = step_statistics([])
    assert e["steps"] == 0 and math.isnan(e["median_ms"]) and math.isnan(e["max_over_median"])


def test_the_events_happen_at_the_steps_the_bench_times(two_uavs):
    steps = 80
    at = event_steps(steps)
    assert at == {"cold start": 0, "dropout ends": 20, "outlier": 32, "manoeuvre": 48}
    sc = events_scenario(two_uavs.replace(controller="cruise"), steps)
    res = run_closed_loop(sc, build_controller(sc), seed=0, duration=steps * sc.Ts, progress=False,
                          disturb=manoeuvre(at["manoeuvre"]))
    status = res["measurement_status"]
    assert np.all(status[16:20] == MeasurementStatus.MISSING.value)         # every sensor lost until it ends
    assert np.all(status[15] != MeasurementStatus.MISSING.value) and np.all(status[20] != MeasurementStatus.MISSING.value)
    assert status[32, 0] == MeasurementStatus.GATED.value                   # the outlier, caught by the gate
    v = res["target_state"][:, [1, 3]]
    k = at["manoeuvre"]
    turn = math.degrees(math.atan2(v[k + 1, 1], v[k + 1, 0]) - math.atan2(v[k, 1], v[k, 0]))
    assert turn == pytest.approx(MANOEUVRE_TURN_DEG, abs=2.0)              # the process noise moves it a little
    before = math.degrees(math.atan2(v[k, 1], v[k, 0]) - math.atan2(v[k - 1, 1], v[k - 1, 0]))
    assert abs(before) < 2.0


def test_bench_events_and_whole_run_figures_in_its_json(tmp_path, capsys):
    out = tmp_path / "bench.json"
    assert main(["bench", "--backends", "cruise", "--uavs", "2", "--steps", "60", "--repeat", "2", "--events",
                 "--examples", str(EXAMPLES), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "worst case over whole runs" in text and "events:" in text and "nothing to compile" in text
    data = json.loads(out.read_text())
    pooled = data["whole_runs"]["cruise/2"]
    assert pooled["runs"] == 2 and pooled["wall"]["steps"] == 120 and pooled["qp_cap_hits"] == 0
    runs = data["runs"]["cruise/2"]
    assert pooled["wall"]["max_ms"] == pytest.approx(max(r["step_max_ms"] for r in runs))
    assert pooled["wall"]["first_ms"] == pytest.approx(runs[0]["step_first_ms"])
    ev = data["events"]["cruise/2"]["events"]
    assert {name: e["step"] for name, e in ev.items()} == event_steps(60)
    for e in ev.values():
        assert e["step_ms"] <= e["window_max_ms"] and e["window_max_over_median"] > 0
    assert EVENT_WINDOW * 5 <= 60


def test_events_need_enough_steps(capsys):
    assert main(["bench", "--backends", "cruise", "--uavs", "2", "--steps", "20", "--events"]) == 2
    assert "--events needs --steps >= 50" in capsys.readouterr().err
