"""A campaign of a scenario that names its own models: a user's vehicle and sensor, defined in this test
module (outside the package), flown on a 2-worker Dask cluster, saved, resumed and refused as a paper run."""
from __future__ import annotations

import numpy as np
import pytest

from uavtrack.ocp.models import sensors as S
from uavtrack.ocp.models import targets as T
from uavtrack.estimation.mathns import components, namespace
from uavtrack.ocp.models.base import VehicleModel
from uavtrack.sim.campaign.execute import run_campaign
from uavtrack.sim.campaign.plan import plan_campaign
from uavtrack.sim.cli.main import main
from uavtrack.sim.closed_loop.model_loop import run_model_loop
from uavtrack.sim.config.model_scenario import ModelScenario, model_scenario_from_dict
from uavtrack.sim.results.model_result import ModelRunResult


class Kite(VehicleModel):
    """A user's vehicle: constant speed, commanded turn rate (state x, y, psi)."""

    state_names = ("x", "y", "psi")
    state_units = ("m", "m", "rad")
    control_names = ("omega",)
    control_units = ("rad/s",)
    has_heading = True
    speed: float = 40.0
    w_max: float = 0.25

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


class SharpRangeBearing(S.RangeBearing):
    """A user's sensor: the built-in range-bearing sensor with its own, finer default noise."""

    sigma_range: float = 5.0


def _scenario(duration: float = 6.0) -> ModelScenario:
    return ModelScenario(target=T.ConstantVelocity(), vehicles=[Kite(), Kite()],
                         sensors=[SharpRangeBearing(), S.Bearing()],
                         initial_states=[[0.0, 0.0, 0.5], [400.0, 0.0, 0.8]], position=(3000.0, 2000.0),
                         duration=duration, name="user_models", controller="rti")


_TOML = f'''name = "user_models"
Ts = 0.5
duration = 6.0
[target]
model = "constant_velocity"
position = [3000.0, 2000.0]
speed = 8.5
[controller]
name = "rti"
[vehicle]
model = "{__name__}:Kite"
[sensor]
model = "{__name__}:SharpRangeBearing"
[[uav]]
initial_state = [0.0, 0.0, 0.5]
[[uav]]
initial_state = [400.0, 0.0, 0.8]
[uav.sensor]
model = "bearing"
'''


def test_the_workers_rebuild_the_user_models_from_the_plan():
    scenario = _scenario()
    assert model_scenario_from_dict(scenario.to_dict()) == scenario
    assert scenario.to_dict()["uav"][0]["vehicle"]["model"] == f"{__name__}:Kite"
    plan = plan_campaign(scenario, runs=2, controllers=["rti", "cruise"])
    assert [t.seed for t in plan.tasks()] == [0, 0, 1, 1]
    assert plan.config_hashes["rti"] != plan.config_hashes["cruise"]


def test_mc_flies_user_models_on_two_workers_and_resumes(tmp_path, capsys):
    from uavtrack.sim.config.scenario import load_any_scenario

    path = tmp_path / "models.toml"
    path.write_text(_TOML)
    out = tmp_path / "campaign"
    assert main(["mc", str(path), "--runs", "1", "--controller", "deadline", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "deadline" in err and "cannot fly a scenario of its own models" in err and not out.exists()
    assert main(["mc", str(path), "--runs", "2", "--controller", "rti", "--controller", "cruise", "--workers", "2",
                 "--out", str(out)]) == 0
    assert "ran 4 in" in capsys.readouterr().out
    scenario = load_any_scenario(path)
    plan = plan_campaign(scenario, runs=2, controllers=["rti", "cruise"])
    runs = {}
    for task in plan.tasks():
        run = ModelRunResult.load(out / task.relative_dir)
        assert run.steps == 12 and run.meta["seed"] == task.seed
        assert run.meta["campaign"]["config_hash"] == task.config_hash
        runs[task.controller, task.seed] = run
    # what a worker flew is what this process flies with the same seed
    mine = run_model_loop(scenario.replace(controller="rti"), seed=1)
    np.testing.assert_array_equal(runs["rti", 1].arrays["target_position"], mine.arrays["target_position"])
    np.testing.assert_array_equal(runs["rti", 1].arrays["control"], mine.arrays["control"])
    assert not np.array_equal(runs["rti", 1].arrays["control"], runs["cruise", 1].arrays["control"])
    again = run_campaign(plan, out, workers=1, progress=False)             # complete: nothing runs
    assert len(again.skipped) == 4 and not again.executed and not again.failed


@pytest.mark.parametrize("controller", ["rti"])
def test_a_model_campaign_run_is_not_read_as_a_paper_run(tmp_path, controller):
    from uavtrack.sim.campaign.manifest import load_any_run
    from uavtrack.sim.results.run_result import ResultsError, RunResult

    result = run_model_loop(_scenario(2.0).replace(controller=controller), seed=1)
    result.save(tmp_path / "r")
    with pytest.raises(ResultsError, match="ModelRunResult"):
        RunResult.load(tmp_path / "r")
    assert isinstance(load_any_run(tmp_path / "r"), ModelRunResult)
