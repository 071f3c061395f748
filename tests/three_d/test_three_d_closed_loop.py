"""Short 3-D closed loops: the NMPC with altitude, the baselines at constant altitude, bad input."""
from __future__ import annotations

import numpy as np
import pytest

from uavtrack.core.errors import ConfigError
from uavtrack.estimation.innovations import MeasurementStatus
from uavtrack.sim.closed_loop.runner import build_controller, run_closed_loop, simulate
from uavtrack.sim.config.scenario import Scenario
from uavtrack.sim.results.run_result import RunResult
from uavtrack.sim.results.schema import check_arrays
from tests.three_d.scenarios import three_d_raw


def _first_used(result, uav: int) -> float:
    used = np.flatnonzero(result["measurement_status"][:, uav] == MeasurementStatus.USED)
    return float(result["t"][used[0]]) if used.size else np.inf


class _Recorder:
    """Wraps the 3-D NMPC and keeps every plan it returns with its predicted altitudes."""

    def __init__(self, inner):
        self.inner = inner
        self.name = inner.name
        self.plans_altitude = True
        self.plans = []

    def reset(self):
        self.inner.reset()

    def describe(self):
        return self.inner.describe()

    def compute(self, *args):
        u, stats = self.inner.compute(*args)
        if not stats.fallback:
            self.plans.append((self.inner.last_plan.copy(), self.inner.last_altitude.copy()))
        return u, stats


def test_low_start_sees_the_target_sooner_under_the_nmpc_than_under_cruise():
    """UAV 2 starts at 500 m, 21 km beyond its radar horizon: the NMPC climbs to see the target."""
    scenario = Scenario.from_dict(three_d_raw([3000.0, 500.0], duration=30.0, controller="ipopt",
                                              target=[8.0e4, 8.0e4]))
    nmpc = simulate(scenario, seed=1)
    cruise = simulate(scenario, "cruise", seed=1)
    assert nmpc["measurement_status"][0, 1] == MeasurementStatus.BEYOND_HORIZON
    assert _first_used(nmpc, 1) < _first_used(cruise, 1)
    assert nmpc["uav_altitude"][-1, 1, 0] > 600.0
    assert np.all(nmpc["solver_success"])


def test_altitude_and_climb_bounds_hold_on_every_returned_plan():
    """A band squeezed around the start (UAV 1 near the ceiling, UAV 2 near the floor) makes the bounds bind."""
    scenario = Scenario.from_dict(three_d_raw([3980.0, 310.0], duration=15.0, controller="ipopt",
                                              h_min=300.0, h_max=4000.0, target=[8.0e4, 8.0e4]))
    rec = _Recorder(build_controller(scenario))
    r = run_closed_loop(scenario, rec, seed=0)
    assert len(rec.plans) == len(r["climb"])
    climb_max = scenario.three_d.climb_max
    for plan, altitude in rec.plans:
        assert np.all(np.abs(plan[:, :, 2]) <= climb_max + 1e-9)
        assert np.all(plan[:, :, :2] >= scenario.control_lower - 1e-9)
        assert np.all(plan[:, :, :2] <= scenario.control_upper + 1e-9)
        assert np.all(altitude[1:] >= 300.0 - 1e-6) and np.all(altitude[1:] <= 4000.0 + 1e-6)
    h = r["uav_altitude"][:, :, 0]
    assert np.all(h >= 300.0 - 1e-6) and np.all(h <= 4000.0 + 1e-6)
    assert np.all(np.abs(r["climb"]) <= climb_max)
    assert np.max(np.abs(r["climb"])) > 1.0            # the optimizer did use the climb channel


def test_nmpc_held_at_constant_altitude_never_climbs():
    scenario = Scenario.from_dict(three_d_raw([3000.0, 3000.0], duration=5.0, controller="ipopt",
                                              plan_altitude=False))
    r = simulate(scenario, seed=0)
    assert np.all(r["climb_cmd"] == 0.0)
    assert np.all(r["uav_altitude"][:, :, 0] == 3000.0)


@pytest.mark.parametrize("controller", ["cruise", "lvfg"])
def test_baselines_fly_the_3d_plant_at_constant_altitude(controller, tmp_path):
    scenario = Scenario.from_dict(three_d_raw([3000.0, 500.0], duration=10.0, controller=controller))
    r = simulate(scenario, seed=0)
    assert np.all(r["uav_altitude"][:, :, 0] == [3000.0, 500.0])
    assert np.all(r["climb"] == 0.0)
    assert np.all(r["measurement_status"][:, 1] == MeasurementStatus.BEYOND_HORIZON)
    assert r.meta["measurement_counts"]["beyond_horizon"] == len(r["t"])
    assert check_arrays(r.arrays) == (20, 2)
    back = RunResult.load(r.save(tmp_path / "run"))
    assert np.array_equal(back["uav_altitude"], r["uav_altitude"])
    assert Scenario.from_dict(back.meta["scenario"]).three_d == scenario.three_d


def test_planar_runs_hold_no_3d_arrays():
    raw = three_d_raw([3000.0, 500.0], duration=2.0)
    del raw["three_d"]
    r = simulate(Scenario.from_dict(raw), seed=0)
    assert "uav_altitude" not in r.arrays and "climb" not in r.arrays


@pytest.mark.parametrize("change, where", [
    ({"h_min": 6000.0, "h_max": 300.0}, "[three_d] h_min = 6000.0: must be < h_max = 300.0"),
    ({"initial_altitude": [3000.0, 200.0]}, "[three_d] initial_altitude[1] = 200.0: must be within the altitude band"),
    ({"sigma_elevation_deg": 0.3}, "[three_d] sigma_elevation_deg = 0.3: given without the elevation component"),
    ({"initial_altitude": [3000.0]}, "[three_d] initial_altitude = [3000.0]: needs one altitude per [[uav]] (2)"),
    ({"refraction_k": 0.0}, "[three_d] refraction_k = 0.0: must be a finite number > 0"),
    ({"refraction_k": -1.5}, "[three_d] refraction_k = -1.5: must be a finite number > 0"),
    ({"earth": "round"}, "[three_d] earth = 'round': unknown; allowed: curved, flat"),
])
def test_bad_three_d_input_gets_one_line(change, where):
    with pytest.raises(ConfigError) as err:
        Scenario.from_dict(three_d_raw([3000.0, 500.0], **change))
    assert len(err.value.problems) == 1 and err.value.problems[0].startswith(where)


def test_backends_without_a_3d_model_are_refused_with_one_line():
    with pytest.raises(ConfigError) as err:
        Scenario.from_dict(three_d_raw([3000.0, 500.0], controller="fatrop"))
    assert err.value.problems == ["[controller] name = 'fatrop': cannot fly the vehicle model 'unicycle_lag_3d'; "
                                  "controllers that can: cruise, ipopt, lvfg, rti"]


def test_plot_adds_altitude_and_3d_trajectory_figures(tmp_path):
    from uavtrack.sim.report.figures import FIGURE_NAMES, THREE_D_FIGURE_NAMES, plot_run
    r = simulate(Scenario.from_dict(three_d_raw([3000.0, 500.0], duration=3.0)), seed=0)
    paths = plot_run(r.save(tmp_path / "run"))
    assert [p.stem for p in paths] == list(FIGURE_NAMES + THREE_D_FIGURE_NAMES)
    assert all(p.stat().st_size > 1000 for p in paths)
