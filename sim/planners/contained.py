"""A plug-in controller, contained: whatever its ``compute`` does, the closed loop flies on.

The registry wraps every controller that does not come with the toolkit in a
:class:`ContainedController`. At each step it calls the plug-in and checks what it returns:

* the call raises, or does not return ``(commands, ControlStats)``, or the commands are not a
  real, finite ``(n, nu)`` array of numbers (a string, ``None``, a complex array): the step flies
  cruise ``[v0, 0]`` (and a climb rate of 0 with an altitude channel), the documented fallback, and is recorded ``success = False``,
  ``fallback = True``, status ``invalid_command: <why>``;
* a command outside the bounds (eq. (2), and ``|u_h| <= climb_max``; beyond a tolerance of 1e-9 of the range): the step
  flies the command clipped to the bounds, as the plant would saturate it, and is recorded
  ``success = False``, ``fallback = True``, status ``bound_violation: <which>``;
* :data:`GIVE_UP_AFTER` such steps in a row: :class:`ControllerGaveUp`, which ends the run as
  aborted; the steps flown before are kept.

An interrupt (SIGINT, SIGTERM) is never contained.
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np

from ...ocp.protocol import ControlStats

GIVE_UP_AFTER = 20
"""Failed calls in a row after which the run is aborted (10 s at the paper's Ts = 0.5 s)."""
BOUND_TOLERANCE = 1e-9
"""Relative to the command range: a command this far outside the bounds is still inside."""


class ControllerGaveUp(RuntimeError):
    """The plug-in failed :data:`GIVE_UP_AFTER` calls in a row; ``str(err)`` is one line."""


class ContainedController:
    """``inner`` with every step checked (see the module docstring).

    lower, upper : (n, nu) command bounds (eq. (2) for the planar unicycle); cruise : (n, nu) the
    commands flown in place of an invalid one; names : the nu command names, for the messages.
    """

    def __init__(self, inner: Any, lower: np.ndarray, upper: np.ndarray, cruise: np.ndarray,
                 names: tuple[str, ...] = ("u_v", "u_omega")):
        self.inner = inner
        self._names = tuple(names)
        self._lower, self._upper = np.asarray(lower, dtype=float), np.asarray(upper, dtype=float)
        self._cruise = np.asarray(cruise, dtype=float)
        self._tol = BOUND_TOLERANCE * np.maximum(self._upper - self._lower, 1.0)
        self._failed_in_a_row = 0

    @property
    def name(self) -> str:
        return getattr(self.inner, "name", "?")

    def __getattr__(self, item: str):          # prepare, plans_altitude, ... of the plug-in
        if item == "inner":
            raise AttributeError(item)
        return getattr(self.inner, item)

    def reset(self) -> None:
        self._failed_in_a_row = 0
        self.inner.reset()

    def describe(self) -> dict[str, Any]:
        return self.inner.describe()

    def compute(self, t: float, uav_state: np.ndarray, target_mean: np.ndarray,
                target_information: np.ndarray) -> tuple[np.ndarray, ControlStats]:
        try:
            answer = self.inner.compute(t, uav_state, target_mean, target_information)
        except Exception as err:               # a plug-in's bug; KeyboardInterrupt passes
            text = str(err).strip().splitlines()
            return self._fallback(t, f"raised {type(err).__name__}" + (f": {text[0]}" if text else ""))
        if not (isinstance(answer, tuple) and len(answer) == 2):
            return self._fallback(t, f"returned {type(answer).__name__}, not (commands, ControlStats)")
        command, stats = answer
        if not isinstance(stats, ControlStats):
            return self._fallback(t, f"returned stats of type {type(stats).__name__}, not ControlStats")
        why = _stats_problem(stats) or _command_problem(command, self._cruise.shape)
        if why:
            return self._fallback(t, why, stats)
        u = np.asarray(command, dtype=float)
        low, high = u < self._lower - self._tol, u > self._upper + self._tol
        if np.any(low) or np.any(high):
            i, j = np.argwhere(low | high)[0]
            which = self._names[j] if j < len(self._names) else f"u[{j}]"
            word = "below" if low[i, j] else "above"
            bound = self._lower[i, j] if low[i, j] else self._upper[i, j]
            reason = f"bound_violation: UAV {i + 1} {which} = {u[i, j]:.6g} {word} {bound:.6g}"
            return self._count(t, np.clip(u, self._lower, self._upper), _failed(stats, reason))
        self._failed_in_a_row = 0
        return u, stats

    def _fallback(self, t: float, why: str, stats: ControlStats | None = None):
        return self._count(t, self._cruise.copy(), _failed(stats, f"invalid_command: {why}"))

    def _count(self, t: float, command: np.ndarray, stats: ControlStats):
        self._failed_in_a_row += 1
        if self._failed_in_a_row >= GIVE_UP_AFTER:
            raise ControllerGaveUp(f"controller {self.name!r} failed {self._failed_in_a_row} steps in a row "
                                   f"(the last at t = {t:g} s: {stats.status}); the run was stopped")
        return command, stats


def _stats_problem(stats: ControlStats) -> str | None:
    """Why ``stats`` cannot be recorded (a status that is no text, a non-numeric field), or None."""
    numbers = (stats.solve_time, stats.objective, *stats.extra.values()) if isinstance(stats.extra, dict) else ()
    if not isinstance(stats.extra, dict) or not isinstance(stats.status, str) \
            or not isinstance(stats.iterations, (int, np.integer)) or isinstance(stats.iterations, bool) \
            or not all(isinstance(v, (int, float, np.number)) and not isinstance(v, bool) for v in numbers) \
            or any(isinstance(v, complex) for v in numbers):
        return "returned ControlStats whose fields are not numbers and a status text"
    return None


def _command_problem(command: Any, shape: tuple[int, int]) -> str | None:
    """Why ``command`` is not a real, finite array of ``shape`` numbers, or None."""
    if isinstance(command, (str, bytes)) or command is None:
        return f"the command is {type(command).__name__}, not an array of numbers"
    try:
        a = np.asarray(command)
    except Exception:
        return f"the command ({type(command).__name__}) is not an array of numbers"
    if np.iscomplexobj(a):
        return "the command is complex"
    if a.dtype.kind not in "biuf" or a.dtype.kind == "b":
        return f"the command has dtype {a.dtype}, not numbers"
    if a.shape != shape:
        return f"the command has shape {a.shape}; expected {shape}"
    if not np.all(np.isfinite(a.astype(float))):
        return "the command is not finite"
    return None


def _failed(stats: ControlStats | None, status: str) -> ControlStats:
    if stats is None or _stats_problem(stats):
        return ControlStats(status=status[:120], success=False, fallback=True, objective=math.nan)
    return ControlStats(solve_time=float(stats.solve_time), iterations=int(stats.iterations), status=status[:120],
                        success=False, fallback=True, objective=math.nan, extra=dict(stats.extra))
