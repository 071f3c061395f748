"""``rti``: real-time iterations of a structure-exploiting SQP on the condensed problem.

At every sample time the backend takes one SQP step (Diehl, Bock and
Schloeder's real-time iteration) on the normalized objective Phi of
:func:`ocp.prediction.normalized_objective`, condensed over the commands
(:mod:`ocp.backends.casadi.condensed`), warm started from the previous plan
shifted one stage:

1. one compiled evaluation of J, its gradient and the curvature pieces at the guess;
2. the Hessian model, convex by construction (see below);
3. one QP in the command step, with the command bounds of eq. (2) as simple bounds;
4. a short backtracking on Phi (``line_search``), so that a step never makes the plan worse;
5. the plan ``u_hat + alpha du`` clipped to [-1, 1]: inside the bounds exactly.

**Hessian model.** J = Psi(S(U)) with Psi convex in the fused position
information S (for ``logdet`` and ``trace``), and S a sum of per-UAV terms.
The exact Hessian is ``G^T W G + blockdiag_i(B_i)`` (``condensed``). The
default model keeps, for every UAV, its own block ``B_i`` (the exact curvature
of its sensor geometry and turning kinematics), projected onto the positive
semidefinite cone stage by stage (2x2 blocks in closed form), plus the exact
smoothing term. The cross-UAV blocks of ``G^T W G``
(positive semidefinite, small once the geometry has opened) are left out.
The QP then splits into one (2N)-variable QP per UAV, so the cost of a step
grows linearly with the team. ``hessian = "gauss-newton"`` keeps only the
Gauss-Newton part (plus a small Levenberg-Marquardt term), the classical
generalized Gauss-Newton RTI; ``docs/nmpc.md`` compares the two.

Options (``[nmpc.options.rti]``):

``qpsol`` : ``"qrqp"`` (default) | ``"daqp"`` | ``"qpoases"`` | ``"hpipm"`` | ``"osqp"`` | ``"proxqp"``
    the QP solver (all ship with CasADi); ``qpsol_options``: a table passed to it. qrqp, osqp,
    proxqp and hpipm solve one QP with the block-diagonal Hessian, daqp and qpoases one
    dense QP per UAV (``docs/nmpc.md`` compares them).
``hessian`` : ``"projected"`` (default: every UAV's exact block, made positive semidefinite stage by
    stage in closed form) | ``"clipped"`` (the exact block, eigenvalues clipped at zero) |
    ``"gauss-newton"`` (Gauss-Newton curvature only, plus a small Levenberg-Marquardt term).
``entropy_curvature`` : add the Gauss-Newton curvature of -log det Y to the blocks (default false).
``iterations`` : SQP iterations per sample (default 1: the real-time iteration).
``qp_iterations`` : the cap on the QP solver's own iterations per QP (default 100 for the active-set
    solvers: qrqp ``max_iter``, daqp ``iter_limit``, qpoases ``nWSR``; osqp, proxqp and hpipm keep
    their own limits unless it is set: ``max_iter``, ``max_iter``, ``iter_max``). It bounds
    the cost of a step: a QP that reaches it fails with the status ``"QP iteration cap"``, the
    controller flies its fallback and counts the step (``meta["qp_cap_hits"]``), and the next step's
    QP starts from the active set the capped one had reached, so that a cold start spread over a
    few steps converges as it would in one.
``line_search`` : backtracking on Phi (default true; false takes every full step).
``prepare`` : split every step into a preparation phase, run between two sample times at the
    predicted next instance (:meth:`NMPCController.prepare`), and a feedback phase that only
    solves the prepared QP when the estimate arrives (default false; ``iterations = 1`` only).
``codegen`` : evaluate compiled C code, built once per problem structure (default true).
``onboard`` : in the closed loop, run the filter update and this iteration as one compiled call
    per sample (:mod:`ocp.backends.casadi.onboard`; default false: the Python path).
``verbose`` : show the QP solver's output.

A QP that fails or reaches ``qp_iterations``, a QP step outside the QP's own bounds
``-1 - U <= du <= 1 - U`` by more than ``QP_BOX_TOL`` (a solver that returns without an error but
not at a feasible point), or a non-finite linearization returns ``success = False`` (the
controller then flies its fallback and counts the step). The largest excess of the step over its
bounds, scaled commands, is reported in ``extra["qp_bound_violation"]`` (0 inside them); excesses
up to ``QP_BOX_TOL`` are round-off of the QP solver and are removed by the clip of the plan.
"""
from __future__ import annotations

import math
import time
from typing import Any, Literal, Mapping, get_args

import casadi as ca
import numpy as np
from pydantic import Field

from .. import register_backend
from ..base import Backend, BackendSolution, PlanningInstance, WarmStart
from ....core.budget import SizeEstimate
from .codegen import BufferedCall, cached_functions, codegen_default, problem_structure
from .condensed import CondensedModel
from .c_stdio import first_line as _first_line, silenced as _silenced
from .option_types import check_qp_option_types
from .stage_model import NP_, SYM_INDEX
from ....core.errors import ConfigError
from ....core.settings import Settings
from ...protocol import QP_CAP_STATUS
from ...prediction import Normalization
from ...problem import NMPCSettings, TrackingProblem

QpSolver = Literal["qrqp", "daqp", "qpoases", "hpipm", "osqp", "proxqp"]
HessianModel = Literal["projected", "clipped", "gauss-newton"]
QP_SOLVERS: tuple[str, ...] = get_args(QpSolver)
HESSIANS: tuple[str, ...] = get_args(HessianModel)
_LM = 1e-6            # Levenberg-Marquardt term of the gauss-newton Hessian, relative to its largest diagonal
_REG = 1e-10          # absolute floor added to every QP Hessian's diagonal (Phi units)
_ARMIJO = 1e-4
_BACKTRACKS = 4       # step sizes 1, 1/2, 1/4, 1/8, 1/16
QP_BOX_TOL = 1e-6
"""Largest excess of a QP step over its bounds accepted as the QP solver's round-off (scaled
commands, whose range is 2; daqp and osqp leave up to about 3e-9, qrqp and qpOASES about 1e-14)."""
_FRESH_BUFFER = ("hpipm",)
"""QP solvers evaluated through a new CasADi buffer for every QP: hpipm, called again through the
same buffer on a QP with other data, returns steps up to a whole range outside their bounds."""


_JOINT_QP = ("qrqp", "osqp", "proxqp", "hpipm")      # one block-diagonal QP; the others: one QP per UAV
_ACTIVE_SET = ("qrqp", "daqp", "qpoases")           # capped by default; the others keep their own limits
QP_ITERATIONS = 100    # default cap on the QP solver's iterations (docs/nmpc.md, "Worst case")


def _qp_cap(plugin: str, cap: int) -> dict:
    """The QP solver's option that caps its iterations at ``cap``."""
    options: dict[str, dict[str, Any]] = {
        "qrqp": {"max_iter": cap}, "daqp": {"daqp": {"iter_limit": cap}}, "qpoases": {"nWSR": cap},
        "hpipm": {"hpipm": {"iter_max": cap}}, "osqp": {"osqp": {"max_iter": cap}},
        "proxqp": {"proxqp": {"max_iter": cap}}}
    return options[plugin]


def _merge(base: dict, extra: dict) -> dict:
    """``base`` updated by ``extra``, nested tables merged key by key."""
    out = dict(base)
    for key, value in extra.items():
        out[key] = _merge(out[key], value) if isinstance(value, dict) and isinstance(out.get(key), dict) else value
    return out


def _hit_cap(stats: Mapping[str, Any]) -> bool:
    """Whether a failed QP stopped at its iteration cap (CasADi's unified status, or the solver's own)."""
    return (stats.get("unified_return_status") == "SOLVER_RET_LIMITED"
            or stats.get("return_status") in ("maximum iterations reached", -4))   # osqp, daqp


def _qp_defaults(plugin: str, verbose: bool, blocks: int, m: int) -> dict:
    """Options of the QP solver (silent unless verbose, tight tolerances): ``blocks`` diagonal blocks of size m."""
    if plugin == "qrqp":
        return {"print_iter": verbose, "print_header": verbose, "print_info": verbose}
    if plugin == "daqp":
        return {}
    if plugin == "qpoases":
        return {"printLevel": "tabular" if verbose else "none", "sparse": False, "schur": False,
                "hessian_type": "posdef"}
    if plugin == "hpipm":                 # one stage per block, no states
        return {"N": blocks, "nx": [0] * (blocks + 1), "nu": [m] * blocks + [0], "ng": [0] * (blocks + 1),
                "hpipm": {"mode": "robust", "iter_max": 100, "res_g_max": 1e-9, "res_b_max": 1e-10,
                          "res_d_max": 1e-10, "res_m_max": 1e-10}}
    if plugin == "osqp":
        return {"osqp": {"verbose": verbose, "eps_abs": 1e-9, "eps_rel": 1e-9, "polish": True, "max_iter": 20000}}
    return {"proxqp": {"eps_abs": 1e-9}}                                    # proxqp


class RTIOptions(Settings):
    """Options of the real-time iteration backend (``[nmpc.options.rti]``, docs/nmpc.md)."""

    qpsol: QpSolver = Field("qrqp", description="QP solver shipped with CasADi")
    qpsol_options: dict[str, Any] = Field(default_factory=dict, description="options passed to the QP solver")
    hessian: HessianModel = Field("projected", description="convex model of the curvature: exact blocks "
                                       "projected onto PSD, clipped, or generalized Gauss-Newton")
    entropy_curvature: bool = Field(False, description="add the convex -log det Y curvature of the lifted "
                                    "information (objective logdet or trace only)")
    iterations: int = Field(1, ge=1, le=1000, description="SQP iterations per sample (1 = real-time iteration)")
    qp_iterations: int = Field(QP_ITERATIONS, ge=1, le=100000, description="cap on the QP solver's iterations per "
                               "QP; a QP that reaches it fails and the controller flies its fallback")
    line_search: bool = Field(True, description="Armijo backtracking on the step (1, 1/2, ..., 1/16)")
    prepare: bool = Field(False, description="linearize around the shifted guess before the new estimate arrives")
    codegen: bool = Field(True, description="compile the QP data functions to C (cached per problem structure; "
                          "unset: true unless UAVTRACK_CODEGEN=0)")
    onboard: bool = Field(False, description="closed loop: filter update and iteration in one compiled call per "
                          "sample (qrqp, projected Hessian, one iteration, no preparation)")
    verbose: bool = Field(False, description="print the QP solver's output")


def _dry_run_qp(qp: ca.Function, plugin: str, nq: int, user: dict, verbose: bool) -> None:
    """Solve a trivial QP of the real one's structure (H = I, g = +-1, the unit box) with the user's
    options: options the solver accepts but then fails every QP with (``max_iter = -1``) are refused."""
    g = np.where(np.arange(nq) % 2 == 0, 1.0, -1.0)
    try:
        with _silenced(not verbose):
            qp(h=ca.DM(qp.sparsity_in("h")) + ca.DM.eye(nq), g=g, lbx=-np.ones(nq), ubx=np.ones(nq))
    except RuntimeError as err:
        raise ConfigError(f"[nmpc.options.rti] qpsol_options = {user!r}: the QP solver {plugin!r} fails a trivial "
                          f"QP with them ({_first_line(err)}); check their values against the solver's "
                          "documentation") from None


@register_backend
class RTIBackend(Backend):
    """Real-time iteration: one convex QP per sample on the condensed problem (fast, linear in the team)."""

    name = "rti"
    normalizes_in_solve = True         # the controller need not call normalization() first
    supported_constraints = frozenset()
    options_model = RTIOptions
    hard_bounds = True
    settings: RTIOptions

    # Measured builds of the condensed functions (uncompiled, 2 and 4 UAVs, horizon x stage_span
    # S = 9 .. 400 samples): time 6.5 s x (S / 100)^2, peak memory 90 MB + 28 MB x (S / 100)^1.8,
    # both nearly independent of the team size (docs/reliability.md).
    _SECONDS_AT_100, _TIME_EXPONENT = 6.5, 2.0
    _BASE_MEMORY_GB, _MEMORY_AT_100_GB, _MEMORY_EXPONENT = 0.09, 0.028, 1.8

    @classmethod
    def size_estimate(cls, n_uavs: int, settings: NMPCSettings,
                      options: Mapping[str, Any] | None = None) -> SizeEstimate:
        """The condensed model's graphs grow with the square of the look-ahead ``horizon x stage_span``."""
        scale = settings.horizon * settings.span / 100.0
        return SizeEstimate(memory_gb=cls._BASE_MEMORY_GB + cls._MEMORY_AT_100_GB * scale ** cls._MEMORY_EXPONENT,
                            seconds=cls._SECONDS_AT_100 * scale ** cls._TIME_EXPONENT,
                            basis="horizon x stage_span")

    def __init__(self, problem: TrackingProblem, options: Mapping[str, Any] | None = None):
        super().__init__(problem, options)
        self.hessian = self.settings.hessian
        self.curvature = self.hessian == "gauss-newton" or self.settings.entropy_curvature
        if self.curvature and problem.objective not in ("logdet", "trace"):
            raise ConfigError(f"[nmpc.options.rti] hessian = 'gauss-newton' and entropy_curvature = true need "
                              f"objective logdet or trace (-det Y is not convex in Y); got {problem.objective!r}")
        blocks = {"projected": "projected", "clipped": "exact", "gauss-newton": "none"}[self.hessian]
        cm = self.model = CondensedModel(problem, hessian=blocks, curvature=self.curvature, build=False)
        self.n, self.N, self.m = cm.n, cm.N, cm.m
        names = ["rti_linearize", "rti_objective", "rti_probes"]
        structure = {"problem": problem_structure(problem), "blocks": blocks, "curvature": self.curvature}
        fns, self.compiled = cached_functions(
            "rti", structure, names,
            lambda: CondensedModel(problem, hessian=blocks, curvature=self.curvature).functions(),
            compile=self.settings.codegen if "codegen" in self.settings.model_fields_set else codegen_default(),
            what=f"the RTI functions of a {cm.n}-UAV problem")
        self._build_buffers(fns)
        self._build_qps()
        self._instance_key: bytes | None = None
        self._carry: np.ndarray | None = None     # multipliers of a QP stopped at the cap
        self.qp_cap_hits = 0
        lo, hi = problem.control_lower, problem.control_upper
        self._lo, self._hi = lo, hi
        self._iterations = self.settings.iterations
        self._line_search = self.settings.line_search
        self._modify = self.hessian != "projected" or self.curvature
        self._objective_scale = problem.settings.objective_scale
        self.prepares = self.settings.prepare and self._iterations == 1
        self._prepared: tuple | None = None

    # ------------------------------------------------------------- setup
    def _build_buffers(self, fns: dict[str, ca.Function]) -> None:
        cm, n, m = self.model, self.n, self.m
        nu, S, ns = cm.nu, cm.S, cm.ns
        self.r = np.zeros(cm.n_raw)
        self.plan_in = np.zeros(nu)
        self.U = np.zeros(nu)
        self.c = np.zeros(3)                       # [J_hold, 1/sigma, given (1) or computed inside (0)]
        self.c_used = np.zeros(2)
        self.phi = np.zeros(1)
        self.g = np.zeros(nu)
        self.H = np.zeros((m, m * n), order="F")
        self.lbx = np.zeros(nu)
        self.ubx = np.zeros(nu)
        outs = [self.phi, self.g, self.H, self.lbx, self.ubx]
        if self.curvature:
            self.G = np.zeros((ns, m * n), order="F")
            self.P = np.zeros((NP_, S), order="F")
            self.JP = np.zeros((NP_ * S, ns), order="F")
            self.d = np.zeros(4)
            outs += [self.G, self.P, self.JP, self.d]
        outs += [self.U, self.c_used]
        self._lin = BufferedCall(fns["rti_linearize"], [self.r, self.plan_in, self.c], outs)
        self.Utry = np.zeros(nu)
        self.phi_try = np.zeros(1)
        self.plan_out = np.zeros(nu)
        self._obj = BufferedCall(fns["rti_objective"], [self.r, self.Utry, self.c_used], [self.phi_try, self.plan_out])
        self._plan_shape = (self.N, self.n, 2)
        self.J5 = np.zeros(5)
        self._probes = BufferedCall(fns["rti_probes"], [self.r], [self.J5])
        E = np.zeros((16, NP_))                     # full symmetric 4x4 from the 10 unique entries
        for e, (i, j) in enumerate(SYM_INDEX):
            E[4 * i + j, e] = 1.0
            E[4 * j + i, e] = 1.0
        self._E = E
        self._Rs = self.problem.settings.smoothing * cm.smoothing_hessian()

    def _build_qps(self) -> None:
        """The QP solver and its buffers, reading and writing the arrays of the linearization in place.

        Solvers that exploit sparsity (qrqp, osqp, proxqp, hpipm) get one QP with the
        block-diagonal Hessian (one dense block per UAV; its nonzeros, column by column, are
        exactly the H buffer). The dense solvers (daqp, qpoases) get one QP per UAV, called
        through one buffer per UAV that reads and writes that UAV's slices.
        """
        n, m = self.n, self.m
        o = self.settings
        plugin = o.qpsol
        joint = plugin in _JOINT_QP
        nq = n * m if joint else m
        check_qp_option_types(plugin, o.qpsol_options, "[nmpc.options.rti] qpsol_options")
        opts = _qp_defaults(plugin, o.verbose, n if joint else 1, m)
        if plugin in _ACTIVE_SET or "qp_iterations" in o.model_fields_set:
            opts = _merge(opts, _qp_cap(plugin, o.qp_iterations))
        opts = _merge(opts, dict(o.qpsol_options))
        opts["error_on_fail"] = True
        hsp = ca.diagcat(*[ca.Sparsity.dense(m, m)] * n) if joint else ca.Sparsity.dense(m, m)
        try:
            with _silenced(not o.verbose):
                qp = ca.conic("rti_qp", plugin, {"h": hsp, "a": ca.Sparsity(0, nq)}, opts)
        except RuntimeError as err:
            raise ConfigError(f"[nmpc.options.rti] the QP solver {plugin!r} refused the options "
                              f"{sorted(o.qpsol_options)}: {_first_line(err)}") from None
        if o.qpsol_options:
            _dry_run_qp(qp, plugin, nq, dict(o.qpsol_options), o.verbose)
        self.du = np.zeros(n * m)
        self.lam = np.zeros(n * m)
        self.lam0 = np.zeros(n * m)
        parts = [slice(0, n * m)] if joint else [slice(i * m, (i + 1) * m) for i in range(n)]
        self._qps = []
        self._qp_buffers: list[tuple[ca.Function, list[np.ndarray], list[np.ndarray]]] = []
        self._fresh_buffers = plugin in _FRESH_BUFFER
        self._qp_excess = np.zeros(n * m)
        self.qp_bound_violation = 0.0
        with _silenced(not o.verbose):     # qpOASES prints a banner when its memory is created
            for sl in parts:
                cols = self.H[:, sl] if not joint else self.H
                ins = {"h": cols, "g": self.g[sl], "lbx": self.lbx[sl], "ubx": self.ubx[sl], "lam_x0": self.lam0[sl]}
                outs = {"x": self.du[sl], "lam_x": self.lam[sl]}
                buffers = (qp, [ins.get(k, np.zeros(qp.nnz_in(k))) for k in qp.name_in()],
                           [outs.get(k, np.zeros(qp.nnz_out(k))) for k in qp.name_out()])
                self._qp_buffers.append(buffers)
                self._qps.append(BufferedCall(*buffers))

    # ------------------------------------------------------------ numerics
    def _set_instance(self, instance: PlanningInstance) -> None:
        x, m, Y = instance.uav_state, instance.target_mean, instance.target_information
        key = x.tobytes() + m.tobytes() + Y.tobytes()
        if key != self._instance_key:
            self.model.raw(x, m, Y, out=self.r)
            self._probes()
            self._instance_key = key

    def probe_objectives(self, instance: PlanningInstance) -> np.ndarray:
        self._set_instance(instance)
        return self.J5.copy()

    def normalization(self, instance: PlanningInstance) -> Normalization:
        """The instance's normalization from the compiled probe rollouts (same formula as
        :func:`ocp.prediction.normalization_from_values`, on Python floats)."""
        if instance.normalization is not None:
            return instance.normalization
        self._set_instance(instance)
        J = self.J5.tolist()
        if not all(math.isfinite(v) for v in J):
            raise ValueError(f"need the 5 finite probe objectives, got {J!r}")
        spread = max(abs(v - J[0]) for v in J[1:])
        floor = 1e-12 * max(1.0, abs(J[0]))
        return Normalization(J_hold=J[0], sigma=self._objective_scale * max(spread, floor, 1e-300))

    def check_warm_start(self, warm: WarmStart) -> np.ndarray:
        plan = warm.plan
        if not (isinstance(plan, np.ndarray) and plan.shape == self._plan_shape and plan.dtype == np.float64
                and np.isfinite(plan).all()):
            return super().check_warm_start(warm)       # the one-line refusal (or a converted copy)
        return plan

    def solve(self, instance: PlanningInstance, warm: WarmStart) -> BackendSolution:
        """One (or ``iterations``) SQP step(s) from the warm start. Without ``instance.normalization``
        the normalization is computed inside the compiled linearization (reported in ``extra``)."""
        guess = self.check_warm_start(warm)
        t0 = time.perf_counter()
        prepared, self._prepared = self._prepared, None
        if (prepared is not None and instance.normalization is None and np.array_equal(prepared[0], guess)
                and np.array_equal(prepared[1], instance.uav_state)):
            return self._feedback(instance, t0)
        self._fill_instance(instance)
        norm = instance.normalization
        if norm is None:
            self.c.fill(0.0)
        else:
            self.c[0], self.c[1], self.c[2] = norm.J_hold, 1.0 / norm.sigma, 1.0
        self.plan_in[:] = guess.reshape(-1)
        self._set_multipliers(warm.data)
        alpha, phi, it = 1.0, float("nan"), 0
        for it in range(1, self._iterations + 1):
            if it > 1:
                self.plan_in[:] = self.plan_out
                self.lam0[:] = self.lam
            if self._lin() != 0 or not math.isfinite(self.phi[0]):
                if not (math.isfinite(self.c_used[0]) and math.isfinite(self.c_used[1])):
                    return self._failed(warm, "normalization failed: non-finite probe objectives", t0, it)
                return self._failed(warm, "non-finite linearization", t0, it)
            if self._modify:
                try:
                    self._modify_hessian()
                except (FloatingPointError, np.linalg.LinAlgError) as err:
                    return self._failed(warm, f"Hessian: {err}", t0, it)
            error = self._solve_qps()
            if error is not None:
                return self._failed(warm, error if error.startswith(QP_CAP_STATUS) else f"QP failed: {error}", t0, it)
            alpha, phi = self._step()
            if it < self._iterations and alpha * float(np.max(np.abs(self.du))) < 1e-12:
                break
        return BackendSolution(plan=self.plan_out.reshape(self._plan_shape).copy(), objective=phi, success=True,
                               status="rti", iterations=it, solve_time=time.perf_counter() - t0,
                               warm=self.lam.copy(),
                               extra={"step_size": alpha, "J_hold": float(self.c_used[0]),
                                      "sigma": 1.0 / float(self.c_used[1]),
                                      "qp_bound_violation": self.qp_bound_violation})

    # ------------------------------------------------- preparation / feedback
    def prepare(self, instance: PlanningInstance | None, warm: WarmStart | None) -> None:
        """Preparation phase (option ``prepare``): linearize at the predicted next instance.

        Called by :meth:`NMPCController.prepare` between two sample times with the instance
        predicted for the next one and the plan the next solve will be warm started from.
        The linearization (with its normalization and Hessian) and the QP data are kept in
        the buffers; the next :meth:`solve` of a matching warm start only solves the QP and
        evaluates the plan at the instance that actually arrived (the feedback phase).
        ``None`` discards a preparation.
        """
        self._prepared = None
        if instance is None or not self.prepares:
            return
        assert warm is not None, "prepare: an instance needs its warm start"
        self._fill_instance(instance)
        self.c.fill(0.0)
        self.plan_in[:] = warm.plan.reshape(-1)
        self._set_multipliers(warm.data)
        if self._lin() != 0 or not math.isfinite(self.phi[0]):
            return
        if self._modify:
            try:
                self._modify_hessian()
            except (FloatingPointError, np.linalg.LinAlgError):
                return
        self._prepared = (np.array(warm.plan, dtype=float), np.array(instance.uav_state, dtype=float))

    def _feedback(self, instance: PlanningInstance, t0: float) -> BackendSolution:
        """Feedback phase: the prepared QP, then Phi and the plan at the instance that arrived."""
        self._fill_instance(instance)
        error = self._solve_qps()
        if error is not None:
            return self._failed_plan(error if error.startswith(QP_CAP_STATUS) else f"QP failed: {error}", t0, 1)
        np.add(self.U, self.du, out=self.Utry)
        self.Utry.clip(-1.0, 1.0, out=self.Utry)
        self._obj()
        return BackendSolution(plan=self.plan_out.reshape(self._plan_shape).copy(), objective=float(self.phi_try[0]),
                               success=True, status="rti (prepared)", iterations=1,
                               solve_time=time.perf_counter() - t0, warm=self.lam.copy(),
                               extra={"step_size": 1.0, "J_hold": float(self.c_used[0]),
                                      "sigma": 1.0 / float(self.c_used[1]), "prepared": 1.0,
                                      "qp_bound_violation": self.qp_bound_violation})

    def _fill_instance(self, instance: PlanningInstance) -> None:
        r, k = self.r, 5 * self.n
        r[:k] = instance.uav_state.reshape(-1)
        r[k:k + 4] = instance.target_mean
        r[k + 4:] = instance.target_information.reshape(-1)
        self._instance_key = None

    def _set_multipliers(self, data) -> None:
        carry, self._carry = self._carry, None
        if isinstance(data, np.ndarray) and data.shape == self.lam0.shape:
            self.lam0[:] = data
        elif carry is not None:        # the step before stopped at the QP cap: go on from its active set
            self.lam0[:] = self.shift_warm(carry)
        else:
            self.lam0.fill(0.0)

    def _modify_hessian(self) -> None:
        """The non-default Hessian models, in place in H (m, m n)."""
        n, m = self.n, self.m
        Hb = np.transpose(self.H.reshape(m, n, m), (1, 0, 2))     # (n, m, m) view: H[:, i m + b] = H_i[a, b]
        if self.hessian == "clipped":
            B = Hb - self._Rs
            w, V = np.linalg.eigh(0.5 * (B + np.swapaxes(B, 1, 2)))
            np.maximum(w, 0.0, out=w)
            Hb[:] = (V * w[:, None, :]) @ np.swapaxes(V, 1, 2) + self._Rs
        if self.curvature:
            ggn = self._ggn_blocks() * self.c[1]
            if self.hessian == "gauss-newton":
                lm = _LM * np.max(np.abs(np.diagonal(ggn, axis1=1, axis2=2)), initial=0.0)
                ggn += lm * np.eye(m)
            Hb += ggn
        Hb += _REG * np.eye(m)
        if not np.all(np.isfinite(self.H)):
            raise FloatingPointError("non-finite Hessian")

    def _ggn_blocks(self) -> np.ndarray:
        """Per-UAV Gauss-Newton curvature of Psi through that UAV's information: (n, m, m).

        ``sum_j (dY_j/dS_i)^T (d2 c/dY2) (dY_j/dS_i)`` with c the stage cost as a function of
        the information Y_j (convex for logdet and trace), written with the covariance
        Jacobians: ``tr(Y dP Y dP) = ||L^T dP L||_F^2`` (logdet), ``2 tr(D^2 dP Y dP) =
        2 ||L^T dP D||_F^2`` (trace), ``Y = L L^T``.
        """
        cm, n, m, S, ns = self.model, self.n, self.m, self.model.S, self.model.ns
        Pm = (self._E @ self.P).T.reshape(S, 4, 4)              # scaled covariances after each update
        Y = np.linalg.inv(Pm)
        Lt = np.swapaxes(np.linalg.cholesky(0.5 * (Y + np.swapaxes(Y, 1, 2))), 1, 2)
        if self.problem.objective == "logdet":
            K = np.einsum("sab,scd->sacbd", Lt, Lt)
        else:
            K = np.sqrt(2.0) * np.einsum("sab,cd->sacbd", Lt, np.diag(self.d))
        C = K.reshape(S, 16, 16) @ self._E                      # (S, 16, 10): dP (unique entries) -> residual
        Z = (C @ self.JP.reshape(S, NP_, ns)).reshape(S * 16, ns)
        W = Z.T @ Z                                              # (ns, ns)
        G = self.G.reshape(ns, n, m)                             # G[k, i, a] = dS_k / dU_i[a]
        return np.einsum("kia,kl,lib->iab", G, W, G, optimize=True)

    def _solve_qps(self) -> str | None:
        """The QP(s) in the step, ``-1 - U <= du <= 1 - U``; an error text, or None.

        The step is checked against those bounds: its largest excess over them is kept in
        ``qp_bound_violation``, and one beyond :data:`QP_BOX_TOL` is an error (the solver
        returned a point that is not feasible for its QP)."""
        calls = [BufferedCall(*b) for b in self._qp_buffers] if self._fresh_buffers else self._qps
        try:
            for call in calls:
                call()
        except RuntimeError as err:
            if _hit_cap(call.stats()):
                self._carry = self.lam.copy()
                self.qp_cap_hits += 1
                return f"{QP_CAP_STATUS} ({self.settings.qp_iterations}) reached"
            return _first_line(err)
        if not np.isfinite(self.du).all():
            return "non-finite QP solution"
        excess = self._qp_excess
        np.subtract(self.du, self.ubx, out=excess)
        over = float(excess.max())
        np.subtract(self.lbx, self.du, out=excess)
        over = max(over, float(excess.max()), 0.0)
        self.qp_bound_violation = over
        if over > QP_BOX_TOL:
            return (f"the QP solver {self.settings.qpsol!r} returned a step {over:.3g} outside its bounds "
                    f"(scaled commands, tolerance {QP_BOX_TOL:g})")
        return None

    def _step(self) -> tuple[float, float]:
        """Step size and Phi at ``Utry = clip(U + alpha du)``: alpha = 1, or backtracked on Phi.

        Armijo's condition, with a tolerance of the round-off of J in Phi units (changes of J
        are divided by a small sigma).
        """
        U, du, Utry = self.U, self.du, self.Utry
        phi0 = float(self.phi[0])
        slope = min(float(self.g.dot(du)), 0.0)
        noise = 1e-12 * (1.0 + abs(self.c[0])) * self.c[1]
        alpha = 1.0
        for _ in range(_BACKTRACKS + 1 if self._line_search else 1):
            np.add(U, du if alpha == 1.0 else alpha * du, out=Utry)
            Utry.clip(-1.0, 1.0, out=Utry)
            self._obj()
            phi = float(self.phi_try[0])
            if not self._line_search or phi <= phi0 + _ARMIJO * alpha * slope + noise:
                return alpha, phi
            alpha *= 0.5
        Utry[:] = U                                       # no decrease found: keep the guess
        self._obj()
        return 0.0, float(self.phi_try[0])

    def _failed(self, warm: WarmStart, status: str, t0: float, iterations: int) -> BackendSolution:
        return self._failed_plan(status, t0, iterations)

    def _failed_plan(self, status: str, t0: float, iterations: int) -> BackendSolution:
        return BackendSolution(plan=np.full(self._plan_shape, np.nan), objective=float("nan"),
                               success=False, status=status[:200], iterations=iterations,
                               solve_time=time.perf_counter() - t0)

    def shift_warm(self, data: Any) -> Any:
        """Shift the bound multipliers one stage (the last stage keeps its own)."""
        if not isinstance(data, np.ndarray):
            return None
        lam = data.reshape(self.n, self.N, 2)
        return np.concatenate([lam[:, 1:], lam[:, -1:]], axis=1).ravel()

    def describe(self) -> dict[str, Any]:
        return {"backend": self.name, "options": self.settings.to_table(), "compiled": self.compiled,
                "n_commands": self.model.nu}
