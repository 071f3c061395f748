"""The checks a model's author runs: Jacobians against finite differences, numpy against CasADi.

Each returns the largest discrepancy it found and raises AssertionError past the tolerance, so a
model's own test module can call them directly::

    from uavtrack.ocp.models.checks import check_vehicle, check_target, check_sensor

    def test_my_sensor():
        check_sensor(MySensor(), ConstantVelocity(), rng=np.random.default_rng(0))

The CasADi Jacobians are what the filters and the planners use; the finite differences and the
numpy evaluation are independent of them.
"""
from __future__ import annotations

import numpy as np

from .base import SensorModel, TargetMotionModel, VehicleModel


def _central_difference(f, x: np.ndarray, step: float) -> tuple[np.ndarray, np.ndarray]:
    """Central differences of f at x, and the round-off each column can carry (the size of f
    times a few ulps, over the step): a position of 1e5 m limits what a difference can resolve."""
    x = np.asarray(x, dtype=float)
    cols, noise = [], []
    scale = float(np.max(np.abs(np.asarray(f(x), dtype=float)), initial=1.0))
    for i in range(x.size):
        h = step * max(1.0, abs(x[i]))
        e = np.zeros_like(x)
        e[i] = h
        cols.append((np.asarray(f(x + e), dtype=float) - np.asarray(f(x - e), dtype=float)) / (2 * h))
        noise.append(np.full(cols[-1].shape, 8.0 * np.finfo(float).eps * scale / h))
    return np.stack(cols, axis=-1), np.stack(noise, axis=-1)


def _compare(name: str, a: np.ndarray, b, rtol: float, atol: float) -> float:
    b, noise = b if isinstance(b, tuple) else (b, 0.0)
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    err = float(np.max(np.abs(a - b) / (atol + noise + rtol * np.abs(b)), initial=0.0))
    assert a.shape == b.shape and err <= 1.0, (f"{name}: largest discrepancy {err:.3g} of the tolerance "
                                               f"(shapes {a.shape} and {b.shape})\n{a}\n{b}")
    return err


def check_vehicle(model: VehicleModel, x: np.ndarray, u: np.ndarray, Ts: float = 0.5,
                  rtol: float = 1e-5, atol: float = 1e-7) -> float:
    """The step's A = df/dx and B = df/du against central differences, and the numpy step
    against the CasADi step, at state x (nx,) and command u (nu,)."""
    f = model.functions(Ts)
    A, B = model.jacobians(x, u, Ts)
    errs = [_compare("A", A, _central_difference(lambda z: model.step(z, u, Ts), x, 1e-5), rtol, atol),
            _compare("B", B, _central_difference(lambda z: model.step(x, z, Ts), u, 1e-5), rtol, atol),
            _compare("numpy step", model.step(np.asarray(x, float), np.asarray(u, float), Ts),
                     np.array(f["step"](x, u)).ravel(), 1e-12, 1e-12),
            _compare("numpy pose", model.pose(np.asarray(x, float)), np.array(f["pose"](x)).ravel(), 1e-12, 1e-12)]
    return max(errs)


def check_target(model: TargetMotionModel, x: np.ndarray, Ts: float = 0.5,
                 rtol: float = 1e-5, atol: float = 1e-7) -> float:
    """F = df/dx against central differences, the numpy transition against CasADi's, and Q
    symmetric positive semi-definite, at state x (nx,)."""
    f = model.functions(Ts)
    Q = model.process_noise(np.asarray(x, float), Ts)
    assert Q.shape == (model.nx, model.nx) and np.allclose(Q, Q.T) and np.min(np.linalg.eigvalsh(Q)) > -1e-15, \
        "Q must be a symmetric positive semi-definite (nx, nx) matrix"
    return max(_compare("F", model.transition_matrix(np.asarray(x, float), Ts),
                        _central_difference(lambda z: model.transition(z, Ts), x, 1e-5), rtol, atol),
               _compare("numpy transition", model.transition(np.asarray(x, float), Ts),
                        np.array(f["f"](x)).ravel(), 1e-12, 1e-12))


def check_sensor(sensor: SensorModel, target: TargetMotionModel, x: np.ndarray, pose: np.ndarray,
                 rtol: float = 1e-5, atol: float = 1e-10) -> float:
    """H = dh/dx against central differences and the numpy h against CasADi's, for a target in
    state x (nx,) seen from ``pose`` (4,); R symmetric positive definite."""
    f = sensor.functions(target)
    R = sensor.noise_covariance()
    assert R.shape == (sensor.dim, sensor.dim) and np.allclose(R, R.T) and np.min(np.linalg.eigvalsh(R)) > 0, \
        "R must be a symmetric positive definite (dim, dim) matrix"
    assert len(sensor.angles) == sensor.dim, "angles must flag every measurement component"

    def h_np(z):
        return sensor.measure(np.asarray(target.position(np.asarray(z, float))), np.asarray(pose, float))

    return max(_compare("H", np.array(f["H"](x, pose)), _central_difference(h_np, x, 1e-5), rtol, atol),
               _compare("numpy h", h_np(x), np.array(f["h"](x, pose)).ravel(), 1e-12, 1e-12))
