"""The extended information filter, eq. (7)-(14): hand-computed steps, equivalence with an EKF written
from the paper (tests/paper.py, no library code below the filters), bearing wrap, bad data, entropy."""
from __future__ import annotations

import math

import numpy as np
import pytest

from uavtrack.estimation.eif import ExtendedInformationFilter, InformationEstimate
from uavtrack.estimation.ekf import ExtendedKalmanFilter, MomentEstimate
from uavtrack.estimation.innovations import MeasurementStatus
from uavtrack.estimation.metrics import gaussian_entropy, gaussian_entropy_from_information
from uavtrack.estimation.sensors import SensorModel
from uavtrack.estimation.target_model import TargetModel
from uavtrack.sim.closed_loop.plant import Plant
from uavtrack.sim.config.scenario import Scenario
from tests import paper
from tests.scenario_data import close_range_raw

P0 = np.diag([100.0, 50.0, 100.0, 50.0])


def _rel(a, b):
    return np.max(np.abs(a - b)) / np.max(np.abs(b))


def _weave(k: int, n: int) -> np.ndarray:
    """Commands that turn the UAVs around, so geometry and statuses change during the run."""
    i = np.arange(n)
    return np.column_stack([100.0 + 12.0 * np.sin(0.05 * k + i), 0.4 * np.sin(0.03 * k + 2.0 * i)])


EPS = np.finfo(float).eps


def _assert_agree(mean, cov, ref_mean, ref_cov, what):
    """Two algebraically equal filters agree to the round-off their conditioning allows.

    Each form solves with P or Y = P^-1 (cond(P) each way): a covariance entry carries an error of
    about cond(P) eps sd_i sd_j, a mean component eps |x_i| from its representation plus cond(P) eps
    sd_i from the solves. The factor 64 is the margin over the worst seen on these runs (14 for the
    mean, 1 for the covariance); a wrong term of the filter moves them by many orders more.
    """
    sd = np.sqrt(np.diag(ref_cov))
    kappa = np.linalg.cond(ref_cov)
    np.testing.assert_array_less(np.abs(mean - ref_mean), 64 * EPS * (np.abs(ref_mean) + kappa * sd),
                                 err_msg=f"{what}: means differ")
    np.testing.assert_array_less(np.abs(cov - ref_cov), 64 * EPS * kappa * np.outer(sd, sd) + 1e-300,
                                 err_msg=f"{what}: covariances differ")


def test_eif_and_ekf_match_the_papers_ekf_on_a_seeded_multi_uav_run():
    """Both library filters against the covariance-form EKF of tests/paper.py (its own F, Q, h, H, R,
    gate): a wrong factor in any shared piece (target model, sensor Jacobian, linearization) shows."""
    raw = close_range_raw(4, seed=11)
    raw["uav"][3]["sensor"] = {"kind": "bearing"}
    raw["uav"][2]["sensor"] = {"kind": "range"}
    raw["fleet"]["dropout_probability"] = 0.1
    scenario = Scenario.from_dict(raw)
    plant = Plant(scenario, seed=11)
    eif = ExtendedInformationFilter(scenario.target_model, scenario.sensors, gate_probability=0.9999)
    ekf = ExtendedKalmanFilter(scenario.target_model, scenario.sensors, gate_probability=0.9999)
    sensors = [paper.Sensor.like(s) for s in scenario.sensors]
    Ts, q = 0.5, 0.01                                   # close_range_raw's, typed again
    info = InformationEstimate.from_moments(plant.initial_estimate, scenario.prior_covariance)
    mom = MomentEstimate(plant.initial_estimate.copy(), scenario.prior_covariance.copy())
    m, P = plant.initial_estimate.copy(), np.diag([100.0, 50.0, 100.0, 50.0])
    used = 0
    for k in range(200):
        if k:
            plant.step(_weave(k, scenario.n_uavs))
            info, mom = eif.predict(info), ekf.predict(mom)
            m, P = paper.ekf_predict(m, P, Ts, q)
            _assert_agree(info.mean, info.covariance, m, P, f"predict {k}, EIF")
            _assert_agree(mom.mean, mom.covariance, m, P, f"predict {k}, EKF")
        z = plant.measure()
        info, st_i = eif.update(info, z, plant.uav_positions)
        mom, st_k = ekf.update(mom, z, plant.uav_positions)
        m, P, st_ref = paper.ekf_update(m, P, z, plant.uav_positions, sensors, 0.9999)
        np.testing.assert_array_equal(st_i, st_ref)
        np.testing.assert_array_equal(st_k, st_ref)
        used += int(np.sum(st_i == MeasurementStatus.USED))
        _assert_agree(info.mean, info.covariance, m, P, f"update {k}, EIF")
        _assert_agree(mom.mean, mom.covariance, m, P, f"update {k}, EKF")
    # The run really exercised the update (most measurements fused, some dropped) ...
    assert 0.8 * 200 * 4 < used < 200 * 4
    # ... and it tracked: the estimate ends near the truth.
    assert np.hypot(*(info.mean - plant.target_state)[[0, 2]]) < 100.0


def _west_setup():
    """One range-bearing UAV at the origin, target 3 km due west, prior just below the branch cut."""
    sensor = SensorModel(kind="range_bearing", sigma_range=20.0, sigma_bearing_deg=0.3)
    model = TargetModel(Ts=0.5, q=0.01)
    prior_mean = np.array([-3000.0, 0.0, -0.5, 0.0])   # predicted bearing = -pi + 1.7e-4
    z = np.array([[3002.0, np.pi - 3e-4]])             # measured bearing = +pi - 3e-4
    return sensor, model, prior_mean, z


@pytest.mark.parametrize("gate", [None, 0.9999])
def test_bearing_near_pi_gives_a_small_innovation_in_the_update(gate):
    sensor, model, prior_mean, z = _west_setup()
    uav = np.zeros((1, 2))
    # By hand: dx = -3000, dy = -0.5; the predicted bearing is -pi + atan(0.5 / 3000), the measured one
    # +pi - 3e-4, so the wrapped innovation is -3e-4 - atan(1 / 6000) (about -4.7e-4 rad), not ~2 pi.
    dx, dy = -3000.0, -0.5
    r2 = dx * dx + dy * dy
    r = math.sqrt(r2)
    nu = np.array([3002.0 - r, -3e-4 - math.atan(1.0 / 6000.0)])
    H = np.array([[dx / r, 0.0, dy / r, 0.0],
                  [-dy / r2, 0.0, dx / r2, 0.0]])
    Rinv = np.diag([1.0 / 20.0**2, 1.0 / math.radians(0.3) ** 2])
    Y_post = np.diag([0.01, 0.02, 0.01, 0.02]) + H.T @ Rinv @ H            # P0 = diag(100, 50, 100, 50)
    expected = prior_mean + np.linalg.solve(Y_post, H.T @ Rinv @ nu)
    assert abs(expected[2] - prior_mean[2]) < 5.0                           # a 2 pi innovation: ~kilometres
    for filt, est in ((ExtendedInformationFilter(model, [sensor], gate),
                       InformationEstimate.from_moments(prior_mean, P0)),
                      (ExtendedKalmanFilter(model, [sensor], gate), MomentEstimate(prior_mean, P0))):
        post, status = filt.update(est, z, uav)
        assert status[0] == MeasurementStatus.USED
        # the filters and this expectation solve with Y_post (or its inverse) in different orders:
        # 64 cond eps of the mean's size, and of each covariance entry's scale sd_i sd_j
        kappa = np.linalg.cond(Y_post)
        P_post = np.linalg.inv(Y_post)
        sd = np.sqrt(np.diag(P_post))
        np.testing.assert_allclose(post.mean, expected, rtol=0, atol=64 * EPS * kappa * 3000.0)
        np.testing.assert_array_less(np.abs(post.covariance - P_post), 64 * EPS * kappa * np.outer(sd, sd))


def _two_uav_filter():
    sensors = [SensorModel(), SensorModel()]
    return ExtendedInformationFilter(TargetModel(Ts=0.5, q=0.01), sensors, gate_probability=None)


@pytest.mark.parametrize("bad_row", [[np.nan, 0.3], [5000.0, np.nan], [np.inf, 0.3], [5000.0, -np.inf]])
def test_non_finite_measurement_is_skipped_not_fused(bad_row):
    eif = _two_uav_filter()
    prior = InformationEstimate.from_moments(np.array([3000.0, 5.0, 4000.0, -2.0]), P0)
    uavs = np.array([[0.0, 0.0], [6000.0, 0.0]])
    good = np.array([5000.0, np.arctan2(4000.0, 3000.0) + 1e-3])
    post, status = eif.update(prior, np.array([bad_row, good]), uavs)
    assert status.tolist() == [MeasurementStatus.NON_FINITE, MeasurementStatus.USED]
    assert np.all(np.isfinite(post.y)) and np.all(np.isfinite(post.Y))
    # Identical to fusing the good UAV alone.
    alone, st = eif.update(prior, np.array([[np.nan, np.nan], good]), uavs)
    assert st[0] == MeasurementStatus.MISSING
    np.testing.assert_array_equal(post.y, alone.y)
    np.testing.assert_array_equal(post.Y, alone.Y)
    # With only the bad measurement, the estimate is left exactly as it was.
    only_bad, st = eif.update(prior, np.array([bad_row, [np.nan, np.nan]]), uavs)
    assert st.tolist() == [MeasurementStatus.NON_FINITE, MeasurementStatus.MISSING]
    np.testing.assert_array_equal(only_bad.y, prior.y)
    np.testing.assert_array_equal(only_bad.Y, prior.Y)


def test_a_uav_closer_than_its_min_range_to_the_prior_mean_is_not_fused():
    """Below ``min_range`` (here 50 m) of the predicted target the linearization is not trusted: the
    measurement is marked TOO_CLOSE and left out, even though it is finite and consistent; at 60 m it
    is fused. Both filters, and the paper's EKF, agree."""
    sensors = [SensorModel(min_range=50.0), SensorModel()]
    model = TargetModel(Ts=0.5, q=0.01)
    prior_mean = np.array([3000.0, 5.0, 0.0, -2.0])
    ref_sensors = [paper.Sensor.like(s) for s in sensors]
    for offset, first in ((30.0, MeasurementStatus.TOO_CLOSE), (60.0, MeasurementStatus.USED)):
        uavs = np.array([[3000.0 + offset, 0.0], [0.0, 0.0]])
        z = np.array([[offset + 1.0, math.pi - 1e-3], [3005.0, 1e-3]])
        m_ref, P_ref, st_ref = paper.ekf_update(prior_mean, P0, z, uavs, ref_sensors, None)
        assert st_ref.tolist() == [first, MeasurementStatus.USED]
        for filt, est in ((ExtendedInformationFilter(model, sensors, None),
                           InformationEstimate.from_moments(prior_mean, P0)),
                          (ExtendedKalmanFilter(model, sensors, None), MomentEstimate(prior_mean, P0))):
            post, status = filt.update(est, z, uavs)
            assert status.tolist() == [first, MeasurementStatus.USED]
            _assert_agree(post.mean, post.covariance, m_ref, P_ref, f"{type(filt).__name__} at {offset} m")
            if first == MeasurementStatus.TOO_CLOSE:
                # exactly what fusing the far UAV alone gives
                alone, _ = filt.update(est, np.array([[np.nan, np.nan], z[1]]), uavs)
                np.testing.assert_array_equal(post.mean, alone.mean)
                np.testing.assert_array_equal(post.covariance, alone.covariance)


def test_gate_rejects_an_outlier():
    eif = ExtendedInformationFilter(TargetModel(Ts=0.5, q=0.01), [SensorModel()], gate_probability=0.9999)
    prior = InformationEstimate.from_moments(np.array([3000.0, 0.0, 0.0, 0.0]), P0)
    _, st = eif.update(prior, np.array([[3000.0 + 2000.0, 0.0]]), np.zeros((1, 2)))
    assert st[0] == MeasurementStatus.GATED
    _, st = eif.update(prior, np.array([[3010.0, 0.0]]), np.zeros((1, 2)))
    assert st[0] == MeasurementStatus.USED


@pytest.mark.parametrize("make", [
    lambda: ExtendedInformationFilter(TargetModel(Ts=0.5, q=0.01), [SensorModel()]),
    lambda: ExtendedKalmanFilter(TargetModel(Ts=0.5, q=0.01), [SensorModel()]),
], ids=["eif", "ekf"])
def test_both_filters_gate_by_default_at_the_documented_probability(make):
    """Without a gate_probability argument each filter gates at 0.9999 (chi-square, 2 dof:
    d^2 = 18.42): a 2 km range outlier is gated, a 10 m innovation is used."""
    filt = make()
    assert filt.gate_probability == 0.9999
    mean = np.array([3000.0, 0.0, 0.0, 0.0])
    prior = (InformationEstimate.from_moments(mean, P0) if isinstance(filt, ExtendedInformationFilter)
             else MomentEstimate(mean, P0))
    _, st = filt.update(prior, np.array([[3000.0 + 2000.0, 0.0]]), np.zeros((1, 2)))
    assert st[0] == MeasurementStatus.GATED
    _, st = filt.update(prior, np.array([[3010.0, 0.0]]), np.zeros((1, 2)))
    assert st[0] == MeasurementStatus.USED


def test_estimates_are_values_that_cannot_be_changed_in_place():
    import dataclasses
    est = MomentEstimate(np.zeros(4), P0)
    with pytest.raises(dataclasses.FrozenInstanceError):
        est.mean = np.ones(4)
    info = InformationEstimate.from_moments(np.zeros(4), P0)
    with pytest.raises(dataclasses.FrozenInstanceError):
        info.y = np.ones(4)


def test_the_information_vector_stays_consistent_with_the_mean_after_an_update():
    """Eq. (14): Y^-1 y = x for the posterior, with the target away from the origin on both axes
    and a UAV off both axes, so that every term of y's update (eq. 10, 13) is exercised."""
    eif = ExtendedInformationFilter(TargetModel(Ts=0.5, q=0.01), [SensorModel(), SensorModel(kind="bearing")])
    mean = np.array([4000.0, 3.0, -2500.0, -1.0])
    prior = InformationEstimate.from_moments(mean, P0)
    uavs = np.array([[-1000.0, 700.0], [6000.0, -6000.0]])
    z = np.array([[np.hypot(5000.0, 3200.0) + 3.0, math.atan2(-3200.0, 5000.0) + 1e-3],
                  [np.nan, math.atan2(3500.0, -2000.0) - 2e-3]])
    post, st = eif.update(prior, z, uavs)
    assert list(st) == [MeasurementStatus.USED, MeasurementStatus.USED]
    x_from_y = np.linalg.solve(post.Y, post.y)
    kappa = np.linalg.cond(post.Y)
    np.testing.assert_array_less(np.abs(x_from_y - post.x), 64 * EPS * kappa * (np.abs(post.x) + 1.0))
    assert np.max(np.abs(post.x - mean)) > 0.1          # the update moved the mean


def test_an_estimate_without_its_carried_mean_updates_and_predicts_like_one_with_it():
    """An estimate given as (y, Y) alone (x recovered by Y^-1 y) goes through both steps like the
    same estimate carrying x, to the round-off of recovering x."""
    eif = ExtendedInformationFilter(TargetModel(Ts=0.5, q=0.01), [SensorModel()])
    mean = np.array([3000.0, 1.0, 500.0, 0.0])
    full = InformationEstimate.from_moments(mean, P0)
    bare = InformationEstimate(y=full.y.copy(), Y=full.Y.copy())
    assert bare.x is None
    z, uav = np.array([[np.hypot(3000.0, 500.0) + 2.0, math.atan2(500.0, 3000.0)]]), np.zeros((1, 2))
    for step in (lambda e: eif.update(e, z, uav)[0], eif.predict):
        a, b = step(full), step(bare)
        np.testing.assert_allclose(b.mean, a.mean, rtol=0, atol=1e-9 * np.max(np.abs(mean)))
        np.testing.assert_allclose(b.Y, a.Y, rtol=1e-12)


def test_the_carried_mean_is_a_cache_not_part_of_the_estimate():
    """Equality and repr are those of (y, Y): the carried x neither enters a comparison nor the repr."""
    full = InformationEstimate.from_moments(np.array([1.0, 2.0, 3.0, 4.0]), P0)
    bare = InformationEstimate(y=full.y, Y=full.Y)
    assert full == bare                                  # the same y and Y objects, different x
    assert "x=" not in repr(full) and "y=" in repr(full) and "Y=" in repr(full)


def test_one_prediction_step_by_hand():
    """eq. (7)-(8) with Ts = 0.5 s, q = 0.01: per axis F P F^T + Q with P = diag(100, 50)
    is [[100 + 0.25 * 50 + 1.5625e-4, 0.5 * 50 + 6.25e-4], [., 50 + 2.5e-3]]."""
    model = TargetModel(Ts=0.5, q=0.01)
    mean = np.array([1.0, 2.0, 3.0, 4.0])
    a, b, d = 112.50015625, 25.000625, 50.0025
    P_pred = np.array([[a, b, 0, 0], [b, d, 0, 0], [0, 0, a, b], [0, 0, b, d]])
    det = a * d - b * b
    Y_pred = np.array([[d, -b, 0, 0], [-b, a, 0, 0], [0, 0, d, -b], [0, 0, -b, a]]) / det
    x_pred = np.array([2.0, 2.0, 5.0, 4.0])                              # x + Ts v per axis
    pred = ExtendedInformationFilter(model, [SensorModel()]).predict(InformationEstimate.from_moments(mean, P0))
    # Two inversions of matrices of condition ~10 (P0: 2, P_pred: 8): 16 cond eps of the largest entry.
    tol = 16 * EPS * np.linalg.cond(P_pred)
    np.testing.assert_allclose(pred.Y, Y_pred, rtol=0, atol=tol * np.max(Y_pred))
    np.testing.assert_allclose(pred.covariance, P_pred, rtol=0, atol=tol * np.max(P_pred))
    np.testing.assert_allclose(pred.mean, x_pred, rtol=EPS, atol=0)      # sums of small integers
    np.testing.assert_allclose(pred.y, Y_pred @ x_pred, rtol=0, atol=tol * np.max(np.abs(Y_pred @ x_pred)))   # eq. (8)
    # eq. (14): the information vector alone gives the mean back, Y^-1 y = x
    bare = InformationEstimate(y=pred.y, Y=pred.Y)
    np.testing.assert_allclose(bare.mean, x_pred, rtol=0, atol=tol * np.max(x_pred))


def test_one_update_by_hand_with_the_target_due_east():
    """One range-bearing UAV at the origin, target 3 km due east: H = [[1, 0, 0, 0], [0, 0, 1/3000, 0]],
    so eq. (9) adds diag(1 / sigma_r^2, 0, 1 / (3000 sigma_b)^2, 0) to Y, and eq. (10)-(14) move the
    mean by Y^-1 H^T R^-1 nu, component by component."""
    sr, sb = 20.0, math.radians(0.3)
    eif = ExtendedInformationFilter(TargetModel(Ts=0.5, q=0.01), [SensorModel(sigma_range=sr, sigma_bearing_deg=0.3)],
                                    gate_probability=0.9999)
    prior_mean = np.array([3000.0, 5.0, 0.0, -2.0])
    prior = InformationEstimate.from_moments(prior_mean, P0)
    z = np.array([[3010.0, 0.001]])                                      # innovation (10 m, 1e-3 rad)
    post, status = eif.update(prior, z, np.zeros((1, 2)))
    assert status[0] == MeasurementStatus.USED
    iy = 1.0 / (3000.0 * sb) ** 2
    Y = np.diag([0.01 + 1.0 / sr**2, 0.02, 0.01 + iy, 0.02])
    tol = 16 * EPS * np.linalg.cond(Y)                                   # cond(Y) = 2
    np.testing.assert_allclose(post.Y, Y, rtol=tol, atol=0)
    x = np.array([3000.0 + (10.0 / sr**2) / Y[0, 0],                    # = 3002 m
                  5.0,
                  (0.001 / 3000.0 / sb**2) / Y[2, 2],
                  -2.0])
    assert x[0] == pytest.approx(3002.0, rel=1e-15)
    np.testing.assert_allclose(post.mean, x, rtol=0, atol=tol * 3000.0)
    # eq. (13): y = y_prior + H^T R^-1 (nu + H x_prior), and eq. (14): Y^-1 y = x
    y = prior.y + np.array([(10.0 + 3000.0) / sr**2, 0.0, (0.001 + 0.0) / (3000.0 * sb**2), 0.0])
    # the bearing residual is wrapped, (nu + pi) mod 2 pi - pi: an absolute error of up to 2 pi eps rad
    wrap_error = 2 * math.pi * EPS / (3000.0 * sb**2)
    np.testing.assert_allclose(post.y, y, rtol=tol, atol=wrap_error)
    np.testing.assert_allclose(InformationEstimate(y=post.y, Y=post.Y).mean, x, rtol=0, atol=tol * 3000.0)


def _random_spd(rng, n, scale):
    A = rng.normal(size=(n, n))
    return scale * (A @ A.T + n * np.eye(n))


def test_entropy_by_cholesky_matches_the_closed_form():
    rng = np.random.default_rng(0)
    for scale in (1e-3, 1.0, 1e3):
        P = _random_spd(rng, 4, scale)
        closed = 0.5 * np.log((2 * np.pi * np.e) ** 4 * np.linalg.det(P))   # eq. (17)
        assert gaussian_entropy(P) == pytest.approx(closed, rel=1e-12)
        assert gaussian_entropy_from_information(np.linalg.inv(P)) == pytest.approx(closed, rel=1e-10)
    # Where det() underflows to 0 the Cholesky form still gives the right, finite value.
    tiny = np.diag([1e-90, 1e-90, 1e-90, 1e-90])
    assert np.linalg.det(tiny) == 0.0
    assert gaussian_entropy(tiny) == pytest.approx(0.5 * (4 * np.log(2 * np.pi * np.e) + 4 * np.log(1e-90)),
                                                   rel=1e-12)


def test_entropy_refuses_an_indefinite_matrix():
    with pytest.raises(ValueError):
        gaussian_entropy(np.diag([1.0, -1.0, 1.0, 1.0]))
