"""The runner's watch of the plant and the filter: a diverging run stops with one clear line.

Eq. (3) steps the speed and yaw-rate lags by ``x+ = x + Ts / tau (u - x)``; with
``Ts / tau <= 1`` (the loader refuses more) that is a convex combination of the state and the
saturated command, so a UAV's speed never leaves the interval spanned by its initial speed and
the command bounds of eq. (2), and the same holds for its yaw rate. A state outside that
interval, a non-finite state, a UAV or target position beyond
:data:`~uavtrack.sim.config.limits.WATCH_POSITION`, or a non-finite filter estimate can only
mean that the numerics broke down. :class:`PlantWatch` checks this after every plant step and
every filter update (0.2 % of a cruise step, docs/reliability.md) and the runner then raises
:class:`RunAborted` with the steps flown so far, marked ``meta["aborted"]``.
"""
from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from ...core.errors import UavtrackError
from ..config.limits import WATCH_POSITION

if TYPE_CHECKING:
    from ..results.run_result import RunResult

_BIG = float(np.finfo(float).max)     # a finite bound that catches inf and NaN (NaN fails every comparison)


class RunAborted(UavtrackError, RuntimeError):
    """The run stopped because its state became non-finite or absurd.

    ``str(err)`` is one line (when and what); ``result`` holds the steps flown before it, marked
    with ``meta["aborted"]`` (None if not even one step was flown); ``step`` is the step at which
    the run stopped.
    """

    def __init__(self, reason: str, result: "RunResult | None" = None, step: int = 0) -> None:
        super().__init__(reason)
        self.reason = reason
        self.result = result
        self.step = step


class PlantWatch:
    """The envelope a scenario's plant cannot leave (see the module docstring)."""

    def __init__(self, scenario):
        x0 = scenario.initial_uav_state
        lower, upper = scenario.control_lower, scenario.control_upper
        n = x0.shape[0]
        lo = np.empty((n, 5))
        hi = np.empty((n, 5))
        lo[:, :2], hi[:, :2] = -WATCH_POSITION, WATCH_POSITION
        lo[:, 2], hi[:, 2] = -_BIG, _BIG
        for col, j in ((3, 0), (4, 1)):
            a = np.minimum(lower[:, j], x0[:, col])
            b = np.maximum(upper[:, j], x0[:, col])
            tol = 1e-9 * np.maximum(1.0, np.maximum(np.abs(a), np.abs(b)))
            lo[:, col], hi[:, col] = a - tol, b + tol
        self.lower, self.upper = lo, hi
        self._bounds = tuple(zip(lo.ravel().tolist(), hi.ravel().tolist()))
        self._target_hi = np.array([WATCH_POSITION, _BIG, WATCH_POSITION, _BIG])
        self.Ts = scenario.Ts

    def plant_ok(self, uav_state: np.ndarray, target_state: np.ndarray) -> bool:
        """True if the true state is finite and inside the envelope (the per-step check).

        Plain Python on the few numbers of a step: cheaper than numpy calls on arrays this small.
        """
        for (lo, hi), value in zip(self._bounds, uav_state.ravel().tolist()):
            if not lo <= value <= hi:
                return False
        x, vx, y, vy = target_state.tolist()
        return abs(x) <= WATCH_POSITION and abs(y) <= WATCH_POSITION and math.isfinite(vx + vy)

    @staticmethod
    def filter_ok(mean: np.ndarray, covariance: np.ndarray, entropy: float) -> bool:
        """True if the filter's estimate, covariance (its diagonal) and entropy are finite.

        A finite entropy means a finite positive-definite information matrix (its Cholesky factor
        exists), so the rest of the covariance is finite too.
        """
        a, b, c, d = mean.tolist()
        diag = covariance.item(0) + covariance.item(5) + covariance.item(10) + covariance.item(15)
        return math.isfinite(entropy + a + b + c + d + diag)

    def plant_problem(self, k: int, uav_state: np.ndarray, target_state: np.ndarray) -> str:
        """One line saying what is wrong with the plant at step ``k`` (time ``k Ts``)."""
        when = f"t = {k * self.Ts:g} s (step {k})"
        names = ("x", "y", "psi", "v", "omega")
        units = ("m", "m", "rad", "m/s", "rad/s")
        for i in range(uav_state.shape[0]):
            for j in range(5):
                value = uav_state[i, j]
                if not math.isfinite(value):
                    return f"at {when} UAV {i + 1}'s {names[j]} is {value}: the plant diverged"
                if not self.lower[i, j] <= value <= self.upper[i, j]:
                    if j < 2:
                        return (f"at {when} UAV {i + 1} is at {names[j]} = {value:.4g} m, beyond "
                                f"+-{WATCH_POSITION:g} m: the plant diverged")
                    what = {3: "speed v", 4: "yaw rate omega"}[j]
                    return (f"at {when} UAV {i + 1}'s {what} = {value:.4g} {units[j]} is outside "
                            f"[{self.lower[i, j]:.6g}, {self.upper[i, j]:.6g}] {units[j]}, which the lag of eq. (3) "
                            "cannot leave (its initial value and the bounds of eq. (2)): the plant diverged")
        for j, label in enumerate(("x", "vx", "y", "vy")):
            value = target_state[j]
            if not math.isfinite(value):
                return f"at {when} the target's {label} is {value}: the plant diverged"
            if abs(value) > self._target_hi[j]:
                return (f"at {when} the target is at {label} = {value:.4g} m, beyond +-{WATCH_POSITION:g} m: "
                        "the plant diverged")
        return f"at {when} the plant state is invalid"

    def filter_problem(self, k: int, mean: np.ndarray, covariance: np.ndarray, entropy: float,
                       error: BaseException | None = None) -> str:
        """One line saying what is wrong with the filter at step ``k``."""
        when = f"t = {k * self.Ts:g} s (step {k})"
        if error is not None:
            text = str(error).splitlines()[0] if str(error) else type(error).__name__
            return f"at {when} the filter failed ({type(error).__name__}: {text}): its estimate diverged"
        what = ("estimate" if not np.isfinite(mean).all() else
                "covariance" if not np.isfinite(covariance).all() else "entropy")
        return f"at {when} the filter's {what} is not finite: its estimate diverged"


def truncate_arrays(arrays: dict[str, np.ndarray], steps: int) -> dict[str, np.ndarray]:
    """The arrays of the first ``steps`` control steps (``steps + 1`` sample times) of a run."""
    from ..results.schema import spec_of

    out = {}
    for name, a in arrays.items():
        spec = spec_of(name)
        first = spec.dims[0] if spec is not None else "step"
        out[name] = a[:steps + 1] if first == "time" else a[:steps]
    return out
