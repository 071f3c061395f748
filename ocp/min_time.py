"""The geometry's kinematic optimum: the least time a team needs to open its lines of sight.

The NMPC of eq. (19)-(20) first turns the UAVs until their lines of sight to the ship have the
geometry that maximises the fused information, then holds it. How fast can eq. (1)-(3) get there
at all? This module answers it with an optimal-control problem of its own, independent of the
NMPC and of the filter.

**The geometry measure.** Seen from the target, UAV ``i`` lies at bearing ``theta_i``. The
position information of a range-bearing (or range-only) UAV is ``a u u^T + b w w^T`` (eq. 9), with
``u`` the unit line of sight, ``w`` its normal and ``a > b`` at long range. For equal ranges the sum
over the team has the largest determinant (smallest entropy, eq. 17) when the *resultant*

    R = | (1/m) sum_i exp(2 j theta_i) |          (0 <= R <= 1)

vanishes, the sum running over the ``m`` lines of sight (the UAVs and optional fixed ``anchors``,
bearings of lines of sight that do not move, e.g. a ground station). For two UAVs ``R = |cos D|``
with ``D`` the angle between their lines of sight (the angle ``uavtrack report`` and the paper
show), so the *equivalent separation* ``phi = arccos(R)`` (deg, in [0, 90]) is exactly the
two-UAV line-of-sight angle folded into [0, 90] deg. For more UAVs ``phi = 90`` deg holds for
every optimal geometry the paper shows: 60/120 deg for three, two pairs 90 deg apart for four,
the 2-2-1 pattern for five. "The geometry is reached to ``phi_goal``" means ``phi >= phi_goal``,
i.e. ``R <= cos(phi_goal)``.

**The problem.** For a number of steps ``K`` the NLP (direct multiple shooting on the plant's
own Euler step, eq. 3, with the commands bounded by eq. 2 and the lags of eq. 1) minimises
``R^2`` at step ``K`` against the target's track, which is known in advance (a constant-velocity
track, or a recorded one). ``K`` steps suffice when the minimum is ``<= cos^2(phi_goal)``. The
least ``K`` is found by bracketing and bisection on ``K``; every solve starts from the best
plan found so far (resampled to ``K`` steps), the first from the best turn-then-straight
manoeuvre (:func:`heading_search`), which is flyable and so bounds the least time from above.

IPOPT is a local solver: the answer is the least time found, an upper bound on the true optimum
that the tests tie to a hand-computed one on a one-UAV case (``tests/ocp/test_min_time.py``).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np

from ..core.errors import ConfigError
from ..estimation.geometry import wrap_angle
from .uav_model import NX, UAVParams, euler_step

__all__ = ["SAMPLED_PEAK_DEG", "reach_threshold_deg", "geometry_resultant", "equivalent_separation_deg", "time_to_separation", "MinTimeResult",
           "MinTimeGeometry", "constant_velocity_track", "fly_headings", "heading_search"]


SAMPLED_PEAK_DEG = 0.01
"""deg: phi never exceeds 90 deg and touches it only at an instant between samples, so a goal of
``g`` deg counts as reached at ``phi >= min(g, 90 - SAMPLED_PEAK_DEG)``."""


def reach_threshold_deg(goal_deg: float) -> float:
    """The separation (deg) at which a goal of ``goal_deg`` counts as reached (see :data:`SAMPLED_PEAK_DEG`)."""
    return min(float(goal_deg), 90.0 - SAMPLED_PEAK_DEG)


def geometry_resultant(uav_xy, target_xy, anchors_rad=()) -> np.ndarray:
    """R = |mean exp(2j theta)| over the lines of sight (see the module docstring).

    uav_xy (..., n, 2) m, target_xy (..., 2) m, anchors_rad: fixed bearings (rad) seen from the
    target. Returns (...). R = 0: the information-optimal geometry; R = 1: all lines of sight on one line.
    """
    d = np.asarray(uav_xy, dtype=float) - np.asarray(target_xy, dtype=float)[..., None, :]
    theta = np.arctan2(d[..., 1], d[..., 0])
    z = np.sum(np.exp(2j * theta), axis=-1)
    anchors = np.asarray(anchors_rad, dtype=float)
    z = z + np.sum(np.exp(2j * anchors))
    return np.abs(z) / (theta.shape[-1] + anchors.size)


def equivalent_separation_deg(uav_xy, target_xy, anchors_rad=()) -> np.ndarray:
    """phi = arccos(R) in degrees, [0, 90]: for two UAVs the angle between their lines of sight
    folded into [0, 90] deg. Shapes as :func:`geometry_resultant`."""
    return np.degrees(np.arccos(np.clip(geometry_resultant(uav_xy, target_xy, anchors_rad), 0.0, 1.0)))


def time_to_separation(t: np.ndarray, uav_xy: np.ndarray, target_xy: np.ndarray, goal_deg: float,
                       anchors_rad=()) -> float | None:
    """The first time in ``t`` (K+1,) s at which :func:`equivalent_separation_deg` of ``uav_xy``
    (K+1, n, 2) against ``target_xy`` (K+1, 2) reaches ``goal_deg`` (:func:`reach_threshold_deg`); None if never."""
    phi = equivalent_separation_deg(uav_xy, target_xy, anchors_rad)
    hit = np.flatnonzero(phi >= reach_threshold_deg(goal_deg) - 1e-9)
    return float(np.asarray(t)[hit[0]]) if hit.size else None


def constant_velocity_track(target_state: np.ndarray, Ts: float, steps: int) -> np.ndarray:
    """(steps + 1, 2) positions (m) of a target ``[x, vx, y, vy]`` that keeps its velocity (eq. 4 without noise)."""
    x, vx, y, vy = (float(v) for v in np.asarray(target_state, dtype=float))
    k = np.arange(steps + 1) * Ts
    return np.stack([x + vx * k, y + vy * k], axis=1)


def _check_goal(goal_deg: float) -> float:
    if not (isinstance(goal_deg, (int, float)) and math.isfinite(goal_deg) and 0.0 < goal_deg <= 90.0):
        raise ConfigError(f"goal = {goal_deg!r} deg: the equivalent line-of-sight separation to reach must be "
                          f"a number in (0, 90] deg")
    return float(goal_deg)


def fly_headings(x0: np.ndarray, headings: np.ndarray, params: tuple[UAVParams, ...], Ts: float,
                 steps: int) -> tuple[np.ndarray, np.ndarray]:
    """Turn every UAV at full yaw rate toward a fixed heading (rad, (n,)), then hold it, at top speed
    (eq. 1-3; the yaw-rate command is the heading error per Ts, clipped to eq. 2).

    Returns states (steps+1, n, 5) and commands (steps, n, 2): a flyable manoeuvre, so the step at
    which it reaches a goal bounds the least time from above.
    """
    x0 = np.asarray(x0, dtype=float)
    lo = np.array([p.control_lower for p in params])
    hi = np.array([p.control_upper for p in params])
    tv = np.array([p.tau_v for p in params])
    tw = np.array([p.tau_w for p in params])
    X = np.empty((steps + 1,) + x0.shape)
    U = np.empty((steps, x0.shape[0], 2))
    X[0] = x0
    for k in range(steps):
        # heading after the next step is psi + Ts * omega_next: aim the rate command at the residual error
        err = wrap_angle(headings - X[k, :, 2] - Ts * X[k, :, 4])
        U[k] = np.clip(np.stack([hi[:, 0], err / Ts], axis=1), lo, hi)
        X[k + 1] = euler_step(X[k], U[k], Ts, tv, tw)
    return X, U


def heading_search(x0: np.ndarray, target_track: np.ndarray, params: tuple[UAVParams, ...], Ts: float,
                   goal_deg: float, anchors_rad=(), grid: int = 24, rng_seed: int = 0,
                   start: np.ndarray | None = None) -> tuple[int | None, np.ndarray]:
    """The best manoeuvre of the family :func:`fly_headings` (one turn, then a straight leg per UAV).

    Headings are searched first on straight lines flown from t = 0 (random picks on a ``grid``-point
    circle, then coordinate refinement), then refined on the flown manoeuvre. Returns the first step
    at which the flown manoeuvre reaches the goal on ``target_track`` (K+1, 2) (None if it does not
    within the track) and the headings (n,) rad. With ``start`` (n,) rad, only the refinement on
    the flown manoeuvre runs, from those headings (a re-plan).
    """
    x0 = np.asarray(x0, dtype=float)
    n = x0.shape[0]
    K = target_track.shape[0] - 1
    vmax = np.array([p.control_upper[0] for p in params])
    cos_goal = math.cos(math.radians(reach_threshold_deg(goal_deg)))
    t = np.arange(K + 1) * Ts

    def first(R: np.ndarray) -> float:
        # the crossing step, interpolated between samples (a slope for the search); if never: K + 1 + the miss
        hit = np.flatnonzero(R <= cos_goal)
        if not hit.size:
            return K + 1.0 + float(np.min(R) - cos_goal)
        k = int(hit[0])
        if k == 0:
            return 0.0
        return k - 1 + float((R[k - 1] - cos_goal) / max(R[k - 1] - R[k], 1e-300))

    def straight(h: np.ndarray) -> float:
        xy = x0[None, :, :2] + (t[:, None, None] * vmax[None, :, None]) * np.stack([np.cos(h), np.sin(h)], 1)[None]
        return first(geometry_resultant(xy, target_track, anchors_rad))

    def flown(h: np.ndarray) -> float:
        X, _ = fly_headings(x0, h, params, Ts, K)
        return first(geometry_resultant(X[:, :, :2], target_track, anchors_rad))

    def refine(h: np.ndarray, cost, step: float, smallest: float) -> tuple[np.ndarray, float]:
        best_h, best_k = h.copy(), cost(h)
        while step > smallest:
            improved = False
            for i in range(n):
                for s in (-step, step):
                    trial = best_h.copy()
                    trial[i] += s
                    k = cost(trial)
                    if k < best_k:
                        best_h, best_k, improved = trial, k, True
            if not improved:
                step /= 2.0
        return best_h, best_k

    if start is not None:
        h, k = refine(np.asarray(start, dtype=float), flown, math.radians(4.0), math.radians(0.02))
        return (int(math.ceil(k)) if k <= K else None), wrap_angle(h)
    rng = np.random.default_rng(rng_seed)
    angles = np.linspace(-np.pi, np.pi, grid, endpoint=False)
    starts = [rng.choice(angles, size=n) for _ in range(64 * n)]
    h0 = min(starts, key=straight)
    h1, _ = refine(h0, straight, 2 * np.pi / grid, math.radians(0.05))
    h2, k2 = refine(h1, flown, math.radians(2.0), math.radians(0.01))
    return (int(math.ceil(k2)) if k2 <= K else None), wrap_angle(h2)


@dataclass(frozen=True)
class MinTimeResult:
    """The least time found to reach the goal geometry.

    steps : K, the number of sample times (None: not reachable within ``max_steps``).
    time_s : K * Ts (s).
    goal_deg : the equivalent separation reached (deg).
    states (K+1, n, 5), controls (K, n, 2) : the manoeuvre (eq. 1-3); empty if not reachable.
    separation_deg : phi at step K of the manoeuvre, replayed through the plant's step.
    turn_then_straight_steps : the first step at which the best one-turn manoeuvre
        (:func:`heading_search`) reaches the goal, the bound the search starts from (None: never).
    solves, solve_time : NLP solves of the bisection and their total wall time (s).
    history : (K, min R^2, success) of every solve.
    """

    steps: int | None
    time_s: float | None
    goal_deg: float
    states: np.ndarray
    controls: np.ndarray
    separation_deg: float | None
    solves: int
    solve_time: float
    history: tuple = field(default=())
    turn_then_straight_steps: int | None = None


class MinTimeGeometry:
    """Least time for a team to reach an equivalent line-of-sight separation (module docstring).

    Parameters
    ----------
    params : per-UAV performance (eq. 1-2), n entries.
    Ts : the plant's sample time (s), the step of eq. (3).
    anchors_rad : fixed bearings (rad, seen from the target) that count as extra lines of sight.
    max_iter : IPOPT iterations per solve.
    """

    def __init__(self, params, Ts: float, anchors_rad=(), max_iter: int = 500):
        self.params = tuple(params)
        if not self.params:
            raise ConfigError("the minimum-time geometry problem needs at least one UAV")
        if not (math.isfinite(Ts) and Ts > 0):
            raise ConfigError(f"Ts = {Ts!r} s: must be a finite number > 0")
        self.n, self.Ts = len(self.params), float(Ts)
        self.anchors = np.asarray(anchors_rad, dtype=float).ravel()
        if self.n + self.anchors.size < 2:
            raise ConfigError("one UAV has no geometry: give a second UAV or an anchor bearing (anchors_rad)")
        self.max_iter = int(max_iter)
        self._solvers: dict[int, tuple] = {}

    # ------------------------------------------------------------------ NLP
    def _solver(self, K: int):
        if K in self._solvers:
            return self._solvers[K]
        n, Ts = self.n, self.Ts
        X = ca.SX.sym("X", NX * n, K + 1)
        U = ca.SX.sym("U", 2 * n, K)
        x0 = ca.SX.sym("x0", NX * n)
        target = ca.SX.sym("pT", 2)        # the target's position at step K
        g = [X[:, 0] - x0]
        for i, p in enumerate(self.params):
            rows = slice(NX * i, NX * (i + 1))
            cols = slice(2 * i, 2 * i + 2)
            # eq. (3), the plant's own step (uav_model.euler_step), at every sample
            g.extend(X[rows, k + 1] - euler_step(X[rows, k], U[cols, k], Ts, p.tau_v, p.tau_w) for k in range(K))
        c2: Any = float(np.sum(np.cos(2 * self.anchors)))      # CasADi expressions from the first UAV on
        s2: Any = float(np.sum(np.sin(2 * self.anchors)))
        for i in range(n):
            dx, dy = X[NX * i, K] - target[0], X[NX * i + 1, K] - target[1]
            r2 = dx * dx + dy * dy
            c2 = c2 + (dx * dx - dy * dy) / r2
            s2 = s2 + 2 * dx * dy / r2
        m = float(n + self.anchors.size)
        R2 = (c2 * c2 + s2 * s2) / (m * m)
        w = ca.veccat(X, U)
        nlp: dict[str, Any] = {"x": w, "p": ca.vertcat(x0, target), "f": R2, "g": ca.vertcat(*g)}
        opts: dict[str, Any] = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes",
                                "ipopt.max_iter": self.max_iter,
                "ipopt.tol": 1e-10, "ipopt.acceptable_tol": 1e-8}
        solver = ca.nlpsol(f"min_time_{K}", "ipopt", nlp, opts)
        lo = np.array([p.control_lower for p in self.params]).ravel()
        hi = np.array([p.control_upper for p in self.params]).ravel()
        lbw = np.concatenate([np.full(NX * n * (K + 1), -np.inf), np.tile(lo, K)])
        ubw = np.concatenate([np.full(NX * n * (K + 1), np.inf), np.tile(hi, K)])
        ng = NX * n * (K + 1)
        entry = (solver, lbw, ubw, np.zeros(ng))
        self._solvers = {K: entry}                       # keep one: bisection rarely revisits a K
        return entry

    def _solve(self, K: int, x0: np.ndarray, target_K: np.ndarray, guess_U: np.ndarray
               ) -> tuple[float, np.ndarray, np.ndarray, bool]:
        """min R^2 at step K from the commands ``guess_U`` (K, n, 2) (states by replay)."""
        solver, lbw, ubw, zeros = self._solver(K)
        Xg = self._replay(x0, guess_U)
        w0 = np.concatenate([Xg.reshape(K + 1, -1).T.ravel(order="F"), guess_U.reshape(K, -1).T.ravel(order="F")])
        sol = solver(x0=w0, lbx=lbw, ubx=ubw, lbg=zeros, ubg=zeros,
                     p=np.concatenate([x0.ravel(), target_K]))
        ok = bool(solver.stats().get("success", False))
        w = np.array(sol["x"]).ravel()
        nXw = NX * self.n * (K + 1)
        U = w[nXw:].reshape(K, 2 * self.n).reshape(K, self.n, 2)
        lo = np.array([p.control_lower for p in self.params])
        hi = np.array([p.control_upper for p in self.params])
        U = np.clip(U, lo, hi)
        X = self._replay(x0, U)                          # the plant's own step: the answer is flyable
        R = float(geometry_resultant(X[K, :, :2], target_K, self.anchors))
        return R * R, X, U, ok

    def _replay(self, x0: np.ndarray, U: np.ndarray) -> np.ndarray:
        """States (K+1, n, 5) of the plant's step (eq. 3) under commands U (K, n, 2)."""
        tv = np.array([p.tau_v for p in self.params])
        tw = np.array([p.tau_w for p in self.params])
        X = np.empty((U.shape[0] + 1, self.n, NX))
        X[0] = x0
        for k in range(U.shape[0]):
            X[k + 1] = euler_step(X[k], U[k], self.Ts, tv, tw)
        return X

    # ------------------------------------------------------------------ search
    def solve(self, x0: np.ndarray, target_track: np.ndarray, goal_deg: float,
              max_steps: int | None = None) -> MinTimeResult:
        """Least K (and the manoeuvre) with phi >= ``goal_deg`` at step K.

        x0 : (n, 5) initial UAV states. target_track : (M+1, 2) target positions (m) at the sample
        times; the search is limited to ``max_steps`` (default M) steps.
        """
        goal = _check_goal(goal_deg)
        x0 = np.asarray(x0, dtype=float).reshape(self.n, NX)
        track = np.asarray(target_track, dtype=float)
        M = track.shape[0] - 1 if max_steps is None else min(int(max_steps), track.shape[0] - 1)
        c2 = math.cos(math.radians(reach_threshold_deg(goal))) ** 2
        t0 = time.perf_counter()
        history: list[tuple[int, float, bool]] = []
        R0 = float(geometry_resultant(x0[:, :2], track[0], self.anchors))
        if R0 * R0 <= c2:
            return MinTimeResult(0, 0.0, goal, x0[None].copy(), np.empty((0, self.n, 2)),
                                 float(np.degrees(np.arccos(min(R0, 1.0)))), 0, 0.0, ())
        k_guess, headings = heading_search(x0, track[: M + 1], self.params, self.Ts, goal, self.anchors)
        X_lead, U_lead = fly_headings(x0, headings, self.params, self.Ts, M)
        best: dict[str, Any] = {}
        if k_guess is not None:                        # flyable, so an upper bound to start from
            best.update(K=k_guess, X=X_lead[: k_guess + 1], U=U_lead[:k_guess])

        def guess(K: int) -> np.ndarray:
            U = best["U"] if "U" in best else U_lead
            if U.shape[0] >= K:
                return U[:K]                          # the best plan cut short keeps its turns
            return np.concatenate([U, np.repeat(U[-1:], K - U.shape[0], axis=0)])

        def feasible(K: int) -> bool:
            R2, X, U, ok = self._solve(K, x0, track[K], guess(K))
            history.append((K, R2, ok))
            reached = R2 <= c2
            if reached and ("K" not in best or K < best["K"]):
                best.update(K=K, X=X, U=U)
            return reached

        if "K" not in best and not feasible(M):
            return MinTimeResult(None, None, goal, np.empty((0, self.n, NX)), np.empty((0, self.n, 2)), None,
                                 len(history), time.perf_counter() - t0, tuple(history), None)
        hi, lo, d = int(best["K"]), 0, 1
        while hi - d > 0:                              # walk down in doubling steps to a K that fails
            if feasible(hi - d):
                hi, d = hi - d, 2 * d
            else:
                lo = hi - d
                break
        while hi - lo > 1:
            mid = (lo + hi) // 2
            if feasible(mid):
                hi = mid
            else:
                lo = mid
        K = int(best["K"])
        X, U = best["X"], best["U"]
        phi = float(equivalent_separation_deg(X[K, :, :2], track[K], self.anchors))
        return MinTimeResult(K, K * self.Ts, goal, X, U, phi, len(history), time.perf_counter() - t0,
                             tuple(history), k_guess)
