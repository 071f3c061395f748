"""The information NMPC of eq. (19)-(20) for any vehicle, target and sensor models, solved by IPOPT.

At each sample the planner chooses every vehicle's commands for ``horizon`` stages of
``stage_span`` samples (a command is held over its stage) to minimize the summed predicted
uncertainty of the fused estimate. The prediction is written on the models' own CasADi
expressions (:mod:`uavtrack.ocp.models`):

* vehicles step with their ``step`` under the planned commands (single shooting);
* the target mean follows the filter's motion model from the current estimate, and the
  covariance its EKF prediction ``F P F^T + Q`` (eq. 7), in coordinates scaled by the current
  standard deviations;
* at every sample every vehicle's predicted measurement is fused (eq. 9, 12) in Kalman form with
  its rows weighted by the sensor's smooth ``visibility`` (a weight w multiplies its information
  ``H^T R^-1 H``): nothing is gained outside a field of view or beyond a horizon;
* a vehicle closer to the predicted target than its sensor's ``planning_floor`` is evaluated as
  if it stood on that circle, so the information stays finite when a plan flies over the ship;
* the stage cost is eq. (17)-(19): ``log det P``, ``-det Y`` or ``trace P``.

As in the paper-specific backends, IPOPT minimizes ``Phi = (J - J_hold) / sigma + rho ||W du||^2``
with ``J_hold`` the value of every vehicle holding its ``hold_control`` and ``sigma`` the
objective scale times the largest change of J among probe plans that hold one command at a
bound; the vehicles' ``path_constraints`` and state bounds hold at every predicted sample, and
``min_standoff`` / ``min_separation`` from the third predicted sample on.
"""
from __future__ import annotations

import time
from typing import Any, Sequence

import casadi as ca
import numpy as np

from ..core.errors import ConfigError
from .backends.casadi.c_stdio import silenced
from .problem import NMPCSettings
from .protocol import ControlStats

_STANDOFF_FROM = 3   # the first predicted sample a command can move (as FIRST_STEERED_SAMPLE)


METHODS: dict[str, tuple[str, dict[str, Any]]] = {
    "ipopt": ("ipopt", {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes", "ipopt.max_iter": 100,
                        "ipopt.tol": 1e-6, "ipopt.warm_start_init_point": "yes", "ipopt.mu_init": 1e-3}),
    "rti": ("sqpmethod", {"max_iter": 1, "qpsol": "qrqp", "hessian_approximation": "exact",
                          "convexify_strategy": "regularize", "convexify_margin": 1e-6, "print_time": False,
                          "print_header": False, "print_iteration": False, "print_status": False,
                          "error_on_fail": False, "qpsol_options": {"print_iter": False, "print_header": False,
                                                                     "error_on_fail": False, "max_iter": 100}}),
}
"""How each controller solves the model NLP: IPOPT to convergence, or one SQP iteration per sample
(the real-time iteration: an exact-Hessian QP, regularized where it is indefinite, solved by
qrqp in at most 100 active-set iterations, with a line search), warm-started from the shifted
last plan. The cap bounds the step's cost: uncapped, a QP with many active speed and standoff rows
took up to qrqp's default 1000 iterations."""


class ModelNMPC:
    """The planner for one team.

    vehicles, sensors : one model per vehicle; target : the filter's motion model; Ts : s;
    settings : the ``[nmpc]`` table (its ``options[method]`` are passed to the solver);
    method : ``"ipopt"`` or ``"rti"`` (:data:`METHODS`).
    """

    def __init__(self, vehicles: Sequence[Any], sensors: Sequence[Any], target: Any, Ts: float,
                 settings: NMPCSettings | None = None, method: str = "ipopt"):
        if method not in METHODS:
            raise ConfigError(f"controller {method!r} cannot fly a scenario of its own models; allowed: "
                              f"{', '.join(METHODS)}, cruise")
        self.name = method
        self.vehicles, self.sensors, self.target = tuple(vehicles), tuple(sensors), target
        self.Ts = float(Ts)
        self.settings = settings if settings is not None else NMPCSettings.model_validate({})
        s = self.settings
        if s.objective not in ("logdet", "det", "trace"):
            raise ConfigError(f"[nmpc] objective = {s.objective!r}: allowed: logdet, det, trace")
        self.N, self.span = s.horizon, s.span
        self._lo = [v.control_bounds()[0] for v in self.vehicles]
        self._hi = [v.control_bounds()[1] for v in self.vehicles]
        self._plan: list[np.ndarray] | None = None
        self._build()

    # ------------------------------------------------------------------ build
    def _build(self) -> None:
        n, N, span, nx_t = len(self.vehicles), self.N, self.span, self.target.nx
        Ts = self.Ts
        x0 = [ca.SX.sym(f"x{i}", v.nx) for i, v in enumerate(self.vehicles)]
        m0, P0, d = ca.SX.sym("m", nx_t), ca.SX.sym("P", nx_t, nx_t), ca.SX.sym("d", nx_t)
        Q = ca.SX.sym("Q", nx_t, nx_t)          # the process noise at the current estimate
        u_hat = [[ca.SX.sym(f"u{i}_{k}", v.nu) for k in range(N)] for i, v in enumerate(self.vehicles)]
        centre = [0.5 * (lo + hi) for lo, hi in zip(self._lo, self._hi)]
        half = [0.5 * (hi - lo) for lo, hi in zip(self._lo, self._hi)]
        D, Dinv = ca.diag(d), ca.diag(1.0 / d)
        Pt = Dinv @ P0 @ Dinv                       # scaled covariance
        f_t = self.target.functions(Ts)
        h_fns = [s.functions(self.target) for s in self.sensors]
        xs = list(x0)
        m = m0
        J = 0
        g, lbg, ubg = [], [], []
        sample = 0
        for k in range(N):
            for _ in range(span):
                sample += 1
                F = f_t["F"](m)
                Ft = Dinv @ F @ D
                Qt = Dinv @ Q @ Dinv
                m = f_t["f"](m)
                Pt = Ft @ Pt @ Ft.T + Qt
                Pt = 0.5 * (Pt + Pt.T)
                rows, noise = [], []
                p_target = f_t["position"](m)
                for i, (veh, sen, fn) in enumerate(zip(self.vehicles, self.sensors, h_fns)):
                    u = centre[i] + half[i] * u_hat[i][k]
                    xs[i] = ca.vertcat(veh.step(xs[i], u, Ts))
                    pose = ca.vertcat(veh.pose(xs[i]))
                    pose_eff = _floored_pose(pose, p_target, sen.planning_floor())
                    w = sen.visibility(p_target, pose_eff)
                    H = fn["H"](m, pose_eff) @ D
                    rows.append(ca.sqrt(w + 1e-12) * H)
                    noise.append(ca.DM(sen.noise_covariance()))
                    lo_x, hi_x = veh.state_bounds()
                    for j in range(veh.nx):
                        if np.isfinite(lo_x[j]) or np.isfinite(hi_x[j]):
                            g.append(xs[i][j])
                            lbg.append(lo_x[j] if np.isfinite(lo_x[j]) else -ca.inf)
                            ubg.append(hi_x[j] if np.isfinite(hi_x[j]) else ca.inf)
                    for c in veh.path_constraints(xs[i]):
                        g.append(c)
                        lbg.append(-ca.inf)
                        ubg.append(0.0)
                    if sample >= _STANDOFF_FROM and self.settings.min_standoff:
                        dx, dy = pose[0] - p_target[0], pose[1] - p_target[1]
                        g.append(dx * dx + dy * dy)
                        lbg.append(self.settings.min_standoff ** 2)
                        ubg.append(ca.inf)
                if sample >= _STANDOFF_FROM and self.settings.min_separation:
                    poses = [ca.vertcat(v.pose(x)) for v, x in zip(self.vehicles, xs)]
                    for a in range(n):
                        for b in range(a + 1, n):
                            dx, dy = poses[a][0] - poses[b][0], poses[a][1] - poses[b][1]
                            g.append(dx * dx + dy * dy)
                            lbg.append(self.settings.min_separation ** 2)
                            ubg.append(ca.inf)
                for Hs, R in zip(rows, noise):      # one vehicle at a time: the same as a batch update
                    PH = Pt @ Hs.T
                    Pt = Pt - PH @ _small_inverse(Hs @ PH + R) @ PH.T
                    Pt = 0.5 * (Pt + Pt.T)
                J = J + self._stage_cost(Pt, d)
        u_flat = ca.vertcat(*[ca.vertcat(*u_hat[i]) for i in range(n)])
        x_flat = ca.vertcat(*x0)
        params = ca.vertcat(x_flat, m0, ca.vec(P0), d, ca.vec(Q))
        self._J = ca.Function("J", [u_flat, params], [J])
        J_hold, sigma = ca.SX.sym("J_hold"), ca.SX.sym("inv_sigma")
        u_prev = ca.SX.sym("u_prev", u_flat.numel())
        smooth = self.settings.smoothing * ca.sumsqr(u_flat - u_prev)
        phi = (J - J_hold) * sigma + smooth
        self._n_params = params.numel()
        p_all = ca.vertcat(params, J_hold, sigma, u_prev)
        nlp = {"x": u_flat, "p": p_all, "f": phi, "g": ca.vertcat(*g) if g else ca.SX(0, 1)}
        user = self.settings.backend_options(self.name)
        self._verbose = bool(user.pop("verbose", False))
        plugin, opts = METHODS[self.name]
        opts = {**opts, **user}
        try:
            with silenced(not self._verbose):
                self._solver = ca.nlpsol(f"model_{self.name}", plugin, nlp, opts)
        except RuntimeError as err:
            raise ConfigError(f"[nmpc.options.{self.name}]: {plugin} refused the options "
                              f"({str(err).strip().splitlines()[-1]})") from None
        self._lbg, self._ubg = np.array(lbg, dtype=float), np.array(ubg, dtype=float)
        self._sizes = [v.nu * self.N for v in self.vehicles]

    def _stage_cost(self, Pt, d):
        objective = self.settings.objective
        if objective == "logdet":
            return ca.log(ca.det(Pt)) + 2 * ca.sum1(ca.log(d))      # log det P, eq. (17)
        if objective == "det":
            return -1.0 / (ca.det(Pt) * ca.prod(d) ** 2)             # -det Y, eq. (18)
        return ca.sum1(ca.diag(Pt) * d * d)                         # trace P

    # ------------------------------------------------------------------ plans
    def _to_hat(self, plan: list[np.ndarray]) -> np.ndarray:
        return np.concatenate([((p - 0.5 * (lo + hi)) / (0.5 * (hi - lo))).ravel()
                               for p, lo, hi in zip(plan, self._lo, self._hi)])

    def _to_physical(self, u_flat: np.ndarray) -> list[np.ndarray]:
        out, o = [], 0
        for v, lo, hi in zip(self.vehicles, self._lo, self._hi):
            chunk = np.clip(u_flat[o:o + v.nu * self.N], -1.0, 1.0).reshape(self.N, v.nu)
            out.append(0.5 * (lo + hi) + 0.5 * (hi - lo) * chunk)
            o += v.nu * self.N
        return out

    def _hold_plan(self, states: Sequence[np.ndarray]) -> list[np.ndarray]:
        return [np.tile(np.clip(v.hold_control(x), lo, hi), (self.N, 1))
                for v, x, lo, hi in zip(self.vehicles, states, self._lo, self._hi)]

    def _probes(self, states) -> list[list[np.ndarray]]:
        hold = self._hold_plan(states)
        probes = []
        for j in range(max(v.nu for v in self.vehicles)):
            for side in (0, 1):
                plan = [h.copy() for h in hold]
                for i, v in enumerate(self.vehicles):
                    if j < v.nu:
                        plan[i][:, j] = (self._lo[i] if side == 0 else self._hi[i])[j]
                probes.append(plan)
        return probes

    def reset(self) -> None:
        self._plan = None

    def describe(self) -> dict[str, Any]:
        return {"name": self.name, "backend": f"model_nmpc ({METHODS[self.name][0]})",
                "nmpc": self.settings.described(), "options": self.settings.backend_options(self.name),
                "vehicles": [v.describe() for v in self.vehicles], "sensors": [s.describe() for s in self.sensors],
                "target": self.target.describe()}

    def compute(self, t: float, states: Sequence[np.ndarray], mean: np.ndarray,
                covariance: np.ndarray) -> tuple[list[np.ndarray], ControlStats]:
        """Commands (one (nu_i,) array per vehicle) for the current states and estimate."""
        d = np.sqrt(np.maximum(np.diag(covariance), 1e-12))
        params = np.concatenate([np.concatenate([np.asarray(x, float) for x in states]), mean,
                                 np.asarray(covariance, float).ravel(order="F"), d,
                                 self.target.process_noise(np.asarray(mean, float), self.Ts).ravel(order="F")])
        Js = [float(self._J(self._to_hat(p), params)) for p in [self._hold_plan(states)] + self._probes(states)]
        J_hold = Js[0]
        spread = max((abs(j - J_hold) for j in Js[1:] if np.isfinite(j)), default=0.0)
        sigma = max(self.settings.objective_scale * spread, 1e-12 * max(1.0, abs(J_hold)))
        guess = self._shifted_guess(states)
        u_prev = self._to_hat(guess)
        t0 = time.perf_counter()
        with silenced(not self._verbose):
            sol = self._solver(x0=np.clip(u_prev, -1, 1), p=np.concatenate([params, [J_hold, 1.0 / sigma], u_prev]),
                               lbx=-1.0, ubx=1.0, lbg=self._lbg, ubg=self._ubg)
        wall = time.perf_counter() - t0
        u = np.asarray(sol["x"]).ravel()
        try:
            st = self._solver.stats()
        except RuntimeError:      # sqpmethod's stats can fail to report a status after one iteration
            # then a plan that did not move from a non-stationary guess means the QP failed
            moved = not np.array_equal(u, np.clip(u_prev, -1, 1))
            st = {"iter_count": 1, "return_status": "Maximum_iterations_reached" if moved else "no_step",
                  "success": moved}
        status = str(st.get("return_status", ""))
        ok = bool(st.get("success", False)) or status in ("Solved_To_Acceptable_Level", "Maximum_Iterations_Exceeded") \
            or (self.name == "rti" and status == "Maximum_iterations_reached")
        ok = ok and bool(np.all(np.isfinite(u))) and np.isfinite(float(sol["f"]))
        if ok:
            plan = self._to_physical(u)
            self._plan = plan
            return [p[0].copy() for p in plan], ControlStats(
                solve_time=wall, iterations=int(st.get("iter_count", 0)), status=status, success=True,
                fallback=False, objective=float(sol["f"]), extra={"J_hold": J_hold, "sigma": sigma})
        return [g[0].copy() for g in guess], ControlStats(
            solve_time=wall, iterations=int(st.get("iter_count", 0)), status=status or "failed", success=False,
            fallback=True, objective=float("nan"), extra={"J_hold": J_hold, "sigma": sigma})

    def _shifted_guess(self, states) -> list[np.ndarray]:
        if self._plan is None:
            return self._hold_plan(states)
        if self.span > 1:
            return [p.copy() for p in self._plan]
        return [np.vstack([p[1:], p[-1:]]) for p in self._plan]


def _small_inverse(S):
    """The inverse of a small symmetric positive definite SX matrix: closed form for 1x1 and 2x2
    (the measurement of one vehicle), a symbolic solve otherwise."""
    if S.shape == (1, 1):
        return 1.0 / S
    if S.shape == (2, 2):
        a, b, c = S[0, 0], S[0, 1], S[1, 1]
        inv_det = 1.0 / (a * c - b * b)
        return ca.vertcat(ca.horzcat(c * inv_det, -b * inv_det), ca.horzcat(-b * inv_det, a * inv_det))
    return ca.inv(S)


def _floored_pose(pose, p_target, floor: float):
    """The pose moved radially out to ``floor`` (m) from the target where it is closer (CasADi)."""
    dx, dy = pose[0] - p_target[0], pose[1] - p_target[1]
    rho = ca.sqrt(dx * dx + dy * dy + 1e-12)
    scale = ca.fmax(1.0, floor / rho)
    return ca.vertcat(p_target[0] + scale * dx, p_target[1] + scale * dy, pose[2], pose[3])
