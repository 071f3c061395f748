"""The deadline planner (sim/planners/deadline.py, ocp/deadline.py) and time-to-accuracy statistics."""
from __future__ import annotations

import numpy as np
import pytest

from uavtrack.core.errors import ConfigError
from uavtrack.ocp.deadline import accumulated_noise, leg_parts
from uavtrack.estimation.target_model import process_noise, transition_matrix
from uavtrack.sim.closed_loop.runner import build_controller, simulate
from uavtrack.sim.report.time_to_accuracy import position_sigma, run_row, spread, time_to_accuracy

ACCURACY = 5.0          # m
DURATION = 300.0        # s


# ------------------------------------------------------------- bad input, nothing run
@pytest.mark.parametrize("changes, words", [
    ({"deadline.deadline": 0.0}, "[deadline] deadline = 0.0: must be"),
    ({"deadline.deadline": -10.0}, "[deadline] deadline = -10.0: must be"),
    ({"deadline.deadline": 1500.5}, "[deadline] deadline = 1500.5: longer than the run (duration = 1500 s)"),
    ({"deadline.accuracy": 0.0}, "[deadline] accuracy = 0.0: must be"),
    ({"deadline.accuracy": -1.0}, "[deadline] accuracy = -1.0: must be"),
])
def test_bad_deadline_or_accuracy_is_one_line_naming_the_key(two_uavs, changes, words):
    with pytest.raises(ConfigError) as err:
        two_uavs.replace(changes, controller="deadline")
    assert words in str(err.value)
    assert len(err.value.problems) == 1


def test_a_deadline_beyond_a_shortened_run_is_refused_before_anything_is_flown(two_uavs, tmp_path):
    from uavtrack.sim.cli.main import main
    scenario = two_uavs.replace({"deadline.deadline": 900.0}, controller="deadline")
    with pytest.raises(ConfigError, match=r"deadline = 900.0: longer than the run \(duration = 600 s\)"):
        simulate(scenario, duration=600.0)
    path = tmp_path / "s.toml"
    path.write_text(scenario.to_toml())
    assert main(["run", str(path), "--duration", "600", "--out", str(tmp_path / "out"), "--quiet"]) == 2
    assert not (tmp_path / "out").exists()


@pytest.mark.slow   # builds the planner's NLP (7 s) for one number of describe()
def test_without_a_criterion_the_deadline_is_the_end_of_the_run(two_uavs):
    assert build_controller(two_uavs, "deadline").describe()["deadline"]["deadline"] == two_uavs.duration


def test_a_planner_context_without_a_deadline_or_an_accuracy_is_refused(two_uavs):
    from uavtrack.sim.planners.deadline import DeadlineController
    from uavtrack.sim.planners.registry import PlannerContext
    ctx = two_uavs.planner_context("deadline")
    unknown = PlannerContext(Ts=ctx.Ts, uav_params=ctx.uav_params, sensors=ctx.sensors,
                             target_model=ctx.target_model, settings=ctx.settings)
    with pytest.raises(ConfigError, match=r"\[deadline\] needs deadline .* and/or accuracy"):
        DeadlineController(unknown)


def test_a_close_range_backend_that_cannot_keep_a_bearing_only_standoff_is_refused_in_one_line(examples):
    from uavtrack.sim.config.scenario import load_scenario
    scenario = load_scenario(examples / "bearing_only.toml")
    with pytest.raises(ConfigError) as err:
        build_controller(scenario, "deadline")        # [deadline] backend defaults to rti
    message = str(err.value)
    assert message.startswith("[deadline] backend = 'rti' cannot keep") and "\n" not in message
    assert "allowed: " in message and "ipopt" in message.split("allowed: ")[1]


# ------------------------------------------------------------- the coarse model
def test_accumulated_noise_equals_the_sum_of_k_ncv_steps():
    Ts, q, k = 0.5, 0.01, 37
    F, Q = transition_matrix(Ts), process_noise(Ts, q)
    total = np.zeros((4, 4))
    for j in range(k):
        Fj = np.linalg.matrix_power(F, j)
        total += Fj @ Q @ Fj.T
    np.testing.assert_allclose(accumulated_noise(k * Ts, Ts, q), total, rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("parts, legs", [(32, 8), (8, 8), (48, 9), (400, 40), (5, 1)])
def test_legs_cover_the_parts_and_lengthen_toward_the_deadline(parts, legs):
    counts = leg_parts(parts, legs)
    assert sum(counts) == parts and len(counts) == legs and min(counts) >= 1
    assert list(counts) == sorted(counts)


# ------------------------------------------------------------- time to accuracy
def test_time_to_accuracy_and_spread_treat_never_as_later_than_all():
    t = np.arange(5) * 10.0
    P = np.zeros((5, 4, 4))
    P[:, 0, 0] = P[:, 2, 2] = np.array([200.0, 80.0, 40.0, 10.0, 12.0]) / 2
    sigma = position_sigma(P)
    np.testing.assert_allclose(sigma, np.sqrt([200.0, 80.0, 40.0, 10.0, 12.0]))
    assert time_to_accuracy(t, sigma, 10.0) == 10.0
    assert time_to_accuracy(t, sigma, 3.0) is None
    row = run_row(t, P, thresholds=(10.0, 3.0), times=(20.0, 100.0))
    assert row["time_to_10m_s"] == 10.0 and row["time_to_3m_s"] is None
    assert row["position_sigma_at_20s_m"] == pytest.approx(np.sqrt(40.0))
    assert row["position_sigma_at_100s_m"] is None
    s = spread([30.0, None, 10.0])
    assert s["median"] == 30.0 and s["min"] == 10.0 and s["max"] is None and s["runs_reached"] == 2
    assert spread([None, None, 10.0])["median"] is None


# ------------------------------------------------------------- closed loop, short
def _close_scenario(two_uavs):
    """The paper's scenario with the ship 21 km away: the default NMPC opens the geometry there
    and levels off near 6 m; 5 m needs the UAVs to close in."""
    return two_uavs.replace({"target.position": [15000.0, 15000.0], "duration": DURATION,
                             "deadline.accuracy": ACCURACY, "deadline.horizon": DURATION})


@pytest.mark.slow    # 300 s of flight, twice per seed
@pytest.mark.parametrize("seed", [1, 2])
def test_deadline_mode_reaches_the_accuracy_no_later_than_the_default_nmpc(two_uavs, seed):
    scenario = _close_scenario(two_uavs)
    times = {}
    for name in ("deadline", "rti"):
        r = simulate(scenario, name, seed=seed)
        times[name] = time_to_accuracy(r["t"], position_sigma(r["target_covariance"]), ACCURACY)
    assert times["deadline"] is not None, times
    assert times["rti"] is None or times["deadline"] <= times["rti"], times
