"""The 3-D information NMPC as one CasADi NLP for ipopt (single shooting on the shared models).

Decision variables: every UAV's normalized commands ``u_hat in [-1, 1]^3`` per stage (speed,
yaw rate, climb rate; ``u = centre + half * u_hat``), N stages of ``stage_span`` samples each.
The prediction is the planar problem's (:mod:`ocp.problem`), with

* the UAVs stepped by the 3-D model of :mod:`ocp.uav_model_3d` (eq. 3 plus the altitude lag);
* each UAV's predicted information the slant sensor's (:meth:`SlantSensor.planning_information`)
  at its predicted position and altitude, times the smooth radar-horizon weight;
* the covariance step and stage cost of the shared scaled stage model
  (:class:`~uavtrack.ocp.backends.casadi.stage_model.ScaledModel`: eq. 7, 9, 12, 17-19).

Constraints: the predicted altitude of every UAV stays in ``[h_min, h_max]`` from the second
predicted sample on (the first is fixed by the current state). The objective is the planar
problem's normalized ``Phi = (J - J_hold) / sigma + rho * sum ||W (u_m - u_{m-1})||^2``, with the
probe spread taken over the planar probes and, when altitude is planned, the climb at either bound.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import casadi as ca
import numpy as np

from ....estimation.target_model import POSITION_INDEX
from .stage_model import SYM_INDEX, ScaledModel, ScaledTarget, _sym_entries, sym_to_vec
from ...problem import TrackingProblem
from ...uav_model_3d import NU3, NX3, AltitudeParams, euler_step_3d

IPOPT_OPTIONS = {"ipopt.print_level": 0, "ipopt.sb": "yes", "print_time": False, "ipopt.tol": 1e-8,
                 "ipopt.max_iter": 200, "ipopt.mu_strategy": "adaptive"}


@dataclass
class Solution3D:
    """One solve: the plan (N, n, 3) in physical units, its predicted altitudes (N * span, n), stats."""

    plan: np.ndarray
    altitude: np.ndarray
    objective: float
    success: bool
    status: str
    iterations: int
    solve_time: float
    J_hold: float
    sigma: float


class ThreeDTranscription:
    """The NLP of one 3-D problem, built once; :meth:`solve` per instance.

    problem : the planar :class:`TrackingProblem` (sample time, UAVs, sensors, target model, [nmpc]).
    sensors : one :class:`~uavtrack.estimation.slant_sensor.SlantSensor` per UAV.
    altitude : the altitude channel (climb bound, lag, band).
    plan_altitude : False fixes every climb command at 0 (the same NMPC at constant altitude).
    visibility_width : m, width of the smooth horizon weight.
    """

    def __init__(self, problem: TrackingProblem, sensors, altitude: AltitudeParams, *,
                 plan_altitude: bool = True, visibility_width: float = 2000.0, ipopt_options: dict | None = None):
        self.problem = problem
        self.sensors = tuple(sensors)
        self.altitude = altitude
        self.plan_altitude = bool(plan_altitude)
        self.width = float(visibility_width)
        n, N, span = problem.n_uavs, problem.horizon, problem.stage_span
        self.n, self.N, self.span = n, N, span
        lo, hi = problem.control_lower, problem.control_upper
        self.centre = np.column_stack([0.5 * (lo + hi), np.zeros(n)])                         # (n, 3)
        self.half = np.column_stack([0.5 * (hi - lo), np.full(n, altitude.climb_max)])      # (n, 3)
        self._model = ScaledModel(problem)
        self._build(ipopt_options or {})

    # ------------------------------------------------------------------ build
    def _build(self, extra_options: dict) -> None:
        p, n, N, span = self.problem, self.n, self.N, self.span
        nv = N * n * NU3
        U = ca.SX.sym("u_hat", nv)
        X0 = ca.SX.sym("x0", n * NX3)
        M0 = ca.SX.sym("m0", 4)
        D = ca.SX.sym("d", 4)
        P0 = ca.SX.sym("P0", len(SYM_INDEX))
        Jh = ca.SX.sym("J_hold")
        inv_sigma = ca.SX.sym("inv_sigma")
        Uprev = ca.SX.sym("u_prev", n * NU3)
        params = ca.vertcat(X0, M0, D, P0, Jh, inv_sigma, Uprev)

        d = [D[i] for i in range(4)]
        target = ScaledTarget.build(p, d)
        F = p.target_model.F
        Pt = _sym_entries(P0)
        m = M0
        x = [X0[i * NX3:(i + 1) * NX3] for i in range(n)]
        J = 0
        heights = []
        a, b = POSITION_INDEX
        for s in range(N):
            u = [self._physical(U, s, i) for i in range(n)]
            for _ in range(span):
                x = [euler_step_3d(x[i], u[i], p.Ts, p.uavs[i].tau_v, p.uavs[i].tau_w, self.altitude.tau_h)
                     for i in range(n)]
                m = ca.mtimes(ca.DM(F), m)
                sxx = sxy = syy = 0
                for i in range(n):
                    ixx, ixy, iyy = self.sensors[i].planning_information(m[a], m[b], x[i][0], x[i][1], x[i][5],
                                                                         self.width)
                    sxx, sxy, syy = sxx + ixx, sxy + ixy, syy + iyy
                gain = (d[0] * d[0] * sxx, d[0] * d[2] * sxy, d[2] * d[2] * syy)
                Pt = ScaledModel.cov_step(Pt, gain, target.Ft, target.Qt)
                J = J + self._model.stage_cost(Pt, target)
                heights.append(ca.vertcat(*[x[i][5] for i in range(n)]))
        # smoothing in normalized units: W divides by the bound range (2 half), u_hat by half
        smooth = 0
        prev = [(Uprev[i * NU3 + c] - self.centre[i, c]) / self.half[i, c] for i in range(n) for c in range(NU3)]
        for s in range(N):
            cur = [U[(s * n + i) * NU3 + c] for i in range(n) for c in range(NU3)]
            smooth = smooth + sum(0.25 * (cu - pr) ** 2 for cu, pr in zip(cur, prev))
            prev = cur
        phi = (J - Jh) * inv_sigma + p.settings.smoothing * smooth
        H = ca.vertcat(*heights)                      # (N * span * n,), sample-major
        g = H[n:] if H.numel() > n else ca.SX.zeros(0, 1)
        self._J = ca.Function("J3d", [U, params], [J])
        self._H = ca.Function("H3d", [U, params], [H])
        opts = {**IPOPT_OPTIONS, **extra_options}
        self._solver = ca.nlpsol("nmpc3d", "ipopt", {"x": U, "p": params, "f": phi, "g": g}, opts)
        self._ng = g.numel()
        lbx = -np.ones((N, n, NU3))
        ubx = np.ones((N, n, NU3))
        if not self.plan_altitude:
            lbx[:, :, 2] = ubx[:, :, 2] = 0.0
        self._lbx, self._ubx = lbx.ravel(), ubx.ravel()

    def _physical(self, U, s: int, i: int):
        k = (s * self.n + i) * NU3
        return ca.vertcat(*[self.centre[i, c] + self.half[i, c] * U[k + c] for c in range(NU3)])

    # ------------------------------------------------------------------ solve
    def to_hat(self, plan: np.ndarray) -> np.ndarray:
        """Physical plan (N, n, 3) -> normalized (N, n, 3)."""
        return (np.asarray(plan, dtype=float) - self.centre) / self.half

    def to_physical(self, u_hat: np.ndarray) -> np.ndarray:
        return self.centre + self.half * np.asarray(u_hat, dtype=float).reshape(self.N, self.n, NU3)

    def hold_plan(self, uav_state: np.ndarray) -> np.ndarray:
        """(N, n, 3): hold every UAV's current speed, yaw rate and climb rate (clipped to the bounds)."""
        x = np.asarray(uav_state, dtype=float)
        u = np.clip(x[:, [3, 4, 6]], self.centre - self.half, self.centre + self.half)
        if not self.plan_altitude:
            u[:, 2] = 0.0
        return np.broadcast_to(u, (self.N,) + u.shape).copy()

    def probe_plans(self, uav_state: np.ndarray) -> np.ndarray:
        """The hold plan and the probes: yaw rate, speed (and climb, if planned) of every UAV at each bound."""
        hold = self.hold_plan(uav_state)
        lo, hi = self.centre - self.half, self.centre + self.half
        channels = (1, 0, 2) if self.plan_altitude else (1, 0)
        out = [hold]
        for c in channels:
            for bound in (hi, lo):
                q = hold.copy()
                q[:, :, c] = bound[:, c]
                out.append(q)
        return np.array(out)

    def parameters(self, uav_state, target_mean, covariance, J_hold=0.0, inv_sigma=1.0) -> np.ndarray:
        x = np.asarray(uav_state, dtype=float)
        d = np.sqrt(np.diag(covariance))
        Pt = covariance / np.outer(d, d)
        return np.concatenate([x.ravel(), np.asarray(target_mean, dtype=float), d, sym_to_vec(Pt),
                               [J_hold, inv_sigma], x[:, [3, 4, 6]].ravel()])

    def objective(self, plan: np.ndarray, uav_state, target_mean, covariance) -> float:
        """J (the summed stage cost) of a physical plan (N, n, 3)."""
        return float(self._J(self.to_hat(plan).ravel(), self.parameters(uav_state, target_mean, covariance)))

    def solve(self, uav_state, target_mean, covariance, guess: np.ndarray | None = None) -> Solution3D:
        """Solve one instance: UAV states (n, 7), target mean (4,), covariance (4, 4); guess (N, n, 3) physical."""
        probes = self.probe_plans(uav_state)
        p0 = self.parameters(uav_state, target_mean, covariance)
        Js = np.array([float(self._J(self.to_hat(q).ravel(), p0)) for q in probes])
        J_hold = Js[0]
        spread = float(np.max(np.abs(Js[1:] - J_hold))) if np.all(np.isfinite(Js)) else 0.0
        sigma = max(self.problem.settings.objective_scale * spread, 1e-12 * max(1.0, abs(J_hold)))
        p = self.parameters(uav_state, target_mean, covariance, J_hold, 1.0 / sigma)
        x0 = self.to_hat(guess if guess is not None else probes[0]).ravel()
        x0 = np.clip(x0, self._lbx, self._ubx)
        lbg = np.full(self._ng, self.altitude.h_min)
        ubg = np.full(self._ng, self.altitude.h_max)
        t0 = time.perf_counter()
        sol = self._solver(x0=x0, p=p, lbx=self._lbx, ubx=self._ubx, lbg=lbg, ubg=ubg)
        wall = time.perf_counter() - t0
        st = self._solver.stats()
        u_hat = np.clip(np.asarray(sol["x"]).ravel(), self._lbx, self._ubx)
        plan = self.to_physical(u_hat)
        alt = np.asarray(self._H(u_hat, p)).reshape(self.N * self.span, self.n)
        return Solution3D(plan=plan, altitude=alt, objective=float(sol["f"]), success=bool(st.get("success", False)),
                          status=str(st.get("return_status", "")), iterations=int(st.get("iter_count", 0)),
                          solve_time=wall, J_hold=J_hold, sigma=sigma)
