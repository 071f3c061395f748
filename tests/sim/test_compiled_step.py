"""The compiled plant and filter step against the numpy plant and filter it replaces.

Each test flies or steps both implementations on the same inputs. Tolerances: the plant's
arithmetic is the numpy plant's operation by operation (the UAV states come out bit-identical);
the filter's Cholesky factorizations and matrix products round differently from LAPACK's and
BLAS's, by a few ulps per step, amplified by the condition number of the 4x4 information matrix
(below 1e6 in these runs): 1e-9 relative leaves three decades of margin.
"""
from __future__ import annotations

import copy

import numpy as np
import pytest

from uavtrack.estimation.eif import ExtendedInformationFilter, InformationEstimate
from uavtrack.estimation.eif_graph import eif_step_function, eif_step_parameters
from uavtrack.estimation.innovations import MeasurementStatus
from uavtrack.estimation.metrics import gaussian_entropy_from_information
from uavtrack.estimation.sensors import SensorModel
from uavtrack.estimation.target_model import TargetModel
from uavtrack.sim.closed_loop import compiled_step
from uavtrack.sim.closed_loop.compiled_step import CompiledFilter, CompiledPlant
from uavtrack.sim.closed_loop.plant import Plant
from uavtrack.sim.closed_loop.runner import build_controller, run_closed_loop
from uavtrack.sim.config.scenario import Scenario
from tests.scenario_data import close_range_raw

RTOL = 1e-9


def mixed_raw(duration: float = 150.0, **filter_changes) -> dict:
    """Three UAVs with the three sensor kinds, dropouts, a fault schedule and an outlier."""
    raw = close_range_raw(3, duration=duration)
    raw["fleet"]["dropout_probability"] = 0.1
    raw["uav"][1]["sensor"] = {"kind": "range", "sigma_range": 35.0}
    raw["uav"][2]["sensor"] = {"kind": "bearing", "sigma_bearing_deg": 0.8}
    raw["fault"] = [{"kind": "dropout", "uavs": [1], "start": 20.0, "end": 40.0},
                    {"kind": "outlier", "uav": 1, "time": duration / 2, "range_offset_sigma": 80.0,
                     "bearing_offset_sigma": 40.0}]
    raw["filter"].update(filter_changes)
    return raw


def fly(scenario: Scenario, controller: str, compiled: bool):
    return run_closed_loop(scenario, build_controller(scenario, controller), compiled_step=compiled)


def assert_runs_agree(a, b) -> None:
    np.testing.assert_array_equal(a["measurement_status"], b["measurement_status"])
    for key in ("uav_state", "target_state", "control", "measurement"):
        np.testing.assert_allclose(a[key], b[key], rtol=0, atol=1e-12 * np.nanmax(np.abs(b[key])), err_msg=key)
    for key in ("target_estimate", "target_covariance", "target_information"):
        scale = np.abs(b[key]).max(axis=tuple(range(1, b[key].ndim)), keepdims=True)   # per sample time
        worst = np.max(np.abs(a[key] - b[key]) / scale)
        assert worst <= RTOL, (key, worst)
    np.testing.assert_allclose(a["entropy"], b["entropy"], rtol=0, atol=RTOL)


@pytest.mark.parametrize("raw", [
    pytest.param(close_range_raw(2, duration=150.0), id="two_range_bearing"),
    pytest.param(mixed_raw(), id="three_kinds_dropouts_faults"),
    pytest.param(mixed_raw(gating=False), id="no_gate"),
])
def test_a_run_with_the_compiled_step_is_the_numpy_run_to_round_off(raw):
    scenario = Scenario.from_dict(raw)
    assert compiled_step.applies(scenario)
    fast, slow = fly(scenario, "cruise", True), fly(scenario, "cruise", False)
    st = slow["measurement_status"]
    if "fault" in raw:       # the run exercises every path: missing, fused, and the outlier gated (or fused)
        assert (st == MeasurementStatus.MISSING).any() and (st == MeasurementStatus.USED).any()
        assert (st == MeasurementStatus.GATED).any() == scenario.filter.gating
    assert_runs_agree(fast, slow)
    assert fast.meta["loop_step"] == {"compiled": True, "numpy_filter_steps": 0}
    assert slow.meta["loop_step"] == {"compiled": False, "numpy_filter_steps": 0}


def test_the_lvfg_closed_loop_is_the_same_with_either_step():
    """A controller that reacts to the estimate: any difference would grow along the run."""
    scenario = Scenario.from_dict(close_range_raw(2, duration=200.0))
    assert_runs_agree(fly(scenario, "lvfg", True), fly(scenario, "lvfg", False))


def test_a_seeded_run_with_the_compiled_step_reproduces_bit_for_bit():
    scenario = Scenario.from_dict(mixed_raw(duration=40.0))
    a, b = fly(scenario, "cruise", True), fly(scenario, "cruise", True)
    for key in a.arrays:
        if key not in ("solve_time", "solver_time"):
            np.testing.assert_array_equal(a[key], b[key], err_msg=key)


def test_the_compiled_plant_draws_the_numpy_plants_numbers_step_by_step():
    raw = mixed_raw(duration=40.0)
    # UAV 1 flies west, due east of the target, with a 30 deg bearing noise: its noisy bearings
    # (about pi) leave (-pi, pi] and wrap, to the other sign, at every other step
    raw["uav"][0]["initial_state"] = [8000.0, 2585.0, np.pi, 100.0, 0.0]
    raw["uav"][0]["sensor"] = {"sigma_bearing_deg": 30.0}
    scenario = Scenario.from_dict(raw)
    fast, slow = CompiledPlant(scenario, 3), Plant(scenario, 3)
    rng = np.random.default_rng(0)
    lower, upper = scenario.control_lower, scenario.control_upper
    signs = set()
    for k in range(60):
        # commands inside, on and far outside the bounds
        u = lower + (upper - lower) * rng.uniform(-0.5, 1.5, lower.shape)
        np.testing.assert_array_equal(fast.step(u), slow.step(u))
        assert fast.step_index == slow.step_index == k + 1
        np.testing.assert_array_equal(fast.uav_state, slow.uav_state)
        np.testing.assert_allclose(fast.target_state, slow.target_state, rtol=1e-15)
        zf, zs = fast.measure(), slow.measure()
        np.testing.assert_array_equal(np.isnan(zf), np.isnan(zs))
        np.testing.assert_allclose(zf, zs, rtol=1e-14, atol=1e-9)
        signs.update(np.sign(zs[0, 1:]).tolist())
        assert fast.uav_state is not fast._uav_next      # fresh arrays, as the numpy plant's
    assert signs >= {-1.0, 1.0}, "the bearings of UAV 1 did not wrap"


def test_the_compiled_plant_blanks_a_measurement_below_the_minimum_range():
    raw = close_range_raw(2, duration=10.0)
    raw["sensor"]["min_range"] = 5.0
    scenario = Scenario.from_dict(raw)
    fast, slow = CompiledPlant(scenario, 0), Plant(scenario, 0)
    for plant in (fast, slow):
        plant.uav_state[0, :2] = plant.target_position + [3.0, -4.0]      # exactly 5 m: measured
        plant.uav_state[1, :2] = plant.target_position + [3.0, -3.99]     # 4.99 m: not
    zf, zs = fast.measure(), slow.measure()
    assert np.isfinite(zf[0]).all() and np.isnan(zf[1]).all()
    np.testing.assert_allclose(zf, zs, rtol=1e-14)


# ------------------------------------------------------------------ the filter step alone
SENSORS = (SensorModel(), SensorModel(kind="range", min_range=50.0), SensorModel(kind="bearing", sigma_bearing_deg=1.0))
MODEL = TargetModel(Ts=0.5, q=0.01)


def random_case(rng, k: int):
    """A prior (mean, covariance of condition up to ~1e5), UAV positions and measurements (NaN,
    inf, wild bearings on both sides of the wrap, a UAV next to the target) as the runner passes them."""
    x = np.array([rng.normal(0, 3000), rng.normal(0, 10), rng.normal(0, 3000), rng.normal(0, 10)])
    A = rng.normal(size=(4, 4))
    P = A @ A.T * 10.0 ** rng.uniform(0, 4) + np.diag([1.0, 0.1, 1.0, 0.1])
    pos = x[[0, 2]] + rng.normal(0, 2000, (3, 2))
    if k % 9 == 0:
        pos[1] = (MODEL.F @ x)[[0, 2]] + 10.0          # the range sensor inside its 50 m minimum range
    if k % 2 == 0:                                     # due east of the target: bearings about +-pi
        pos[0] = (MODEL.F @ x)[[0, 2]] + [3000.0, rng.normal(0, 2.0)]
        pos[2] = (MODEL.F @ x)[[0, 2]] + [1500.0, rng.normal(0, 2.0)]
    z = np.full((3, 2), np.nan)
    for i, s in enumerate(SENSORS):
        z[i, list(s.columns)] = s.measure(x[[0, 2]] + rng.normal(0, 30, 2), pos[i])
    if k % 7 == 0:
        z[0, 0] = np.inf
    if k % 6 == 1:                                     # every component +inf or -inf: non-finite, not missing
        z[1, 0] = np.inf
        z[0] = -np.inf if k % 12 == 1 else np.inf
    if k % 5 == 0:
        z[2, 1] = np.nan
    if k % 4 == 0:
        z[2, 1] += 0.5                                 # 29 sigma: gated
    if k % 7 in (3, 5):                                # innovations of about -2.6 and +2.8 rad: gated, or
        shift = -2.6 if k % 7 == 3 else 2.8            # fused after the wrap from either side
        z[2, 1] = (z[2, 1] + shift + np.pi) % (2.0 * np.pi) - np.pi
    return InformationEstimate.from_moments(x, P), z, pos


@pytest.mark.parametrize("gate", [0.9999, None])
def test_the_compiled_filter_step_is_predict_then_update(gate):
    eif = ExtendedInformationFilter(MODEL, SENSORS, gate_probability=gate)
    f = eif_step_function(SENSORS, gate is not None)
    par = eif_step_parameters(MODEL, SENSORS, gate)
    rng = np.random.default_rng(1)
    seen = set()
    for k in range(200):
        est, z, pos = random_case(rng, k)
        want, status = eif.update(eif.predict(est), z, pos)
        x, y, Y, P, H, st, ok = (np.array(v).ravel() for v in f(est.mean, est.covariance.ravel(), z.ravel(), pos.ravel(), par))
        assert ok[0] == 1.0
        np.testing.assert_array_equal(st.astype(np.int8), status)
        seen.update(status.tolist())
        for got, ref in ((x, want.mean), (y, want.y), (Y, want.Y.ravel()), (P, want.covariance.ravel())):
            assert np.max(np.abs(got - ref)) <= RTOL * np.max(np.abs(ref)), k
        assert abs(H[0] - gaussian_entropy_from_information(want.Y)) <= RTOL
    expected = {MeasurementStatus.USED, MeasurementStatus.NON_FINITE, MeasurementStatus.MISSING,
                MeasurementStatus.TOO_CLOSE} | ({MeasurementStatus.GATED} if gate else set())
    assert seen == {int(s) for s in expected}


def test_the_gate_of_the_compiled_step_is_the_chi_square_threshold_on_both_sides():
    """A bearing-only measurement placed at Mahalanobis distance^2 just inside and just outside
    the 1-D threshold 15.137 (chi-square, p = 0.9999)."""
    sensors = (SensorModel(kind="bearing"),)
    eif = ExtendedInformationFilter(MODEL, sensors, gate_probability=0.9999)
    f = eif_step_function(sensors, True)
    par = eif_step_parameters(MODEL, sensors, 0.9999)
    est = InformationEstimate.from_moments(np.array([1000.0, 0.0, 0.0, 0.0]), np.diag([100.0, 1.0, 100.0, 1.0]))
    pred = eif.predict(est)
    P = pred.covariance
    # bearing from the origin to (1000, 0): 0; dh/dy = 1/1000; S = P_yy / 1e6 + sigma^2
    S = P[2, 2] / 1e6 + sensors[0].sigma_bearing ** 2
    for d2, status in ((15.13, MeasurementStatus.USED), (15.15, MeasurementStatus.GATED)):
        z = np.array([[np.nan, np.sqrt(d2 * S)]])
        out = f(est.mean, est.covariance.ravel(), z.ravel(), np.zeros(2), par)
        assert int(out[5]) == status == eif.update(pred, z, np.zeros((1, 2)))[1][0]


@pytest.mark.parametrize("sigma_range, sigma_bearing_deg, scale, uav, margin", [
    (5.0, 0.05, 2500.0, (0.0, 0.0), 0.02),          # 5 km away: S's cross term of the position
    (1.0, 5.0, 25.0, (2940.0, 3920.0), 0.005),      # 100 m away: the bearing variance beside it
])
def test_the_two_component_gate_reads_the_cross_terms_of_s(sigma_range, sigma_bearing_deg, scale, uav, margin):
    """A range-bearing measurement at Mahalanobis distance^2 (1 - margin) and (1 + margin) times the
    2-D threshold (chi-square, p = 0.9999: 18.42), along a direction whitened by a correlated S written
    out here: H = [[dx/r, dy/r], [-dy/r^2, dx/r^2]] on the position, S = H P_pos H^T + R with R
    diagonal, P_pred = F P F^T + Q."""
    from scipy.stats import chi2
    sensors = (SensorModel(sigma_range=sigma_range, sigma_bearing_deg=sigma_bearing_deg),)
    eif = ExtendedInformationFilter(MODEL, sensors, gate_probability=0.9999)
    f = eif_step_function(sensors, True)
    par = eif_step_parameters(MODEL, sensors, 0.9999)
    Ts, q = 0.5, 0.01
    F = np.array([[1, Ts, 0, 0], [0, 1, 0, 0], [0, 0, 1, Ts], [0, 0, 0, 1]], dtype=float)
    Qa = q * np.array([[Ts**4 / 4, Ts**3 / 2], [Ts**3 / 2, Ts**2]])
    Q = np.zeros((4, 4))
    Q[np.ix_([0, 1], [0, 1])] = Qa
    Q[np.ix_([2, 3], [2, 3])] = Qa
    x = np.array([3000.0, 2.0, 4000.0, -1.0])
    C = np.array([[1.0, 0.05, 0.9, 0.0], [0.05, 1.0, 0.0, 0.0], [0.9, 0.0, 1.0, -0.1], [0.0, 0.0, -0.1, 1.0]])
    sd = np.array([np.sqrt(scale), 2.0, np.sqrt(scale), 2.0])
    P = sd[:, None] * C * sd[None, :]                  # positions correlated 0.9: a definite prior
    np.linalg.cholesky(P)
    uav = np.array(uav)
    xp, Pp = F @ x, F @ P @ F.T + Q
    dx, dy = xp[0] - uav[0], xp[2] - uav[1]
    r = np.hypot(dx, dy)
    H = np.array([[dx / r, dy / r], [-dy / r**2, dx / r**2]])
    S = H @ Pp[np.ix_([0, 2], [0, 2])] @ H.T + np.diag([sigma_range**2, np.radians(sigma_bearing_deg) ** 2])
    assert abs(S[0, 1]) / np.sqrt(S[0, 0] * S[1, 1]) > 0.05          # the cross term matters
    L = np.linalg.cholesky(S)
    e = np.array([0.6, -0.8])
    threshold = chi2.ppf(0.9999, 2)
    est = InformationEstimate.from_moments(x, P)
    for factor, status in ((1.0 - margin, MeasurementStatus.USED), (1.0 + margin, MeasurementStatus.GATED)):
        nu = np.sqrt(factor * threshold) * (L @ e)
        z = np.array([[r + nu[0], np.arctan2(dy, dx) + nu[1]]])
        out = f(x, P.ravel(), z.ravel(), uav, par)
        assert int(out[5]) == status == eif.update(eif.predict(est), z, uav[None, :])[1][0], factor


def test_a_uav_exactly_at_the_minimum_range_is_fused_and_just_inside_it_is_not():
    sensors = (SensorModel(min_range=5.0), SensorModel(min_range=5.0))
    f = eif_step_function(sensors, False)
    par = eif_step_parameters(MODEL, sensors, None)
    x = np.array([1000.0, 0.0, 2000.0, 0.0])                  # at rest: the predicted position is x's
    pos = np.array([[997.0, 2004.0], [997.0, 2003.99]])       # 5 m (3-4-5) and 4.99 m away
    z = np.array([[5.0, np.arctan2(-4.0, 3.0)], [5.0, np.arctan2(-3.99, 3.0)]])
    out = f(x, np.diag([100.0, 1.0, 100.0, 1.0]).ravel(), z.ravel(), pos.ravel(), par)
    assert np.array(out[5]).ravel().astype(int).tolist() == [MeasurementStatus.USED, MeasurementStatus.TOO_CLOSE]


def test_a_bearing_innovation_of_exactly_minus_pi_stays_minus_pi():
    """The target due west of the UAV (predicted bearing exactly pi) and a bearing of 0 measured:
    the innovation -pi is wrapped to -pi, not +pi, as the numpy filter's [-pi, pi) wrap does."""
    sensors = (SensorModel(),)
    eif = ExtendedInformationFilter(MODEL, sensors, gate_probability=None)
    f = eif_step_function(sensors, False)
    par = eif_step_parameters(MODEL, sensors, None)
    x, P = np.array([1000.0, 0.0, 2000.0, 0.0]), np.diag([400.0, 1.0, 400.0, 1.0])
    uav = np.array([[1500.0, 2000.0]])
    z = np.array([[503.0, 0.0]])
    want, _ = eif.update(eif.predict(InformationEstimate.from_moments(x, P)), z, uav)
    out = [np.array(v).ravel() for v in f(x, P.ravel(), z.ravel(), uav.ravel(), par)]
    np.testing.assert_allclose(out[0], want.mean, rtol=1e-12)
    np.testing.assert_allclose(out[1], want.y, rtol=1e-12)


def test_a_step_the_compiled_filter_cannot_factor_goes_to_the_numpy_filter():
    """An indefinite prior covariance: the compiled Cholesky fails (ok = 0) and the numpy filter,
    whose inverse floors the eigenvalues, takes the step; the count says so."""
    scenario = Scenario.from_dict(close_range_raw(2, duration=10.0))
    eif = ExtendedInformationFilter(scenario.target_model, scenario.sensors, gate_probability=scenario.gate_probability)
    filt = CompiledFilter(eif, compiled_step.step_functions(scenario))
    plant = Plant(scenario, 0)
    good = InformationEstimate.from_moments(plant.initial_estimate, scenario.prior_covariance)
    z, pos = plant.measure(), plant.uav_positions
    post, status, entropy = filt.step(good, z, pos)
    assert filt.numpy_steps == 0 and entropy is not None
    bad = InformationEstimate(y=good.y, Y=good.Y, x=good.x)
    bad.__dict__["_covariance"] = np.diag([-50.0, 1.0, 100.0, 1.0])
    want, want_status = eif.update(eif.predict(copy.copy(bad)), z, pos)
    got, got_status, entropy = filt.step(bad, z, pos)
    assert filt.numpy_steps == 1 and entropy is None
    np.testing.assert_array_equal(got.Y, want.Y)
    np.testing.assert_array_equal(got_status, want_status)


def test_a_step_with_any_non_finite_result_is_not_ok():
    """The Cholesky factorizations succeed, but a non-finite prior mean entry (or a huge one whose
    posterior overflows) makes results non-finite: ok = 0, so the caller takes the numpy filter."""
    f = eif_step_function(SENSORS, True)
    par = eif_step_parameters(MODEL, SENSORS, 0.9999)
    rng = np.random.default_rng(3)
    est, z, pos = random_case(rng, 1)
    out = f(est.mean, est.covariance.ravel(), z.ravel(), pos.ravel(), par)
    assert float(out[6]) == 1.0
    for i in range(4):
        for bad in (np.nan, np.inf, -np.inf, 1e308):
            x = est.mean.copy()
            x[i] = bad
            out = f(x, est.covariance.ravel(), z.ravel(), pos.ravel(), par)
            finite = all(np.isfinite(np.array(v)).all() for v in out[:5])
            assert float(out[6]) == float(finite), (i, bad)
            if not np.isfinite(bad):
                assert float(out[6]) == 0.0, (i, bad)


def test_only_planar_runs_with_the_sensors_of_eq_6_take_the_compiled_step():
    raw = close_range_raw(2)
    assert compiled_step.applies(Scenario.from_dict(raw))
    raw["three_d"] = {"initial_altitude": [500.0, 500.0]}
    assert not compiled_step.applies(Scenario.from_dict(raw))
    with pytest.raises(TypeError, match="SensorModel"):
        eif_step_function((object(),), True)


def test_the_structure_key_changes_with_the_team_the_sensor_kinds_and_the_gate():
    base = Scenario.from_dict(close_range_raw(2))
    keys = {repr(compiled_step.structure(s)) for s in (
        base, Scenario.from_dict(close_range_raw(3)), Scenario.from_dict(mixed_raw()),
        Scenario.from_dict(mixed_raw(gating=False)))}
    assert len(keys) == 4
    # parameters are not structure: a different noise level reuses the functions
    other = close_range_raw(2)
    other["sensor"]["sigma_range"] = 5.0
    assert compiled_step.structure(Scenario.from_dict(other)) == compiled_step.structure(base)
    assert compiled_step.step_functions(Scenario.from_dict(other)) is compiled_step.step_functions(base)


def test_the_step_compiles_once_per_structure_and_a_later_process_loads_the_library(tmp_path, monkeypatch, caplog):
    """With compiled code on: one line while it compiles, a library in the cache, a second
    construction (a new process, here: emptied in-process caches) that loads it without compiling,
    and a run identical to the one on CasADi's virtual machine."""
    import logging

    from uavtrack.core import compile_cache as codegen

    if codegen.find_compiler() is None:
        pytest.skip("no C compiler on this machine")
    scenario = Scenario.from_dict(mixed_raw(duration=40.0))
    vm = fly(scenario, "cruise", True)                              # UAVTRACK_CODEGEN=0 in the tests
    monkeypatch.setenv("UAVTRACK_CACHE", str(tmp_path))
    monkeypatch.setenv("UAVTRACK_CODEGEN", "1")
    monkeypatch.setattr(compiled_step, "_built", {})
    with caplog.at_level(logging.WARNING, logger="uavtrack.codegen"):
        compiled_step.step_functions(scenario)
    lines = [r.getMessage() for r in caplog.records]
    assert len(lines) == 1 and "compiling the plant and filter step of a 3-UAV run" in lines[0]
    (lib,) = (tmp_path / "codegen").glob("loop_*.so")
    stamp = lib.stat().st_mtime_ns
    caplog.clear()
    monkeypatch.setattr(compiled_step, "_built", {})
    monkeypatch.setattr(codegen, "_loaded", {})
    with caplog.at_level(logging.WARNING, logger="uavtrack.codegen"):
        functions = compiled_step.step_functions(scenario)
        run = fly(scenario, "cruise", True)
    assert not caplog.records and lib.stat().st_mtime_ns == stamp
    assert all(f.class_name() == "External" for f in functions.values())
    for key in ("uav_state", "target_state", "measurement", "measurement_status", "target_estimate",
                "target_covariance", "entropy"):
        np.testing.assert_array_equal(run[key], vm[key], err_msg=key)
