"""Plant and closed loop: seeded determinism, paired noise streams, actuator saturation."""
from __future__ import annotations

import numpy as np
import pytest

from uavtrack.estimation.innovations import MeasurementStatus
from uavtrack.sim.closed_loop.runner import build_controller
from uavtrack.sim.results.run_result import RESULTS_FILE, TIMING_KEYS
from uavtrack.sim.closed_loop.runner import run_closed_loop
from uavtrack.sim.config.scenario import Scenario
from tests.scenario_data import ScriptedController, close_range_raw

DURATION = 20.0


@pytest.fixture(scope="module")
def scenario() -> Scenario:
    return Scenario.from_dict(close_range_raw(3, duration=DURATION))


def _deterministic(result) -> dict:
    return {k: v for k, v in result.arrays.items() if k not in TIMING_KEYS}


def _assert_bitwise_equal(a: dict, b: dict) -> None:
    assert sorted(a) == sorted(b)
    for key in a:
        assert a[key].dtype == b[key].dtype and a[key].shape == b[key].shape, key
        assert a[key].tobytes() == b[key].tobytes(), f"{key} differs"


def test_same_seed_gives_bitwise_identical_arrays(scenario):
    a = run_closed_loop(scenario, build_controller(scenario), seed=5, progress=False)
    b = run_closed_loop(scenario, build_controller(scenario), seed=5, progress=False)
    _assert_bitwise_equal(_deterministic(a), _deterministic(b))


def test_different_seeds_give_different_noise_and_tracks(scenario):
    a = run_closed_loop(scenario, build_controller(scenario), seed=5, progress=False)
    b = run_closed_loop(scenario, build_controller(scenario), seed=6, progress=False)
    for key in ("target_state", "measurement", "target_estimate", "entropy"):
        assert not np.array_equal(a[key], b[key]), key
    # The UAVs fly the same (cruise) commands regardless of the seed.
    np.testing.assert_array_equal(a["uav_state"], b["uav_state"])


def test_same_seed_gives_byte_identical_results_files(scenario, tmp_path):
    for name in ("a", "b"):
        run_closed_loop(scenario, build_controller(scenario), seed=3, progress=False).save(tmp_path / name)
    assert (tmp_path / "a" / RESULTS_FILE).read_bytes() == (tmp_path / "b" / RESULTS_FILE).read_bytes()
    other = tmp_path / "c"
    run_closed_loop(scenario, build_controller(scenario), seed=4, progress=False).save(other)
    assert (tmp_path / "a" / RESULTS_FILE).read_bytes() != (other / RESULTS_FILE).read_bytes()


def test_truth_and_noise_do_not_depend_on_the_controller(scenario):
    cruise = run_closed_loop(scenario, build_controller(scenario), seed=9, progress=False)
    turning = run_closed_loop(scenario, ScriptedController(lambda k, n: np.tile([95.0, 0.3], (n, 1))),
                              seed=9, progress=False)
    assert not np.array_equal(cruise["uav_state"], turning["uav_state"])
    np.testing.assert_array_equal(cruise["target_state"], turning["target_state"])
    # Same noise draws: the range noise is measured-minus-true range, identical for both.
    def range_noise(res):
        d = res["target_state"][:, None, [0, 2]] - res["uav_state"][..., :2]
        return res["measurement"][..., 0] - np.hypot(d[..., 0], d[..., 1])
    np.testing.assert_allclose(range_noise(cruise), range_noise(turning), rtol=0, atol=1e-8)


def _wild(k: int, n: int) -> np.ndarray:
    """Commands far outside the bounds, inside them, and huge, changing every step."""
    table = [[1e300, -1e300], [-1e300, 1e300], [0.0, 0.0], [-50.0, 7.0], [250.0, -3.0],
             [100.0, 0.1], [1e12, 1e-12], [89.999, 0.3500001]]
    rows = [table[(k + 3 * i) % len(table)] for i in range(n)]
    return np.array(rows)


def test_applied_controls_never_leave_the_bounds(scenario):
    res = run_closed_loop(scenario, ScriptedController(_wild), seed=1, progress=False)
    lo, hi = scenario.control_lower, scenario.control_upper
    u, cmd = res["control"], res["control_cmd"]
    assert np.all(u >= lo) and np.all(u <= hi)
    np.testing.assert_array_equal(u, np.clip(cmd, lo, hi))
    assert np.any(cmd > hi) and np.any(cmd < lo), "the test controller must really exceed the bounds"
    # With Ts = tau the speed and yaw rate equal the previous (saturated) command
    # (to round-off), so the states stay inside the bounds too.
    np.testing.assert_allclose(res["uav_state"][1:, :, 3:5], u, rtol=1e-14, atol=1e-15)
    assert not np.any(res["fallback"])


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_non_finite_command_falls_back_to_cruise_and_is_flagged(scenario, bad):
    def cmd(k, n):
        u = np.tile([100.0, 0.2], (n, 1))
        if k % 2:
            u[0, 1] = bad
        return u
    res = run_closed_loop(scenario, ScriptedController(cmd), seed=1, progress=False)
    odd = np.arange(res.steps) % 2 == 1
    assert np.all(res["fallback"][odd]) and not np.any(res["fallback"][~odd])
    assert np.all(res["solver_status"][odd] == "invalid_command")
    cruise = np.array([u.params.cruise_control for u in scenario.uavs])
    np.testing.assert_array_equal(res["control"][odd], np.broadcast_to(cruise, res["control"][odd].shape))
    assert np.all(np.isfinite(res["uav_state"]))


def test_uav_inside_min_range_takes_no_measurement():
    raw = close_range_raw(2, duration=20.0)
    raw["sensor"]["min_range"] = 1000.0
    raw["target"]["speed"] = 0.0
    # UAV 1 flies straight at the target from 1.5 km: inside min_range after about 5 s.
    raw["uav"][0]["initial_state"] = [1500.0, 2500.0, 0.0, 100.0, 0.0]
    raw["uav"][1]["initial_state"] = [-5000.0, 0.0, 0.0, 100.0, 0.0]
    sc = Scenario.from_dict(raw)
    res = run_closed_loop(sc, build_controller(sc), seed=0, progress=False)
    d = res["target_state"][:, [0, 2]] - res["uav_state"][:, 0, :2]
    inside = np.hypot(d[:, 0], d[:, 1]) < 1000.0
    assert 0 < np.sum(inside) < len(inside)
    assert np.all(np.isnan(res["measurement"][inside, 0]))
    assert np.all(res["measurement_status"][inside, 0] != MeasurementStatus.USED)
    assert np.all(np.isfinite(res["measurement"][~inside, 0]))
    assert np.all(np.isfinite(res["target_estimate"]))


def test_run_records_the_documented_shapes(scenario):
    res = run_closed_loop(scenario, build_controller(scenario), seed=0, progress=False)
    K, n = scenario.steps, scenario.n_uavs
    assert res["t"].shape == (K + 1,) and res["t"][-1] == pytest.approx(DURATION)
    assert res["uav_state"].shape == (K + 1, n, 5)
    assert res["control"].shape == (K, n, 2)
    assert res["target_covariance"].shape == (K + 1, 4, 4)
    np.testing.assert_array_equal(res["uav_state"][0], scenario.initial_uav_state)


def test_the_numpy_plant_saturates_commands_in_both_directions(scenario):
    """The numpy plant itself (the closed loop flies the compiled plant by default): commands beyond
    each bound, one ulp beyond and on them are applied as the bound, and the UAVs move with that."""
    from uavtrack.ocp.uav_model import euler_step
    from uavtrack.sim.closed_loop.plant import Plant

    plant = Plant(scenario, seed=2)
    lo, hi = scenario.control_lower, scenario.control_upper
    cmd = np.array([[hi[0, 0] + 30.0, lo[0, 1] - 1.0],
                    [np.nextafter(lo[1, 0], -np.inf), np.nextafter(hi[1, 1], np.inf)],
                    [hi[2, 0], lo[2, 1]]])
    want = np.array([[hi[0, 0], lo[0, 1]], [lo[1, 0], hi[1, 1]], [hi[2, 0], lo[2, 1]]])
    before = plant.uav_state.copy()
    applied = plant.step(cmd)
    np.testing.assert_array_equal(applied, want)
    tau_v = np.array([u.params.tau_v for u in scenario.uavs])
    tau_w = np.array([u.params.tau_w for u in scenario.uavs])
    np.testing.assert_array_equal(plant.uav_state, euler_step(before, want, scenario.Ts, tau_v, tau_w))
