"""The lifted multiple-shooting NLP of the tracking problem, built once per problem (CasADi SX).

Decision variables, stage by stage (interleaved, so that structure-exploiting
solvers such as fatrop see an optimal-control problem)::

    [s_0], u_0, s_1, u_1, ..., u_{N-1}, s_N

* ``u_k`` (n*2): every UAV's command of stage k, scaled to [-1, 1]:
  ``u = c + h * u_hat`` with c the centre and h the half-width of the bounds
  of eq. (2). The command bounds are the simple bounds ``-1 <= u_hat <= 1``
  (lbx/ubx), so a returned plan satisfies eq. (2) exactly.
* ``s_k``: the lifted state at the end of stage k:
  every UAV's ``[dx/L, dy/L, psi, v_hat, w_hat]`` (position relative to its
  current position in units of L = one cruise step, speed and yaw rate
  scaled like the commands), then the 10 unique entries of the scaled target
  covariance ``P~ = D^-1 P D^-1`` (D = the square roots of the current
  covariance's diagonal), and for the ``fatrop`` layout the previous command
  (so the smoothing term is a stage cost). ``s_0`` is a decision variable
  fixed by its bounds only in the fatrop layout; otherwise it is data.

Constraints, stage by stage: the gap ``s_{k+1} - f(s_k, u_k) = 0``, then the
optional path constraints of that stage's samples. The stage map f applies
``stage_span`` sample steps, each:

* UAVs: the Euler step of eq. (3) (the shared model of :mod:`ocp.uav_model`);
* target covariance: ``M = F P F^T + Q`` (eq. 7 in covariance form) and the
  measurement update of eq. (9, 12) written with the Woodbury identity in the
  2x2 position block, where all information enters::

      P+ = M - M E K E^T M,   K = S (I2 + M_pp S)^-1,

  with S the summed 2x2 position information of all UAVs at their predicted
  positions and the predicted target mean (eq. 9), E the position selector
  and M_pp = E^T M E. Only a closed-form 2x2 inverse is needed, and the
  expression graph and the Lagrangian Hessian stay small and block-sparse.

Stage costs ``L = log det P`` (= -log det Y), ``-1/det P`` (= -det Y) or
``trace P`` are functions of the lifted covariances; the NLP objective is the
normalized objective Phi of :func:`ocp.prediction.normalized_objective`.
"""
from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from .stage_model import (  # noqa: F401  (re-exported)
    NP_, SYM_INDEX, ScaledModel, ScaledTarget, _det4, _sym_entries, sym_to_vec, vec_to_sym)
from ...problem import TrackingProblem
from ...uav_model import FIRST_STEERED_SAMPLE

_UAV_NX = 5

@dataclass(frozen=True)
class Layout:
    """Index arrays into the decision vector (all numpy int arrays).

    u : (N, n, 2) indices of the scaled commands.
    s : (N+1, ns) indices of the lifted states (row 0 is -1 when s_0 is data).
    uav : (N+1, n, 5) indices of the UAV part of s_k; cov : (N+1, 10) the covariance part.
    """

    u: np.ndarray
    s: np.ndarray
    uav: np.ndarray
    cov: np.ndarray
    n_w: int
    n_g: int


@dataclass(frozen=True)
class ParamLayout:
    """Where each block of the parameter vector p sits (slices into p, in this order).

    s0 : (ns,) the lifted state at the current time (scaled speed / yaw rate; zeros elsewhere).
    d : (4,) D, the square roots of the current covariance's diagonal.
    target_rel : (S*n*2,) predicted target position minus each UAV's current position (m),
        sample j = 1..S, UAV i: ``[(j-1)*n*2 + 2*i, +1]``.
    J_hold, inv_sigma : (1,) the normalization ``Phi = (J - J_hold) * inv_sigma + ...``.
    u_prev : (2n,) the current scaled ``[v, omega]`` (u_{-1} of the smoothing term).
    psi0 : (n,) current headings (rad).
    nom : ((N+1)*10,) nominal lifted covariances P~_nom,k (row 0: the current posterior).
    eps, inv_eps : (N+1,) deviation scale of the lifted covariances and its inverse.
    sep : (n(n-1),) UAV i's start minus UAV j's start (m), pairs i < j, for the
        separation constraints (empty when they are off).
    size : length of p.
    """

    s0: slice
    d: slice
    target_rel: slice
    J_hold: slice
    inv_sigma: slice
    u_prev: slice
    psi0: slice
    nom: slice
    eps: slice
    inv_eps: slice
    sep: slice
    size: int

    @classmethod
    def build(cls, **sizes: int) -> "ParamLayout":
        """Consecutive slices of the given sizes (keyword order = order in p)."""
        off, slices = 0, {}
        for name, size in sizes.items():
            slices[name] = slice(off, off + size)
            off += size
        return cls(size=off, **slices)


class LiftedTranscription:
    """The lifted NLP ``min Phi(w; p) s.t. g(w; p) in [lbg, ubg], lbx <= w <= ubx`` for one problem.

    Parameters
    ----------
    problem : the frozen problem description.
    fatrop_layout : lift ``s_0`` (fixed by bounds) and the previous command
        into the stage state, so every cost and constraint is stage-wise.

    Attributes
    ----------
    nlp : dict ``x, p, f, g`` of SX expressions (for ``casadi.nlpsol``).
    lbg, ubg : (n_g,) constraint bounds; ``equality`` : (n_g,) bool.
    lbx, ubx : (n_w,) simple bounds (``s_0`` rows set per solve by :meth:`bounds`).
    params : :class:`ParamLayout`, where each block of the parameter vector p sits.
    rollout : casadi Function ``(p, u_hat (N*n*2,)) -> w`` condensing the stages:
        the feasible lifted point of a plan (the initial guess).
    """

    def __init__(self, problem: TrackingProblem, fatrop_layout: bool = False, lift_covariance: bool = True):
        self.problem = problem
        self.fatrop_layout = bool(fatrop_layout)
        self.lift_covariance = bool(lift_covariance)
        n, N, span = problem.n_uavs, problem.horizon, problem.stage_span
        self.n, self.N, self.span = n, N, span
        self.S = N * span
        self.model = ScaledModel(problem)
        self.u_centre, self.u_half, self.L = self.model.u_centre, self.model.u_half, self.model.L
        self.ncov = NP_ if self.lift_covariance else 0
        self._iu = tuple(np.array(SYM_INDEX).T)
        self.ns = n * _UAV_NX + self.ncov + (2 * n if self.fatrop_layout else 0)
        self._build()

    # ------------------------------------------------------------ parameters
    def _param_layout(self) -> "ParamLayout":
        n, S, N = self.n, self.S, self.N
        sep = n * (n - 1) if self.problem.settings.min_separation > 0 else 0
        return ParamLayout.build(s0=self.ns, d=4, target_rel=S * n * 2, J_hold=1, inv_sigma=1, u_prev=2 * n,
                                 psi0=n, nom=(N + 1) * NP_, eps=N + 1, inv_eps=N + 1, sep=sep)

    # ---------------------------------------------------------------- model
    def _uav_step(self, x_hat, u_hat):
        return self.model.uav_step(x_hat, u_hat, self._psi0)

    def _gain(self, x_hat, target_rel, d):
        return self.model.gain(x_hat, target_rel, d)

    def _cov_step(self, P, gain, Ft, Qt):
        return self.model.cov_step(P, gain, Ft, Qt)

    def _stage_cost(self, P, log_scale, det_scale, d2):
        return self.model.stage_cost(P, self._target)

    def _path_constraints(self, x_hat, target_rel):
        """Standoff and separation constraints at one sample (scaled so the bound is 1).

        Imposed from sample :data:`FIRST_STEERED_SAMPLE` on: the positions at samples 1 and 2
        follow from the current state (and the speed command) alone, whatever the yaw-rate
        command, so a bound there cannot be met by planning and makes the problem infeasible
        as soon as the estimate moves the target a metre towards a UAV riding its standoff.
        """
        s = self.problem.settings
        out = []
        if s.min_standoff > 0:
            for i in range(self.n):
                L = self.L[i]
                dx = (target_rel[i][0] - L * x_hat[i][0]) / s.min_standoff
                dy = (target_rel[i][1] - L * x_hat[i][1]) / s.min_standoff
                out.append(dx * dx + dy * dy)
        if s.min_separation > 0:
            for i in range(self.n):
                for j in range(i + 1, self.n):
                    # positions relative to each UAV's own start: add the start offset
                    dx = (self.L[i] * x_hat[i][0] - self.L[j] * x_hat[j][0] + self._start_sep[i][j][0])
                    dy = (self.L[i] * x_hat[i][1] - self.L[j] * x_hat[j][1] + self._start_sep[i][j][1])
                    out.append((dx * dx + dy * dy) / s.min_separation**2)
        return out

    # ---------------------------------------------------------------- build
    def _build(self):
        n, N, span, ns = self.n, self.N, self.span, self.ns
        pl = self.params = self._param_layout()
        n_p = pl.sep.start
        p = ca.SX.sym("p", n_p)
        d = [p[pl.d.start + i] for i in range(4)]
        tr = p[pl.target_rel]
        J_hold, inv_sigma = p[pl.J_hold.start], p[pl.inv_sigma.start]
        u_prev = p[pl.u_prev]
        self._psi0 = [p[pl.psi0.start + i] for i in range(n)]
        nom = p[pl.nom]
        eps = p[pl.eps]
        inv_eps = p[pl.inv_eps]
        self._target = ScaledTarget.build(self.problem, d)
        Ft, Qt = self._target.Ft, self._target.Qt
        log_scale, det_scale, d2 = self._target.log_scale, self._target.det_scale, self._target.d2
        # UAV i's start minus UAV j's start (m), for the separation constraints
        sep_size = pl.sep.stop - pl.sep.start
        p_sep = ca.SX.sym("p_sep", sep_size)
        self._start_sep = [[None] * n for _ in range(n)]
        kk = 0
        for i in range(n):
            for j in range(i + 1, n):
                if sep_size:
                    self._start_sep[i][j] = (p_sep[kk], p_sep[kk + 1])
                    kk += 2
        p_all = ca.vertcat(p, p_sep)
        rho = self.problem.settings.smoothing

        lift = self.lift_covariance

        def split_state(s, k, P_carry=None):
            """UAV part and covariance P~ = nom_k + eps_k * (lifted deviation) of s_k
            (the carried expression ``P_carry`` when the covariance is not lifted)."""
            x_hat = [[s[i * _UAV_NX + c] for c in range(_UAV_NX)] for i in range(n)]
            c0 = n * _UAV_NX
            if not lift:
                return x_hat, P_carry
            P = _sym_entries(ca.vertcat(*[nom[k * NP_ + e] + eps[k] * s[c0 + e] for e in range(NP_)]))
            return x_hat, P

        def join_state(x_hat, P, k, uprev=None):
            parts = [x_hat[i][c] for i in range(n) for c in range(_UAV_NX)]
            if lift:
                parts += [(P[i][j] - nom[k * NP_ + e]) * inv_eps[k] for e, (i, j) in enumerate(SYM_INDEX)]
            if uprev is not None:
                parts += [uprev[c] for c in range(uprev.numel())]
            return ca.vertcat(*parts)

        def target_at(j):
            base = (j - 1) * n * 2
            return [(tr[base + 2 * i], tr[base + 2 * i + 1]) for i in range(n)]

        def stage_map(s, u, k, P_carry=None):
            """Stage k: samples j = k*span + m, m = 0..span-1.

            ``s_k`` holds the UAVs at sample k*span and the covariance *before*
            that sample's measurement update (the posterior of sample k*span - 1;
            for k = 0 the current posterior, which already holds sample 0's
            measurement). Each sample j >= 1 is updated with the information
            at the UAV positions of that sample (for m = 0 those are decision
            variables, so the update's Hessian does not chain through the
            Euler step), then the UAVs step. Returns s_{k+1}, the stage cost
            of the samples except the last one (charged on the lifted
            covariance of s_{k+1}), the path constraints of its samples as
            (sample, rows) pairs, and the covariance after the stage (an expression).
            """
            x_hat, P = split_state(s, k, P_carry)
            uu = [[u[2 * i], u[2 * i + 1]] for i in range(n)]
            cost, cons = 0, []
            for m in range(span):
                j = k * span + m
                if j >= 1:
                    P = self._cov_step(P, self._gain(x_hat, target_at(j), d), Ft, Qt)
                    if j >= FIRST_STEERED_SAMPLE:
                        cons.append((j, self._path_constraints(x_hat, target_at(j))))
                    if m < span - 1:
                        cost = cost + self._stage_cost(P, log_scale, det_scale, d2)
                x_hat = self._uav_step(x_hat, uu)
            return join_state(x_hat, P, k + 1, u if self.fatrop_layout else None), cost, cons, P

        def smooth(u, up):
            return sum(((u[c] - up[c]) * 0.5) ** 2 for c in range(2 * n))

        # --- the NLP
        s0_par = p[pl.s0]
        w, g, lbg, ubg = [], [], [], []
        idx_u, idx_s = [], []
        off = 0
        J, smooth_sum = 0, 0
        if self.fatrop_layout:
            s_k = ca.SX.sym("s0", ns)
            w.append(s_k)
            idx_s.append(np.arange(off, off + ns))
            off += ns
        else:
            s_k = s0_par
            idx_s.append(np.full(ns, -1))
        u_last = u_prev
        g_off = 0
        P0 = _sym_entries(nom[:NP_])        # the current posterior P~_0 (nom row 0, eps_0 = 1)
        P_carry = P0

        g_keys = []

        def add_constraints(cons, lo, hi, kind, k):
            nonlocal g_off
            g_keys.extend((kind, k, i) for i in range(len(cons)))
            if cons:
                g.append(ca.vertcat(*cons))
                lbg.extend([lo] * len(cons))
                ubg.extend([hi] * len(cons))
                g_off += len(cons)

        for k in range(N):
            u_k = ca.SX.sym(f"u{k}", 2 * n)
            w.append(u_k)
            idx_u.append(np.arange(off, off + 2 * n))
            off += 2 * n
            s_next_expr, c_int, cons, P_carry = stage_map(s_k, u_k, k, P_carry)
            if self.fatrop_layout:
                u_last = s_k[n * _UAV_NX + self.ncov:]
            smooth_sum = smooth_sum + smooth(u_k, u_last)
            u_last = u_k
            s_next = ca.SX.sym(f"s{k + 1}", ns)
            w.append(s_next)
            idx_s.append(np.arange(off, off + ns))
            off += ns
            _, P_next = split_state(s_next, k + 1, P_carry)
            J = J + c_int
            if (k + 1) * span - 1 >= 1:
                J = J + self._stage_cost(P_next, log_scale, det_scale, d2)
            add_constraints([s_next[i] - s_next_expr[i] for i in range(ns)], 0.0, 0.0, "gap", k)
            for j, rows in cons:
                add_constraints(rows, 1.0, np.inf, "path", j)
            s_k = s_next
        # terminal sample S: update with the positions of s_N
        x_N, P_N = split_state(s_k, N, P_carry)
        P_S = self._cov_step(P_N, self._gain(x_N, target_at(self.S), d), Ft, Qt)
        J = J + self._stage_cost(P_S, log_scale, det_scale, d2)
        if self.S >= FIRST_STEERED_SAMPLE:
            add_constraints(self._path_constraints(x_N, target_at(self.S)), 1.0, np.inf, "path", self.S)
        # Constraint rows are keyed (kind, stage, i) for the gaps and (kind, sample, i) for the path
        # constraints. Multiplier shift by one stage: a row takes the value of the row one stage
        # (gaps) or stage_span samples (path) later when it exists, else keeps its own.
        self.g_keys = tuple(g_keys)
        where = {key: r for r, key in enumerate(g_keys)}
        step = {"gap": 1, "path": span}
        self.g_shift_source = np.array([where.get((kind, k + step[kind], i), r)
                                        for r, (kind, k, i) in enumerate(g_keys)], dtype=int)
        phi = (J - J_hold) * inv_sigma + rho * smooth_sum
        wv = ca.vertcat(*w)
        gv = ca.vertcat(*g)
        self.nlp = {"x": wv, "p": p_all, "f": phi, "g": gv}
        self.lbg = np.array(lbg)
        self.ubg = np.array(ubg)
        self.equality = self.lbg == self.ubg
        idx_u = np.array(idx_u).reshape(N, n, 2)
        idx_s = np.array(idx_s)
        uav = idx_s[:, :n * _UAV_NX].reshape(N + 1, n, _UAV_NX)
        cov = idx_s[:, n * _UAV_NX:n * _UAV_NX + self.ncov]
        self.layout = Layout(u=idx_u, s=idx_s, uav=uav, cov=cov, n_w=off, n_g=g_off)
        # simple bounds
        lbx = np.full(off, -np.inf)
        ubx = np.full(off, np.inf)
        lbx[idx_u.ravel()] = -1.0
        ubx[idx_u.ravel()] = 1.0
        if self.problem.settings.state_bounds:
            vw = uav[1:, :, 3:5].ravel()
            lbx[vw] = -1.0
            ubx[vw] = 1.0
        self.lbx, self.ubx = lbx, ubx
        self.objective_fn = ca.Function("phi", [wv, p_all], [phi])
        self.raw_objective_fn = ca.Function("J", [wv, p_all], [J])
        self.constraint_fn = ca.Function("g", [wv, p_all], [gv])

        # --- condensed rollout: w from (p, u_hat) with every gap closed
        U = ca.SX.sym("U", N * 2 * n)
        s_k = s0_par
        parts = [s_k] if self.fatrop_layout else []
        P_carry = P0
        for k in range(N):
            u_k = U[k * 2 * n:(k + 1) * 2 * n]
            s_k, _, _, P_carry = stage_map(s_k, u_k, k, P_carry)
            parts += [u_k, s_k]
        self.rollout = ca.Function("rollout", [p_all, U], [ca.vertcat(*parts)])
        w_roll = ca.vertcat(*parts)
        self.rollout_objective = ca.Function("rollout_J", [p_all, U], [ca.substitute(J, wv, w_roll), w_roll])
        self.rollout_probes = self.rollout_objective.map(5)


    # ------------------------------------------------------------ numerics
    def scale_plan(self, plan: np.ndarray) -> np.ndarray:
        """Physical plan (N, n, 2) -> scaled commands (N*n*2,)."""
        return ((np.asarray(plan, dtype=float) - self.u_centre) / self.u_half).ravel()

    def plan_from_w(self, w: np.ndarray) -> np.ndarray:
        """The physical plan (N, n, 2) in w, clipped to the bounds (removes round-off only)."""
        u_hat = np.clip(np.asarray(w)[self.layout.u], -1.0, 1.0)
        plan = self.u_centre + self.u_half * u_hat
        return np.minimum(np.maximum(plan, self.problem.control_lower), self.problem.control_upper)

    def parameters(self, uav_state: np.ndarray, target_mean: np.ndarray, target_information: np.ndarray,
                   J_hold: float = 0.0, sigma: float = 1.0,
                   nominal: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
        """The parameter vector p of one planning instance.

        nominal : ``(P_nom (N+1, 10), eps (N+1,))``: the lifted covariance
            variables are the deviations ``(P~_k - P_nom_k) / eps_k`` from a
            nominal trajectory (the hold plan's), scaled by what steering can
            change (see :meth:`deviation_scaling`); ``None``: raw ``P~_k``
            (nominal 0, eps 1), as used for rollouts of probe plans.
        """
        p = self.base_parameters(uav_state, target_mean, target_information)
        return self.with_normalization(p, J_hold, sigma, nominal)

    def base_parameters(self, uav_state: np.ndarray, target_mean: np.ndarray,
                        target_information: np.ndarray) -> np.ndarray:
        """p of an instance with J_hold = 0, sigma = 1 and raw lifted covariances."""
        pl = self.params
        n = self.n
        x = np.asarray(uav_state, dtype=float)
        P = np.linalg.inv(target_information)            # SPD, checked by the caller
        P = 0.5 * (P + P.T)
        d = np.sqrt(np.diag(P))
        out = np.zeros(pl.size)
        vh = (x[:, 3:5] - self.u_centre) / self.u_half   # scaled speed and yaw rate (n, 2)
        s0 = out[pl.s0]
        s0[3:n * _UAV_NX:_UAV_NX] = vh[:, 0]
        s0[4:n * _UAV_NX:_UAV_NX] = vh[:, 1]
        if self.fatrop_layout:
            s0[n * _UAV_NX + self.ncov:] = vh.ravel()
        out[pl.s0] = s0
        out[pl.d] = d
        m = np.asarray(target_mean, dtype=float)
        j = np.arange(1, self.S + 1)[:, None] * self.problem.Ts        # eq. (4), noise-free: F^j m
        tx = (m[0] + j * m[1]) - x[None, :, 0]
        ty = (m[2] + j * m[3]) - x[None, :, 1]
        out[pl.target_rel] = np.stack([tx, ty], axis=-1).ravel()
        out[pl.inv_sigma] = 1.0
        out[pl.u_prev] = vh.ravel()
        out[pl.psi0] = x[:, 2]
        nom = np.zeros((self.N + 1, NP_))
        nom[0] = (P / np.outer(d, d))[self._iu]     # row 0: the current posterior P~_0
        out[pl.nom] = nom.ravel()
        out[pl.eps] = 1.0
        out[pl.inv_eps] = 1.0
        if pl.sep.stop > pl.sep.start:
            ii, jj = np.triu_indices(n, 1)
            out[pl.sep] = (x[ii, :2] - x[jj, :2]).ravel()
        return out

    def with_normalization(self, base: np.ndarray, J_hold: float, sigma: float,
                           nominal: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
        """A copy of ``base`` with the normalization and (lifted backends) the deviation scaling."""
        pl = self.params
        p = base.copy()
        p[pl.J_hold] = J_hold
        p[pl.inv_sigma] = 1.0 / sigma
        if nominal is not None and self.lift_covariance:
            nom = p[pl.nom].reshape(self.N + 1, NP_)
            nom[1:] = nominal[0][1:]
            eps = np.asarray(nominal[1], dtype=float).copy()
            eps[0] = 1.0
            p[pl.nom] = nom.ravel()
            p[pl.eps] = eps
            p[pl.inv_eps] = 1.0 / eps
        return p

    def deviation_scaling(self, lifted_cov: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Nominal and scale of the lifted covariances from the raw rollouts of the probe plans.

        lifted_cov : (5, N+1, 10) raw ``P~_k`` (rows k >= 1) of :func:`ocp.prediction.probe_plans`
            (first index 0 = the hold plan).
        Returns ``P_nom = `` the hold plan's, and ``eps_k = max |P~_probe,k - P_nom,k|``,
        so the lifted deviations are O(1).

        A row that no plan can change (with ``stage_span = 1`` rows 1 and 2: the current
        posterior, and its update at the positions fixed by the current state) has zero
        spread. Its scale is floored at ``1e-3`` of the largest spread of the horizon:
        the gap Jacobian of row k holds ``dP~_k / d(s_{k-1}) / eps_k``, and a floor at
        round-off level (1e-12) made those entries reach 1e10-1e12 near the target,
        where ``dP~/d(position)`` is large; fatrop's restoration phase then cannot
        factor its KKT system and retries forever (a fly-over hang).
        """
        nom = lifted_cov[0]
        spread = np.max(np.abs(lifted_cov[1:] - nom[None]), axis=(0, 2))
        size = np.maximum(np.max(np.abs(nom), axis=1), 1e-300)
        floor = np.maximum(1e-3 * np.max(spread[1:], initial=0.0), 1e-12 * size)
        return nom, np.maximum(spread, floor)

    def bounds(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """lbx, ubx for one instance (s_0 fixed in the fatrop layout)."""
        if not self.fatrop_layout:
            return self.lbx, self.ubx
        lbx, ubx = self.lbx.copy(), self.ubx.copy()
        s0 = p[self.params.s0]
        lbx[self.layout.s[0]] = s0
        ubx[self.layout.s[0]] = s0
        return lbx, ubx

    def initial_guess(self, p: np.ndarray, plan: np.ndarray) -> np.ndarray:
        """The feasible lifted point w (n_w,) of a physical plan."""
        u_hat = np.clip(self.scale_plan(plan), -1.0, 1.0)
        return np.asarray(self.rollout(p, u_hat)).ravel()

    def lifted_covariances(self, w: np.ndarray, p: np.ndarray) -> np.ndarray:
        """Physical lifted covariances (N+1, 4, 4): row k >= 1 is the posterior of sample
        ``k * stage_span - 1``, row 0 the current posterior."""
        pl = self.params
        d = p[pl.d]
        nom = p[pl.nom].reshape(self.N + 1, NP_)
        eps = p[pl.eps]
        dev = np.empty((self.N + 1, NP_))
        dev[0] = 0.0
        dev[1:] = np.asarray(w)[self.layout.cov[1:]]
        return vec_to_sym(nom + eps[:, None] * dev) * np.outer(d, d)

    def lifted_uav_states(self, w: np.ndarray, p: np.ndarray, uav_state: np.ndarray) -> np.ndarray:
        """Physical UAV states (N+1, n, 5) at the stage ends stored in w (row 0: current)."""
        x0 = np.asarray(uav_state, dtype=float)
        out = np.empty((self.N + 1, self.n, _UAV_NX))
        out[0] = x0
        xh = np.asarray(w)[self.layout.uav[1:]]
        out[1:, :, 0] = x0[:, 0] + self.L * xh[:, :, 0]
        out[1:, :, 1] = x0[:, 1] + self.L * xh[:, :, 1]
        out[1:, :, 2] = x0[:, 2] + xh[:, :, 2]
        out[1:, :, 3] = self.u_centre[:, 0] + self.u_half[:, 0] * xh[:, :, 3]
        out[1:, :, 4] = self.u_centre[:, 1] + self.u_half[:, 1] * xh[:, :, 4]
        return out

    def shift_stages(self, v: np.ndarray, blocks: np.ndarray) -> np.ndarray:
        """Shift per-stage blocks of a vector one stage earlier (last stage repeated).

        blocks : (N, m) indices of stage k's entries, k = 0..N-1 (or N+1 rows).
        """
        v = np.array(v, dtype=float, copy=True)
        src = blocks[1:]
        dst = blocks[:-1]
        v[dst.ravel()] = v[src.ravel()]
        return v
