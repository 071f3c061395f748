"""The long-range deadline problem: where should the UAVs fly so the estimate is accurate by T_f?

The receding NMPC of eq. (19)-(20) looks 4.5 s ahead. Far from the target that is myopic in a
way no solver can repair: the information a UAV gains by closing in (bearing information grows
as 1/r^2, eq. 9) is negligible over 4.5 s at 100 km, so the planner opens the angle between the
lines of sight first and approaches only slowly; in the paper's scenario the estimate levels off
near 6.2 m and never reaches 5 m (docs/deadline.md).

This module plans instead over the whole time left, ``T_h = T_f - t`` (a shrinking horizon; with a
hold time H, ``T_f + H - t``), on
a coarse model: every UAV flies ``L`` straight legs, leg ``l`` with heading ``theta_{i,l}`` and
speed ``v_{i,l}`` (decision variables; speed within eq. (2)), lasting ``d_l``. The legs lengthen
geometrically toward the deadline (:meth:`LongRangePlanner.leg_durations`): the first ones are short, so the plan
the UAVs fly now is resolved finely, the last ones long, so that a horizon of 1500 s costs only
``L`` legs. Turns are taken as instantaneous: at 100 m/s and 0.35 rad/s a UAV reverses its
heading in 9 s, within a leg. Each leg is split into ``substeps`` equal parts; over a part of
``k = d / Ts`` sample times the target covariance follows the NCV model (eq. 4-5) exactly,

    P <- F(d) P F(d)^T + Q_d,   Q_d = sum_{j<k} F^j Q F^jT   (closed form below),

and then gains ``k`` times every UAV's ``H^T R^-1 H`` (eq. 9, 12) at the part's mid-point, the
information of the ``k`` measurements taken there, fused by the Woodbury form of eq. (12) on the
position block (a 2x2 inverse). The cost is

* with a required accuracy ``a``: the sum over the parts of the smooth excess of the predicted
  variance over ``a^2`` (:func:`part_excess`), each part weighted (``part_weights``). With an
  accuracy only, every part weighs 1: the cost is smallest when the variance falls below ``a^2``
  earliest. With a deadline T and a hold time H (:func:`hold_weights`) the horizon runs to
  ``T + H``; the parts in ``[T, T + H]`` weigh 10 and those before T 0.1: the estimate must be
  accurate by T and stay so for H, and of two plans that hold, the earlier wins. In this mode a
  leg's net speed may fall to 0 (``min_speed``): a UAV that circles in place at its turn radius
  (v / omega_max, about 300 m) stands still on the coarse scale;
* (``terminal``) the position variance at the end, ``(P_xx + P_yy)(T_h) / sigma0^2`` (sigma0^2 the
  current one), alone or added to the above.

The NLP is built once (CasADi SX, IPOPT); the instance (UAV positions, the estimate, the leg
durations, a^2 and the weights) enters as parameters, so the shrinking horizon needs no rebuild.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from ..core.budget import SizeEstimate
from ..estimation.sensors import SensorModel
from ..estimation.target_model import TargetModel


def leg_parts(parts: int, legs: int) -> tuple[int, ...]:
    """How many of ``parts`` equal parts each of ``legs`` legs spans: growing about geometrically
    from 1 (the first legs short, the last long), summing to ``parts``."""
    if not (legs >= 1 and parts >= legs):
        raise ValueError(f"need 1 <= legs <= parts; got legs = {legs}, parts = {parts}")
    r = 1.0
    if legs > 1 and parts > legs:
        lo, hi = 1.0, float(parts)
        for _ in range(100):
            r = 0.5 * (lo + hi)
            if sum(r**l for l in range(legs)) < parts:
                lo = r
            else:
                hi = r
    raw = np.array([r**l for l in range(legs)])
    counts = np.maximum(1, np.floor(raw * parts / raw.sum())).astype(int)
    for i in np.argsort(-(raw * parts / raw.sum() - counts))[: parts - counts.sum()]:
        counts[i] += 1
    while counts.sum() > parts:
        counts[int(np.argmax(counts))] -= 1
    return tuple(int(c) for c in np.sort(counts))


def accumulated_noise(d, Ts: float, q: float):
    """Q_d (4, 4) of k = d / Ts NCV steps (eq. 5): ``sum_{j<k} F^j Q F^jT``, closed form, any k > 0.

    Per axis, with T = Ts: ``q T^4 (k^3/3 - k/12)``, ``q T^3 k^2 / 2``, ``q T^2 k``. Works on floats
    and CasADi symbols.
    """
    k = d / Ts
    a = q * Ts**4 * (k**3 / 3.0 - k / 12.0)
    b = q * Ts**3 * k**2 / 2.0
    c = q * Ts**2 * k
    z = 0.0 * d
    rows = [[a, b, z, z], [b, c, z, z], [z, z, a, b], [z, z, b, c]]
    return ca.vertcat(*[ca.horzcat(*r) for r in rows]) if isinstance(d, (ca.SX, ca.MX)) else np.array(rows, float)


SOFTNESS = 0.05
"""Width of the softplus of :func:`part_excess`, as a share of a^2."""


def part_excess(s2, acc2):
    """The smooth excess of a part's position variance ``s2`` over ``acc2 = a^2`` (m^2), relative to a^2:
    ``softplus((s2 - a^2) / w) * w / a^2`` with ``w = SOFTNESS a^2``; about ``(s2 - a^2) / a^2`` above
    a^2 and about 0 below it. Floats or CasADi symbols."""
    soft = SOFTNESS * acc2
    x = (s2 - acc2) / soft                              # softplus, overflow-free
    return soft * (ca.fmax(x, 0) + ca.log1p(ca.exp(-ca.fabs(x)))) / acc2


def excess_cost(part_variances, accuracy: float, weights) -> float:
    """The accuracy term of the long-range cost for predicted part variances (parts,) m^2:
    ``sum_j w_j part_excess(s2_j, a^2) / parts`` (the NLP builds the same sum on its prediction)."""
    s2 = np.asarray(part_variances, dtype=float)
    w = np.asarray(weights, dtype=float)
    return float(sum(wj * part_excess(float(v), accuracy**2) for v, wj in zip(s2, w)) / s2.size)


def hold_weights(parts: int, horizon: float, deadline_in: float, hold: float, reach_weight: float = 0.1,
                 hold_weight: float = 10.0) -> np.ndarray:
    """Weights (parts,) of the parts' excess over a^2 for "reach a by T, keep it for ``hold`` s after".

    The horizon (s) is cut into ``parts`` equal parts; the deadline lies ``deadline_in`` s ahead
    (<= 0: passed). A part inside ``[T, T + hold]`` weighs ``hold_weight``, one before T
    ``reach_weight`` (so that, of two plans that hold, the one that gets there earlier wins), one
    straddling T the mix by the share of its time on each side.
    """
    edges = np.linspace(0.0, float(horizon), int(parts) + 1)
    lo, hi = edges[:-1], edges[1:]
    T0, T1 = float(deadline_in), float(deadline_in) + float(hold)
    inside = np.clip(np.minimum(hi, T1) - np.maximum(lo, T0), 0.0, None)
    before = np.clip(np.minimum(hi, T0) - lo, 0.0, None)
    width = hi - lo
    return (hold_weight * inside + reach_weight * before) / width


def hold_fraction(t: np.ndarray, sigma: np.ndarray, accuracy: float, deadline: float, hold: float) -> float | None:
    """Share (0-1) of the samples of ``[deadline, deadline + hold]`` (s) with ``sigma <= accuracy`` (m).

    ``t`` (K+1,) s, ``sigma`` (K+1,) m. None if the run ends before ``deadline + hold``.
    """
    t, sigma = np.asarray(t, dtype=float), np.asarray(sigma, dtype=float)
    if t[-1] < deadline + hold - 1e-9:
        return None
    inside = (t >= deadline - 1e-9) & (t <= deadline + hold + 1e-9)
    return float(np.mean(sigma[inside] <= accuracy))


@dataclass(frozen=True)
class LongRangeSolution:
    """headings (L, n) rad and speeds (L, n) m/s of the legs; durations (L,) s; the cost; the
    predicted sigma_p (L*substeps + 1,) m at the parts' ends (index 0: now); ipopt's status."""

    headings: np.ndarray
    speeds: np.ndarray
    durations: np.ndarray
    cost: float
    sigma: np.ndarray
    success: bool
    status: str
    iterations: int
    solve_time: float


class LongRangePlanner:
    """The coarse deadline NLP for one team (see the module docstring).

    Parameters
    ----------
    Ts : the sample time of the measurements (s); each coarse part of d s fuses d / Ts of them.
    sensors : per-UAV sensor models (n).
    target_model : the NCV model (its q is used at every coarse step).
    speed_bounds : (n, 2) [lower, upper] speed commands (m/s), eq. (2).
    parts : equal parts of the horizon (each fuses its measurements at once).
    legs : straight legs per UAV, spanning growing numbers of parts (:func:`leg_parts`).
    max_iter : IPOPT iterations per solve.
    """

    # Measured (2 and 4 UAVs, legs 8-16, parts 32-64, fusions 4-16; exact Hessian): the graph has
    # about parts x fusions x legs x n nodes per fused part; peak memory 90 MB + 0.18 MB, the build
    # 1.6 ms and each IPOPT iteration 5 us per unit of legs x parts x fusions x n.
    _BASE_MEMORY_GB, _GB_PER_UNIT = 0.09, 0.18e-3
    _BUILD_S_PER_UNIT, _ITERATION_S_PER_UNIT = 1.6e-3, 5e-6

    @classmethod
    def size_estimate(cls, n_uavs: int, parts: int, legs: int, fusions: int, max_iter: int) -> SizeEstimate:
        """Memory and time of the build and of the first (worst-case: ``max_iter`` iterations) solve."""
        units = float(parts) * fusions * legs * n_uavs
        return SizeEstimate(memory_gb=cls._BASE_MEMORY_GB + cls._GB_PER_UNIT * units,
                            seconds=units * (cls._BUILD_S_PER_UNIT + cls._ITERATION_S_PER_UNIT * max_iter),
                            basis="legs x parts x fusions x n, and max_iter")

    def __init__(self, Ts: float, sensors: tuple[SensorModel, ...], target_model: TargetModel,
                 speed_bounds: np.ndarray, parts: int = 32, legs: int = 8, fusions: int = 4,
                 max_iter: int = 100, hessian: str = "exact"):
        self.Ts, self.sensors, self.q = float(Ts), tuple(sensors), float(target_model.q)
        self.fusions, self.hessian = int(fusions), hessian
        self.n, self.L, self.parts = len(sensors), int(legs), int(parts)
        self.leg_parts = leg_parts(self.parts, self.L)
        self.speed_bounds = np.asarray(speed_bounds, dtype=float).reshape(self.n, 2)
        self._build(max_iter)

    def leg_durations(self, horizon: float) -> np.ndarray:
        """Durations (L,) s of the legs for a horizon of ``horizon`` s."""
        return np.array(self.leg_parts, dtype=float) * (horizon / self.parts)

    def _build(self, max_iter: int) -> None:
        n, L = self.n, self.L
        th = ca.SX.sym("theta", L, n)
        sp = ca.SX.sym("v", L, n)
        p0 = ca.SX.sym("p0", n, 2)          # UAV positions (m)
        m0 = ca.SX.sym("m0", 4)             # target mean [x, vx, y, vy]
        P0 = ca.SX.sym("P0", 4, 4)          # target covariance
        horizon = ca.SX.sym("T_h")          # s
        acc2 = ca.SX.sym("a2")              # required accuracy^2 (m^2)
        w_term = ca.SX.sym("w_term")
        w_part = ca.SX.sym("w_part", self.parts)   # weight of each part's excess over a^2
        sig02 = P0[0, 0] + P0[2, 2]
        dpart = horizon / self.parts
        dsub = dpart / self.fusions
        F = ca.SX.eye(4)
        F[0, 1] = dsub
        F[2, 3] = dsub
        Qd = accumulated_noise(dsub, self.Ts, self.q)
        k = dsub / self.Ts                  # measurements per fusion
        P = P0
        pos = [p0[i, :] for i in range(n)]
        excess: Any = 0                  # a CasADi expression from the first leg on
        sig2 = [sig02]
        j = 0
        for l in range(L):
            for _ in range(self.leg_parts[l]):
                mid = (j + 0.5) * dpart
                tx, ty = m0[0] + m0[1] * mid, m0[2] + m0[3] * mid
                Ixx = Ixy = Iyy = 0
                for i, sensor in enumerate(self.sensors):
                    step = dpart * sp[l, i] * ca.horzcat(ca.cos(th[l, i]), ca.sin(th[l, i]))
                    half = pos[i] + 0.5 * step
                    pos[i] = pos[i] + step
                    a, b, c = sensor.position_information(tx, ty, half[0], half[1])
                    Ixx, Ixy, Iyy = Ixx + a, Ixy + b, Iyy + c
                for _ in range(self.fusions):
                    P = F @ P @ F.T + Qd
                    I2 = k * ca.vertcat(ca.horzcat(Ixx, Ixy), ca.horzcat(Ixy, Iyy))
                    Pe = P[:, [0, 2]]                                   # P E (4, 2)
                    A = ca.SX.eye(2) + I2 @ Pe[[0, 2], :]
                    detA = A[0, 0] * A[1, 1] - A[0, 1] * A[1, 0]
                    Ainv = ca.vertcat(ca.horzcat(A[1, 1], -A[0, 1]), ca.horzcat(-A[1, 0], A[0, 0])) / detA
                    P = P - Pe @ Ainv @ I2 @ Pe.T                       # (P^-1 + E I E^T)^-1, eq. (12)
                    P = 0.5 * (P + P.T)
                s2 = P[0, 0] + P[2, 2]
                sig2.append(s2)
                excess = excess + w_part[j] * part_excess(s2, acc2)
                j += 1
        cost = w_term * (P[0, 0] + P[2, 2]) / sig02 + excess / self.parts
        w = ca.veccat(th, sp)
        par = ca.veccat(p0, m0, P0, horizon, acc2, w_term, w_part)
        self._sig2 = ca.Function("sig2", [w, par], [ca.vertcat(*sig2)])
        opts = {"ipopt.hessian_approximation": "limited-memory" if self.hessian == "lbfgs" else "exact",
                "ipopt.print_level": 0, "print_time": False, "ipopt.max_iter": max_iter, "ipopt.sb": "yes",
                "ipopt.tol": 1e-6, "ipopt.acceptable_tol": 1e-4, "ipopt.acceptable_iter": 5}
        self._solver = ca.nlpsol("deadline_long_range", "ipopt", {"x": w, "p": par, "f": cost}, opts)
        lo, hi = self.speed_bounds[:, 0], self.speed_bounds[:, 1]
        # veccat of an (L, n) SX is column-major: theta[:, 0], theta[:, 1], ..., then v likewise
        self._lbw = np.concatenate([np.full(L * n, -np.inf), np.repeat(lo, L)])
        self._ubw = np.concatenate([np.full(L * n, np.inf), np.repeat(hi, L)])

    def solve(self, uav_pos: np.ndarray, target_mean: np.ndarray, target_cov: np.ndarray,
              horizon: float, accuracy: float | None, terminal: bool,
              guesses: list[np.ndarray], part_weights: np.ndarray | None = None,
              min_speed: np.ndarray | None = None) -> LongRangeSolution:
        """Plan from UAV positions (n, 2) m, the estimate (4,), its covariance (4, 4) over
        ``horizon`` s. ``accuracy`` (m) or None; ``terminal``: weigh the variance at the end.
        ``guesses``: initial headings (L, n) rad, each tried (speeds start at the upper bound);
        the best solution is returned. ``part_weights`` (parts,): the weight of each part's excess
        over ``accuracy^2`` (default: 1 each with an accuracy, 0 without; :func:`hold_weights`).
        ``min_speed`` (n,) m/s: the lowest net leg speed (default: the speed bound of eq. 2;
        0 lets a leg stand for circling in place)."""
        n, L = self.n, self.L
        if part_weights is None:
            part_weights = np.full(self.parts, 1.0 if accuracy else 0.0)
        part_weights = np.asarray(part_weights, dtype=float).reshape(self.parts)
        par = np.concatenate([np.asarray(uav_pos, float).ravel(order="F"), np.asarray(target_mean, float),
                              np.asarray(target_cov, float).ravel(order="F"), [float(horizon)],
                              [(accuracy or 1.0) ** 2, 1.0 if terminal else 0.0], part_weights])
        lbw = self._lbw
        if min_speed is not None:
            lbw = self._lbw.copy()
            lbw[L * n:] = np.repeat(np.asarray(min_speed, dtype=float).reshape(n), L)
        best: Any = None                 # (w, f, ok, status) of the best start
        t0 = time.perf_counter()
        iterations = 0
        for g in guesses:
            w0 = np.concatenate([np.asarray(g, float).ravel(order="F"), np.repeat(self.speed_bounds[:, 1], L)])
            sol = self._solver(x0=w0, p=par, lbx=lbw, ubx=self._ubw)
            st = self._solver.stats()
            iterations += int(st.get("iter_count", 0))
            f = float(sol["f"])
            status = str(st.get("return_status", ""))
            ok = bool(st.get("success", False)) or status in ("Solved_To_Acceptable_Level",
                                                             "Maximum_Iterations_Exceeded")
            if math.isfinite(f) and (best is None or f < best[1]):
                best = (np.array(sol["x"]).ravel(), f, ok, status)
        w, f, ok, status = best
        sig = np.sqrt(np.maximum(np.array(self._sig2(w, par)).ravel(), 0.0))
        return LongRangeSolution(headings=w[: L * n].reshape((L, n), order="F"),
                                 speeds=w[L * n:].reshape((L, n), order="F"),
                                 durations=self.leg_durations(horizon), cost=f, sigma=sig, success=ok,
                                 status=status, iterations=iterations, solve_time=time.perf_counter() - t0)
