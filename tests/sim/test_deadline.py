"""The deadline planner (sim/planners/deadline.py, ocp/deadline.py) and time-to-accuracy statistics."""
from __future__ import annotations

import numpy as np
import pytest

from uavtrack.core.errors import ConfigError
from uavtrack.ocp.deadline import accumulated_noise, excess_cost, hold_fraction, hold_weights, leg_parts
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
    ({"deadline.deadline": 1300.0}, "[deadline] deadline + hold = 1300 + 300 s runs past the run "
                                    "(duration = 1500 s); allowed: deadline + hold <= 1500 s"),
    ({"deadline.hold": 301.0}, "[deadline] deadline + hold = 1200 + 301 s runs past the run"),
    ({"deadline.hold": 0.0}, "[deadline] hold = 0.0: must be"),
    ({"deadline.accuracy": 0.0}, "[deadline] accuracy = 0.0: must be a finite number > 0"),
    ({"deadline.accuracy": -1.0}, "[deadline] accuracy = -1.0: must be a finite number > 0"),
    ({"deadline.accuracy": float("nan")}, "[deadline] accuracy = nan: must be a finite number > 0"),
    ({"deadline.accuracy": None}, "[deadline] deadline = 1200.0 needs an accuracy"),
])
def test_bad_deadline_hold_or_accuracy_is_one_line_naming_the_key(two_uavs, changes, words):
    base = {"deadline.deadline": 1200.0, "deadline.accuracy": 5.0}
    with pytest.raises(ConfigError) as err:
        two_uavs.replace({**base, **changes}, controller="deadline")
    assert words in str(err.value)
    assert len(err.value.problems) == 1


def test_a_deadline_beyond_a_shortened_run_is_refused_before_anything_is_flown(two_uavs, tmp_path):
    from uavtrack.sim.cli.main import main
    scenario = two_uavs.replace({"deadline.deadline": 900.0, "deadline.accuracy": 5.0}, controller="deadline")
    with pytest.raises(ConfigError, match=r"deadline = 900.0: longer than the run \(duration = 600 s\)"):
        simulate(scenario, duration=600.0)
    path = tmp_path / "s.toml"
    path.write_text(scenario.to_toml())
    assert main(["run", str(path), "--duration", "600", "--out", str(tmp_path / "out"), "--quiet"]) == 2
    assert not (tmp_path / "out").exists()


def test_without_an_accuracy_the_controller_is_refused_in_one_line(two_uavs):
    from uavtrack.sim.planners.deadline import DeadlineController
    with pytest.raises(ConfigError) as err:
        DeadlineController(two_uavs.planner_context("deadline"))
    assert str(err.value).startswith("[deadline] needs accuracy (m, the required sqrt(Pxx + Pyy))")
    assert len(err.value.problems) == 1


def test_a_planner_context_whose_hold_runs_past_the_run_is_refused(two_uavs):
    from uavtrack.sim.planners.deadline import DeadlineController, DeadlineSettings
    from uavtrack.sim.planners.registry import PlannerContext
    ctx = two_uavs.planner_context("deadline")
    late = PlannerContext(Ts=ctx.Ts, uav_params=ctx.uav_params, sensors=ctx.sensors, target_model=ctx.target_model,
                          settings=DeadlineSettings(deadline=1400.0, accuracy=5.0), duration=1500.0)
    with pytest.raises(ConfigError, match=r"deadline \+ hold = 1400 \+ 300 s runs past the run"):
        DeadlineController(late)


def test_a_close_range_backend_that_cannot_keep_a_bearing_only_standoff_is_refused_in_one_line(examples):
    from uavtrack.sim.config.scenario import load_scenario
    scenario = load_scenario(examples / "bearing_only.toml").replace({"deadline.accuracy": 5.0})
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


# ------------------------------------------------------------- the hold objective
def _curve(kind: str, t: np.ndarray, T: float) -> np.ndarray:
    """Hand-made sigma_p^2 curves (m^2) about an accuracy of 5 m (25 m^2), 60 parts of 20 s."""
    if kind == "hold":          # under 25 m^2 from 900 s on, and kept
        return np.where(t < 900.0, 50.0, 9.0)
    if kind == "late hold":     # under from 1150 s on, and kept
        return np.where(t < 1150.0, 50.0, 9.0)
    if kind == "fly-over":      # 4 m^2 within 20 s of T, 36 m^2 elsewhere (one pass)
        return np.where(np.abs(t - T) <= 20.0, 4.0, 36.0)
    if kind == "miss":          # never under
        return np.full_like(t, 36.0)
    raise ValueError(kind)


def test_the_hold_objective_ranks_hand_made_variance_curves():
    """Deadline T = 1200 s, hold 300 s, horizon 1500 s in 75 parts of 20 s (part mid-times). A curve that
    gets under the accuracy and stays wins; of two that hold, the earlier; a fly-over that is under the
    accuracy only near T loses to both, and beats only a curve that is never under it."""
    parts, horizon, T, hold = 75, 1500.0, 1200.0, 300.0
    mid = (np.arange(parts) + 0.5) * horizon / parts
    w = hold_weights(parts, horizon, T, hold)
    np.testing.assert_allclose(w[mid < T], 0.1)
    np.testing.assert_allclose(w[mid > T], 10.0)
    cost = {k: excess_cost(_curve(k, mid, T), 5.0, w) for k in ("hold", "late hold", "fly-over", "miss")}
    assert cost["hold"] < cost["late hold"] < cost["fly-over"] < cost["miss"], cost
    # inside the hold, 9 m^2 against 25 m^2 costs almost nothing: the hold curves pay only their time before
    assert cost["hold"] == pytest.approx(0.1 * (45 / 75) * 1.0, rel=1e-3)          # 45 parts at (50-25)/25
    # the fly-over pays (36-25)/25 with weight 10 in the 14 hold parts it is above
    assert cost["fly-over"] > 10 * 14 / 75 * 0.44 * 0.99


def test_a_part_straddling_the_deadline_or_the_end_of_the_hold_is_weighed_by_its_shares():
    w = hold_weights(4, 400.0, 150.0, 200.0)         # parts [0,100], [100,200], [200,300], [300,400]; hold 150-350
    np.testing.assert_allclose(w, [0.1, 0.5 * 0.1 + 0.5 * 10.0, 10.0, 0.5 * 10.0])
    np.testing.assert_allclose(hold_weights(2, 100.0, -50.0, 300.0), [10.0, 10.0])   # deadline passed


def test_hold_fraction_counts_the_samples_of_the_hold_window_at_or_below_the_accuracy():
    t = np.arange(11) * 10.0                          # 0 .. 100 s
    sigma = np.array([9, 9, 9, 5, 5, 6, 5, 5, 7, 9, 9], float)
    assert hold_fraction(t, sigma, 5.0, 30.0, 40.0) == pytest.approx(4 / 5)    # 30..70 s: 5, 5, 6, 5, 5
    assert hold_fraction(t, sigma, 5.0, 30.0, 80.0) is None                      # the run ends first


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
