"""The linearization and gate shared by both filters, against expectations written out by hand.

The innovation covariance of eq. (6)-(9) is built here from the geometry alone,
``H = [[dx/r, dy/r], [-dy/r^2, dx/r^2]]`` on the position block and
``S = H P_pos H^T + R``, and the gate's verdict is checked on both sides of its chi-square
threshold with a prior whose position block is correlated and whose other entries all differ, so
that reading a wrong entry of P, or a wrong term of ``nu^T S^-1 nu``, moves a measurement across it.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.stats import chi2

from uavtrack.estimation.innovations import MeasurementStatus, linearize_measurements
from uavtrack.estimation.sensors import SensorModel

GATE = 0.99
TARGET = np.array([4000.0, 3.0, -2500.0, 1.5])
# SPD, every entry distinct; position block [[P00, P02], [P20, P22]] = [[900, 500], [500, 700]]
P = np.array([[900.0, 11.0, 500.0, 13.0],
              [11.0, 40.0, 17.0, 19.0],
              [500.0, 17.0, 700.0, 23.0],
              [13.0, 19.0, 23.0, 30.0]])


def sensor(kind: str) -> SensorModel:
    return SensorModel(kind=kind, sigma_range=25.0, sigma_bearing_deg=0.5, min_range=50.0)


def by_hand(kind: str, uav: np.ndarray):
    """(h, S) of one sensor kind at the prior mean TARGET, written out from the geometry."""
    dx, dy = TARGET[0] - uav[0], TARGET[2] - uav[1]
    r = math.hypot(dx, dy)
    rows, h, var = [], [], []
    if kind in ("range_bearing", "range"):
        rows.append([dx / r, dy / r]); h.append(r); var.append(25.0 ** 2)
    if kind in ("range_bearing", "bearing"):
        rows.append([-dy / r**2, dx / r**2]); h.append(math.atan2(dy, dx)); var.append(math.radians(0.5) ** 2)
    H = np.array(rows)
    Ppos = P[np.ix_([0, 2], [0, 2])]
    return np.array(h), H @ Ppos @ H.T + np.diag(var)


def z_at(kind: str, uav: np.ndarray, d2: float, direction: np.ndarray) -> np.ndarray:
    """A measurement row [range, bearing] whose innovation has Mahalanobis distance^2 ``d2``, along
    ``direction`` in whitened coordinates (nu = C u |u|^-1 sqrt(d2) with S = C C^T), so that range
    and bearing both carry a share of it and the cross term of S counts."""
    h, S = by_hand(kind, uav)
    u = direction[:h.size]
    nu = np.linalg.cholesky(S) @ u / np.linalg.norm(u) * math.sqrt(d2)
    assert nu @ np.linalg.solve(S, nu) == pytest.approx(d2, rel=1e-12)
    z = np.full(2, np.nan)
    cols = {"range_bearing": [0, 1], "range": [0], "bearing": [1]}[kind]
    z[cols] = h + nu
    return z


def test_the_status_codes_are_the_stored_ones():
    """The codes are written to results files as int8 (the README's table of `measurement_status`): they must not move."""
    assert {s.name: int(s) for s in MeasurementStatus} == {
        "USED": 0, "MISSING": 1, "NON_FINITE": 2, "GATED": 3, "TOO_CLOSE": 4, "BEYOND_HORIZON": 5}


@pytest.mark.parametrize("kind", ["range_bearing", "range", "bearing"])
@pytest.mark.parametrize("direction", [(1.0, 0.7), (1.0, -0.7), (-0.3, 1.0)])
def test_the_gate_accepts_just_inside_its_threshold_and_rejects_just_outside(kind, direction):
    uav = np.array([-3000.0, 1200.0])
    thr = chi2.ppf(GATE, 2 if kind == "range_bearing" else 1)
    _, S = by_hand(kind, uav)
    d = np.asarray(direction)
    for factor, expected in ((0.98, MeasurementStatus.USED), (1.02, MeasurementStatus.GATED)):
        z = z_at(kind, uav, factor * thr, d)
        accepted, status = linearize_measurements((sensor(kind),), z[None], uav[None], TARGET, P, GATE)
        assert status.tolist() == [expected], (factor, status)
        assert len(accepted) == (expected == MeasurementStatus.USED)
    # the accepted measurement carries the hand-made Jacobian (velocity columns zero) and R
    accepted, _ = linearize_measurements((sensor(kind),), z_at(kind, uav, 0.5 * thr, d)[None], uav[None],
                                         TARGET, P, GATE)
    h, _ = by_hand(kind, uav)
    H = accepted[0].H
    dx, dy = TARGET[0] - uav[0], TARGET[2] - uav[1]
    r = math.hypot(dx, dy)
    expected_rows = {"range": [[dx / r, dy / r]], "bearing": [[-dy / r**2, dx / r**2]],
                     "range_bearing": [[dx / r, dy / r], [-dy / r**2, dx / r**2]]}[kind]
    np.testing.assert_allclose(H[:, [0, 2]], expected_rows, rtol=1e-12)
    assert np.all(H[:, [1, 3]] == 0.0)
    np.testing.assert_allclose(accepted[0].R_inverse, np.linalg.inv(sensor(kind).R), rtol=1e-15)


def test_a_gated_measurement_does_not_stop_the_next_uavs_from_being_fused():
    uavs = np.array([[-3000.0, 1200.0], [6000.0, -7000.0], [1000.0, 2000.0]])
    thr = chi2.ppf(GATE, 2)
    Z = np.stack([z_at("range_bearing", uavs[0], 3.0 * thr, np.array([1.0, 0.2])),
                  z_at("range_bearing", uavs[1], 0.2 * thr, np.array([1.0, 0.2])),
                  z_at("range_bearing", uavs[2], 0.3 * thr, np.array([-1.0, 0.5]))])
    accepted, status = linearize_measurements((sensor("range_bearing"),) * 3, Z, uavs, TARGET, P, GATE)
    assert status.tolist() == [MeasurementStatus.GATED, MeasurementStatus.USED, MeasurementStatus.USED]
    assert len(accepted) == 2


def test_the_min_range_is_measured_from_the_prior_mean_off_both_axes():
    """A UAV 40 m from the prior mean (min_range 50 m) is too close; one 60 m away is not, with the
    target and the UAVs away from both axes."""
    uavs = np.array([[TARGET[0] - 24.0, TARGET[2] + 32.0], [TARGET[0] + 36.0, TARGET[2] - 48.0]])   # 40 m, 60 m
    h0, _ = by_hand("range_bearing", uavs[0])
    h1, _ = by_hand("range_bearing", uavs[1])
    accepted, status = linearize_measurements((sensor("range_bearing"),) * 2, np.stack([h0, h1]), uavs,
                                              TARGET, P, None)
    assert status.tolist() == [MeasurementStatus.TOO_CLOSE, MeasurementStatus.USED]
    assert len(accepted) == 1
    on_it = np.array([[TARGET[0] + 30.0, TARGET[2] - 40.0]])                     # exactly 50 m: measured
    h, _ = by_hand("range_bearing", on_it[0])
    _, status = linearize_measurements((sensor("range_bearing"),), h[None], on_it, TARGET, P, None)
    assert status.tolist() == [MeasurementStatus.USED]


def test_a_linearized_measurement_and_its_noise_matrices_cannot_be_changed():
    """R and R^-1 are cached per sensor model and shared by every measurement: read-only."""
    import dataclasses

    uav = np.array([-3000.0, 1200.0])
    h, _ = by_hand("range_bearing", uav)
    accepted, _ = linearize_measurements((sensor("range_bearing"),), h[None], uav[None], TARGET, P, GATE)
    lin = accepted[0]
    with pytest.raises(dataclasses.FrozenInstanceError):
        lin.R = np.eye(2)
    for A in (lin.R, lin.R_inverse):
        with pytest.raises(ValueError, match="read-only"):
            A[0, 0] = 1.0


def test_a_list_of_sensors_changed_in_place_is_read_again():
    """Only tuples are remembered between calls: a list may change between them."""
    uav = np.array([[-3000.0, 1200.0]])
    sensors = [sensor("range_bearing")]
    h, _ = by_hand("range_bearing", uav[0])
    first, _ = linearize_measurements(sensors, h[None], uav, TARGET, P, None)
    sensors[0] = SensorModel(kind="range_bearing", sigma_range=50.0, sigma_bearing_deg=0.5, min_range=50.0)
    second, _ = linearize_measurements(sensors, h[None], uav, TARGET, P, None)
    assert first[0].R[0, 0] == 25.0 ** 2 and second[0].R[0, 0] == 50.0 ** 2


class UnhashableSensor(SensorModel):
    """A sensor model that cannot be a cache key."""

    __hash__ = None


def test_an_unhashable_sensor_model_is_linearized_without_the_cache():
    s = UnhashableSensor(kind="range_bearing", sigma_range=25.0, sigma_bearing_deg=0.5, min_range=50.0)
    with pytest.raises(TypeError):
        hash(s)
    uav = np.array([[-3000.0, 1200.0]])
    h, _ = by_hand("range_bearing", uav[0])
    accepted, status = linearize_measurements([s], h[None], uav, TARGET, P, GATE)
    assert status.tolist() == [MeasurementStatus.USED]
    np.testing.assert_allclose(accepted[0].R, np.diag([25.0 ** 2, math.radians(0.5) ** 2]), rtol=1e-15)


def test_a_3d_sensor_measures_its_min_range_along_the_slant():
    """Seen from 1000 m up, a target 30 m away over the ground is 1000 m away along the line of
    sight: measured (min_range 50 m), where a planar check of the ground distance would refuse it."""
    from uavtrack.estimation.slant_sensor import SlantSensor

    slant = SlantSensor(sensor("range_bearing"))
    uav = np.array([TARGET[0] - 18.0, TARGET[2] + 24.0, 1000.0])               # 30 m over the ground
    z = np.array(slant.measure(TARGET[[0, 2]], uav), dtype=float)
    accepted, status = linearize_measurements((slant,), z[None], uav[None], TARGET, P, None)
    assert status.tolist() == [MeasurementStatus.USED] and len(accepted) == 1
    low = uav.copy()
    low[2] = 20.0                                                            # 36 m along the slant
    z = np.array(slant.measure(TARGET[[0, 2]], low), dtype=float)
    _, status = linearize_measurements((slant,), z[None], low[None], TARGET, P, None)
    assert status.tolist() == [MeasurementStatus.TOO_CLOSE]


def test_a_3d_sensor_with_elevation_is_gated_on_all_three_components():
    """A range that agrees with the prediction does not let a bearing 5 standard deviations off
    through the gate of a (range, azimuth, elevation) measurement."""
    from uavtrack.estimation.slant_sensor import SlantSensor

    slant = SlantSensor(sensor("range_bearing"), elevation=True, sigma_elevation=0.004)
    uav = np.array([-3000.0, 1200.0, 800.0])
    z = np.array(slant.measure(TARGET[[0, 2]], uav), dtype=float)
    accepted, status = linearize_measurements((slant,), z[None], uav[None], TARGET, P, GATE)
    assert status.tolist() == [MeasurementStatus.USED] and accepted[0].innovation.shape == (3,)
    z_off = z.copy()
    z_off[1] += 5.0 * math.sqrt(accepted[0].R[1, 1] + float(accepted[0].H[1] @ P @ accepted[0].H[1]))
    _, status = linearize_measurements((slant,), z_off[None], uav[None], TARGET, P, GATE)
    assert status.tolist() == [MeasurementStatus.GATED]
