"""Faults the closed loop must survive: scheduled dropouts, outliers, ill-conditioning, range -> 0.

Every closed-loop test flies the ``cruise`` controller by default and, by
name, every other registered controller under ``pytest -m slow``, so the
NMPC controllers are covered as soon as they are registered.
"""
from __future__ import annotations

import math
import tomllib
import warnings

import casadi as ca
import numpy as np
from scipy.stats import binom
import pytest

from uavtrack.estimation.eif import ExtendedInformationFilter, InformationEstimate
from uavtrack.estimation.innovations import MeasurementStatus, gate_threshold
from uavtrack.estimation.linalg import is_spd, spd_inverse
from uavtrack.estimation.metrics import position_error
from uavtrack.estimation.sensors import SensorModel
from uavtrack.estimation.target_model import TargetModel
from uavtrack.ocp.prediction import normalized_objective, predict
from uavtrack.ocp.problem import TrackingProblem
from uavtrack.ocp.uav_model import euler_step
from uavtrack.core.errors import ConfigError
from uavtrack.sim.closed_loop.runner import build_controller
from uavtrack.sim.planners.registry import known_controllers
from uavtrack.sim.closed_loop.plant import Plant
from uavtrack.sim.closed_loop.runner import make_filter, run_closed_loop
from uavtrack.sim.config.scenario import Scenario, load_scenario
from tests import paper
from tests.conftest import EXAMPLES

TWO_UAVS = str(EXAMPLES / "two_uavs.toml")
USED, MISSING, GATED, TOO_CLOSE = (MeasurementStatus.USED, MeasurementStatus.MISSING,
                                   MeasurementStatus.GATED, MeasurementStatus.TOO_CLOSE)


def controller_names():
    """cruise in the default run; every other registered controller under -m slow."""
    return [pytest.param(n, marks=() if n == "cruise" else pytest.mark.slow) for n in known_controllers()]


def base_dict(duration: float = 300.0) -> dict:
    d = load_scenario(TWO_UAVS).to_dict()
    d["duration"] = duration
    return d


def with_faults(faults: list[dict], duration: float = 300.0, **filter_changes) -> Scenario:
    d = base_dict(duration)
    d["fault"] = faults
    d["filter"].update(filter_changes)
    return Scenario.from_dict(d)


def fly(scenario: Scenario, name: str = "cruise", seed: int | None = None):
    return run_closed_loop(scenario, build_controller(scenario, name), seed=seed)


def step_of(t: float, Ts: float = 0.5) -> int:
    return int(round(t / Ts))


# ------------------------------------------------------------ fault tables
class TestFaultTables:
    def test_dropout_and_outlier_tables_parse_to_steps_and_offsets(self):
        s = with_faults([{"kind": "dropout", "uavs": [2], "start": 100.0, "end": 160.0},
                         {"kind": "dropout", "uavs": "all", "start": 200.0, "end": 210.0},
                         {"kind": "outlier", "uav": 1, "time": 50.0, "range_offset_sigma": 50.0,
                          "bearing_offset_sigma": -3.0}])
        d1, d2 = s.faults.dropouts
        assert (d1.uavs, d1.first_step, d1.stop_step) == ((1,), 200, 320)
        assert (d2.uavs, d2.first_step, d2.stop_step) == ((0, 1), 400, 420)
        (o,) = s.faults.outliers
        assert (o.uav, o.step) == (0, 100)
        assert o.range_offset == pytest.approx(50.0 * 20.0)
        assert o.bearing_offset == pytest.approx(-3.0 * math.radians(0.3))

    def test_a_scenario_without_faults_has_an_empty_schedule(self):
        s = load_scenario(TWO_UAVS)
        assert not s.faults and s.faults.dropouts == () and s.faults.outliers == ()

    def test_dropout_boundaries_survive_float_round_off_in_k_times_Ts(self):
        d = base_dict(20.0)
        d["Ts"] = 0.1
        d["fault"] = [{"kind": "dropout", "uavs": [1], "start": 0.3, "end": 0.7}]
        (drop,) = Scenario.from_dict(d).faults.dropouts
        assert [k for k in range(10) if drop.active(k)] == [3, 4, 5, 6]

    def test_faults_survive_the_dict_and_toml_round_trips(self):
        faults = [{"kind": "dropout", "uavs": "all", "start": 10.0, "end": 20.0},
                  {"kind": "outlier", "uav": 2, "time": 5.0, "range_offset_sigma": 50.0}]
        s = with_faults(faults)
        again = Scenario.from_dict(tomllib.loads(s.to_toml()))
        assert again.to_dict() == s.to_dict()
        assert again.to_dict()["fault"] == [{**faults[0]}, {"bearing_offset_sigma": 0.0, **faults[1]}]
        assert again.faults == s.faults
        assert Scenario.from_dict(s.to_dict()).faults == s.faults

    @pytest.mark.parametrize("fault, words", [
        ({"kind": "jam", "uavs": [1], "start": 1.0, "end": 2.0}, ["[fault.1]", "kind", "'jam'", "dropout, outlier"]),
        ({"uavs": [1], "start": 1.0, "end": 2.0}, ["[fault.1]", "'kind'"]),
        ({"kind": "dropout", "uavs": [1], "start": -1.0, "end": 2.0}, ["[fault.1]", "start = -1.0", ">= 0"]),
        ({"kind": "dropout", "uavs": [1], "start": 1.0, "end": 301.0}, ["[fault.1]", "end = 301.0", "<= 300"]),
        ({"kind": "dropout", "uavs": [1], "start": 5.0, "end": 5.0}, ["[fault.1]", "end = 5.0", "later than start"]),
        ({"kind": "dropout", "uavs": [1], "start": 5.1, "end": 5.3}, ["[fault.1]", "no measurement time"]),
        ({"kind": "dropout", "uavs": [3], "start": 1.0, "end": 2.0}, ["[fault.1]", "uavs[0] = 3", "<= 2"]),
        ({"kind": "dropout", "uavs": [0], "start": 1.0, "end": 2.0}, ["[fault.1]", "uavs[0] = 0", ">= 1"]),
        ({"kind": "dropout", "uavs": [1, 1], "start": 1.0, "end": 2.0}, ["[fault.1]", "listed twice"]),
        ({"kind": "dropout", "uavs": "some", "start": 1.0, "end": 2.0}, ["[fault.1]", "uavs = 'some'", '"all"']),
        ({"kind": "dropout", "uavs": [], "start": 1.0, "end": 2.0}, ["[fault.1]", "uavs = []"]),
        ({"kind": "dropout", "uavs": [1], "start": 1.0}, ["[fault.1]", "missing required key 'end'"]),
        ({"kind": "dropout", "uavs": [1], "start": 1.0, "end": 2.0, "uav": 1}, ["[fault.1]", "unknown key 'uav'"]),
        ({"kind": "outlier", "uav": 3, "time": 1.0, "range_offset_sigma": 5.0}, ["[fault.1]", "uav = 3", "<= 2"]),
        ({"kind": "outlier", "uav": True, "time": 1.0, "range_offset_sigma": 5.0}, ["[fault.1]", "uav = True", "integer"]),
        ({"kind": "outlier", "uav": 1, "time": 400.0, "range_offset_sigma": 5.0}, ["[fault.1]", "time = 400.0"]),
        ({"kind": "outlier", "uav": 1, "time": 1.0}, ["[fault.1]", "changes nothing"]),
        ({"kind": "outlier", "uav": 1, "time": 1.0, "range_offset_sigma": "big"},
         ["[fault.1]", "range_offset_sigma = 'big'", "number"]),
        ({"kind": "outlier", "uav": 1, "time": 1.0, "range_offset_sigma": math.nan},
         ["[fault.1]", "range_offset_sigma", "finite"]),
    ])
    def test_a_bad_fault_table_is_refused_with_one_line_naming_the_field(self, fault, words):
        with pytest.raises(ConfigError) as err:
            with_faults([fault])
        msg = str(err.value)
        assert "\n" not in msg
        for w in words:
            assert w in msg, (w, msg)

    def test_the_index_in_the_message_is_the_offending_table(self):
        good = {"kind": "dropout", "uavs": [1], "start": 1.0, "end": 2.0}
        with pytest.raises(ConfigError, match=r"\[fault\.2\] kind"):
            with_faults([good, {"kind": "nope"}])

    def test_shortening_the_duration_past_a_fault_is_refused_by_name(self):
        s = with_faults([{"kind": "outlier", "uav": 1, "time": 250.0, "range_offset_sigma": 50.0}])
        with pytest.raises(ConfigError, match=r"\[fault\.1\] time = 250.0: must be a finite number >= 0 and <= 200"):
            s.replace(duration=200.0)
        assert s.replace(duration=250.0).faults == s.faults

    def test_fault_must_be_an_array_of_tables(self):
        with pytest.raises(ConfigError, match="fault must be an array of tables"):
            with_faults({"kind": "dropout"})                       # type: ignore[arg-type]
        with pytest.raises(ConfigError, match=r"\[fault\.1\] must be a table"):
            with_faults(["dropout"])

    def test_an_offset_on_a_quantity_the_sensor_does_not_measure_is_refused(self):
        d = base_dict()
        d["sensor"]["kind"] = "bearing"
        d["fault"] = [{"kind": "outlier", "uav": 1, "time": 1.0, "range_offset_sigma": 50.0}]
        with pytest.raises(ConfigError, match=r"\[fault\.1\] range_offset_sigma = 50.0: UAV 1's sensor \(bearing\)"):
            Scenario.from_dict(d)
        d["sensor"]["kind"] = "range"
        d["fault"] = [{"kind": "outlier", "uav": 1, "time": 1.0, "bearing_offset_sigma": 50.0}]
        with pytest.raises(ConfigError, match="does not measure bearing"):
            Scenario.from_dict(d)


# ----------------------------------------------- faults keep streams paired
class TestFaultsDoNotShiftRandomStreams:
    def test_an_outlier_changes_only_that_steps_range_measurement(self):
        base = Scenario.from_dict(base_dict(100.0))
        faulty = with_faults([{"kind": "outlier", "uav": 2, "time": 40.0, "range_offset_sigma": 50.0}],
                             duration=100.0)
        a, b = fly(base), fly(faulty)
        k = step_of(40.0)
        diff = a["measurement"] != b["measurement"]
        assert np.argwhere(diff).tolist() == [[k, 1, 0]]
        assert b["measurement"][k, 1, 0] - a["measurement"][k, 1, 0] == pytest.approx(1000.0, abs=1e-6)
        for key in ("target_state", "uav_state", "control"):
            np.testing.assert_array_equal(a[key], b[key], err_msg=key)

    def test_a_dropout_blanks_exactly_its_window_and_changes_no_other_draw(self):
        base = Scenario.from_dict(base_dict(100.0))
        faulty = with_faults([{"kind": "dropout", "uavs": [1], "start": 20.0, "end": 30.0}], duration=100.0)
        a, b = fly(base), fly(faulty)
        lost = np.isnan(b["measurement"]) & ~np.isnan(a["measurement"])
        rows = sorted({(k, i) for k, i, _ in np.argwhere(lost)})
        assert rows == [(k, 0) for k in range(step_of(20.0), step_of(30.0))]
        same = ~np.isnan(b["measurement"])
        np.testing.assert_array_equal(a["measurement"][same], b["measurement"][same])
        np.testing.assert_array_equal(a["target_state"], b["target_state"])

    def test_the_plant_makes_the_same_draws_with_and_without_faults(self):
        base = Scenario.from_dict(base_dict(100.0))
        faulty = with_faults([{"kind": "dropout", "uavs": "all", "start": 0.0, "end": 100.0}], duration=100.0)
        p, q = Plant(base, 3), Plant(faulty, 3)
        np.testing.assert_array_equal(p.initial_estimate, q.initial_estimate)
        u = np.array([[100.0, 0.1], [100.0, -0.1]])
        for _ in range(20):
            assert np.all(np.isnan(q.measure()))
            p.measure()
            p.step(u), q.step(u)
        assert q.step_index == 20 and q.time == pytest.approx(10.0)
        np.testing.assert_array_equal(p.target_state, q.target_state)
        # the noise stream is where it would have been: the next draws agree
        np.testing.assert_array_equal(p._noise_rng.standard_normal(3), q._noise_rng.standard_normal(3))


# ----------------------------------------------------------------- dropouts
DROPOUTS = [{"kind": "dropout", "uavs": [1], "start": 100.0, "end": 160.0},
            {"kind": "dropout", "uavs": "all", "start": 200.0, "end": 210.0}]


@pytest.mark.parametrize("name", controller_names())
def test_the_loop_survives_a_60s_single_and_10s_total_sensor_dropout(name):
    s = with_faults(DROPOUTS)
    r = fly(s, name)
    st = r["measurement_status"]
    expected = np.zeros_like(st, dtype=bool)
    expected[step_of(100.0):step_of(160.0), 0] = True
    expected[step_of(200.0):step_of(210.0), :] = True
    np.testing.assert_array_equal(st == MISSING, expected)
    assert np.all(st[~expected] == USED)
    assert r.meta["measurement_counts"]["missing"] == 120 + 2 * 20
    # commands finite and inside the bounds throughout, no controller bug caught by the runner
    assert np.all(np.isfinite(r["control_cmd"]))
    assert np.all(r["control_cmd"] >= s.control_lower - 1e-9) and np.all(r["control_cmd"] <= s.control_upper + 1e-9)
    assert "invalid_command" not in set(r["solver_status"])
    for key in ("target_estimate", "target_covariance", "target_information", "entropy"):
        assert np.all(np.isfinite(r[key])), key


def test_during_a_total_dropout_the_filter_only_predicts_and_its_uncertainty_grows():
    s = with_faults(DROPOUTS)
    r = fly(s)
    a, b = step_of(200.0), step_of(210.0)
    F = s.target_model.F
    est = r["target_estimate"]
    for k in range(a, b):
        np.testing.assert_allclose(est[k], F @ est[k - 1], rtol=1e-9, atol=1e-6)
    P = r["target_covariance"]
    pos_var = P[:, 0, 0] + P[:, 2, 2]
    assert np.all(np.diff(pos_var[a - 1:b]) > 0)
    assert np.all(np.diff(r["entropy"][a - 1:b]) > 0)
    # and the first measurements after the dropout shrink it again
    assert pos_var[b] < pos_var[b - 1]


def test_position_rmse_recovers_after_the_dropouts():
    """Paired with fault-free runs (same seeds, same draws): after the outage the faulty filter
    converges back onto the fault-free one, and so does its error."""
    faulty, clean = with_faults(DROPOUTS), Scenario.from_dict(base_dict())
    late = slice(step_of(250.0), step_of(300.0) + 1)
    e2_f, e2_c = [], []
    for seed in range(4):
        rf, rc = fly(faulty, seed=seed), fly(clean, seed=seed)
        e2_f.append(position_error(rf["target_state"], rf["target_estimate"])[late] ** 2)
        e2_c.append(position_error(rc["target_state"], rc["target_estimate"])[late] ** 2)
        # the estimates: pushed apart by the outage (up to ~1 sigma), back together 90 s later
        Pc = rc["target_covariance"]
        apart = position_error(rf["target_estimate"], rc["target_estimate"]) / np.sqrt(Pc[:, 0, 0] + Pc[:, 2, 2])
        assert apart[: step_of(100.0)].max() == 0.0
        assert apart[-1] < 0.3 and apart[-1] < 0.25 * apart.max(), (apart[-1], apart.max())
        # the covariance forgets the outage: within 2 % of the fault-free run at the end
        assert np.trace(rf["target_covariance"][-1]) == pytest.approx(np.trace(Pc[-1]), rel=0.02)
    rmse_f, rmse_c = np.sqrt(np.mean(e2_f)), np.sqrt(np.mean(e2_c))
    assert rmse_f < 1.5 * rmse_c, (rmse_f, rmse_c)
    # and the error is consistent with the filter's own covariance (below sqrt(trace P_pos))
    P_end = rf["target_covariance"][-1]
    assert rmse_f < math.sqrt(P_end[0, 0] + P_end[2, 2]), (rmse_f, P_end)


# ----------------------------------------------------------------- outliers
OUTLIER = {"kind": "outlier", "uav": 1, "time": 50.0, "range_offset_sigma": 50.0}
ONE_STEP_DROPOUT = {"kind": "dropout", "uavs": [1], "start": 50.0, "end": 50.5}


@pytest.mark.parametrize("name", controller_names())
def test_a_50_sigma_range_outlier_is_gated_counted_and_leaves_the_estimate_untouched(name):
    k = step_of(50.0)
    r = fly(with_faults([OUTLIER]), name)
    st = r["measurement_status"]
    assert st[k, 0] == GATED
    assert r.meta["measurement_counts"]["gated"] == int(np.sum(st == GATED)) >= 1
    # Gating the outlier is exactly as if that one measurement had been lost:
    ref = fly(with_faults([ONE_STEP_DROPOUT]), name)
    assert ref["measurement_status"][k, 0] == MISSING
    np.testing.assert_array_equal(r["target_estimate"], ref["target_estimate"])
    np.testing.assert_array_equal(r["target_information"], ref["target_information"])


def test_without_the_gate_the_same_outlier_drags_the_estimate():
    """The check above can fail: an ungated 50-sigma range pulls the estimate along the line of sight."""
    k = step_of(50.0)
    r = fly(with_faults([OUTLIER], gating=False))
    ref = fly(with_faults([ONE_STEP_DROPOUT], gating=False))
    assert r["measurement_status"][k, 0] == USED
    pull = position_error(r["target_estimate"][k], ref["target_estimate"][k])
    assert pull > 5.0, pull


def test_the_gate_threshold_is_the_documented_chi_square_quantile():
    assert gate_threshold(0.9999, 2) == pytest.approx(18.42, abs=0.01)
    assert gate_threshold(0.9999, 1) == pytest.approx(15.14, abs=0.01)
    assert gate_threshold(None, 2) == math.inf


@pytest.mark.parametrize("probability", [0.9, 0.99])
def test_the_gate_probability_is_configurable_and_calibrated(probability):
    """The scenario's gate probability reaches the filter: in closed loop it rejects about 1 - p of the
    clean measurements. The gate tests of one step share the prior error, so the count is binomial only
    approximately; the bounds are the binomial 1e-6 quantiles (4.9 sd), which measured counts stay well
    inside (tests/estimation/test_gate_calibration.py checks the gate exactly, in isolation)."""
    d = base_dict(300.0)
    d["filter"]["gate_probability"] = probability
    s = Scenario.from_dict(d)
    counts = [fly(s, seed=seed).meta["measurement_counts"] for seed in range(2)]
    gated = sum(c["gated"] for c in counts)
    total = sum(c["gated"] + c["used"] for c in counts)
    lo, hi = binom.ppf([5e-7, 1 - 5e-7], total, 1 - probability)
    assert lo <= gated <= hi, (gated, total, lo, hi)


def test_the_gate_probability_is_refused_outside_0_1():
    d = base_dict()
    d["filter"]["gate_probability"] = 1.0
    with pytest.raises(ConfigError, match=r"\[filter\] gate_probability = 1.0"):
        Scenario.from_dict(d)


# -------------------------------------------------------- ill-conditioning
def far_parallel_scenario(P0_diag, kind="bearing", duration=1500.0) -> Scenario:
    """Target 500 km away, two UAVs 10 m apart: the lines of sight are parallel to 2e-5 rad."""
    return Scenario.from_dict(dict(
        Ts=0.5, duration=duration, seed=1,
        target=dict(position=[500000.0, 0.0], speed=8.5, heading_deg=90.0),
        filter=dict(P0_diag=list(P0_diag)),
        sensor=dict(kind=kind),
        uav=[dict(initial_state=[0.0, 0.0, 0.0, 100.0, 0.0]),
             dict(initial_state=[0.0, 10.0, 0.0, 100.0, 0.0])]))


def replay_with_ekf(r, s: Scenario):
    """Refilter the run's measurements with the covariance-form EKF of tests/paper.py (the paper's
    equations typed again, sharing no code with the library's filters) and compare with the run's EIF.

    Returns per step: max |mean difference| / sigma, max relative covariance
    difference (entry-wise, scaled by sqrt(P_ii P_jj)), and the number of
    gate decisions that differ.
    """
    sensors = [paper.Sensor.like(x) for x in s.sensors]
    mean, P = Plant(s, r.meta["seed"]).initial_estimate.copy(), s.prior_covariance.copy()
    K = r["measurement"].shape[0]
    means, covs = np.empty((K, 4)), np.empty((K, 4, 4))
    status = np.empty((K, s.n_uavs), dtype=np.int8)
    for k in range(K):
        if k:
            mean, P = paper.ekf_predict(mean, P, s.Ts, s.target.process_noise_q)
        mean, P, status[k] = paper.ekf_update(mean, P, r["measurement"][k], r["uav_state"][k, :, :2], sensors,
                                              s.gate_probability)
        means[k], covs[k] = mean, P
    sd = np.sqrt(np.diagonal(covs, axis1=1, axis2=2))
    dm = np.max(np.abs(r["target_estimate"] - means) / sd, axis=1)
    dP = np.max(np.abs(r["target_covariance"] - covs) / (sd[:, :, None] * sd[:, None, :]), axis=(1, 2))
    return dm, dP, int(np.sum(status != r["measurement_status"]))


@pytest.mark.slow   # 3000 steps; the default run checks the same priors over 600 steps (below)
@pytest.mark.filterwarnings("error")
def test_an_ill_conditioned_3000_step_run_stays_finite_symmetric_and_positive_definite():
    s = far_parallel_scenario([1e-8, 1e8, 1e-8, 1e8])
    r = fly(s)
    assert r.steps == 3000
    Y = r["target_information"]
    assert np.linalg.cond(Y[0]) > 1e15                          # it really is ill-conditioned
    np.testing.assert_array_equal(Y, np.swapaxes(Y, 1, 2))        # exactly symmetric
    np.linalg.cholesky(Y)                                         # every step positive definite
    assert all(is_spd(P) for P in r["target_covariance"])
    for key in ("target_estimate", "target_covariance", "entropy"):
        assert np.all(np.isfinite(r[key])), key
    # The numpy reference of the NMPC objective stays finite on these information matrices.
    problem = TrackingProblem.build(s.Ts, s.uav_params, s.sensors, s.target_model)
    hold = problem.hold_plan(r["uav_state"][0])
    for k in range(0, 3001, 250):
        phi = normalized_objective(problem, r["uav_state"][k], hold, r["target_estimate"][k], Y[k])
        assert math.isfinite(phi)
    # EIF and EKF on the same measurements: the agreement achieved under this
    # conditioning (documented in docs/reliability.md), not the 1e-12 of a benign prior.
    dm, dP, dstatus = replay_with_ekf(r, s)
    assert dstatus == 0
    assert dm.max() < 1e-4 and dP.max() < 3e-4, (dm.max(), dP.max())
    assert np.median(dm) < 1e-5 and np.median(dP) < 1e-6, (np.median(dm), np.median(dP))


@pytest.mark.filterwarnings("error")
@pytest.mark.parametrize("P0_diag, kind", [([1e8, 1e-8, 1e8, 1e-8], "bearing"),
                                           ([1e-8, 1e8, 1e-8, 1e8], "range_bearing"),
                                           ([1e8, 1e-8, 1e8, 1e-8], "range_bearing")])
def test_other_extreme_priors_stay_finite_and_agree_with_the_ekf(P0_diag, kind):
    s = far_parallel_scenario(P0_diag, kind=kind, duration=300.0)
    r = fly(s)
    Y = r["target_information"]
    np.testing.assert_array_equal(Y, np.swapaxes(Y, 1, 2))
    np.linalg.cholesky(Y)
    assert np.all(np.isfinite(r["target_estimate"])) and np.all(np.isfinite(r["entropy"]))
    dm, dP, dstatus = replay_with_ekf(r, s)
    assert dstatus == 0 and dm.max() < 1e-4 and dP.max() < 1e-4, (dm.max(), dP.max())


def test_with_a_benign_prior_eif_and_ekf_agree_to_1e_10():
    s = far_parallel_scenario([100.0, 50.0, 100.0, 50.0], duration=300.0)
    dm, dP, dstatus = replay_with_ekf(fly(s), s)
    assert dstatus == 0 and dm.max() < 1e-10 and dP.max() < 1e-10, (dm.max(), dP.max())


def test_the_eif_mean_is_carried_not_recovered_from_y_at_large_coordinates():
    """With positions of 5e5 m and cond(Y) ~ 1e12, x = Y^-1 y loses digits; the carried mean does not."""
    s = far_parallel_scenario([1e-8, 1e8, 1e-8, 1e8], duration=50.0)
    r = fly(s)
    dm, _, _ = replay_with_ekf(r, s)
    eif = make_filter(s)
    prior = Plant(s, r.meta["seed"]).initial_estimate
    est = InformationEstimate.from_moments(prior, s.prior_covariance)
    recovered = []
    for k in range(r["measurement"].shape[0]):
        if k:
            est = eif.predict(est)
        est, _ = eif.update(est, r["measurement"][k], r["uav_state"][k, :, :2])
        bare = InformationEstimate(y=est.y, Y=est.Y)           # no carried mean: x = Y^-1 y
        sd = np.sqrt(np.diag(r["target_covariance"][k]))
        recovered.append(np.max(np.abs(bare.mean - r["target_estimate"][k]) / sd))
    assert np.max(recovered) > 10 * np.max(dm)               # recovering from y is visibly worse
    assert np.max(dm) < 1e-4


@pytest.mark.filterwarnings("error")
@pytest.mark.parametrize("name", controller_names())
def test_every_controller_flies_the_ill_conditioned_scenario_with_finite_commands_and_objective(name):
    s = far_parallel_scenario([1e-8, 1e8, 1e-8, 1e8], duration=5.0)
    try:
        controller = build_controller(s, name)
    except ConfigError as err:
        # bearing-only sensors get a default standoff; a backend that cannot impose it says so in
        # one line naming the way out, which is taken here (the test is about conditioning)
        assert "standoff" in str(err) and "min_standoff" in str(err) and "\n" not in str(err)
        raw = s.to_dict()
        if name == "deadline":      # its close-range phase flies the paper's problem: another backend
            raw.setdefault("deadline", {})["backend"] = "ipopt"
        else:
            raw.setdefault("nmpc", {})["min_standoff"] = 0.0
        s = Scenario.from_dict(raw)
        controller = build_controller(s, name)
    r = run_closed_loop(s, controller)
    assert np.all(np.isfinite(r["control_cmd"]))
    assert np.all(r["control_cmd"] >= s.control_lower - 1e-9) and np.all(r["control_cmd"] <= s.control_upper + 1e-9)
    assert "invalid_command" not in set(r["solver_status"])
    assert np.all(np.isfinite(r["target_estimate"])) and np.all(np.isfinite(r["entropy"]))
    objective = r["objective"]
    if np.any(np.isfinite(objective)):          # controllers that report an objective
        assert np.all(np.isfinite(objective[r["solver_success"]]))


@pytest.mark.filterwarnings("error")
def test_spd_inverse_recovers_a_matrix_that_lost_definiteness_to_round_off():
    rng = np.random.default_rng(0)
    V, _ = np.linalg.qr(rng.standard_normal((4, 4)))
    A = (V * np.array([1e8, 1.0, 1e-4, -1e-9])) @ V.T           # one eigenvalue slightly negative
    inv = spd_inverse(A)
    assert np.all(np.isfinite(inv)) and is_spd(inv)
    # the well-determined directions are inverted correctly
    np.testing.assert_allclose(V[:, 1] @ inv @ V[:, 1], 1.0, rtol=1e-6)


# ---------------------------------------------------------------- range -> 0
def flyover_scenario(min_range: float = 1.0) -> Scenario:
    """One UAV flies due east straight through a (nearly) stationary target 5 km ahead."""
    return Scenario.from_dict(dict(
        Ts=0.5, duration=100.0, seed=0,
        target=dict(position=[5000.0, 0.0], speed=0.0, process_noise_q=1e-12),
        filter=dict(P0_diag=[100.0, 1.0, 100.0, 1.0], initial_estimate="truth"),
        sensor=dict(min_range=min_range),
        uav=[dict(initial_state=[0.0, 0.0, 0.0, 100.0, 0.0])]))


@pytest.mark.filterwarnings("error")
@pytest.mark.parametrize("name", controller_names())
def test_a_uav_passing_over_the_target_divides_by_nothing(name):
    s = flyover_scenario(min_range=1.0)
    r = fly(s, name)
    for key in ("target_estimate", "target_covariance", "target_information", "entropy"):
        assert np.all(np.isfinite(r[key])), key
    assert np.all(np.isfinite(r["control_cmd"]))
    true_range = np.hypot(*(r["target_state"][:, [0, 2]] - r["uav_state"][:, 0, :2]).T)
    st = r["measurement_status"][:, 0]
    assert np.all(st[true_range < 1.0] == MISSING)      # the plant takes no measurement that close
    if name == "cruise":
        assert true_range.min() < 1e-3                  # and the cruise UAV really crosses the target
        assert np.sum(st == MISSING) >= 1


def test_a_measurement_is_skipped_as_too_close_when_the_estimate_is_within_min_range():
    sensor = SensorModel(min_range=25.0)
    eif = ExtendedInformationFilter(TargetModel(Ts=0.5, q=0.01), [sensor])
    prior = InformationEstimate.from_moments(np.array([1000.0, 0.0, 0.0, 0.0]), np.eye(4) * 100.0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for uav in ([1000.0, 0.0], [1010.0, 10.0]):      # on top of / 14 m from the estimate
            post, status = eif.update(prior, np.array([[30.0, 0.5]]), np.array([uav]))
            assert status.tolist() == [TOO_CLOSE]
            np.testing.assert_array_equal(post.Y, prior.Y)
        post, status = eif.update(prior, np.array([[30.0, 3.14]]), np.array([[1030.0, 0.0]]))
        assert status.tolist() == [USED]


@pytest.mark.filterwarnings("error")
@pytest.mark.parametrize("min_range", [1.0, 0.0])
def test_sensor_model_at_zero_range_is_finite(min_range):
    s = SensorModel(min_range=min_range)
    p = np.array([100.0, -50.0])
    assert not s.in_range(p, p)
    assert np.all(np.isfinite(s.measure(p, p)))
    assert np.all(np.isfinite(s.position_information(p[0], p[1], p[0], p[1])))
    assert np.all(np.isfinite(s.information(p, p)))
    # and symbolically, with its gradient (what the NMPC differentiates)
    t, u = ca.SX.sym("t", 2), ca.SX.sym("u", 2)
    info = ca.vertcat(*s.position_information(t[0], t[1], u[0], u[1]))
    f = ca.Function("f", [t, u], [info, ca.jacobian(info, u)])
    val, jac = f(p, p)
    assert np.all(np.isfinite(np.array(val))) and np.all(np.isfinite(np.array(jac)))


@pytest.mark.filterwarnings("error")
@pytest.mark.parametrize("min_range", [1.0, 0.0])
def test_nmpc_prediction_and_objective_are_finite_when_a_predicted_uav_sits_on_the_target(min_range):
    s = flyover_scenario(min_range=min_range)
    problem = TrackingProblem.build(s.Ts, s.uav_params, s.sensors, s.target_model)
    x0 = s.initial_uav_state
    plan = problem.cruise_plan()
    x1 = euler_step(x0, plan[0], s.Ts, problem.tau_v, problem.tau_w)
    mean = np.array([x1[0, 0], 0.0, x1[0, 1], 0.0])                  # predicted target at the UAV's next position
    Y = spd_inverse(np.diag([100.0, 1.0, 100.0, 1.0]))
    pred = predict(problem, x0, plan, mean, Y)
    assert np.hypot(*(pred.uav_state[1, 0, :2] - pred.target_mean[1, [0, 2]])) == 0.0
    assert np.all(np.isfinite(pred.information)) and np.all(np.isfinite(pred.stage_cost))
    assert math.isfinite(normalized_objective(problem, x0, plan, mean, Y))
