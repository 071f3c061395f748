"""Scenarios of the user's own models: TOML and Python, flown closed loop, stored, refused in one line."""
from __future__ import annotations

import math
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from uavtrack.core.errors import ConfigError
from uavtrack.estimation.mathns import components, namespace
from uavtrack.ocp.models import sensors as S
from uavtrack.ocp.models import targets as T
from uavtrack.ocp.models import vehicles as V
from uavtrack.ocp.models.base import VehicleModel
from uavtrack.sim.closed_loop.model_loop import run_model_loop
from uavtrack.sim.closed_loop.runner import simulate
from uavtrack.sim.config.model_scenario import ModelScenario
from uavtrack.sim.config.scenario import load_any_scenario, load_scenario
from uavtrack.sim.results.model_result import ModelRunResult
from uavtrack.sim.results.run_result import ResultsError, RunResult

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"


class Glider(VehicleModel):
    """A user's vehicle, defined outside the package: constant speed, commanded turn rate."""

    state_names = ("x", "y", "psi")
    state_units = ("m", "m", "rad")
    control_names = ("omega",)
    control_units = ("rad/s",)
    has_heading = True
    speed: float = 30.0
    w_max: float = 0.3

    def step(self, x, u, Ts):
        px, py, psi = components(x, 3)
        (w,) = components(u, 1)
        ns = namespace(x, u)
        return ns.stack([px + Ts * self.speed * ns.cos(psi), py + Ts * self.speed * ns.sin(psi), psi + Ts * w])

    def pose(self, x):
        px, py, psi = components(x, 3)
        return namespace(x).stack([px, py, 0.0 * px, psi])

    def control_bounds(self):
        return np.array([-self.w_max]), np.array([self.w_max])

    def hold_control(self, x):
        return np.zeros(1)


def _team(**changes):
    base = dict(target=T.ConstantVelocity(), vehicles=[Glider(), V.DoubleIntegrator()],
                sensors=[S.RangeBearing(), S.Bearing()], initial_states=[[0.0, 0.0, 0.5], [300.0, 0.0, 5.0, 5.0]],
                position=(3000.0, 2000.0), duration=10.0, name="user_models")
    base.update(changes)
    return ModelScenario(**base)


def test_a_user_vehicle_defined_in_a_test_module_is_flown_by_ipopt_and_stored(tmp_path):
    scenario = _team()
    result = simulate(scenario, seed=3)
    assert isinstance(result, ModelRunResult) and result.steps == 20
    a = result.arrays
    assert np.isnan(a["uav_state"][:, 0, 3:]).all() and np.isfinite(a["uav_state"][:, 1]).all()   # padded
    assert np.all(np.abs(a["control"][:, 0, 0]) <= 0.3 + 1e-12)
    assert not a["fallback"].any() and a["solver_success"].all()
    # the glider's states re-simulate exactly from the recorded controls
    x = np.array([0.0, 0.0, 0.5])
    for k in range(result.steps):
        x = Glider().step(x, a["control"][k, 0, :1], 0.5)
        assert np.array_equal(x, a["uav_state"][k + 1, 0, :3])
    saved = result.save(tmp_path / "run")
    back = ModelRunResult.load(saved)
    assert back.summary() == result.summary()
    with pytest.raises(ResultsError, match="read it with ModelRunResult.load"):
        RunResult.load(saved)


def test_seeded_model_runs_reproduce_bit_for_bit():
    a = run_model_loop(_team(), seed=4).arrays
    b = run_model_loop(_team(), seed=4).arrays
    for key in a:
        if key not in ("solve_time", "solver_time"):
            assert np.array_equal(a[key], b[key], equal_nan=a[key].dtype.kind == "f"), key


def test_a_camera_fuses_nothing_outside_its_view():
    scenario = _team(vehicles=[V.UnicycleLag(), V.UnicycleLag()], sensors=[S.RangeBearing(), S.Camera(fov_deg=30.0)],
                     initial_states=[[0.0, 0.0, 0.0, 100.0, 0.0], [0.0, 500.0, math.pi, 100.0, 0.0]],
                     controller="cruise", duration=20.0)
    a = run_model_loop(scenario).arrays
    assert not a["in_view"][:, 1].any()                      # flying away from the ship
    assert np.all(a["measurement_status"][:, 1] == 1)        # so nothing was measured or fused
    assert np.all(np.isnan(a["measurement"][:, 1]))
    assert a["in_view"][:, 0].all()


def test_the_multirotor_example_keeps_its_bounds():
    scenario = load_any_scenario(EXAMPLES / "multirotor_two_uavs.toml")
    assert isinstance(scenario, ModelScenario)
    a = run_model_loop(scenario, duration=15.0).arrays
    assert np.all(np.abs(a["control"]) <= 3.0 + 1e-12)
    speed = np.hypot(a["uav_state"][..., 2], a["uav_state"][..., 3])
    assert np.all(speed <= 20.0 + 1e-9)
    for i in range(2):   # the states re-simulate exactly from the applied accelerations
        x = a["uav_state"][0, i]
        for k in range(a["control"].shape[0]):
            x = V.DoubleIntegrator().step(x, a["control"][k, i], 0.5)
            assert np.array_equal(x, a["uav_state"][k + 1, i])


@pytest.mark.parametrize("name", ["multirotor_two_uavs", "turning_ship", "radar_and_camera"])
def test_model_examples_load_and_name_their_models(name):
    scenario = load_any_scenario(EXAMPLES / f"{name}.toml")
    assert isinstance(scenario, ModelScenario) and scenario.name == name
    with pytest.raises(ConfigError, match="names its own models"):
        load_scenario(EXAMPLES / f"{name}.toml")


def test_mismatch_is_flown_and_skips_the_pcrb():
    scenario = load_any_scenario(EXAMPLES / "turning_ship.toml").replace(
        filter_model=T.ConstantVelocity(), prior_variances=(100.0, 50.0, 100.0, 50.0), controller="cruise")
    result = run_model_loop(scenario, duration=20.0)
    assert scenario.mismatched and "pcrb_position_sigma" not in result.arrays
    assert result.arrays["target_state"].shape[1] == 5 and result.arrays["target_estimate"].shape[1] == 4


def _write(tmp_path, body: str) -> Path:
    p = tmp_path / "s.toml"
    p.write_text(textwrap.dedent(body))
    return p


BASE = """
Ts = 0.5
duration = 10.0
[target]
position = [3000.0, 2000.0]
speed = 5.0
{target}
[vehicle]
{vehicle}
[sensor]
{sensor}
[[uav]]
initial_state = {state}
"""


@pytest.mark.parametrize("target, vehicle, sensor, state, message", [
    ("", 'model = "nowhere.module:Thing"', "", "[0.0, 0.0, 0.0, 100.0, 0.0]",
     r"^\[uav.1\] vehicle model = 'nowhere.module:Thing': module 'nowhere.module' does not import"),
    ("", "", 'model = "camera"\nfov_deg = 0.0', "[0.0, 0.0, 0.0, 100.0, 0.0]",
     r"^\[uav.1\] sensor fov_deg = 0.0: must be in \(0, 360\]"),
    ("", "", 'model = "camera"\nfov_deg = 400.0', "[0.0, 0.0, 0.0, 100.0, 0.0]", r"fov_deg = 400.0"),
    ("", "", 'model = "slant_radar"\nrefraction_k = 0.0', "[0.0, 0.0, 0.0, 100.0, 0.0]",
     r"^\[uav.1\] sensor refraction_k = 0.0: must be a finite number > 0"),
    ('model = "uavtrack.ocp.models.sensors:Camera"', "", "", "[0.0, 0.0, 0.0, 100.0, 0.0]",
     r"^\[target\] model = 'uavtrack.ocp.models.sensors:Camera': .* is not a target model"),
    ("", 'model = "double_integrator"', "", "[0.0, 0.0, 0.0, 100.0, 0.0]",
     r"^\[uav.1\] initial_state = .*: must be 4 finite numbers \[x, y, vx, vy\]"),
    ("", 'model = "double_integrator"\na_max = -1.0', "", "[0.0, 0.0, 0.0, 1.0]", r"a_max = -1.0"),
    ("", 'model = "tests.models.test_model_scenarios:NaNVehicle"', "", "[0.0, 0.0, 0.0]",
     r"^\[uav.1\] vehicle: the Jacobian of NaNVehicle at the initial state is not finite"),
    ("", 'model = "tests.models.test_model_scenarios:NotAModel"', "", "[0.0, 0.0, 0.0]",
     r"is not a vehicle model"),
])
def test_bad_models_are_refused_in_one_line_and_nothing_is_written(tmp_path, target, vehicle, sensor, state, message):
    path = _write(tmp_path, BASE.format(target=target, vehicle=vehicle, sensor=sensor, state=state))
    before = sorted(p.name for p in tmp_path.iterdir())
    with pytest.raises(ConfigError, match=message) as err:
        load_any_scenario(path)
    assert "\n" not in str(err.value)
    assert sorted(p.name for p in tmp_path.iterdir()) == before


class NaNVehicle(Glider):
    def step(self, x, u, Ts):
        return super().step(x, u, Ts) + 1e-9 * namespace(x).sqrt(x)


class NotAModel:
    pass


def test_a_controller_that_cannot_fly_models_is_refused_by_name():
    with pytest.raises(ConfigError, match=r"\[controller\] name = 'fatrop' cannot fly a scenario of its own models; "
                                          r"allowed: ipopt, rti, lvfg, cruise"):
        _team(controller="fatrop")


def test_rti_flies_a_user_vehicle_and_gains_what_ipopt_gains():
    """One SQP iteration per sample on the same NLP: it flies the user's glider within its bounds
    and ends within a small margin of the entropy IPOPT's full solves reach."""
    near = dict(duration=30.0, position=(800.0, 600.0))     # close enough for steering to matter
    rti = run_model_loop(_team(controller="rti", **near), seed=1)
    ipopt = run_model_loop(_team(controller="ipopt", **near), seed=1)
    assert rti.arrays["solver_success"].all() and not rti.arrays["fallback"].any()
    assert np.all(np.abs(rti.arrays["control"][:, 0, 0]) <= 0.3 + 1e-12)
    hold = run_model_loop(_team(controller="cruise", **near), seed=1)
    gain_rti = hold.summary()["entropy_final"] - rti.summary()["entropy_final"]
    gain_ipopt = hold.summary()["entropy_final"] - ipopt.summary()["entropy_final"]
    assert gain_ipopt > 0.5 and gain_rti > 0.7 * gain_ipopt      # measured: 0.83 of IPOPT's gain


def test_the_cli_runs_a_model_scenario(tmp_path, capsys):
    from uavtrack.sim.cli.main import main
    out = tmp_path / "r"
    code = main(["run", str(EXAMPLES / "radar_and_camera.toml"), "--duration", "5", "--out", str(out), "--quiet",
                 "--controller", "cruise"])
    text = capsys.readouterr().out
    assert code == 0 and "target in view" in text and (out / "results.npz").is_file()
    assert ModelRunResult.load(out).steps == 10


def test_three_d_flight_is_a_model_flown_by_ipopt():
    """The 3-D unicycle with a slant radar is a model scenario like any other: the altitude
    band and the climb-rate limit hold on every step, and nothing is fused beyond the horizon."""
    scenario = _team(vehicles=[V.UnicycleLag3D(h_min=300.0, h_max=3000.0), V.UnicycleLag3D(h_min=300.0, h_max=3000.0)],
                     sensors=[S.SlantRadar(elevation=True), S.SlantRadar()],
                     initial_states=[[0.0, 0.0, 0.0, 100.0, 0.0, 600.0, 0.0], [0.0, 1000.0, 0.0, 100.0, 0.0, 300.0, 0.0]],
                     position=(80000.0, 20000.0), duration=15.0)
    a = run_model_loop(scenario, seed=2).arrays
    assert np.all(np.abs(a["control"][..., 2]) <= 10.0 + 1e-12)
    h = a["uav_state"][..., 5]
    assert np.all(h >= 300.0 - 1.0) and np.all(h <= 3000.0 + 1.0)
    d = np.hypot(*(a["pose"][..., :2] - a["target_position"][:, None, :]).transpose(2, 0, 1))
    beyond = d > 4120.0 * np.sqrt(np.maximum(a["pose"][..., 2], 0.0))
    assert beyond[:, 1].any()                                    # the low UAV starts below the horizon
    assert not np.any(a["measurement_status"][beyond] == 0)      # and nothing beyond it was fused


@pytest.mark.parametrize("name", ["multirotor_two_uavs", "turning_ship", "radar_and_camera"])
def test_a_model_scenario_round_trips_through_its_plain_form(name):
    from uavtrack.sim.config.model_scenario import model_scenario_from_dict
    scenario = load_any_scenario(EXAMPLES / f"{name}.toml")
    again = model_scenario_from_dict(scenario.to_dict())
    assert again == scenario and again.to_dict() == scenario.to_dict()
    assert again.replace(seed=5) != scenario


def test_a_user_model_and_a_full_prior_round_trip():
    from uavtrack.sim.config.model_scenario import model_scenario_from_dict
    P0 = np.diag([100.0, 50.0, 100.0, 50.0])
    P0[0, 2] = P0[2, 0] = 30.0
    scenario = _team(prior_matrix=tuple(map(tuple, P0)), gate_probability=None)
    plain = scenario.to_dict()
    assert plain["uav"][0]["vehicle"]["model"] == "tests.models.test_model_scenarios:Glider"
    assert plain["filter"]["P0"][0][2] == 30.0 and plain["filter"]["gating"] is False
    assert model_scenario_from_dict(plain) == scenario


def test_a_model_run_is_flown_again_from_its_meta_json(tmp_path):
    from uavtrack.sim.closed_loop.rerun import rerun
    saved = run_model_loop(_team(duration=5.0), seed=9).save(tmp_path / "run")
    outcome = rerun(saved)
    assert outcome.identical and isinstance(outcome.result, ModelRunResult)
    assert outcome.result.meta["scenario"]["seed"] == 9 and outcome.result.meta["scenario"]["duration"] == 5.0


def test_the_cli_plots_a_model_run_and_prints_json(tmp_path, capsys):
    import json
    from uavtrack.sim.cli.main import main
    out = tmp_path / "r"
    code = main(["run", str(EXAMPLES / "turning_ship.toml"), "--duration", "3", "--out", str(out), "--quiet",
                 "--controller", "cruise", "--plot", "--dpi", "40", "--json"])
    summary = json.loads(capsys.readouterr().out)
    assert code == 0 and summary["steps"] == 6 and summary["controller"] == "cruise"
    assert sorted(p.name for p in out.glob("*.png")) == ["errors.png", "tracks.png"]
    assert summary["figures"] == [str(out / "tracks.png"), str(out / "errors.png")]


def test_model_lvfg_gives_the_paper_lvfg_commands():
    """The adapter feeds LVFG the unicycle part of each state and the estimate's [x, vx, y, vy], and
    appends a zero climb rate for a vehicle with an altitude channel."""
    from uavtrack.sim.closed_loop.model_loop import ModelLVFG
    from uavtrack.sim.planners.lvfg import LVFGController, LVFGSettings

    vehicles = [V.UnicycleLag(), V.UnicycleLag3D(h_min=300.0, h_max=3000.0)]
    states = [np.array([-3000.0, 200.0, 0.3, 101.0, 0.01]), np.array([2500.0, -900.0, 2.0, 99.0, -0.02, 900.0, 0.5])]
    mean = np.array([400.0, 3.0, -250.0, 1.0, 0.004])          # a CT estimate: [x, vx, y, vy, omega]
    u, stats = ModelLVFG(vehicles).compute(0.0, states, mean, np.eye(5))
    ref, _ = LVFGController(LVFGSettings(), np.array([v.control_lower for v in vehicles]),
                            np.array([v.control_upper for v in vehicles]),
                            np.array([v.v0 for v in vehicles])).compute(0.0, np.array([x[:5] for x in states]),
                                                                       mean[:4], np.eye(4))
    np.testing.assert_array_equal(u[0], ref[0])
    np.testing.assert_array_equal(u[1], np.append(ref[1], 0.0))
    assert stats.status == "ok"


@pytest.mark.slow
def test_lvfg_flies_unicycle_models_and_gains_on_cruise():
    """LVFG where its geometry applies: the turning ship (unicycles, CT filter) for 300 s (measured
    final entropy 1.06 against cruise's 1.12, seed 0)."""
    scenario = load_any_scenario(EXAMPLES / "turning_ship.toml").replace(controller="lvfg", duration=300.0)
    lvfg = run_model_loop(scenario, seed=0)
    hold = run_model_loop(scenario.replace(controller="cruise"), seed=0)
    lo = np.array([v.control_lower for v in scenario.vehicles])
    hi = np.array([v.control_upper for v in scenario.vehicles])
    u = lvfg.arrays["control"][:, :, :2]
    assert np.all(u >= lo - 1e-12) and np.all(u <= hi + 1e-12)
    assert lvfg.meta["controller"]["name"] == "lvfg"
    assert lvfg.summary()["entropy_final"] < hold.summary()["entropy_final"]


def test_lvfg_refuses_what_its_geometry_does_not_cover():
    multirotor = load_any_scenario(EXAMPLES / "multirotor_two_uavs.toml")
    with pytest.raises(ConfigError, match=r"\[controller\] name = 'lvfg': \[uav.1\] vehicle model "
                                          r"'double_integrator' is not a unicycle"):
        multirotor.replace(controller="lvfg")
    turning = load_any_scenario(EXAMPLES / "turning_ship.toml")
    assert turning.replace(controller="lvfg").controller == "lvfg"     # [x, vx, y, vy, omega] begins right
