"""UAV kinematics, eq. (1)-(3): Jacobians, the lag's exact response, numpy/CasADi single definition."""
from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from uavtrack.ocp.uav_model import (NU, NX, UAVParams, continuous_dynamics, control_jacobian, euler_step,
                           saturate, state_jacobian)

TS, TAU_V, TAU_W = 0.5, 0.7, 0.4
H_STEP = 1e-6


def _states(seed: int = 0, count: int = 20):
    rng = np.random.default_rng(seed)
    x = np.column_stack([rng.uniform(-1e5, 1e5, count), rng.uniform(-1e5, 1e5, count),
                         rng.uniform(-np.pi, np.pi, count), rng.uniform(85, 115, count),
                         rng.uniform(-0.4, 0.4, count)])
    u = np.column_stack([rng.uniform(90, 110, count), rng.uniform(-0.35, 0.35, count)])
    return x, u


def _fd(f, x0):
    cols = []
    for j in range(len(x0)):
        e = np.zeros_like(x0)
        e[j] = H_STEP * max(1.0, abs(x0[j]))
        cols.append((f(x0 + e) - f(x0 - e)) / (2 * e[j]))
    return np.stack(cols, axis=-1)


def test_state_jacobian_matches_finite_differences_of_euler_step():
    xs, us = _states()
    for x, u in zip(xs, us):
        A = state_jacobian(x, TS, TAU_V, TAU_W)
        assert A.shape == (NX, NX)
        num = _fd(lambda s: euler_step(s, u, TS, TAU_V, TAU_W), x)
        np.testing.assert_allclose(A, num, rtol=1e-6, atol=1e-6)


def test_control_jacobian_matches_finite_differences_of_euler_step():
    xs, us = _states(seed=1)
    B = control_jacobian(TS, TAU_V, TAU_W)
    assert B.shape == (NX, NU)
    for x, u in zip(xs, us):
        num = _fd(lambda c: euler_step(x, c, TS, TAU_V, TAU_W), u)
        np.testing.assert_allclose(B, num, rtol=1e-7, atol=1e-9)


def test_state_jacobian_broadcasts_over_a_batch():
    xs, _ = _states(seed=2, count=6)
    batch = state_jacobian(xs, TS, TAU_V, TAU_W)
    assert batch.shape == (6, NX, NX)
    for i, x in enumerate(xs):
        np.testing.assert_array_equal(batch[i], state_jacobian(x, TS, TAU_V, TAU_W))


def test_lag_equal_to_sample_time_reaches_the_command_in_one_step():
    # Ts = tau: v_{k+1} = v_k + Ts (u_v - v_k) / tau = u_v, likewise omega.
    xs, us = _states(seed=3)
    nxt = euler_step(xs, us, 0.5, 0.5, 0.5)
    np.testing.assert_allclose(nxt[:, 3], us[:, 0], rtol=1e-15, atol=0)
    np.testing.assert_allclose(nxt[:, 4], us[:, 1], rtol=0, atol=1e-15)


def test_euler_step_kinematics():
    x = np.array([10.0, -5.0, np.pi / 2, 100.0, 0.1])
    nxt = euler_step(x, np.array([110.0, 0.3]), 0.5, 0.5, 1.0)
    np.testing.assert_allclose(nxt, [10.0, 45.0, np.pi / 2 + 0.05, 110.0, 0.2], atol=1e-12)


def test_casadi_evaluation_equals_numpy():
    x = ca.SX.sym("x", NX)
    u = ca.SX.sym("u", NU)
    f = ca.Function("f", [x, u], [continuous_dynamics(x, u, TAU_V, TAU_W),
                                  euler_step(x, u, TS, TAU_V, TAU_W),
                                  state_jacobian(x, TS, TAU_V, TAU_W),
                                  ca.jacobian(euler_step(x, u, TS, TAU_V, TAU_W), x),
                                  ca.jacobian(euler_step(x, u, TS, TAU_V, TAU_W), u)])
    xs, us = _states(seed=4)
    for xn, un in zip(xs, us):
        rhs, nxt, A, A_ad, B_ad = (np.array(v) for v in f(xn, un))
        np.testing.assert_allclose(rhs.ravel(), continuous_dynamics(xn, un, TAU_V, TAU_W), rtol=1e-14, atol=1e-14)
        np.testing.assert_allclose(nxt.ravel(), euler_step(xn, un, TS, TAU_V, TAU_W), rtol=1e-14, atol=1e-12)
        np.testing.assert_allclose(A, state_jacobian(xn, TS, TAU_V, TAU_W), rtol=1e-14, atol=1e-14)
        np.testing.assert_allclose(A_ad, A, rtol=1e-13, atol=1e-13)
        np.testing.assert_allclose(B_ad, control_jacobian(TS, TAU_V, TAU_W), rtol=1e-14, atol=0)


def test_saturate_clips_to_the_bounds_of_eq2():
    p = UAVParams(v0=100.0, dv_max=10.0, w_max=0.35)
    np.testing.assert_array_equal(p.control_lower, [90.0, -0.35])
    np.testing.assert_array_equal(p.control_upper, [110.0, 0.35])
    cmd = np.array([[1e300, -1e300], [-np.inf, np.inf], [95.0, 0.1], [-5.0, 2.0]])
    got = saturate(cmd, p.control_lower, p.control_upper)
    np.testing.assert_array_equal(got, [[110.0, -0.35], [90.0, 0.35], [95.0, 0.1], [90.0, 0.35]])


@pytest.mark.parametrize("kwargs", [dict(v0=0.0), dict(w_max=0.0), dict(w_max=-0.35), dict(tau_v=0.0),
                                    dict(tau_w=-0.5), dict(dv_max=100.0), dict(dv_max=np.inf)])
def test_invalid_uav_parameters_are_refused(kwargs):
    with pytest.raises(ValueError):
        UAVParams(**kwargs)
