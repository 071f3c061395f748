"""The onboard step of the ``rti`` controller as one CasADi function: filter update, then one RTI.

Per sample time a flight computer needs: fuse the new measurements into the target estimate
(the EIF of eq. 7-14 with its gate, :func:`~uavtrack.estimation.eif_graph.eif_step_function`),
then plan with one real-time iteration from the previous plan shifted one stage
(:mod:`ocp.backends.casadi.rti` on :class:`~ocp.backends.casadi.condensed.CondensedModel`), and
fly the plan's first command. :func:`onboard_functions` writes exactly that as one expression
graph, from the same pieces the Python path calls (the filter's graph, the condensed model's
``linearize`` and ``objective``, the QP solver qrqp), with everything the Python path decides by
branching written as selections:

1. the filter update (``predict = 0`` skips the time update: the first sample of a run);
2. the controller's checks: a UAV within its sensor's planning floor of the estimate flies the
   previous plan (:class:`~ocp.nmpc_controller.NMPCController`);
3. the warm start: the stored plan and bound multipliers shifted one stage (once per
   ``stage_span`` samples), or the hold plan when there is none;
4. the linearization at the warm start (normalization of Phi included), the QP of the step
   (qrqp, as the Python path: same options, its multipliers warm started);
5. the line search as fixed trial steps: Phi at ``clip(U + a du)`` for every ``a`` in
   1, 1/2, ..., 1/16, the first that meets Armijo's condition taken, else the guess kept
   (``line_search = false``: the full step);
6. the checks of the controller on the plan, the fallback (the previous plan shifted, or cruise)
   where one fails, and the memory of the next step: the plan, the multipliers and the age of
   the plan.

The controller's memory is an input and an output (``mem``, see :func:`memory_layout`); the
caller copies ``mem_next`` into ``mem`` between steps. The whole step has no data-dependent
branch except qrqp's own iterations. When qrqp fails, the function returns a non-zero status
(CasADi's generated code stops there); ``onboard_fallback``, the same step with the QP
replaced by the failure, gives the fallback of that case.

The QP's step is checked against the QP's own bounds ``-1 - U <= du <= 1 - U`` as the Python
path checks it (:meth:`RTIBackend._solve_qps`): an excess beyond ``QP_BOX_TOL`` is outcome 8
(the fallback). qrqp has the Python path's iteration cap (``qp_iterations``); a QP that stops
there fails as any other failed QP. Bound multipliers of a QP stopped at the cap (the Python
path's carry, ``RTIBackend._carry``) are an input in ``mem`` and start the next QP, shifted one
stage, when no multipliers of a solved QP are stored; the step itself never produces them (a failed
QP stops it), the closed loop (:mod:`uavtrack.sim.closed_loop.onboard`) hands such a sample to the
Python path.

Stats (output ``stats``, 9 numbers): the outcome code (:data:`OUTCOMES`), the index of the UAV
over the target (outcome 1), Phi of the plan flown (NaN on a fallback), the step size, J_hold,
sigma, the bound violation of the plan (NaN where the Python path does not report them), the
SQP iterations (0 or 1) and the QP step's largest excess over the QP's bounds (scaled commands;
NaN where no step was checked).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import cast

import casadi as ca
import numpy as np

from ....core.errors import ConfigError
from ....estimation.eif_graph import eif_step_function, eif_step_parameters
from ....estimation.sensors import SensorModel
from .condensed import CondensedModel
from .rti import _ARMIJO, _BACKTRACKS, QP_BOX_TOL, RTIBackend, RTIOptions, _merge, _qp_cap, _qp_defaults

OUTCOMES = {
    0: "rti",
    1: "UAV {uav} over the target estimate; previous plan flown",
    2: "non-finite linearization",
    3: "normalization failed: non-finite probe objectives",
    4: "QP failed: non-finite QP solution",
    5: "non-finite plan",
    6: "plan violates the bounds by {violation:.3g}",
    7: "QP failed: the QP solver qrqp returned an error",
    8: ("QP failed: the QP solver 'qrqp' returned a step {qp_violation:.3g} outside its bounds "
        f"(scaled commands, tolerance {QP_BOX_TOL:g})"),
}
"""Outcome codes of one onboard step and the status text the Python path records for each."""

N_STATS = 9
BOUND_TOL = 1e-9          # as ocp.nmpc_controller.BOUND_TOL
_BIG = float(np.finfo(float).max)


def _finite(v):
    return ca.fabs(v) <= _BIG


def unsupported(backend) -> str | None:
    """Why the onboard step cannot be written for ``backend`` (a built controller's backend), or None.

    It covers the ``rti`` backend with its default numerics: qrqp, the projected Hessian, one
    iteration per sample, no preparation phase, no time limit.
    """
    limit = getattr(getattr(backend, "problem", None), "settings", None)
    if limit is not None and limit.time_limit > 0:       # the backend then solves in a stoppable process
        return (f"the onboard step runs without a time limit; this scenario sets nmpc.time_limit = "
                f"{limit.time_limit:g} (allowed: 0)")
    if not isinstance(backend, RTIBackend):
        return f"the onboard step is written for the rti controller; got {getattr(backend, 'name', backend)!r}"
    o = cast(RTIOptions, backend.settings)
    wrong = []
    if o.qpsol != "qrqp":
        wrong.append(f"qpsol = {o.qpsol!r} (allowed: 'qrqp')")
    if o.hessian != "projected" or o.entropy_curvature:
        wrong.append("hessian = 'projected' without entropy_curvature")
    if o.iterations != 1:
        wrong.append(f"iterations = {o.iterations} (allowed: 1)")
    if o.prepare:
        wrong.append("prepare = true (allowed: false)")
    if wrong:
        return "the onboard step covers rti with its default numerics; this scenario sets " + ", ".join(wrong)
    return None


@dataclass(frozen=True)
class MemoryLayout:
    """Where the controller's memory lives in ``mem`` (length ``size``).

    ``plan`` (N n 2, plan order: the C-order ravel of an (N, n, 2) plan) the stored plan;
    ``lam`` (2 n N, UAV by UAV) its QP bound multipliers; then three flags: a plan is stored,
    multipliers are stored, and the age of the plan (samples since it was made); then ``carry``
    (2 n N) the multipliers of a QP stopped at its iteration cap and a flag: they are stored.
    """

    nu: int

    @property
    def size(self) -> int:
        return 3 * self.nu + 4

    @property
    def plan(self) -> slice:
        return slice(0, self.nu)

    @property
    def lam(self) -> slice:
        return slice(self.nu, 2 * self.nu)

    has_plan = property(lambda self: 2 * self.nu)
    has_lam = property(lambda self: 2 * self.nu + 1)
    age = property(lambda self: 2 * self.nu + 2)

    @property
    def carry(self) -> slice:
        return slice(2 * self.nu + 3, 3 * self.nu + 3)

    has_carry = property(lambda self: 3 * self.nu + 3)


def memory_layout(backend) -> MemoryLayout:
    return MemoryLayout(backend.model.nu)


def filter_parameters(scenario_eif) -> np.ndarray:
    """The filter's parameter vector (:func:`~uavtrack.estimation.eif_graph.eif_step_parameters`)."""
    return eif_step_parameters(scenario_eif.model, scenario_eif.sensors, scenario_eif.gate_probability)


def onboard_functions(backend, sensors, gated: bool, prefix: str = "") -> list[ca.Function]:
    """``onboard_step`` and ``onboard_fallback``: ``(x, P, z, uav, mem, par, predict) -> (x_post,
    y_post, Y_post, P_post, entropy, status, filter_ok, u, mem_next, stats)``.

    Inputs: ``x`` (4,) the posterior mean of the previous sample ``[x (m), vx (m/s), y (m), vy
    (m/s)]``; ``P`` (16,) its covariance, row-major; ``z`` (2n,) this sample's measurements,
    ``[range (m), bearing (rad)]`` per UAV, NaN where absent; ``uav`` (5n,) the UAV states now,
    ``[x (m), y (m), psi (rad), v (m/s), omega (rad/s)]`` per UAV; ``mem`` the controller's
    memory (:class:`MemoryLayout`); ``par`` the filter's parameters (:func:`filter_parameters`);
    ``predict`` (1,) 1 to run the time update first, 0 to fuse into ``x, P`` as they are.

    Outputs: the filter's (:func:`~uavtrack.estimation.eif_graph.eif_step_function`: the posterior,
    its entropy (nats), the status codes, ``filter_ok``), ``u`` (2n,) the commands ``[u_v (m/s),
    u_omega (rad/s)]`` per UAV, ``mem_next`` and ``stats`` (module docstring).

    ``backend``: a built :class:`RTIBackend` (its problem, options and normalization); ``sensors``
    the filter's :class:`SensorModel` list; ``gated`` whether the filter's gate is on; ``prefix``
    starts both functions' names (the symbols of their generated C).
    """
    why = unsupported(backend)
    if why:
        raise ConfigError(why)
    if not all(type(s) is SensorModel for s in sensors):
        raise ConfigError("the onboard step covers the planar sensors of eq. (6) only")
    problem = backend.problem
    cm = CondensedModel(problem, hessian="projected", curvature=False)
    eif = eif_step_function(sensors, gated, name="onboard_eif")
    n, N, m, nu = cm.n, cm.N, cm.m, cm.nu
    qp = _qp_solver(backend, n, m)
    return [_step(cm, eif, qp, backend, sensors, with_qp=True, name=f"{prefix}onboard_step"),
            _step(cm, eif, qp, backend, sensors, with_qp=False, name=f"{prefix}onboard_fallback")]


def _qp_solver(backend, n: int, m: int) -> ca.Function:
    """The QP of the Python path (:meth:`RTIBackend._build_qps`: the same plugin and options)."""
    o = cast(RTIOptions, backend.settings)
    opts = _merge(_merge(_qp_defaults("qrqp", False, n, m), _qp_cap("qrqp", o.qp_iterations)),
                  dict(o.qpsol_options))
    opts["error_on_fail"] = True         # a failed QP stops the step (non-zero status; an error on the VM)
    hsp = ca.diagcat(*[ca.Sparsity.dense(m, m)] * n)
    return ca.conic("onboard_qp", "qrqp", {"h": hsp, "a": ca.Sparsity(0, n * m)}, opts)


def _shift_plan(plan, n: int, N: int):
    """Plan order (N n 2,): one stage earlier, the last stage repeated (ocp.nmpc_controller.shift_plan)."""
    w = 2 * n
    return ca.vertcat(plan[w:], plan[(N - 1) * w:])


def _shift_lam(lam, n: int, N: int):
    """UAV by UAV (n 2N,): every UAV's multipliers one stage earlier (RTIBackend.shift_warm)."""
    m = 2 * N
    return ca.vertcat(*[ca.vertcat(lam[i * m + 2:(i + 1) * m], lam[(i + 1) * m - 2:(i + 1) * m]) for i in range(n)])


def _physical_plan(cm: CondensedModel, problem, U):
    """The physical plan (plan order) of the scaled commands U (UAV by UAV), as the condensed
    model's ``objective`` computes it: ``c + h clip(U, -1, 1)`` clipped to the bounds of eq. (2)."""
    n, N = cm.n, cm.N
    lo, hi = problem.control_lower, problem.control_upper
    out = []
    for k in range(N):
        for i in range(n):
            for c in (0, 1):
                e = U[i * cm.m + 2 * k + c]
                v = cm.u_centre[i][c] + cm.u_half[i][c] * ca.fmin(ca.fmax(e, -1), 1)
                out.append(ca.fmin(ca.fmax(v, float(lo[i, c])), float(hi[i, c])))
    return ca.vertcat(*out)


def _select(cond, a, b):
    return ca.if_else(cond, a, b)


def _step(cm: CondensedModel, eif: ca.Function, qp: ca.Function, backend, sensors, *, with_qp: bool,
          name: str) -> ca.Function:
    problem = backend.problem
    n, N, m, nu = cm.n, cm.N, cm.m, cm.nu
    lay = MemoryLayout(nu)
    x = ca.MX.sym("x", 4)
    P = ca.MX.sym("P", 16)
    z = ca.MX.sym("z", 2 * n)
    uav = ca.MX.sym("uav", 5 * n)
    mem = ca.MX.sym("mem", lay.size)
    par = ca.MX.sym("par", eif.nnz_in(4))
    predict = ca.MX.sym("predict", 1)

    # 1. the filter (predict = 0: Ts = 0 and Q = 0, so F = I and the time update is the identity)
    pos = ca.vertcat(*[uav[5 * i + c] for i in range(n) for c in (0, 1)])
    par_used = ca.vertcat(par[:17] * predict, par[17:])
    x_post, y_post, Y_post, P_post, entropy, status, filter_ok = eif(x, P, z, pos, par_used)

    # 2. UAVs within their planning floor of the estimate (the first one found is reported)
    lower = np.asarray(problem.control_lower, dtype=float)
    upper = np.asarray(problem.control_upper, dtype=float)
    over_index = ca.MX(-1)
    for i in reversed(range(n)):
        floor = float(problem.sensors[i].planning_min_range)
        near = ca.hypot(uav[5 * i] - x_post[0], uav[5 * i + 1] - x_post[2]) < floor
        over_index = _select(near, ca.MX(i), over_index)
    over = over_index >= 0

    # 3. the warm start
    plan_mem, lam_mem = mem[lay.plan], mem[lay.lam]
    has_plan, has_lam, age = mem[lay.has_plan] > 0.5, mem[lay.has_lam] > 0.5, mem[lay.age] + 1
    shifted = age >= problem.stage_span         # whole stages elapsed: 0 or 1 whenever a plan is stored
    guess = _select(shifted, _shift_plan(plan_mem, n, N), plan_mem)
    lo_plan, hi_plan = np.tile(lower.ravel(), N), np.tile(upper.ravel(), N)
    hold = ca.vertcat(*[ca.fmin(ca.fmax(uav[5 * i + 3 + c], lower[i, c]), upper[i, c])
                        for i in range(n) for c in (0, 1)])
    warm_plan = ca.fmin(ca.fmax(_select(has_plan, guess, ca.repmat(hold, N, 1)), lo_plan), hi_plan)
    carry_mem, has_carry = mem[lay.carry], mem[lay.has_carry] > 0.5
    lam0 = _select(has_lam, _select(shifted, _shift_lam(lam_mem, n, N), lam_mem),
                   _select(has_carry, _shift_lam(carry_mem, n, N), ca.DM.zeros(nu)))

    # 4. linearization and QP (normalization computed inside: c = 0)
    r = ca.vertcat(uav, x_post, Y_post)
    lin = cm.linearize(r=r, plan=warm_plan, c=ca.DM.zeros(3))
    phi0, g, H, lbx, ubx, U, c_used = (lin[k] for k in ("Phi", "g", "H", "lbx", "ubx", "U", "c_used"))
    lin_ok = _finite(phi0)
    lin_code = _select(ca.logic_and(_finite(c_used[0]), _finite(c_used[1])), 2, 3)
    hsp = ca.diagcat(*[ca.Sparsity.dense(m, m)] * n)
    eye = np.hstack([np.eye(m)] * n)
    if with_qp:
        Hq = ca.MX(hsp, ca.vec(_select(lin_ok, H, ca.DM(eye))))     # H's columns are the blocks' nonzeros
        lbq, ubq = _select(lin_ok, lbx, -ca.DM.ones(nu)), _select(lin_ok, ubx, ca.DM.ones(nu))
        sol = qp(h=Hq, g=_select(lin_ok, g, ca.DM.zeros(nu)), lbx=lbq, ubx=ubq, x0=ca.DM.zeros(nu), lam_x0=lam0)
        du, lam = sol["x"], sol["lam_x"]
        du_ok = ca.mmin(_finite(du)) > 0.5
        qp_excess = ca.fmax(ca.fmax(ca.mmax(du - ubq), ca.mmax(lbq - du)), 0)    # as RTIBackend._solve_qps
    else:
        du, lam, du_ok, qp_excess = ca.DM.zeros(nu), ca.DM.zeros(nu), ca.MX(0), ca.MX(np.nan)

    # 5. the line search as fixed trial steps: Phi at every trial point, the first that passes taken
    line_search = backend.settings.line_search
    alphas = [0.5 ** j for j in range(_BACKTRACKS + 1)] if line_search else [1.0]
    trials = [ca.fmin(ca.fmax(U + (du if a == 1.0 else a * du), -1), 1) for a in alphas]
    phis, plans = cm.objective.map(len(trials))(r, ca.horzcat(*trials), c_used[:2])
    slope = ca.fmin(ca.dot(g, du), 0)
    if line_search:      # no decrease found: keep the guess (Phi there is the linearization's)
        alpha, phi, plan = ca.MX(0.0), phi0, _physical_plan(cm, problem, U)
        for j in reversed(range(len(alphas))):
            passes = phis[j] <= phi0 + (_ARMIJO * alphas[j]) * slope    # the tolerance term is 0 here
            alpha = _select(passes, alphas[j], alpha)
            phi = _select(passes, phis[j], phi)
            plan = _select(passes, plans[:, j], plan)
    else:
        alpha, phi, plan = ca.MX(1.0), phis[0], plans[:, 0]

    # 6. the controller's checks, the fallback and the memory of the next step
    plan_ok = ca.mmin(_finite(plan)) > 0.5
    violation = ca.fmax(ca.mmax(ca.fmax(lo_plan - plan, plan - hi_plan)), 0)
    code = ca.MX(0)
    for bad, c in reversed([(over, 1), (ca.logic_not(lin_ok), lin_code), (ca.logic_not(du_ok), 4 if with_qp else 7),
                            (qp_excess > QP_BOX_TOL, 8), (ca.logic_not(plan_ok), 5), (violation > BOUND_TOL, 6)]):
        code = _select(bad, c, code)
    success = code == 0
    cruise = np.tile(np.array([u.cruise_control for u in problem.uavs], dtype=float).ravel(), N)
    fallback = ca.fmin(ca.fmax(_select(has_plan, guess, ca.DM(cruise)), lo_plan), hi_plan)
    flown = _select(success, plan, fallback)
    u = flown[:2 * n]
    span = float(problem.stage_span)
    plan_next = _select(ca.logic_or(success, has_plan), flown, plan_mem)
    age_next = _select(success, 0, _select(has_plan, ca.fmod(age, span), age))
    keep_carry = ca.logic_and(over, has_carry)      # a solve takes the carry (RTIBackend._set_multipliers)
    mem_next = ca.vertcat(plan_next, _select(success, lam, ca.DM.zeros(nu)),
                          ca.logic_or(success, has_plan), success, age_next,
                          _select(keep_carry, carry_mem, ca.DM.zeros(nu)), keep_carry)
    solved = code == 0
    after_solve = ca.logic_or(code == 0, ca.logic_or(code == 5, code == 6))
    nan = ca.DM(np.nan)
    stats = ca.vertcat(code, over_index, _select(solved, phi, nan), _select(after_solve, alpha, nan),
                       _select(after_solve, c_used[0], nan), _select(after_solve, 1 / c_used[1], nan),
                       _select(ca.logic_or(code == 0, code == 6), violation, nan), _select(over, 0, 1),
                       _select(ca.logic_or(after_solve, code == 8), qp_excess, nan))
    return ca.Function(name, [x, P, z, uav, mem, par, predict],
                       [x_post, y_post, Y_post, P_post, entropy, status, filter_ok, u, mem_next, stats],
                       ["x", "P", "z", "uav", "mem", "par", "predict"],
                       ["x_post", "y_post", "Y_post", "P_post", "entropy", "status", "filter_ok", "u", "mem_next",
                        "stats"])
