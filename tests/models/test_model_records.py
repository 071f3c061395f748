"""What a model run stores and draws: the figure curves as numbers, the figures as files, the
checks of a stored run, and the TOML refusals of a model scenario."""
from __future__ import annotations

import math

import numpy as np
import pytest

from uavtrack.core.errors import ConfigError
from uavtrack.ocp.models import sensors as S
from uavtrack.ocp.models import targets as T
from uavtrack.ocp.models import vehicles as V
from uavtrack.sim.closed_loop.model_loop import run_model_loop
from uavtrack.sim.config.model_scenario import ModelScenario, model_scenario_from_dict
from uavtrack.sim.report.model_figures import plot_model_run, tracking_curves
from uavtrack.sim.results.model_result import ModelRunResult
from uavtrack.sim.results.run_result import ResultsError


@pytest.fixture(scope="module")
def short_run() -> ModelRunResult:
    scenario = ModelScenario(target=T.ConstantVelocity(), vehicles=[V.UnicycleLag(), V.UnicycleLag()],
                             sensors=[S.RangeBearing(), S.Camera(fov_deg=90.0)],
                             initial_states=[[0.0, 0.0, 0.0, 100.0, 0.0], [0.0, 500.0, math.pi, 100.0, 0.0]],
                             position=(4000.0, 3000.0), duration=10.0, controller="cruise")
    return run_model_loop(scenario, seed=2)


def test_the_error_figure_curves_are_the_stored_numbers(short_run):
    a = short_run.arrays
    c = tracking_curves(a)
    np.testing.assert_allclose(c["time_min"], a["t"] / 60.0)
    np.testing.assert_array_equal(c["error_m"], a["position_error"])
    P = a["position_covariance"][7]
    assert c["sigma_m"][7] == pytest.approx(math.sqrt(P[0, 0] + P[1, 1]))
    assert c["pcrb_sigma_m"][-1] == a["pcrb_position_sigma"][-1]
    assert set(np.unique(c["in_view"])) <= {0.0, 1.0} and c["in_view"][:, 0].all() and not c["in_view"][:, 1].any()


def test_the_model_run_figures_are_written(short_run, tmp_path):
    files = plot_model_run(short_run, tmp_path, formats=("png", "svg"), dpi=40)
    assert sorted(f.name for f in files) == ["errors.png", "errors.svg", "tracks.png", "tracks.svg"]
    assert all(f.stat().st_size > 1000 for f in files)


def test_a_damaged_model_run_is_refused_in_one_line(short_run, tmp_path):
    arrays = dict(short_run.arrays)
    del arrays["pose"]
    with pytest.raises(ResultsError, match="lacks the array 'pose'"):
        ModelRunResult(arrays=arrays, meta=short_run.meta).save(tmp_path / "a")
    arrays = dict(short_run.arrays)
    arrays["entropy"] = arrays["entropy"][:-1]
    with pytest.raises(ResultsError, match="entropy has 20 sample times, t has 21"):
        ModelRunResult(arrays=arrays, meta=short_run.meta).save(tmp_path / "b")
    arrays = dict(short_run.arrays)
    arrays["control"] = arrays["control"][:-1]
    with pytest.raises(ResultsError, match="control has 19 steps, expected 20"):
        ModelRunResult(arrays=arrays, meta=short_run.meta).save(tmp_path / "c")
    arrays = dict(short_run.arrays)
    arrays["pose"] = arrays["pose"].copy()
    arrays["pose"][3, 0, 0] = np.nan
    with pytest.raises(ResultsError, match="pose holds NaN"):
        ModelRunResult(arrays=arrays, meta=short_run.meta).save(tmp_path / "d")
    assert not any(tmp_path.iterdir())


def _plain(**changes):
    raw = {"Ts": 0.5, "duration": 5.0, "target": {"position": [3000.0, 2000.0], "speed": 5.0},
           "uav": [{"initial_state": [0.0, 0.0, 0.0, 100.0, 0.0]}]}
    raw.update(changes)
    return raw


@pytest.mark.parametrize("changes, message", [
    ({"wind": 3.0}, r"unknown table or key 'wind' in a model scenario"),
    ({"vehicle": 5}, r"\[vehicle\] must be a table"),
    ({"uav": []}, r"needs at least one \[\[uav\]\]"),
    ({"uav": ["x"]}, r"\[uav.1\] must be a table"),
    ({"uav": [{"initial_state": [0.0, 0.0, 0.0, 100.0, 0.0], "gust": 1}]}, r"\[uav.1\] unknown key 'gust'"),
    ({"uav": [{"initial_state": "here"}]}, r"\[uav.1\] initial_state = 'here': must be a list of numbers"),
    ({"uav": [{"initial_state": [0.0, 0.0, 0.0, 100.0, 0.0], "dropout_probability": 1.5}]},
     r"dropout_probability = 1.5: must be a number in \[0, 1\]"),
    ({"uav": [{"initial_state": [0.0, 0.0, 0.0, 100.0, 0.0], "sensor": 3}]}, r"\[uav.1\] sensor must be a table"),
    ({"filter": {"P0": [[1.0, 0, 0, 0], [0, 1.0, 0, 0], [0, 0, 1.0, 0], [0, 0, 0, 1.0]], "P0_diag": [1.0] * 4}},
     r"either P0 or P0_diag"),
    ({"filter": {"P0_diag": [1.0, 2.0]}}, r"P0_diag: must be 4 positive variances"),
    ({"filter": {"P0_diag": [1e20] * 4}}, r"variances must be within"),
    ({"target": {"position": [1e9, 0.0], "speed": 5.0}}, r"position = .*within"),
    ({"controller": {"name": "deadline"}}, r"name = 'deadline' cannot fly a scenario of its own models"),
    ({"name": "a/b"}, r"name = 'a/b'"),
])
def test_model_scenario_tables_are_refused_in_one_line(changes, message):
    raw = _plain(**changes)
    raw.setdefault("vehicle", {"model": "unicycle_lag"}) if "vehicle" not in changes else None
    with pytest.raises(ConfigError, match=message) as err:
        model_scenario_from_dict(raw)
    assert "\n" not in str(err.value)


def test_a_uav_sensor_table_without_a_model_changes_the_fleets():
    raw = _plain(sensor={"model": "range_bearing", "sigma_range": 10.0},
                 uav=[{"initial_state": [0.0, 0.0, 0.0, 100.0, 0.0], "sensor": {"sigma_bearing_deg": 1.0}},
                      {"initial_state": [0.0, 0.0, 0.0, 100.0, 0.0], "sensor": {"model": "bearing"}}])
    raw["vehicle"] = {"model": "unicycle_lag"}
    s = model_scenario_from_dict(raw)
    assert s.sensors[0] == S.RangeBearing(sigma_range=10.0, sigma_bearing_deg=1.0)
    assert s.sensors[1] == S.Bearing()
