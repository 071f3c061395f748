"""The tracking objective condensed over the commands, with its convex-over-nonlinear structure.

With the UAV states eliminated (they are explicit functions of the commands,
eq. 3), the raw objective of a plan is

    J(U) = Psi(S(U)),      S(U) = sum_i S_i(U_i),

where ``S_j`` (3 numbers per sample j = 1..S) is the summed position
information of all UAVs at their predicted positions (eq. 9, 12), scaled by
``D_pp``, ``S_i`` UAV i's share, which depends on UAV i's commands ``U_i``
only, and ``Psi`` runs the covariance recursion (eq. 7, 12) from the current
posterior and sums the stage costs (eq. 17-19).

For ``objective = "logdet"`` and ``"trace"``, Psi is convex in S: the
information-form prediction ``Y -> (F Y^-1 F^T + Q)^-1`` is matrix-concave and
monotone, so each predicted ``Y_j`` is a matrix-concave function of
``S_1..S_j``, and ``-log det`` and ``trace(.^-1)`` are convex and
matrix-decreasing. The exact Hessian of J therefore splits as

    d2J/dU2 = G^T W G + blockdiag_i( d2/dU_i2 (lambda . S_i(U_i)) ),

with ``G = dS/dU`` (3S x 2nN), ``W = d2Psi/dS2`` (3S x 3S, positive
semidefinite) and ``lambda = dPsi/dS``: a coupling term that is convex, plus
one (2N x 2N) block per UAV that carries all the non-convexity (the sensor
geometry and the turning kinematics). The RTI backend convexifies only those
per-UAV blocks (:meth:`CondensedModel._projected_hessian`).

**Structure of the code.** The per-UAV parts are SX kernels written once per
group of identical UAVs (same performance and sensor parameters) and applied
to every member by ``Function.map``, composed with the covariance kernel in
an MX function. The generated code therefore has one copy of each kernel,
whatever the team size: compile time and code size do not grow with n, and
the code stays in the processor caches between steps.

Commands are scaled, ``u = c + h * u_hat`` with ``u_hat in [-1, 1]``, and
ordered UAV by UAV: entry ``i * 2N + 2 k + c`` of U is command c of UAV i in
stage k, so that every UAV's block is contiguous. A physical plan (N, n, 2)
is passed in plan order (its C-order ravel).

The functions take the planning instance as one raw vector ``r = [x (n*5,
row-major), target mean (4), Y (16, row-major)]`` and compute the scaled
quantities themselves (a Cholesky factorization of Y in closed form).
"""
from __future__ import annotations

import json
from typing import Any

import casadi as ca
import numpy as np

from .stage_model import NP_, SYM_INDEX, ScaledModel, ScaledTarget, _sym_entries
from ...problem import TrackingProblem

HESSIAN_BLOCKS = ("projected", "exact", "none")


def _cholesky_inverse(Y: list) -> list:
    """P = Y^-1 of a symmetric positive-definite 4x4 (nested list of SX) by a closed-form Cholesky factor."""
    n = 4
    L: list[list[Any]] = [[0] * n for _ in range(n)]
    for j in range(n):
        s = Y[j][j] - sum(L[j][k] * L[j][k] for k in range(j))
        L[j][j] = ca.sqrt(s)
        for i in range(j + 1, n):
            L[i][j] = (Y[i][j] - sum(L[i][k] * L[j][k] for k in range(j))) / L[j][j]
    M: list[list[Any]] = [[0] * n for _ in range(n)]          # M = L^-1 (lower triangular)
    for i in range(n):
        M[i][i] = 1 / L[i][i]
        for j in range(i):
            M[i][j] = -sum(L[i][k] * M[k][j] for k in range(j, i)) / L[i][i]
    return [[sum(M[k][i] * M[k][j] for k in range(max(i, j), n)) for j in range(n)] for i in range(n)]


def uav_groups(problem: TrackingProblem) -> list[list[int]]:
    """UAV indices grouped by identical performance and sensor parameters (one kernel per group)."""
    from .codegen import plain_settings

    groups: dict[str, list[int]] = {}
    for i, (u, s) in enumerate(zip(problem.uavs, problem.sensors)):
        key = json.dumps([plain_settings(u), plain_settings(s)], sort_keys=True, default=repr)
        groups.setdefault(key, []).append(i)
    return list(groups.values())


class CondensedModel:
    """Phi(U) = (Psi(S(U)) - J_hold) / sigma + rho * smoothing, condensed over the commands.

    Parameters
    ----------
    problem : the frozen problem description.
    hessian : which per-UAV curvature blocks enter the ``H`` output: ``"projected"`` (the
        exact blocks with every stage block projected onto the PSD cone, see
        :meth:`_projected_hessian`), ``"exact"`` (the exact, possibly indefinite blocks) or
        ``"none"`` (only the smoothing term).
    curvature : also output what the Gauss-Newton curvature of Psi needs (see ``linearize``).
    build : build the CasADi functions (False: only the numpy layout, for loading compiled code).

    Attributes
    ----------
    n, N, S : UAVs, stages, samples.  m = 2N commands per UAV, nu = n m.  ns = 3S information entries.
    n_raw : length of the raw instance vector r.
    linearize : Function ``(r, plan, c) -> (Phi, g, H, lbx, ubx[, G, P, JP, d], U, c_used)`` at the
        physical plan (plan order, N*n*2) with ``c = [J_hold, 1/sigma, given]`` (``given = 0``:
        the normalization is computed from the probe plans inside, as
        :func:`ocp.prediction.normalization_from_values` does; ``c_used`` is the one used): Phi, its gradient in U
        (nu,), the per-UAV Hessian blocks side by side (m, m n: the chosen J blocks times
        1/sigma plus the smoothing term), the QP's step bounds ``-1 - U``, ``1 - U``, and
        last the scaled commands U of the plan (clipped to [-1, 1]); with ``curvature`` also
        the per-UAV ``G_i = dS_i/dU_i`` side by side (ns, m n), the scaled covariances after
        every update (10, S), their Jacobian with respect to S (10 S, ns) and D (4,), from
        which the Gauss-Newton curvature of Psi is formed (all dense, column-major).
    objective : Function ``(r, U, c) -> (Phi, plan)``: Phi at U and the physical plan of U
        (plan order, inside the bounds of eq. (2)).
    probes : Function ``r -> J (5,)`` of the probe plans of :func:`ocp.prediction.probe_plans`.
    """

    def __init__(self, problem: TrackingProblem, hessian: str = "projected", curvature: bool = False,
                 build: bool = True):
        if hessian not in HESSIAN_BLOCKS:
            raise ValueError(f"hessian = {hessian!r}: allowed {', '.join(HESSIAN_BLOCKS)}")
        self.problem = problem
        self.hessian = hessian
        self.curvature = bool(curvature)
        self.model = ScaledModel(problem)
        n, N, span = problem.n_uavs, problem.horizon, problem.stage_span
        self.n, self.N, self.span, self.S = n, N, span, N * span
        self.m = 2 * N
        self.nu = n * self.m
        self.ns = 3 * self.S
        self.n_raw = 5 * n + 20
        self.u_centre, self.u_half = self.model.u_centre, self.model.u_half
        self.groups = uav_groups(problem)
        if build:
            self._build()

    # ------------------------------------------------------ SX kernels
    def _vh(self, i: int, x):
        """UAV i's current scaled [v, omega] from its state x (5)."""
        c, h = self.u_centre[i], self.u_half[i]
        return [(x[3] - c[0]) / h[0], (x[4] - c[1]) / h[1]]

    def _rollout(self, i: int, x, U):
        """UAV i's scaled states x_l (l = 0..S; x_0 relative = 0 position and heading) and commands u_l."""
        vh = self._vh(i, x)
        xs = [[0, 0, 0, vh[0], vh[1]]]
        us = []
        for l in range(self.S):
            k = l // self.span
            us.append([U[2 * k], U[2 * k + 1]])
            xs.append(self.model.uav_step_one(i, xs[l], us[l], x[2]))
        return xs, us

    def _target_rel(self, x, mean, j: int):
        """Predicted target position at sample j minus the UAV's current position (m), eq. (4)."""
        t = j * self.problem.Ts
        return ((mean[0] + t * mean[1]) - x[0], (mean[2] + t * mean[3]) - x[1])

    def _scaled_info(self, i: int, pos, x, mean, d, j: int):
        ixx, ixy, iyy = self.model.information_one(i, pos, self._target_rel(x, mean, j))
        return [d[0] * d[0] * ixx, d[0] * d[2] * ixy, d[2] * d[2] * iyy]

    def _info_kernel(self, i: int) -> ca.Function:
        """(x_i, mean, d, U_i) -> S_i (3S,): UAV i's scaled information at every sample."""
        x, mean, d, U = ca.SX.sym("x", 5), ca.SX.sym("mean", 4), ca.SX.sym("d", 4), ca.SX.sym("U", self.m)
        xs, _ = self._rollout(i, x, U)
        out = []
        for j in range(1, self.S + 1):
            out += self._scaled_info(i, xs[j], x, mean, d, j)
        return ca.Function(f"info{i}", [x, mean, d, U], [ca.vertcat(*out)])

    def _smoothing(self, i: int, x, U):
        """sum_k ||(u_k - u_{k-1}) / 2||^2 of UAV i in scaled commands, u_{-1} = current."""
        prev = self._vh(i, x)
        out = 0
        for k in range(self.N):
            u = [U[2 * k], U[2 * k + 1]]
            out = out + ((u[0] - prev[0]) * 0.5) ** 2 + ((u[1] - prev[1]) * 0.5) ** 2
            prev = u
        return out

    def smoothing_hessian(self) -> np.ndarray:
        """The (m, m) Hessian of one UAV's smoothing sum (constant)."""
        m = self.m
        D = np.eye(m)
        D[np.arange(2, m), np.arange(0, m - 2)] = -1.0
        return 0.5 * D.T @ D

    def _deriv_kernel(self, i: int) -> ca.Function:
        """(x_i, mean, d, U_i, lambda, c) -> (g_i, H_i, smoothing_i) of Phi for UAV i."""
        m = self.m
        x, mean, d, U = ca.SX.sym("x", 5), ca.SX.sym("mean", 4), ca.SX.sym("d", 4), ca.SX.sym("U", m)
        lam, c = ca.SX.sym("lam", self.ns), ca.SX.sym("c", 2)
        rho = self.problem.settings.smoothing
        xs, us = self._rollout(i, x, U)
        share = ca.vertcat(*[v for j in range(1, self.S + 1) for v in self._scaled_info(i, xs[j], x, mean, d, j)])
        weighted = ca.dot(lam, share)
        sm = self._smoothing(i, x, U)
        g = ca.gradient(weighted, U) * c[1] + rho * ca.gradient(sm, U)
        R = rho * self.smoothing_hessian()
        if self.hessian == "projected":
            H = self._projected_hessian(i, x, mean, d, U, lam, (xs, us)) * c[1] + R
        elif self.hessian == "exact":
            H = ca.hessian(weighted, U)[0] * c[1] + R
        else:
            H = ca.SX(R)
        return ca.Function(f"deriv{i}", [x, mean, d, U, lam, c], [g, ca.densify(H), sm])

    def _projected_hessian(self, i: int, x, mean, d, U, lam, rollout) -> ca.SX:
        """UAV i's Hessian of ``lambda . S_i(U_i)`` with every stage block projected onto the PSD cone.

        The condensed Hessian is ``sum_l T_l^T Hs_l T_l`` (Hessian condensing): ``T_l =
        d(x_l, u_l)/dU_i`` the sensitivity of the stage variables of step l and ``Hs_l`` the
        Hessian of the stage Lagrangian ``mu_{l+1} . f(x_l, u_l) + phi_l(x_l)`` (f the Euler
        step of eq. 3, phi_l the weighted information at the position of sample l, mu the
        costates). Each ``Hs_l`` splits into small blocks of coupled variables (here the
        position pair from phi, and heading and speed from f); every block is replaced by its
        projection onto the positive semidefinite cone (closed form for 1x1 and 2x2), so the
        result is positive semidefinite by construction and equal to the exact Hessian
        wherever every stage block is convex. Returns an (m, m) SX matrix (symmetric).
        """
        m, S = self.m, self.S
        xs_, us_ = rollout
        X = [ca.vertcat(*v) for v in xs_]
        Uc = [ca.vertcat(*v) for v in us_]
        zx, zu, zmu = ca.SX.sym("zx", 5), ca.SX.sym("zu", 2), ca.SX.sym("zmu", 5)
        f = ca.vertcat(*self.model.uav_step_one(i, [zx[k] for k in range(5)], [zu[0], zu[1]], x[2]))

        def phi(z, j):
            return ca.dot(lam[3 * (j - 1):3 * j], ca.vertcat(*self._scaled_info(i, [z[0], z[1]], x, mean, d, j)))
        # costates: mu_S = grad phi_S(x_S), mu_l = grad phi_l(x_l) + f_x(x_l, u_l)^T mu_{l+1}
        fx = ca.jacobian(f, zx)
        mu: list[Any] = [None] * (S + 1)
        mu[S] = ca.substitute(ca.gradient(phi(zx, S), zx), zx, X[S])
        for l in range(S - 1, 0, -1):
            mu[l] = (ca.substitute(ca.gradient(phi(zx, l), zx), zx, X[l])
                     + ca.mtimes(ca.substitute(fx, ca.vertcat(zx, zu), ca.vertcat(X[l], Uc[l])).T, mu[l + 1]))
        H: list[list[Any]] = [[0] * m for _ in range(m)]                  # upper triangle, accumulated
        z = ca.vertcat(zx, zu)
        for l in range(1, S + 1):                        # l = 0: only u_0 varies and f is linear in u
            if l < S:
                Hs = ca.hessian(ca.dot(zmu, f) + phi(zx, l), z)[0]
                Hs = ca.substitute(Hs, ca.vertcat(z, zmu), ca.vertcat(X[l], Uc[l], mu[l + 1]))
                zl = ca.vertcat(X[l], Uc[l])
            else:                                        # the last sample: its information only
                Hs = ca.substitute(ca.hessian(phi(zx, S), zx)[0], zx, X[S])
                zl = X[S]
            for blk in _coupled_blocks(Hs.sparsity()):
                T = ca.jacobian(zl[blk], U)              # (len(blk), m)
                Hb = _psd_projection(Hs[blk, blk])
                W = ca.mtimes(Hb, T)                     # rows of Hb T
                for p in range(len(blk)):
                    for a in range(m):
                        if T[p, a].is_zero():
                            continue
                        for b in range(a, m):
                            if W[p, b].is_zero():
                                continue
                            H[a][b] = H[a][b] + T[p, a] * W[p, b]
        return ca.blockcat([[H[min(a, b)][max(a, b)] for b in range(m)] for a in range(m)])

    def _psi(self, d, P0, Svec, trajectory: bool = False):
        """Psi: the covariance recursion from P0 with the scaled gains Svec (3S,), summed stage costs
        (and the scaled covariances after every update if ``trajectory``)."""
        target = ScaledTarget.build(self.problem, [d[k] for k in range(4)])
        P = _sym_entries(P0)
        J, traj = 0, []
        for j in range(self.S):
            P = self.model.cov_step(P, (Svec[3 * j], Svec[3 * j + 1], Svec[3 * j + 2]), target.Ft, target.Qt)
            J = J + self.model.stage_cost(P, target)
            traj.append(ca.vertcat(*[P[a][b] for a, b in SYM_INDEX]))
        return (J, traj) if trajectory else J

    def _instance_kernel(self) -> ca.Function:
        """Y (16, row-major) -> (d (4), P0 (10)): D and the scaled covariance ``D^-1 Y^-1 D^-1``."""
        Yv = ca.SX.sym("Y", 16)
        Y = [[0.5 * (Yv[4 * a + b] + Yv[4 * b + a]) for b in range(4)] for a in range(4)]
        P = _cholesky_inverse(Y)
        d = [ca.sqrt(P[a][a]) for a in range(4)]
        P0 = [P[a][b] / (d[a] * d[b]) for a, b in SYM_INDEX]
        return ca.Function("instance", [Yv], [ca.vertcat(*d), ca.vertcat(*P0)])

    def _scale_kernel(self, i: int) -> ca.Function:
        """UAV i's physical commands (m, stage order) -> scaled, clipped to [-1, 1]."""
        u = ca.SX.sym("u", self.m)
        c, h = self.u_centre[i], self.u_half[i]
        return ca.Function(f"scale{i}", [u], [ca.vertcat(*[ca.fmin(ca.fmax((u[k] - c[k % 2]) / h[k % 2], -1), 1)
                                                          for k in range(self.m)])])

    def _plan_kernel(self, i: int) -> ca.Function:
        """UAV i's scaled commands (m) -> physical, clipped to the bounds of eq. (2)."""
        U = ca.SX.sym("U", self.m)
        c, h = self.u_centre[i], self.u_half[i]
        lo, hi = self.problem.control_lower[i], self.problem.control_upper[i]
        out = [ca.fmin(ca.fmax(c[k % 2] + h[k % 2] * ca.fmin(ca.fmax(U[k], -1), 1), lo[k % 2]), hi[k % 2])
               for k in range(self.m)]
        return ca.Function(f"plan{i}", [U], [ca.vertcat(*out)])

    def _probe_kernel(self, i: int) -> ca.Function:
        """x_i -> (m, 5): UAV i's scaled commands of the five probe plans (ocp.prediction.probe_plans)."""
        x = ca.SX.sym("x", 5)
        hold = [ca.fmin(ca.fmax(v, -1), 1) for v in self._vh(i, x)]
        cols = []
        for k in range(5):
            u = list(hold)
            if k > 0:
                comp, value = {1: (1, 1.0), 2: (1, -1.0), 3: (0, 1.0), 4: (0, -1.0)}[k]
                u[comp] = value
            cols.append(ca.vertcat(*(u * self.N)))
        return ca.Function(f"probe{i}", [x], [ca.horzcat(*cols)])

    # ------------------------------------------------------ MX composition
    def _build(self):
        n, m, ns = self.n, self.m, self.ns
        r = ca.MX.sym("r", self.n_raw)
        plan_in = ca.MX.sym("plan", self.nu)
        Uin = ca.MX.sym("U", self.nu)
        c_in = ca.MX.sym("c", 3)                         # [J_hold, 1/sigma, given (1) or computed (0)]
        c_obj = ca.MX.sym("c", 2)
        X = ca.reshape(r[:5 * n], 5, n)                  # column i: UAV i's state
        mean = r[5 * n:5 * n + 4]
        d, P0 = self._instance_kernel()(r[5 * n + 4:])
        Sp = ca.SX.sym("S", ns)
        dp, P0p = ca.SX.sym("d", 4), ca.SX.sym("P0", NP_)
        psi_expr, traj = self._psi(dp, P0p, Sp, trajectory=True)
        psiJ = ca.Function("psi", [Sp, dp, P0p], [psi_expr])
        psiG = ca.Function("psi_grad", [Sp, dp, P0p], [psi_expr, ca.gradient(psi_expr, Sp)])
        kern = {}
        for grp in self.groups:
            rep = grp[0]
            kern[rep] = dict(info=self._info_kernel(rep), deriv=self._deriv_kernel(rep), scale=self._scale_kernel(rep),
                             plan=self._plan_kernel(rep), probe=self._probe_kernel(rep))
        Pm = ca.reshape(plan_in, 2 * n, self.N)          # column k: stage k, rows 2i + c

        def per_uav(values, rows):
            """Columns of a per-group map output back into UAV order: (rows, n)."""
            cols = [None] * n
            for grp, val in values:
                for pos, i in enumerate(grp):
                    cols[i] = val[:, pos]
            return ca.horzcat(*cols)

        def info_sum(Ucols):
            S = 0
            for grp in self.groups:
                k = kern[grp[0]]["info"].map(len(grp))
                S = S + ca.sum2(k(X[:, grp], mean, d, Ucols[:, grp]))
            return S

        # probes: J of the five probe plans
        probeU = [None] * n
        for grp in self.groups:
            pu = kern[grp[0]]["probe"].map(len(grp))(X[:, grp])      # (m, 5 n_g)
            for pos, i in enumerate(grp):
                probeU[i] = pu[:, 5 * pos:5 * pos + 5]
        Js = []
        for k in range(5):
            Js.append(psiJ(info_sum(ca.horzcat(*[probeU[i][:, k] for i in range(n)])), d, P0))
        J5 = ca.vertcat(*Js)
        self.probes = ca.Function("rti_probes", [r], [J5], ["r"], ["J"])
        # the normalization of ocp.prediction.normalization_from_values, or the given one (flag c[2] = 1)
        spread = ca.mmax(ca.fabs(J5[1:] - J5[0]))
        sigma = self.problem.settings.objective_scale * ca.fmax(ca.fmax(spread, 1e-12 * ca.fmax(1, ca.fabs(J5[0]))),
                                                                1e-300)
        c = ca.if_else(c_in[2] > 0.5, c_in[:2], ca.vertcat(J5[0], 1 / sigma))

        # scaled commands of the plan, UAV by UAV
        Ug = []
        for grp in self.groups:
            cols = ca.horzcat(*[ca.reshape(Pm[2 * i:2 * i + 2, :], m, 1) for i in grp])
            Ug.append((grp, kern[grp[0]]["scale"].map(len(grp))(cols)))
        Ucols = per_uav(Ug, m)
        S = info_sum(Ucols)
        J, lam = psiG(S, d, P0)
        gs, Hs, sms = [], [], 0
        for grp in self.groups:
            g_, H_, sm_ = kern[grp[0]]["deriv"].map(len(grp))(X[:, grp], mean, d, Ucols[:, grp], lam, c)
            gs.append((grp, g_))
            Hs.append((grp, H_))
            sms = sms + ca.sum2(sm_)
        g = ca.reshape(per_uav(gs, m), self.nu, 1)
        Hcols = [None] * n
        for grp, H_ in Hs:
            for pos, i in enumerate(grp):
                Hcols[i] = H_[:, pos * m:(pos + 1) * m]
        H = ca.horzcat(*Hcols)
        Uvec = ca.reshape(Ucols, self.nu, 1)
        rho = self.problem.settings.smoothing
        phi = (J - c[0]) * c[1] + rho * sms
        outs = [phi, g, H, -1 - Uvec, 1 - Uvec]
        names = ["Phi", "g", "H", "lbx", "ubx"]
        if self.curvature:
            trajf = ca.Function("psi_traj", [Sp, dp, P0p], [ca.horzcat(*traj), ca.jacobian(ca.vertcat(*traj), Sp)])
            Pt, JP = trajf(S, d, P0)
            Gcols = [None] * n
            for grp in self.groups:
                rep = grp[0]
                xs_, Us_, ds_, ms_ = ca.SX.sym("x", 5), ca.SX.sym("U", m), ca.SX.sym("d", 4), ca.SX.sym("mean", 4)
                share = kern[rep]["info"](xs_, ms_, ds_, Us_)
                Gk = ca.Function(f"G{rep}", [xs_, ms_, ds_, Us_], [ca.jacobian(share, Us_)]).map(len(grp))
                G_ = Gk(X[:, grp], mean, d, Ucols[:, grp])
                for pos, i in enumerate(grp):
                    Gcols[i] = G_[:, pos * m:(pos + 1) * m]
            outs += [ca.horzcat(*Gcols), Pt, JP, d]
            names += ["G", "P", "JP", "d"]
        outs += [Uvec, c]
        names += ["U", "c_used"]
        outs = [ca.densify(o) for o in outs]
        self.linearize = ca.Function("rti_linearize", [r, plan_in, c_in], outs, ["r", "plan", "c"], names)
        # objective and physical plan at U
        Uc = ca.reshape(Uin, m, n)
        sm_all, plan_cols = 0, [None] * n
        for grp in self.groups:
            xs_, Us_ = ca.SX.sym("x", 5), ca.SX.sym("U", m)
            smk = ca.Function(f"smooth{grp[0]}", [xs_, Us_], [self._smoothing(grp[0], xs_, Us_)]).map(len(grp))
            sm_all = sm_all + ca.sum2(smk(X[:, grp], Uc[:, grp]))
            pc = kern[grp[0]]["plan"].map(len(grp))(Uc[:, grp])
            for pos, i in enumerate(grp):
                plan_cols[i] = ca.reshape(pc[:, pos], 2, self.N)
        plan_out = ca.reshape(ca.vertcat(*plan_cols), self.nu, 1)      # rows 2i + c, columns k -> plan order
        phi_U = (psiJ(info_sum(Uc), d, P0) - c_obj[0]) * c_obj[1] + rho * sm_all
        self.objective = ca.Function("rti_objective", [r, Uin, c_obj], [phi_U, plan_out], ["r", "U", "c"],
                                     ["Phi", "plan"])
    def functions(self) -> list[ca.Function]:
        """The functions to compile: ``linearize``, ``objective``, ``probes``."""
        return [self.linearize, self.objective, self.probes]

    # ------------------------------------------------------------ numerics
    def raw(self, uav_state: np.ndarray, target_mean: np.ndarray, target_information: np.ndarray,
            out: np.ndarray | None = None) -> np.ndarray:
        """The raw instance vector r (n_raw,)."""
        r = np.empty(self.n_raw) if out is None else out
        k = 5 * self.n
        r[:k] = np.asarray(uav_state, dtype=float).reshape(-1)
        r[k:k + 4] = target_mean
        r[k + 4:] = np.asarray(target_information, dtype=float).reshape(-1)
        return r

    def scale_plan(self, plan: np.ndarray) -> np.ndarray:
        """Physical plan (N, n, 2) -> scaled commands U (nu,), UAV by UAV."""
        u = (np.asarray(plan, dtype=float) - self.u_centre) / self.u_half
        return np.ascontiguousarray(u.transpose(1, 0, 2)).reshape(-1)

    def plan(self, U: np.ndarray) -> np.ndarray:
        """Scaled commands (nu,) -> the physical plan (N, n, 2), inside the bounds of eq. (2)."""
        u_hat = np.clip(np.asarray(U).reshape(self.n, self.N, 2), -1.0, 1.0).transpose(1, 0, 2)
        plan = self.u_centre + self.u_half * u_hat
        return np.minimum(np.maximum(plan, self.problem.control_lower), self.problem.control_upper)


def _coupled_blocks(sp: ca.Sparsity) -> list[list[int]]:
    """Index groups of a symmetric sparsity pattern that are coupled (connected components), skipping empty rows."""
    n = sp.size1()
    rows, cols = sp.get_triplet()
    adj: dict[int, set[int]] = {i: set() for i in range(n)}
    for r, c in zip(rows, cols):
        adj[r].add(c)
        adj[c].add(r)
    seen, groups = set(), []
    for i in range(n):
        if i in seen or not adj[i]:
            continue
        stack, comp = [i], []
        seen.add(i)
        while stack:
            k = stack.pop()
            comp.append(k)
            for q in adj[k]:
                if q not in seen:
                    seen.add(q)
                    stack.append(q)
        groups.append(sorted(comp))
    return groups


def _psd_projection(A: ca.SX) -> ca.SX:
    """Projection of a symmetric 1x1 or 2x2 SX matrix onto the positive semidefinite cone (closed form).

    For eigenvalues ``l- <= l+``: ``A+ = t / (t - s) (A - s I)`` with ``t = max(l+, 0)``,
    ``s = min(l-, 0)`` (= A if A >= 0, 0 if A <= 0, ``l+ v v^T`` otherwise).
    """
    if A.size1() == 1:
        return ca.fmax(A, 0)
    if A.size1() != 2:
        raise ValueError(f"stage Hessian block of size {A.size1()}: only 1x1 and 2x2 blocks are projected in "
                         "closed form")
    a, b, c = A[0, 0], 0.5 * (A[0, 1] + A[1, 0]), A[1, 1]
    mean, rad = 0.5 * (a + c), ca.sqrt(0.25 * (a - c) ** 2 + b * b)
    t, s = ca.fmax(mean + rad, 0), ca.fmin(mean - rad, 0)
    scale = t / ca.fmax(t - s, 1e-300)
    return scale * ca.blockcat([[a - s, b], [b, c - s]])
