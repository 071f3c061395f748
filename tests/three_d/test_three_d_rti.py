"""3-D flight as a vehicle model: rti flies it through the model NMPC, the registry says who can."""
from __future__ import annotations

import numpy as np
import pytest

from uavtrack.core.errors import ConfigError
from uavtrack.ocp.protocol import ControlStats
from uavtrack.sim.closed_loop.flight import AltitudeFlight, PlanarFlight, flight_for
from uavtrack.sim.closed_loop.runner import build_controller, run_closed_loop, simulate
from uavtrack.sim.config.scenario import Scenario, load_scenario
from uavtrack.sim.planners.registry import (controllers_flying, register_controller, unregister_controller,
                                            vehicle_problem)
from tests.three_d.scenarios import REPO, three_d_raw


class _Recorder:
    """Wraps a controller and keeps every command it returns."""

    def __init__(self, inner):
        self.inner, self.commands = inner, []
        self.name = inner.name
        self.plans_altitude = getattr(inner, "plans_altitude", False)

    def reset(self):
        self.inner.reset()

    def describe(self):
        return self.inner.describe()

    def compute(self, t, x, m, Y):
        u, stats = self.inner.compute(t, x, m, Y)
        self.commands.append(np.array(u, copy=True))
        return u, stats


def test_the_flight_follows_the_vehicle_model():
    planar = load_scenario(REPO / "examples" / "two_uavs.toml")
    three_d = Scenario.from_dict(three_d_raw([3000.0, 500.0]))
    assert {v.model_name for v in planar.vehicle_models} == {"unicycle_lag"}
    assert {v.model_name for v in three_d.vehicle_models} == {"unicycle_lag_3d"}
    assert type(flight_for(planar, 0)) is PlanarFlight
    assert type(flight_for(three_d, 0)) is AltitudeFlight
    assert three_d.vehicle_models[0].climb_max == three_d.three_d.climb_max
    assert three_d.vehicle_models[1].v0 == three_d.uav_params[1].v0


def test_rti_flies_3d_within_every_bound_and_gains_on_cruise():
    scenario = Scenario.from_dict(three_d_raw([3000.0, 900.0], duration=20.0, controller="rti",
                                              h_min=300.0, h_max=3000.0, target=[3.0e4, 3.0e4]))
    rec = _Recorder(build_controller(scenario))
    r = run_closed_loop(scenario, rec, seed=0)
    cruise = simulate(scenario, "cruise", seed=0)
    assert r.meta["controller"]["backend"].startswith("model_nmpc")
    assert all(c.shape == (2, 3) for c in rec.commands)
    climb_max = scenario.three_d.climb_max
    for c in rec.commands:          # every returned command within its bounds
        assert np.all(c[:, :2] >= scenario.control_lower - 1e-9) and np.all(c[:, :2] <= scenario.control_upper + 1e-9)
        assert np.all(np.abs(c[:, 2]) <= climb_max + 1e-9)
    np.testing.assert_array_equal(r["climb_cmd"], np.vstack(rec.commands)[:, 2].reshape(-1, 2))
    h = r["uav_altitude"][:, :, 0]
    assert np.all(h >= 300.0 - 1e-6) and np.all(h <= 3000.0 + 1e-6)
    assert np.all(r["solver_success"]) and not np.any(r["fallback"])
    assert np.max(np.abs(r["climb"])) > 0.1                 # it plans the altitude
    assert r["entropy"][-1] < cruise["entropy"][-1] - 0.05


def test_who_flies_3d_is_declared_by_the_registry():
    assert controllers_flying("unicycle_lag_3d") == ["cruise", "ipopt", "lvfg", "rti"]
    assert vehicle_problem("rti", "unicycle_lag_3d") is None
    assert vehicle_problem("gradient", "unicycle_lag_3d") == (
        "[controller] name = 'gradient': cannot fly the vehicle model 'unicycle_lag_3d'; "
        "controllers that can: cruise, ipopt, lvfg, rti")


class _Climber:
    """A plug-in that declares the 3-D model: it climbs at 1 m/s and flies straight."""

    name = "climber"
    plans_altitude = True

    def reset(self):
        pass

    def describe(self):
        return {"name": self.name}

    def compute(self, t, x, m, Y):
        assert x.shape == (2, 7)
        return np.column_stack([x[:, 3], np.zeros(2), np.ones(2)]), ControlStats(status="ok")


def _make_climber(context):
    return _Climber()


def test_a_plugin_that_declares_the_3d_model_flies_it():
    register_controller("climber", _make_climber, "climbs", vehicle_models=("unicycle_lag_3d",))
    try:
        scenario = Scenario.from_dict(three_d_raw([1000.0, 1000.0], duration=5.0, controller="climber"))
        r = simulate(scenario, seed=0)
        assert np.all(r["climb_cmd"] == 1.0) and r["uav_altitude"][-1, 0, 0] > 1000.0
        planar = load_scenario(REPO / "examples" / "two_uavs.toml")
        with pytest.raises(ConfigError, match="'climber': cannot fly the vehicle model 'unicycle_lag'"):
            planar.replace(controller="climber")
    finally:
        unregister_controller("climber")


@pytest.mark.parametrize("change, match", [
    ({"target_height": 10.0}, r"\[three_d\] target_height = 10.0: the model NMPC"),
    ({"plan_altitude": False}, r"\[three_d\] plan_altitude = false: controller 'rti'"),
])
def test_what_the_3d_rti_cannot_fly_is_refused_in_one_line(change, match):
    scenario = Scenario.from_dict(three_d_raw([3000.0, 900.0], duration=5.0, controller="rti", **change))
    with pytest.raises(ConfigError, match=match):
        build_controller(scenario)


def test_a_range_only_3d_team_is_refused_by_rti():
    raw = three_d_raw([3000.0, 900.0], duration=5.0, controller="rti")
    raw["sensor"]["kind"] = "range"
    with pytest.raises(ConfigError, match=r"\[uav.1\] kind = 'range': the model NMPC .* range_bearing sensors only"):
        build_controller(Scenario.from_dict(raw))
