"""Sensor kinds that behave: the NMPC's close-range rule and the bearing-only / range-only examples."""
from __future__ import annotations

import functools
from pathlib import Path

import numpy as np
import pytest

from uavtrack.core.errors import ConfigError
from uavtrack.estimation.geometry import pairwise_los_angles
from uavtrack.estimation.sensors import SensorModel
from uavtrack.ocp.problem import NMPCSettings, TrackingProblem, close_range_stage_span, close_range_standoff
from uavtrack.ocp.uav_model import UAVParams
from uavtrack.sim.closed_loop.runner import build_controller, run_closed_loop
from uavtrack.sim.config.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[2]


def _problem(kinds, settings=None, uavs=None):
    from uavtrack.estimation.target_model import TargetModel
    uavs = uavs or [UAVParams() for _ in kinds]
    return TrackingProblem.build(0.5, uavs, [SensorModel(kind=k) for k in kinds], TargetModel(0.5, 0.01), settings)


def _circle_radius(v, yaw_rate):
    """Radius (m) of the track a UAV flies at speed v (m/s) and constant yaw rate (rad/s), from
    integrating one full turn: half the track's extent across."""
    dt = 1e-3
    psi = np.arange(0.0, 2 * np.pi, yaw_rate * dt)
    x = np.cumsum(v * np.cos(psi) * dt)
    return 0.5 * (x.max() - x.min())


def test_the_default_standoff_is_the_circle_flown_on_a_third_of_the_turn_rate_for_bearing_only_sensors():
    standoff = _problem(["bearing", "bearing"]).settings.min_standoff
    assert standoff == pytest.approx(_circle_radius(110.0, 0.35 / 3), rel=1e-4)
    assert standoff == pytest.approx(942.86, abs=0.01)
    assert _problem(["range", "range"]).settings.min_standoff == 0.0
    assert _problem(["range_bearing", "range_bearing"]).settings.min_standoff == 0.0
    # The same for any look-ahead.
    assert _problem(["bearing"] * 2, NMPCSettings(stage_span=2)).settings.min_standoff == standoff
    # A mixed fleet takes the largest value of its bearing-only UAVs; other kinds do not count.
    agile = UAVParams(v0=60.0, dv_max=10.0, w_max=0.5)
    sluggish = UAVParams(w_max=0.1)
    mixed = _problem(["range_bearing", "bearing", "bearing"], uavs=[sluggish, UAVParams(), agile])
    assert mixed.settings.min_standoff == pytest.approx(standoff)
    assert close_range_standoff([agile], [SensorModel(kind="bearing")]) == pytest.approx(_circle_radius(70.0, 0.5 / 3),
                                                                                      rel=1e-4)
    assert close_range_standoff([sluggish, agile], [SensorModel(kind="bearing")] * 2) == pytest.approx(
        _circle_radius(110.0, 0.1 / 3), rel=1e-4)
    assert close_range_standoff([agile, UAVParams()], [SensorModel(kind="range"), SensorModel()]) == 0.0


def test_an_explicit_standoff_overrides_the_rule_either_way():
    assert _problem(["bearing"] * 2, NMPCSettings(min_standoff=0.0)).settings.min_standoff == 0.0
    assert _problem(["range_bearing"] * 2, NMPCSettings(min_standoff=500.0)).settings.min_standoff == 500.0
    with pytest.raises(ConfigError, match="min_standoff or stage_span is unset"):
        from uavtrack.estimation.target_model import TargetModel
        TrackingProblem(Ts=0.5, uavs=(UAVParams(),), sensors=(SensorModel(),), target_model=TargetModel(0.5, 0.01),
                        settings=NMPCSettings())


@pytest.mark.parametrize("standoff, span", [(942.857, 2), (2000.0, 5)])
def test_the_bearing_only_default_look_ahead_covers_one_radian_of_the_standoff_circle(standoff, span):
    """r / (v0 + dv_max) = 8.57 s on the default 942.9 m: two stages of 4.5 s; 18.2 s on 2000 m: five."""
    settings = None if standoff == 942.857 else NMPCSettings(min_standoff=standoff)
    p = _problem(["bearing", "bearing"], settings)
    assert p.settings.min_standoff == pytest.approx(standoff, abs=1e-3)
    assert p.settings.stage_span == span
    one_radian = standoff / 110.0
    assert (span - 1) * 9 * 0.5 < one_radian <= span * 9 * 0.5 == p.lookahead
    # range and range-bearing sensors keep the paper's 1, with or without a standoff; so does no standoff
    assert _problem(["range_bearing"] * 2, settings).settings.stage_span == 1
    assert _problem(["range"] * 2).settings.stage_span == 1
    assert _problem(["bearing"] * 2, NMPCSettings(min_standoff=0.0)).settings.stage_span == 1
    # an explicit stage_span wins
    assert _problem(["bearing"] * 2, NMPCSettings(stage_span=3, min_standoff=standoff)).settings.stage_span == 3
    # the slowest bearing-only UAV sets it; a longer horizon needs fewer samples per stage
    slow = UAVParams(v0=50.0, dv_max=5.0)
    assert close_range_stage_span([UAVParams(), slow], [SensorModel(kind="bearing")] * 2, standoff, 9, 0.5) == \
        int(np.ceil(standoff / 55.0 / 4.5))
    assert close_range_stage_span([UAVParams()], [SensorModel(kind="bearing")], standoff, 40, 0.5) == 1


def test_a_bearing_only_fleet_with_a_short_explicit_look_ahead_gets_one_warning_line(caplog):
    scenario = load_scenario(ROOT / "examples" / "bearing_only.toml")
    with caplog.at_level("WARNING", logger="uavtrack.nmpc"):
        controller = build_controller(scenario, "ipopt")                     # stage_span unset: 2, silent
        assert not caplog.records and controller.problem.settings.stage_span == 2
        build_controller(scenario.replace({"nmpc.min_standoff": 0.0, "nmpc.stage_span": 1}), "ipopt")
        assert not caplog.records                                           # no standoff: nothing to lock on
        build_controller(scenario.replace({"nmpc.stage_span": 1}), "ipopt")
    assert len(caplog.records) == 1
    text = caplog.records[0].getMessage()
    assert "stage_span = 1" in text and "942.9 m" in text and "default (stage_span unset) is 2" in text
    assert "\n" not in text


def test_the_papers_scenario_keeps_no_standoff(two_uavs):
    controller = build_controller(two_uavs)
    assert controller.problem.settings.min_standoff == 0.0


def test_a_backend_that_cannot_keep_the_default_standoff_is_refused_in_one_line():
    scenario = load_scenario(ROOT / "examples" / "bearing_only.toml")
    with pytest.raises(ConfigError) as err:
        build_controller(scenario, "rti")
    text = str(err.value)
    assert "default standoff of a bearing-only sensor" in text and "942.9 m" in text and "\n" not in text
    # Switched off explicitly, the backend flies.
    build_controller(scenario.replace({"nmpc.min_standoff": 0.0}), "rti")
    assert build_controller(scenario, "ipopt").problem.settings.min_standoff == pytest.approx(942.86, abs=0.01)


@functools.lru_cache(maxsize=2)
def _fly(name: str):
    scenario = load_scenario(ROOT / "examples" / f"{name}.toml")
    result = run_closed_loop(scenario, build_controller(scenario), seed=0, progress=False)
    truth = result["target_state"][:, [0, 2]]
    ranges = np.hypot(*(result["uav_state"][:, :, :2] - truth[:, None, :]).transpose(2, 0, 1))
    final = np.degrees(pairwise_los_angles(result["uav_state"][-1, :, :2], truth[-1]))[0]
    status = np.asarray(result["solver_status"])
    return scenario, result, ranges, final, status


@pytest.mark.slow
def test_bearing_only_two_uavs_keep_the_standoff_and_end_at_90_degrees_with_every_solve_feasible():
    """Measured (seed 0, ipopt, 942.9 m standoff, 9 s look-ahead): closest approach 939.2 m to the
    estimate and 932.7 m to the true target, 87.8 deg at 1500 s, no failed solve. The standoff is
    a constraint on the predicted estimate from sample 3 of every plan on: the flown track meets
    it to within the estimate's movement between two solves (against the estimate) and the
    estimation error (against the truth)."""
    scenario, result, ranges, final, status = _fly("bearing_only")
    standoff = close_range_standoff(scenario.uav_params, scenario.sensors)
    assert scenario.sections["nmpc"].stage_span == 2 and standoff == pytest.approx(942.86, abs=0.01)
    assert result.steps == int(round(1500.0 / scenario.Ts))
    estimate = result["target_estimate"][:, [0, 2]]
    to_estimate = np.hypot(*(result["uav_state"][:, :, :2] - estimate[:, None, :]).transpose(2, 0, 1))
    assert np.min(to_estimate) >= 0.99 * standoff
    assert np.min(ranges) >= 0.98 * standoff
    assert abs(final - 90.0) <= 5.0
    assert not np.any(np.char.find(status.astype(str), "Maximum_Iterations") >= 0)
    assert int(np.sum(~result["solver_success"])) == 0


@pytest.mark.slow
def test_range_only_two_uavs_hold_90_degrees_without_closing_in_over_1500_s():
    scenario, result, ranges, final, status = _fly("range_only")
    assert result.steps == int(round(1500.0 / scenario.Ts))
    assert abs(final - 90.0) <= 5.0
    assert np.min(ranges) > 10_000.0          # nothing draws the UAVs to the ship
    assert not np.any(np.char.find(status.astype(str), "Maximum_Iterations") >= 0)
    assert int(np.sum(~result["solver_success"])) == 0
