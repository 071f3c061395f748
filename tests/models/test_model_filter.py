"""The model filters: EIF against EKF for every model, the paper's EIF reproduced, the PCRB
against the information recursion at the truth, gating and missing measurements."""
from __future__ import annotations

import math

import numpy as np
import pytest

from uavtrack.estimation.eif import ExtendedInformationFilter, InformationEstimate
from uavtrack.estimation.innovations import MeasurementStatus
from uavtrack.estimation.model_filter import ModelEIF, ModelEKF, model_pcrb
from uavtrack.estimation.sensors import SensorModel as PaperSensor
from uavtrack.estimation.target_model import TargetModel
from uavtrack.ocp.models import sensors as S
from uavtrack.ocp.models import targets as T

TS = 0.5


def _circling_poses(n: int, k: int, centre=(20000.0, 15000.0), radius=8000.0, h=600.0) -> np.ndarray:
    """(n, 4) poses of n vehicles on a circle around ``centre``, each heading at the centre."""
    out = []
    for i in range(n):
        a = 2 * math.pi * i / n + 0.01 * k
        x, y = centre[0] + radius * math.cos(a), centre[1] + radius * math.sin(a)
        out.append([x, y, h, math.atan2(centre[1] - y, centre[0] - x)])
    return np.array(out)


def _simulate(target, sensors, steps: int, x0: np.ndarray, seed: int):
    """Truth (K+1, nx), poses (K+1, n, 4) and measurements (K+1, n, dim) with NaN where not valid."""
    rng = np.random.default_rng(seed)
    truth, poses, meas = [x0], [], []
    for k in range(steps + 1):
        if k > 0:
            truth.append(np.asarray(target.transition(truth[-1], TS)) + target.sample_noise(truth[-1], TS, rng))
        pose = _circling_poses(len(sensors), k)
        poses.append(pose)
        p = np.asarray(target.position(truth[-1]))
        zs = []
        for s, ps in zip(sensors, pose):
            z = np.asarray(s.measure(p, ps)) + rng.multivariate_normal(np.zeros(s.dim), s.noise_covariance())
            zs.append(s.wrap(z) if s.valid(p, ps) else np.full(s.dim, np.nan))
        meas.append(zs)
    return np.array(truth), np.array(poses), meas


CASES = [
    (T.ConstantVelocity(q=0.01), [S.RangeBearing(), S.RangeBearing(sigma_range=5.0)]),
    (T.ConstantVelocity(q=0.01), [S.Bearing(), S.Range()]),
    (T.CoordinatedTurn(turn_rate_deg=0.5), [S.RangeBearing(), S.Camera(fov_deg=360.0)]),
    (T.CoordinatedTurn(turn_rate_deg=-0.5), [S.SlantRadar(elevation=True), S.Camera(fov_deg=120.0, elevation=True)]),
    (T.ConstantVelocity(q=0.05), [S.SlantRadar(horizon=False), S.Bearing(), S.Camera(fov_deg=60.0)]),
]


@pytest.mark.parametrize("target, sensors", CASES, ids=lambda v: type(v).__name__ if not isinstance(v, list) else "+".join(type(s).__name__ for s in v))
def test_eif_matches_ekf_for_every_model(target, sensors):
    x0 = target.initial_state((20000.0, 15000.0), 8.5, 0.3)
    truth, poses, meas = _simulate(target, sensors, 120, x0, seed=3)
    P = np.diag([100.0, 50.0, 100.0, 50.0] + [1e-4] * (target.nx - 4))
    eif, ekf = ModelEIF(target, sensors, TS), ModelEKF(target, sensors, TS)
    xi, Pi, xk, Pk = x0.copy(), P.copy(), x0.copy(), P.copy()
    used = 0
    for k in range(1, 121):
        xi, Pi, _, si = eif.step(xi, Pi, meas[k], poses[k])
        xk, Pk, sk = ekf.step(xk, Pk, meas[k], poses[k])
        assert np.array_equal(si, sk)
        used += int(np.sum(si == MeasurementStatus.USED))
        np.testing.assert_allclose(xi, xk, rtol=1e-9, atol=1e-7)
        np.testing.assert_allclose(Pi, Pk, rtol=1e-7, atol=1e-12 * np.max(np.abs(Pk)))
    assert used > 60                                      # the comparison covered fused measurements
    err = np.asarray(target.position(xi)) - np.asarray(target.position(truth[-1]))
    assert np.hypot(*err) < 4 * math.sqrt(Pi[0, 0] + Pi[2, 2]) + 1.0   # and the filter tracks


def test_model_eif_reproduces_the_paper_eif():
    q, sensors = 0.01, [PaperSensor(), PaperSensor(kind="bearing")]
    models = [S.RangeBearing(), S.Bearing()]
    target = T.ConstantVelocity(q=q)
    x0 = np.array([20000.0, 8.5, 15000.0, 0.0])
    _, poses, meas = _simulate(target, models, 80, x0, seed=5)
    paper = ExtendedInformationFilter(TargetModel(Ts=TS, q=q), sensors)
    est = InformationEstimate.from_moments(x0, np.diag([100.0, 50.0, 100.0, 50.0]))
    eif = ModelEIF(target, models, TS)
    x, P = x0.copy(), np.diag([100.0, 50.0, 100.0, 50.0])
    for k in range(1, 81):
        z = np.full((2, 2), np.nan)
        z[0] = meas[k][0]
        z[1, 1] = meas[k][1][0]
        est, status = paper.update(paper.predict(est), z, poses[k][:, :2])
        x, P, _, st = eif.step(x, P, meas[k], poses[k])
        assert np.array_equal(status, st)
        np.testing.assert_allclose(x, est.mean, rtol=1e-10, atol=1e-8)
        np.testing.assert_allclose(P, est.covariance, rtol=1e-8)


def test_pcrb_equals_the_information_recursion_at_the_truth():
    """Linearized at the true states with no gate, the EIF's information is the PCRB."""
    target, sensors = T.CoordinatedTurn(turn_rate_deg=0.5), [S.RangeBearing(), S.Camera(fov_deg=360.0)]
    x0 = target.initial_state((20000.0, 15000.0), 8.5, 0.3)
    truth, poses, meas = _simulate(target, sensors, 60, x0, seed=11)
    P0 = np.diag([100.0, 50.0, 100.0, 50.0, 1e-4])
    core = ModelEIF(target, sensors, TS, gate_probability=None)
    used = np.ones((61, 2), dtype=bool)
    J = model_pcrb(target, sensors, TS, truth, poses, used, np.linalg.inv(P0))
    Y = np.linalg.inv(P0)
    for k in range(1, 61):
        F = target.transition_matrix(truth[k - 1], TS)
        P_pred = F @ np.linalg.inv(Y) @ F.T + target.process_noise(truth[k - 1], TS)
        accepted, _ = core.linearize(truth[k], P_pred, meas[k], poses[k], at=truth[k])
        Y = np.linalg.inv(P_pred) + sum(a.H.T @ a.R_inverse @ a.H for a in accepted)
        np.testing.assert_allclose(J[k], Y, rtol=1e-9)
    assert np.all(np.diff([np.linalg.slogdet(j)[1] for j in J[1:]]) > -1.0)   # information is gained


def test_missing_non_finite_and_gated_measurements_are_not_fused():
    target, sensors = T.ConstantVelocity(), [S.RangeBearing(), S.RangeBearing(), S.RangeBearing()]
    eif = ModelEIF(target, sensors, TS)
    x, P = np.array([20000.0, 8.5, 15000.0, 0.0]), np.diag([100.0, 50.0, 100.0, 50.0])
    poses = _circling_poses(3, 0)
    xp, Pp = eif.predict_moments(x, P)
    good = np.asarray(sensors[0].measure(np.asarray(target.position(xp)), poses[0]))
    z = [good, np.array([np.nan, 0.1]), np.array([np.nan, np.nan])]
    _, P1, _, status = eif.step(x, P, z, poses)
    assert list(status) == [MeasurementStatus.USED, MeasurementStatus.NON_FINITE, MeasurementStatus.MISSING]
    z = [good + np.array([5000.0, 0.0]), np.full(2, np.nan), np.full(2, np.nan)]
    x2, P2, _, status = eif.step(x, P, z, poses)
    assert status[0] == MeasurementStatus.GATED
    np.testing.assert_allclose(P2, Pp)                     # nothing fused: the prediction
    bad = [np.array([1.0, 2.0, 3.0]), np.full(2, np.nan), np.full(2, np.nan)]
    with pytest.raises(ValueError, match="vehicle 0: a measurement of 3 components, the sensor has 2"):
        eif.step(x, P, bad, poses)


def test_a_bearing_innovation_wraps_across_pi():
    target, sensor = T.ConstantVelocity(), S.Bearing()
    eif = ModelEIF(target, [sensor], TS, gate_probability=None)
    pose = np.array([[0.0, 0.0, 0.0, 0.0]])
    x = np.array([-10000.0, 0.0, 1e-3, 0.0])                   # due west: bearing near +pi
    xp, _ = eif.predict_moments(x, np.eye(4))
    h = float(np.asarray(sensor.measure(np.asarray(target.position(xp)), pose[0]))[0])
    z = [np.array([h - 2 * math.pi + 1e-4])]                    # the same direction written near -pi
    accepted, _ = eif.linearize(xp, np.eye(4), z, pose)
    assert abs(accepted[0].innovation[0] - 1e-4) < 1e-9
