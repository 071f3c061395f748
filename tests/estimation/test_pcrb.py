"""The posterior Cramer-Rao bound: equal to the EIF's information at the truth, monotone in the
sensors, right by hand on one step, and below the closed-loop RMSE within sampling error."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import chi2, t as student_t

from uavtrack.estimation.eif import ExtendedInformationFilter, InformationEstimate
from uavtrack.estimation.innovations import MeasurementStatus
from uavtrack.estimation.pcrb import (efficiency, measurement_information, pcrb_along_run, pcrb_for_run,
                                      pcrb_for_runs, pcrb_monte_carlo)
from uavtrack.estimation.sensors import SensorModel
from uavtrack.estimation.target_model import TargetModel
from uavtrack.sim.closed_loop.runner import run_closed_loop
from uavtrack.sim.config.scenario import Scenario
from tests.estimation.campaign_data import cruise_campaign
from tests.scenario_data import ScriptedController, close_range_raw

P0 = np.diag([100.0, 50.0, 100.0, 50.0])


def _rel(a, b):
    return np.max(np.abs(a - b)) / np.max(np.abs(b))


def _weave(k: int, n: int) -> np.ndarray:
    i = np.arange(n)
    return np.column_stack([100.0 + 10.0 * np.sin(0.05 * k + i), 0.3 * np.sin(0.02 * k + 2.0 * i)])


def _weaving_run(seed: int = 3, duration: float = 50.0):
    """A flown 3-UAV run with three sensor kinds and dropouts."""
    raw = close_range_raw(3, duration=duration, seed=seed)
    raw["uav"][1]["sensor"] = {"kind": "bearing"}
    raw["uav"][2]["sensor"] = {"kind": "range"}
    raw["fleet"]["dropout_probability"] = 0.15
    scenario = Scenario.from_dict(raw)
    return scenario, run_closed_loop(scenario, ScriptedController(_weave), seed=seed)


# ------------------------------------------------------------ the EIF at the truth
def test_pcrb_equals_the_eif_information_recursion_linearized_at_the_truth():
    scenario, run = _weaving_run()
    truth, uav = run["target_state"], run["uav_state"][:, :, :2]
    status = run["measurement_status"].copy()
    # Every status code the filter can record, so that only USED ones count.
    rng = np.random.default_rng(0)
    status[rng.random(status.shape) < 0.2] = MeasurementStatus.GATED
    status[rng.random(status.shape) < 0.05] = MeasurementStatus.TOO_CLOSE
    status[rng.random(status.shape) < 0.05] = MeasurementStatus.NON_FINITE
    assert 0.4 < np.mean(status == MeasurementStatus.USED) < 0.8

    bound = pcrb_along_run(truth, run["uav_state"], scenario.sensors, scenario.target_model, P0, status)

    # The EIF, with its estimate pinned to the truth before every update, fusing the noise-free
    # measurements at the truth wherever the status says USED (NaN elsewhere).
    eif = ExtendedInformationFilter(scenario.target_model, scenario.sensors, gate_probability=None)

    def measurements(k):
        z = np.full((scenario.n_uavs, 2), np.nan)
        for i, s in enumerate(scenario.sensors):
            if status[k, i] == MeasurementStatus.USED:
                z[i, list(s.columns)] = s.measure(truth[k, [0, 2]], uav[k, i])
        return z

    est = InformationEstimate.from_moments(truth[0], P0)
    for k in range(len(truth)):
        if k:
            Y_pred = eif.predict(InformationEstimate(y=est.Y @ truth[k - 1], Y=est.Y, x=truth[k - 1])).Y
            est = InformationEstimate(y=Y_pred @ truth[k], Y=Y_pred, x=truth[k].copy())
        est, st = eif.update(est, measurements(k), uav[k])
        np.testing.assert_array_equal(st == MeasurementStatus.USED, status[k] == MeasurementStatus.USED)
        assert _rel(bound.information[k], est.Y) < 1e-10, f"step {k}"
        np.testing.assert_allclose(est.mean, truth[k], rtol=0, atol=1e-6)   # zero innovations
    # The same run through the run-record entry point gives the same bound.
    again = pcrb_for_run(run, scenario.sensors, scenario.target_model, P0, use_status=False)
    expected = pcrb_along_run(truth, run["uav_state"], scenario.sensors, scenario.target_model, P0)
    np.testing.assert_array_equal(again.information, expected.information)
    with_status = pcrb_for_run(run, scenario.sensors, scenario.target_model, P0)
    np.testing.assert_array_equal(
        with_status.information,
        pcrb_along_run(truth, run["uav_state"], scenario.sensors, scenario.target_model, P0,
                       run["measurement_status"]).information)


# ------------------------------------------------------------ monotonicity
def _random_geometry(rng, K, n):
    """A straight target track and n UAVs wandering 2-15 km around it."""
    t = np.arange(K + 1) * 0.5
    truth = np.column_stack([1e5 + 8.0 * t, np.full_like(t, 8.0), 2e5 - 3.0 * t, np.full_like(t, -3.0)])
    ang = rng.uniform(0, 2 * np.pi, n) + 0.01 * t[:, None] * rng.normal(size=n)
    rad = rng.uniform(2e3, 15e3, n) * (1.0 + 0.2 * np.sin(0.01 * t[:, None] + rng.uniform(0, 6, n)))
    uav = np.zeros((K + 1, n, 5))
    uav[..., 0] = truth[:, [0]] + rad * np.cos(ang)
    uav[..., 1] = truth[:, [2]] + rad * np.sin(ang)
    return truth, uav


@pytest.mark.parametrize("kinds", [("range_bearing",) * 3, ("bearing", "range", "bearing"),
                                   ("range", "range", "range_bearing")])
def test_a_third_uav_never_loosens_the_bound(kinds):
    rng = np.random.default_rng(len(kinds[0]))
    model = TargetModel(Ts=0.5, q=0.01)
    sensors = [SensorModel(kind=k, sigma_range=15.0 + 5.0 * i) for i, k in enumerate(kinds)]
    truth, uav = _random_geometry(rng, 400, 3)
    status = np.where(rng.random((401, 3)) < 0.3, MeasurementStatus.MISSING, MeasurementStatus.USED)
    two = pcrb_along_run(truth, uav[:, :2], sensors[:2], model, P0, status[:, :2])
    three = pcrb_along_run(truth, uav, sensors, model, P0, status)
    for J2, J3 in zip(two.information, three.information):
        assert np.min(np.linalg.eigvalsh(J3 - J2)) >= -1e-12 * np.max(np.abs(J3))
    assert np.all(three.position_sigma <= two.position_sigma * (1 + 1e-12))
    assert three.position_sigma[-1] < 0.999 * two.position_sigma[-1]   # and it does help
    # Losing measurements never tightens it either.
    fewer = status.copy()
    fewer[::3] = MeasurementStatus.GATED
    lossy = pcrb_along_run(truth, uav, sensors, model, P0, fewer)
    assert np.all(lossy.position_sigma >= three.position_sigma * (1 - 1e-12))


# ------------------------------------------------------------ by hand
def test_one_step_bound_by_hand():
    # Ts = 2 s, q = 0.5 (m/s^2)^2: F and Q of eq. (5) written out.
    model = TargetModel(Ts=2.0, q=0.5)
    F = np.array([[1.0, 2.0, 0.0, 0.0],
                  [0.0, 1.0, 0.0, 0.0],
                  [0.0, 0.0, 1.0, 2.0],
                  [0.0, 0.0, 0.0, 1.0]])
    Q = 0.5 * np.array([[4.0, 4.0, 0.0, 0.0],     # [Ts^4/4, Ts^3/2; Ts^3/2, Ts^2] per axis
                        [4.0, 4.0, 0.0, 0.0],
                        [0.0, 0.0, 4.0, 4.0],
                        [0.0, 0.0, 4.0, 4.0]])
    np.testing.assert_allclose(model.F, F)
    np.testing.assert_allclose(model.Q, Q)
    # F P0 F^T + Q with P0 = diag(100, 50, 100, 50): [[100 + 4*50, 2*50], [2*50, 50]] + Q per axis.
    P_pred = np.array([[302.0, 102.0, 0.0, 0.0],
                       [102.0, 52.0, 0.0, 0.0],
                       [0.0, 0.0, 302.0, 102.0],
                       [0.0, 0.0, 102.0, 52.0]])
    sensor = SensorModel(kind="range_bearing", sigma_range=20.0)
    # UAV at the origin, target at (3000, 4000) m at step 1: r = 5000 m.
    H = np.array([[0.6, 0.0, 0.8, 0.0],                       # d r / d(x, vx, y, vy)
                  [-4000.0 / 25e6, 0.0, 3000.0 / 25e6, 0.0]])  # d bearing / d(...)
    Rinv = np.diag([1.0 / 20.0**2, 1.0 / sensor.sigma_bearing**2])
    J1 = np.linalg.inv(P_pred) + H.T @ Rinv @ H
    truth = np.array([[3000.0 - 2.0, 1.0, 4000.0 + 2.0, -1.0], [3000.0, 1.0, 4000.0, -1.0]])
    uav = np.zeros((2, 1, 5))
    status = np.array([[MeasurementStatus.MISSING], [MeasurementStatus.USED]])
    bound = pcrb_along_run(truth, uav, [sensor], model, P0, status)
    np.testing.assert_allclose(bound.information[0], np.diag([0.01, 0.02, 0.01, 0.02]), rtol=1e-14)
    np.testing.assert_allclose(bound.information[1], J1, rtol=1e-12, atol=1e-15)
    C = np.linalg.inv(J1)
    assert bound.position_sigma[1] == pytest.approx(np.sqrt(C[0, 0] + C[2, 2]), rel=1e-12)
    assert bound.position_sigma[0] == pytest.approx(np.sqrt(200.0), rel=1e-14)
    # A measurement at step 0 enters J_0 on top of the prior.
    used0 = pcrb_along_run(truth, uav, [sensor], model, P0, np.zeros((2, 1), dtype=np.int8))
    d = truth[0, [0, 2]]
    r = np.hypot(*d)
    H0 = np.array([[d[0] / r, 0, d[1] / r, 0], [-d[1] / r**2, 0, d[0] / r**2, 0]])
    np.testing.assert_allclose(used0.information[0], np.linalg.inv(P0) + H0.T @ Rinv @ H0, rtol=1e-12)


def test_monte_carlo_bound_averages_the_information_and_is_below_the_conditional_ones():
    rng = np.random.default_rng(5)
    model = TargetModel(Ts=0.5, q=0.01)
    sensors = [SensorModel(kind="range_bearing", sigma_range=20.0), SensorModel(kind="bearing", sigma_range=20.0)]
    geo = [_random_geometry(rng, 60, 2) for _ in range(3)]
    truths = np.stack([g[0] for g in geo])
    uavs = np.stack([g[1] for g in geo])
    campaign = pcrb_monte_carlo(truths, uavs, sensors, model, P0)
    # By hand: average the per-run information, then the recursion with plain inverses.
    info = np.mean([measurement_information(t, u, sensors) for t, u in zip(truths, uavs)], axis=0)
    J = np.linalg.inv(P0) + info[0]
    for k in range(1, 61):
        J = np.linalg.inv(model.Q + model.F @ np.linalg.inv(J) @ model.F.T) + info[k]
        assert _rel(campaign.information[k], J) < 1e-10
    for m in range(3):
        one = pcrb_along_run(truths[m], uavs[m], sensors, model, P0)
        np.testing.assert_allclose(campaign.conditional_position_sigma[m], one.position_sigma, rtol=1e-12)
    assert campaign.runs == 3
    # The prediction map is matrix-concave, so the Monte Carlo bound is the looser one.
    assert np.all(campaign.position_sigma <= campaign.conditional_rms_sigma * (1 + 1e-12))


def test_measurement_information_counts_only_fused_measurements():
    s = SensorModel(kind="range", sigma_range=10.0)
    truth = np.array([[300.0, 0.0, 400.0, 0.0]] * 3)
    uav = np.zeros((3, 1, 5))
    status = np.array([[MeasurementStatus.USED], [MeasurementStatus.GATED], [MeasurementStatus.MISSING]])
    I = measurement_information(truth, uav, [s], status)
    u = np.array([0.6, 0.0, 0.8, 0.0])
    np.testing.assert_allclose(I[0], np.outer(u, u) / 100.0, rtol=1e-14)
    np.testing.assert_array_equal(I[1:], 0.0)
    # Without a status, a UAV closer than min_range does not count.
    close = SensorModel(kind="range", sigma_range=10.0)
    near = np.array([[0.5, 0.0, 0.0, 0.0]])
    assert np.all(measurement_information(near, np.zeros((1, 1, 5)), [close]) == 0.0)


# ------------------------------------------------------------ bad input
@pytest.mark.parametrize("record", [
    {"uav_state": np.zeros((3, 1, 5)), "measurement_status": np.zeros((3, 1), dtype=np.int8)},
    {"target_state": np.full((3, 4), np.nan), "uav_state": np.zeros((3, 1, 5)),
     "measurement_status": np.zeros((3, 1), dtype=np.int8)},
])
def test_a_run_without_truth_gets_one_clear_line(record):
    for call in (lambda: pcrb_for_run(record, [SensorModel()], TargetModel(0.5, 0.01), P0),
                 lambda: pcrb_for_runs([record], [SensorModel()], TargetModel(0.5, 0.01), P0)):
        with pytest.raises(ValueError, match="no truth") as err:
            call()
        assert "\n" not in str(err.value)


def test_shapes_that_do_not_match_are_refused():
    model = TargetModel(0.5, 0.01)
    truth = np.zeros((5, 4)) + [1e3, 0, 1e3, 0]
    with pytest.raises(ValueError, match="uav_state must have shape"):
        pcrb_along_run(truth, np.zeros((5, 2, 5)), [SensorModel()], model, P0)
    with pytest.raises(ValueError, match="status must have shape"):
        pcrb_along_run(truth, np.zeros((5, 1, 5)), [SensorModel()], model, P0, np.zeros((4, 1)))


# ------------------------------------------------------------ closed loop
def _assert_rmse_at_least_the_bound(scenario, runs, checkpoint_s: float, alpha: float = 1e-3):
    """RMSE >= PCRB within sampling error, per checkpoint and time-averaged.

    Per checkpoint k: for an efficient filter with Gaussian errors, M * MSE_k is a
    sum of chi2(1) variables weighted by the eigenvalues lambda of the bound's position
    block, ~ (sum l^2 / sum l) chi2(h) with h = M (sum l)^2 / sum l^2 (Satterthwaite);
    a filter worse than the bound only shifts it up (Anderson's theorem). The lower
    quantile at alpha / (number of checkpoints) (Bonferroni) is the tolerance.
    Time-averaged: each run's mean of |e_k|^2 / sigma_k^2 is independent across runs,
    so their mean must reach 1 - t_{1-alpha, M-1} s / sqrt(M).
    """
    bound = pcrb_for_runs(runs, scenario.sensors, scenario.target_model, scenario.prior_covariance)
    truth = np.stack([r["target_state"] for r in runs])
    est = np.stack([r["target_estimate"] for r in runs])
    e2 = np.sum((truth - est)[..., [0, 2]] ** 2, axis=-1)           # (M, K+1)
    M, n_steps = e2.shape
    step = int(round(checkpoint_s / scenario.Ts))
    checks = range(0, n_steps, step)
    for k in checks:
        B = np.linalg.inv(bound.information[k])[np.ix_([0, 2], [0, 2])]
        lam = np.linalg.eigvalsh(B)
        h = M * lam.sum() ** 2 / np.sum(lam**2)
        floor = lam.sum() * chi2.ppf(alpha / len(checks), h) / h
        assert np.mean(e2[:, k]) >= floor, f"t = {k * scenario.Ts} s: MSE {np.mean(e2[:, k]):.2f} < {floor:.2f}"
        assert bound.position_sigma[k] ** 2 == pytest.approx(lam.sum(), rel=1e-9)
    a = np.mean(e2 / bound.position_sigma**2, axis=1)
    tol = student_t.ppf(1 - alpha, M - 1) * np.std(a, ddof=1) / np.sqrt(M)
    assert np.mean(a) >= 1.0 - tol
    # The EIF at close range is nearly efficient: well within 25 % of the bound in MSE.
    assert np.mean(a) <= 1.25 + tol
    rmse = np.sqrt(np.mean(e2, axis=0))
    assert np.mean(efficiency(rmse, bound.position_sigma)) == pytest.approx(np.mean(rmse / bound.position_sigma))


def test_rmse_is_at_least_the_bound_within_sampling_error_fast():
    scenario, runs = cruise_campaign(8, 40.0)
    _assert_rmse_at_least_the_bound(scenario, runs, checkpoint_s=10.0)


@pytest.mark.slow
def test_rmse_is_at_least_the_bound_over_20_seeds_of_300_s():
    scenario, runs = cruise_campaign(20, 300.0)
    _assert_rmse_at_least_the_bound(scenario, runs, checkpoint_s=25.0)


@pytest.mark.parametrize("codegen", ["0", "1"])
def test_the_chunked_recursion_of_a_long_run_equals_the_lapack_one(monkeypatch, tmp_path, codegen):
    """Runs longer than one chunk take the compiled recursion (VM or C); it agrees with the 4x4 LAPACK
    loop to round-off, also for a length that is not a multiple of the chunk, and hands a factorization
    that fails (a matrix that is not positive definite) to the LAPACK path and its fallback."""
    import uavtrack.estimation.pcrb as P
    from uavtrack.core import compile_cache as cc

    monkeypatch.setenv("UAVTRACK_CODEGEN", codegen)
    monkeypatch.setenv(cc.CACHE_ENV, str(tmp_path))
    if codegen == "1" and cc.find_compiler() is None:
        pytest.skip("no C compiler")
    rng = np.random.default_rng(7)
    model = TargetModel(Ts=0.5, q=0.01)
    K1 = P._CHUNK * 2 + 137
    A = rng.normal(size=(K1, 2, 4))
    I = np.einsum("kai,kaj->kij", A, A) * np.where(rng.random(K1) < 0.2, 0.0, 1.0)[:, None, None]  # gaps
    P0 = np.diag([100.0, 50.0, 100.0, 50.0])
    got = P.pcrb_recursion(I, model, P0)
    monkeypatch.setattr(P, "_CHUNK", 10 ** 9)                    # the LAPACK loop
    want = P.pcrb_recursion(I, model, P0)
    np.testing.assert_allclose(got, want, rtol=1e-10, atol=1e-12 * np.max(np.abs(want)))
    assert not np.array_equal(got[1:], np.broadcast_to(got[1], got[1:].shape))
    monkeypatch.undo()
    monkeypatch.setenv("UAVTRACK_CODEGEN", codegen)
    monkeypatch.setenv(cc.CACHE_ENV, str(tmp_path))
    bad = I.copy()
    bad[P._CHUNK + 5] = -1e6 * np.eye(4)                          # J loses positive definiteness there
    assert P._compiled_recursion(bad, model.F, model.Q, P.symmetrize(P.spd_inverse(P0) + bad[0])) is None
    assert np.isfinite(P.pcrb_recursion(bad, model, P0)).all()
