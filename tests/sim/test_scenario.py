"""Scenario files: the examples load with the paper's values; every bad value is refused in one line."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from uavtrack.core.errors import ConfigError
from uavtrack.sim.config.scenario import Scenario, load_scenario
from tests.scenario_data import DELETE, close_range_raw, modified, write_toml

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"
_NON_SPD = [[100.0, 200.0, 0.0, 0.0], [200.0, 100.0, 0.0, 0.0], [0.0, 0.0, 100.0, 0.0], [0.0, 0.0, 0.0, 50.0]]
_ASYMMETRIC = [[100.0, 5.0, 0.0, 0.0], [0.0, 50.0, 0.0, 0.0], [0.0, 0.0, 100.0, 0.0], [0.0, 0.0, 0.0, 50.0]]

# (where in the document, bad value, text naming the field, text giving what is allowed)
BAD_VALUES = [
    (("Ts",), 0.0, "Ts = 0.0", "> 0"),
    (("Ts",), -0.5, "Ts = -0.5", "> 0"),
    (("Ts",), "0.5", "Ts = '0.5'", "must be a number"),
    (("duration",), 0.1, "duration = 0.1", "at least one sample time"),
    (("fleet", "tau_v"), 0.0, "[fleet] tau_v = 0.0", "> 0"),
    (("fleet", "tau_w"), -1.0, "[fleet] tau_w = -1.0", "> 0"),
    (("uav", 0, "tau_v"), 0.0, "[uav.1] tau_v = 0.0", "> 0"),
    (("sensor", "sigma_range"), 0.0, "[sensor] sigma_range = 0.0", ">= 1e-06 and <= 1e+09"),
    (("sensor", "sigma_range"), math.inf, "[sensor] sigma_range = inf", "finite number >= 1e-06"),
    (("sensor", "sigma_bearing_deg"), -0.3, "[sensor] sigma_bearing_deg = -0.3", ">= 1e-09 and < 180"),
    (("uav", 1, "sensor"), {"sigma_range": -2.0}, "[uav.2.sensor] sigma_range = -2.0", ">= 1e-06"),
    (("target", "process_noise_q"), 0.0, "[target] process_noise_q = 0.0", "> 0"),
    (("fleet", "w_max"), 0.0, "[fleet] w_max = 0.0", "> 0"),
    (("fleet", "w_max"), -0.35, "[fleet] w_max = -0.35", "> 0"),
    (("uav", 1, "w_max"), 0.0, "[uav.2] w_max = 0.0", "> 0"),
    (("fleet", "dv_max"), 100.0, "[fleet] dv_max = 100.0", "must be < v0 = 100.0"),
    (("fleet", "dropout_probability"), 1.5, "[fleet] dropout_probability = 1.5", ">= 0 and <= 1"),
    (("uav", 0, "initial_state"), [3000.0, 2500.0, 0.0, 100.0, 0.0], "[uav.1] initial_state",
     "must be farther than the sensor's min_range = 1 m"),
    (("uav", 0, "initial_state"), [0.0, 0.0, 0.0], "[uav.1] initial_state", "list of 5 numbers"),
    (("filter", "P0_diag"), [100.0, -50.0, 100.0, 50.0], "[filter] P0", "symmetric positive definite"),
    (("filter", "P0_diag"), [100.0, 0.0, 100.0, 50.0], "[filter] P0", "symmetric positive definite"),
    (("seed",), -1, "seed = -1", "integer >= 0"),
    (("durration",), 10.0, "unknown key 'durration'", "allowed keys: name, description, Ts, duration"),
    (("fleet", "wmax"), 0.3, "[fleet] unknown key 'wmax'", "w_max"),
    (("sensor", "sigma_rng"), 3.0, "[sensor] unknown key 'sigma_rng'", "sigma_range"),
    (("uav", 0, "sensr"), {}, "[uav.1] unknown key 'sensr'", "sensor"),
    (("Ts",), DELETE, "missing required key 'Ts'", ""),
    (("uav", 0, "initial_state"), DELETE, "[uav.1] missing required key 'initial_state'", ""),
    (("target", "position"), DELETE, "[target] missing required key 'position'", ""),
    (("sensor", "kind"), "lidar", "[sensor] kind = 'lidar'", "allowed: range_bearing, range, bearing"),
    (("controller", "name"), "nmcp", "[controller] name = 'nmcp'", "allowed: "),
]


@pytest.mark.parametrize("path, value, field_text, allowed_text", BAD_VALUES,
                         ids=["/".join(map(str, c[0])) + ("=<deleted>" if c[1] is DELETE else f"={c[1]!r}"[:30])
                              for c in BAD_VALUES])
def test_bad_value_is_refused_naming_file_field_and_allowed_range(tmp_path, path, value, field_text,
                                                                  allowed_text):
    f = write_toml(tmp_path / "bad.toml", modified(close_range_raw(2), path, value))
    with pytest.raises(ConfigError) as err:
        load_scenario(f)
    msg = str(err.value)
    assert msg.startswith(f"{f}: "), msg
    assert field_text in msg, msg
    assert allowed_text in msg, msg
    assert "\n" not in msg


@pytest.mark.parametrize("P0", [_NON_SPD, _ASYMMETRIC])
def test_full_P0_that_is_not_positive_definite_is_refused(tmp_path, P0):
    raw = modified(close_range_raw(2), ("filter", "P0_diag"), DELETE)
    raw["filter"]["P0"] = P0
    with pytest.raises(ConfigError, match=r"bad\.toml: \[filter\] P0 = .*must be symmetric positive definite"):
        load_scenario(write_toml(tmp_path / "bad.toml", raw))


def test_missing_and_malformed_files_are_refused(tmp_path):
    with pytest.raises(ConfigError, match="scenario file not found"):
        load_scenario(tmp_path / "none.toml")
    broken = tmp_path / "broken.toml"
    broken.write_text("Ts = = 0.5\n")
    with pytest.raises(ConfigError, match="broken.toml: not valid TOML"):
        load_scenario(broken)
    with pytest.raises(ConfigError, match="is not a file"):
        load_scenario(tmp_path)


@pytest.mark.parametrize("name, n", [("two_uavs", 2), ("three_uavs", 3), ("four_uavs", 4), ("five_uavs", 5)])
def test_examples_load_with_the_papers_values(name, n):
    s = load_scenario(EXAMPLES / f"{name}.toml")
    assert s.n_uavs == n and s.Ts == 0.5 and s.duration == 1500.0
    for u in s.uavs:
        assert (u.params.v0, u.params.dv_max, u.params.w_max) == (100.0, 10.0, 0.35)
        assert u.sensor.sigma_range == 20.0
        assert u.sensor.sigma_bearing == pytest.approx(math.radians(0.3))
    np.testing.assert_array_equal(s.prior_covariance, np.diag([100.0, 50.0, 100.0, 50.0]))
    assert s.target.position == (80000.0, 80000.0)
    assert s.steps == 3000


def test_uav_values_override_fleet_values_which_override_defaults():
    raw = close_range_raw(3)
    raw["fleet"] = {"w_max": 0.2}
    raw["uav"][1]["w_max"] = 0.5
    raw["uav"][2]["tau_v"] = 2.0
    raw["sensor"] = {"sigma_range": 5.0}
    raw["uav"][2]["sensor"] = {"kind": "bearing"}
    s = Scenario.from_dict(raw)
    assert [u.params.w_max for u in s.uavs] == [0.2, 0.5, 0.2]
    assert [u.params.tau_v for u in s.uavs] == [0.5, 0.5, 2.0]
    assert [u.params.v0 for u in s.uavs] == [100.0, 100.0, 100.0]          # default
    assert [u.sensor.kind for u in s.uavs] == ["range_bearing", "range_bearing", "bearing"]
    assert [u.sensor.sigma_range for u in s.uavs] == [5.0, 5.0, 5.0]       # [sensor] reaches the override
    np.testing.assert_array_equal(s.control_upper[:, 1], [0.2, 0.5, 0.2])


def test_dict_round_trip_and_replace():
    s = load_scenario(EXAMPLES / "three_uavs.toml")
    assert Scenario.from_dict(s.to_dict()) == s
    short = s.replace(duration=20.0)
    assert short.duration == 20.0 and short.steps == 40 and short != s
    assert short.replace(duration=1500.0) == s
    with pytest.raises(ConfigError, match="Ts = -1"):
        s.replace(Ts=-1.0)
    with pytest.raises(ConfigError, match="name = 'nope'"):
        s.replace(controller="nope")


def test_toml_round_trip(tmp_path):
    s = load_scenario(EXAMPLES / "two_uavs.toml")
    f = tmp_path / "copy.toml"
    f.write_text(s.to_toml())
    assert load_scenario(f) == s


def test_the_scenario_keys_page_is_written_from_the_declarations():
    from uavtrack.sim.config.docs import PAGE, render
    assert PAGE.read_text() == render(), "regenerate with: python -m uavtrack.sim.config.docs > docs/scenarios.md"
