"""CasADi NLP backends on the lifted multiple-shooting transcription: ``ipopt``, ``sqpmethod``, ``fatrop``.

All three solve the same NLP (:class:`~uavtrack.ocp.backends.casadi.transcription.LiftedTranscription`,
built once per problem; the instance enters as parameters) with the command
bounds of eq. (2) as simple bounds, so their plans satisfy them exactly.
They differ only in the solver:

``ipopt``
    interior point with the exact Hessian and MUMPS; warm started from the
    shifted primal and dual solution (``warm_start_init_point``).
``sqpmethod``
    CasADi's SQP with the exact Hessian (convexified) and a QP solver shipped
    with CasADi (``qrqp`` by default, or ``osqp``).
``fatrop``
    the structure-exploiting interior-point OCP solver; the stage variables
    are interleaved (``s_0, u_0, s_1, ...``) so its automatic structure
    detection finds the Riccati structure.

Options (``[nmpc.options.<backend>]``): ``verbose`` (bool, solver output on),
``codegen`` (bool, default true unless ``UAVTRACK_CODEGEN=0``: evaluate C code
of the NLP functions, compiled once per problem structure and machine, see
:mod:`ocp.backends.casadi.codegen`), ``iterations`` (int: real-time
termination, at most that many solver iterations per sample; the iterate
reached is applied and counts as a success), ``jit`` (bool, CasADi's
in-memory JIT, recompiled every run), and any option of ``casadi.nlpsol`` for that solver, e.g.
``"ipopt.max_iter" = 200``, ``"max_iter" = 50`` (sqpmethod),
``"fatrop.tol" = 1e-8``. An option the solver does not know is refused at
construction with one line naming it.
"""
from __future__ import annotations

import abc
import weakref

import os
from pathlib import Path
import tempfile
import time
from typing import IO, Any, ClassVar, Mapping

import casadi as ca
import numpy as np

from .. import register_backend
from ..base import Backend, BackendSolution, PlanningInstance, WarmStart
from ...prediction import probe_plans
from ...problem import TrackingProblem
from .codegen import (BufferedCall, cached_library, codegen_default, generate_c, log, problem_structure,
                      structure_key)
from .c_stdio import first_line as _first_line, silenced as _silenced
from .option_types import check_fatrop_types, check_option_types
from .transcription import LiftedTranscription
from ....core.budget import SizeEstimate
from ....core.errors import ConfigError
from ....core.interrupts import raise_if_interrupted

_OWN_OPTIONS = ("verbose", "jit", "codegen", "iterations")
# solver options that change which NLP functions are generated (the others, e.g. iteration
# limits and tolerances, share one compiled library)
_CODEGEN_OPTION_KEYS = ("hessian_approximation", "ipopt.hessian_approximation", "structure_detection", "equality")
_ALL_CONSTRAINTS = frozenset({"min_standoff", "min_separation", "state_bounds"})


class CasadiNLPBackend(Backend):
    """Shared machinery: build the transcription and the solver, warm start, read the result."""

    solver_plugin: ClassVar[str] = ""
    fatrop_layout: ClassVar[bool] = False
    lift_covariance: ClassVar[bool] = True
    option_names = None           # validated against the solver itself
    supported_constraints = _ALL_CONSTRAINTS
    hard_bounds = True


    # Fit of the NLP build (CasADi, exact Hessian) to 19 measured sizes, 1-10 UAVs, horizon 9-144,
    # stage_span 1-32: expression nodes of the Hessian of the Lagrangian
    #   nodes = S (a + b n) span / (span + c),   S = horizon * stage_span,
    # peak memory 100 MB + 130 B per node, build time 0.1 s per sample plus 8 us per node (+-30 %).
    _NODES_A, _NODES_B, _NODES_C = 11829.0, 10297.0, 3.43
    _BYTES_PER_NODE = 130.0
    _BASE_MEMORY_GB = 0.1
    _SECONDS_PER_SAMPLE, _SECONDS_PER_NODE = 0.1, 8e-6

    @classmethod
    def size_estimate(cls, n_uavs: int, settings, options: Mapping[str, Any] | None = None) -> SizeEstimate:
        """The lifted NLP with its exact Hessian grows with ``horizon x stage_span x n`` (the fit above)."""
        span = settings.span
        samples = settings.horizon * span
        nodes = samples * (cls._NODES_A + cls._NODES_B * n_uavs) * span / (span + cls._NODES_C)
        return SizeEstimate(memory_gb=cls._BASE_MEMORY_GB + nodes * cls._BYTES_PER_NODE / 2**30,
                            seconds=samples * cls._SECONDS_PER_SAMPLE + nodes * cls._SECONDS_PER_NODE,
                            basis="horizon x stage_span x n")

    def __init__(self, problem: TrackingProblem, options: Mapping[str, Any] | None = None):
        super().__init__(problem, options)
        opts = dict(self.options)
        self.verbose = self._bool_option(opts.pop("verbose", False), "verbose")
        self.jit = self._bool_option(opts.pop("jit", False), "jit")
        self.codegen = self._bool_option(opts.pop("codegen", codegen_default()), "codegen")
        cap = opts.pop("iterations", None)
        if cap is not None and (isinstance(cap, bool) or not isinstance(cap, int) or not 1 <= cap <= 100000):
            raise ConfigError(f"[nmpc.options.{self.name}] iterations = {cap!r}: must be an integer "
                              "from 1 to 100000 (solver iterations per sample)")
        self.iteration_cap = cap
        check_option_types(self.solver_plugin, opts, f"[nmpc.options.{self.name}]")
        self.user_solver_options = opts
        self.tr = LiftedTranscription(problem, fatrop_layout=self.fatrop_layout,
                                      lift_covariance=self.lift_covariance)
        solver_opts = self._solver_options(dict(opts))
        if self.iteration_cap is not None:
            self._apply_iteration_cap(solver_opts, self.iteration_cap)
        if self.jit:
            solver_opts.update({"jit": True, "compiler": "shell",
                                "jit_options": {"flags": ["-O1"], "verbose": False}})
        self.compiled = False
        solver = self._compiled_solver(solver_opts) if (self.codegen and not self.jit) else None
        self.solver: ca.Function = solver if solver is not None else self._nlpsol(self.tr.nlp, solver_opts)
        self._probe_cache: tuple[Any, tuple[np.ndarray, np.ndarray | None, np.ndarray]] | None = None
        self._sink: IO[bytes] | None = None
        self._nlp: BufferedCall | None = None
        with _silenced(not self.verbose):
            self._check_options_by_dry_run()

    def _nlpsol(self, nlp, solver_opts: dict):
        try:
            with _silenced(not self.verbose):
                return ca.nlpsol(f"{self.solver_plugin}_nlp", self.solver_plugin, nlp, solver_opts)
        except RuntimeError as err:
            raise ConfigError(f"backend {self.name!r}: solver refused the options "
                              f"{sorted(self.user_solver_options)!r}: {_first_line(err)}") from None

    def _compiled_solver(self, solver_opts: dict):
        """The solver on C code of the NLP functions, compiled once per problem structure and machine.

        The libraries (NLP functions; rollout and probe functions) are named by a key over the
        problem structure, the solver and its options and the modules that write the
        expressions (:func:`~uavtrack.ocp.backends.casadi.codegen.structure_key`), so a later construction loads them
        without generating or compiling anything. The first compile of a structure takes
        15-60 s for 2-5 UAVs on a 2-core machine; one line says so. Returns None (the
        uncompiled solver is used) when there is no C compiler.
        """
        shaping = {k: v for k, v in solver_opts.items() if k in _CODEGEN_OPTION_KEYS}
        structure = {"problem": problem_structure(self.problem), "plugin": self.solver_plugin,
                     "fatrop_layout": self.fatrop_layout, "lift_covariance": self.lift_covariance,
                     "options": shaping}
        key = structure_key(self.solver_plugin, structure)
        def nlp_source(directory: Path) -> Path:
            solver = self._nlpsol(self.tr.nlp, solver_opts)
            cwd = os.getcwd()
            try:
                os.chdir(directory)
                solver.generate_dependencies("nlp.c")
            finally:
                os.chdir(cwd)
            return directory / "nlp.c"

        what = f"the {self.solver_plugin} NLP of a {self.problem.n_uavs}-UAV problem (tens of seconds)"
        lib = cached_library(self.solver_plugin, key, nlp_source, what)
        roll = lib and cached_library("rollout", key, lambda d: generate_c(
            [self.tr.rollout, self.tr.rollout_probes], d, "rollout.c"), f"the rollout functions of {what}")
        if lib is None or roll is None:
            return None
        try:
            rollout = ca.external(self.tr.rollout.name(), str(roll))
            probes = ca.external(self.tr.rollout_probes.name(), str(roll))
            solver = self._nlpsol(str(lib), solver_opts)
        except (RuntimeError, ConfigError) as err:
            log.warning(f"uavtrack: the cached {self.solver_plugin} libraries cannot be loaded "
                        f"({_first_line(err)}); the NLP runs uncompiled")
            return None
        self.tr.rollout, self.tr.rollout_probes = rollout, probes
        self.compiled = True
        return solver

    def _apply_iteration_cap(self, solver_opts: dict, cap: int) -> None:
        """Real-time termination: at most ``cap`` solver iterations; the iterate is then applied."""
        solver_opts["max_iter"] = cap

    def _iteration_capped(self, status: str) -> bool:
        return self.iteration_cap is not None and status == "Maximum_Iterations_Exceeded"

    # ----------------------------------------------------------- options
    def _bool_option(self, value, name):
        if not isinstance(value, bool):
            raise ConfigError(f"backend {self.name!r}: option {name} = {value!r}: must be true or false")
        return value

    @abc.abstractmethod
    def _solver_options(self, user: dict) -> dict:
        """Defaults (silent unless verbose) updated by the user's options."""

    def _check_options_by_dry_run(self) -> None:
        """IPOPT and fatrop read some options only when solving: try one solve if options were given."""
        if not self.user_solver_options:
            return
        tr = self.tr
        x = np.tile([0.0, 0.0, 0.0, 100.0, 0.0], (tr.n, 1))
        x[:, 1] = 1e3 * np.arange(tr.n)
        p = tr.parameters(x, np.array([1e4, 0.0, 1e4, 0.0]), np.eye(4), 0.0, 1.0)
        lbx, ubx = tr.bounds(p)
        names = ", ".join(sorted(self.user_solver_options))
        try:
            self.solver(x0=tr.initial_guess(p, self.problem.hold_plan(x)), p=p, lbx=lbx, ubx=ubx,
                        lbg=tr.lbg, ubg=tr.ubg)
        except RuntimeError as err:
            if "option" in str(err).lower():
                raise ConfigError(f"backend {self.name!r}: the solver refused the options {names}: "
                                  f"{_first_line(err)}") from None
        try:
            status = self.solver.stats().get("return_status")
        except RuntimeError:
            status = None
        if status == "Invalid_Option":
            raise ConfigError(f"backend {self.name!r}: the solver refused one of the options {names} "
                              "(unknown name or bad value)")

    # ------------------------------------------------------------ solving
    def _buffers(self) -> None:
        """Preallocated inputs and outputs of the solver, the rollout and the probe rollouts,
        evaluated through CasADi's buffer interface (built on first use)."""
        tr, f = self.tr, self.solver
        n_w, n_g, n_p = tr.layout.n_w, tr.layout.n_g, tr.params.size
        self._in = {k: np.zeros(f.nnz_in(k)) for k in f.name_in()}
        self._out = {k: np.zeros(f.nnz_out(k)) for k in f.name_out()}
        self._in["lbg"][:] = tr.lbg
        self._in["ubg"][:] = tr.ubg
        if not self.fatrop_layout:
            self._in["lbx"][:] = tr.lbx
            self._in["ubx"][:] = tr.ubx
        self._nlp = BufferedCall(f, [self._in[k] for k in f.name_in()], [self._out[k] for k in f.name_out()])
        self._roll_u = np.zeros(tr.rollout.nnz_in(1))
        self._roll_w = np.zeros(n_w)
        self._roll = BufferedCall(tr.rollout, [self._in["p"], self._roll_u], [self._roll_w])
        self._probe_p = np.zeros((n_p, 5), order="F")        # p repeated for the 5 mapped rollouts
        self._probe_U = np.zeros((tr.rollout.nnz_in(1), 5), order="F")
        self._probe_J = np.zeros(5)
        self._probe_W = np.zeros((n_w, 5), order="F")
        self._probes = BufferedCall(tr.rollout_probes, [self._probe_p, self._probe_U], [self._probe_J, self._probe_W])

    def _probe(self, instance: PlanningInstance):
        """Raw rollouts of the 5 probe plans: J (5,) and the lifted covariances (5, N+1, 10).

        Cached for the last instance, since the controller asks for the
        normalization first and then solves the same instance.
        """
        key = (instance.uav_state.tobytes(), instance.target_mean.tobytes(),
               instance.target_information.tobytes())
        if self._probe_cache is not None and self._probe_cache[0] == key:
            return self._probe_cache[1]
        if self._nlp is None:
            self._buffers()
        tr = self.tr
        p = tr.base_parameters(instance.uav_state, instance.target_mean, instance.target_information)
        self._probe_p[:] = p[:, None]
        self._probe_U[:] = np.clip((probe_plans(self.problem, instance.uav_state) - tr.u_centre) / tr.u_half,
                                   -1.0, 1.0).reshape(5, -1).T
        self._probes()
        J = self._probe_J.copy()
        covs = None
        if tr.lift_covariance:
            covs = self._probe_W[tr.layout.cov.ravel()].T.reshape(5, tr.N + 1, -1)
        result = (J, covs, p)
        self._probe_cache = (key, result)
        return result

    def probe_objectives(self, instance: PlanningInstance) -> np.ndarray:
        return self._probe(instance)[0]

    def solve_cache(self) -> Any:
        """The probe rollouts of the last instance (the normalization's), reused by :meth:`solve`."""
        return self._probe_cache

    def adopt_solve_cache(self, cache: Any) -> None:
        self._probe_cache = cache

    def solve(self, instance: PlanningInstance, warm: WarmStart) -> BackendSolution:
        guess = self.check_warm_start(warm)
        norm = self.normalization(instance)
        tr = self.tr
        if self._nlp is None:      # a copy in a solver process gets the probes, not the buffers
            self._buffers()
        _, covs, base = self._probe(instance)
        nominal = tr.deviation_scaling(covs) if tr.lift_covariance else None
        inp, out = self._in, self._out
        inp["p"][:] = tr.with_normalization(base, norm.J_hold, norm.sigma, nominal)
        self._roll_u[:] = np.clip(tr.scale_plan(guess), -1.0, 1.0)
        self._roll()
        inp["x0"][:] = self._roll_w                      # the feasible lifted point of the guess
        if self.fatrop_layout:
            lbx, ubx = tr.bounds(inp["p"])
            inp["lbx"][:] = lbx
            inp["ubx"][:] = ubx
        if isinstance(warm.data, dict):
            inp["lam_x0"][:] = warm.data["lam_x"]
            inp["lam_g0"][:] = warm.data["lam_g"]
        else:
            inp["lam_x0"].fill(0.0)
            inp["lam_g0"].fill(0.0)
        t0 = time.perf_counter()
        if self._sink is None and not self.verbose:
            # where the solver's C-level output goes; closed with the backend
            self._sink = tempfile.TemporaryFile(mode="w+b")
            weakref.finalize(self, self._sink.close)
        nlp = self._nlp
        assert nlp is not None                           # built above
        with _silenced(not self.verbose, self._sink):
            try:
                nlp()
                error = None
            except (RuntimeError, SystemError) as err:      # e.g. NaN in a function evaluation
                raise_if_interrupted()
                _reraise_interrupt(err)
                error = _first_line(err)
        solve_time = time.perf_counter() - t0
        # ipopt and sqpmethod turn a signal during the solve into an ended solve: that is a
        # request to stop, never a solver failure
        raise_if_interrupted()
        try:
            stats = nlp.stats()
        except RuntimeError:
            stats = {}
        iterations = int(stats.get("iter_count", 0) or 0)
        if error is not None:
            return BackendSolution(plan=np.full_like(warm.plan, np.nan), objective=float("nan"), success=False,
                                   status=f"error: {error}"[:200], iterations=iterations,
                                   solve_time=solve_time)
        w = out["x"].copy()
        status = self._status_text(stats.get("return_status", "unknown"))
        finite = bool(np.isfinite(w).all())
        g = out["g"]
        success = finite and (self._success(stats, status, w, g) or self._iteration_capped(status))
        plan = tr.plan_from_w(w) if finite else np.full_like(warm.plan, np.nan)
        warm_out = None
        if finite:
            warm_out = {"lam_x": out["lam_x"].copy(), "lam_g": out["lam_g"].copy()}
        return BackendSolution(plan=plan, objective=float(out["f"][0]), success=success, status=status,
                               iterations=iterations, solve_time=solve_time, warm=warm_out,
                               extra={"lifted_gap": float(np.max(np.abs(g[tr.equality]), initial=0.0))})

    def _success(self, stats: dict, status: str, w: np.ndarray, g: np.ndarray) -> bool:
        return bool(stats.get("success", False))

    def _status_text(self, status: Any) -> str:
        return str(status)

    def shift_warm(self, data: Any) -> Any:
        """Shift the multipliers one stage (the last stage keeps its own)."""
        if not isinstance(data, dict):
            return None
        lay = self.tr.layout
        lam_x = np.array(data["lam_x"], copy=True)
        lam_x = self.tr.shift_stages(lam_x, lay.u)
        rows = lay.s[1:] if not self.fatrop_layout else lay.s[1:]
        lam_x = self.tr.shift_stages(lam_x, rows)
        lam_g = np.asarray(data["lam_g"])[self.tr.g_shift_source]
        return {"lam_x": lam_x, "lam_g": lam_g}

    def describe(self) -> dict[str, Any]:
        d = super().describe()
        d.update({"solver": self.solver_plugin, "n_variables": self.tr.layout.n_w,
                  "n_constraints": self.tr.layout.n_g})
        return d


def _reraise_interrupt(err: BaseException) -> None:
    """Raise the KeyboardInterrupt behind ``err``, if there is one.

    With Python's own SIGINT handler, a Ctrl-C during an ipopt or sqpmethod solve reaches
    Python inside CasADi's interrupt check, and the solver call ends in a SystemError
    ("returned a result with an exception set") whose cause is the KeyboardInterrupt; sqpmethod
    reports it as a RuntimeError that only names it.
    """
    if "KeyboardInterrupt" in str(err):
        raise KeyboardInterrupt from err
    seen = set()
    cause: BaseException | None = err
    while cause is not None and id(cause) not in seen:
        if isinstance(cause, KeyboardInterrupt):
            raise cause
        seen.add(id(cause))
        cause = cause.__cause__ or cause.__context__


@register_backend
class IpoptBackend(CasadiNLPBackend):
    """IPOPT on the lifted NLP (exact Hessian, MUMPS), warm started primal-dual."""

    name = "ipopt"
    solver_plugin = "ipopt"

    def _solver_options(self, user: dict) -> dict:
        o: dict[str, Any] = {
            "print_time": self.verbose,
            "ipopt.print_level": 5 if self.verbose else 0,
            "ipopt.sb": "yes",
            "ipopt.warm_start_init_point": "yes",
            "ipopt.warm_start_bound_push": 1e-6,
            "ipopt.warm_start_mult_bound_push": 1e-6,
            "ipopt.mu_init": 1e-5,
            "ipopt.mu_strategy": "adaptive",
            "ipopt.tol": 1e-8,
            # a warm-started step converges in 4-15 iterations; a real-time planner
            # must not spend IPOPT's default 3000 on a degenerate instance
            "ipopt.max_iter": 200,
        }
        if self.problem.settings.time_limit > 0:
            o["ipopt.max_wall_time"] = self.problem.settings.time_limit
        o.update(user)
        return o

    def _success(self, stats: dict, status: str, w: np.ndarray, g: np.ndarray) -> bool:
        return status in ("Solve_Succeeded", "Solved_To_Acceptable_Level")

    def _apply_iteration_cap(self, solver_opts: dict, cap: int) -> None:
        solver_opts["ipopt.max_iter"] = cap


@register_backend
class SqpMethodBackend(CasadiNLPBackend):
    """CasADi's sqpmethod (exact, convexified Hessian) with a QP solver shipped with CasADi."""

    name = "sqpmethod"
    solver_plugin = "sqpmethod"
    # The Lagrangian Hessian is indefinite (the reduced Hessian too: the optimum is mostly
    # bang-bang); eigen-clip convexifies it stage block by stage block. Its eigen-solver
    # needs many sweeps on these blocks: with casadi's default max_iter_eig = 50 it fails
    # silently at the first iteration.

    def _solver_options(self, user: dict) -> dict:
        qpsol = user.pop("qpsol", "qrqp")
        qp_user = dict(user.pop("qpsol_options", {}))
        if qpsol == "qrqp":
            qp = {"print_iter": self.verbose, "print_header": self.verbose, "print_info": self.verbose,
                  "error_on_fail": False}
        elif qpsol == "osqp":
            qp = {"osqp": {"verbose": self.verbose, "eps_abs": 1e-9, "eps_rel": 1e-9, "polish": True},
                  "error_on_fail": False}
        else:
            qp = {"error_on_fail": False}
        qp.update(qp_user)
        o: dict[str, Any] = {
            "qpsol": qpsol, "qpsol_options": qp,
            "print_time": self.verbose, "print_header": self.verbose, "print_iteration": self.verbose,
            "print_status": self.verbose, "error_on_fail": False,
            "convexify_strategy": "eigen-clip", "max_iter_eig": 100000, "max_iter": 200,
            "tol_du": 1e-8, "tol_pr": 1e-9,
        }
        o.update(user)
        return o

    def _success(self, stats: dict, status: str, w: np.ndarray, g: np.ndarray) -> bool:
        # sqpmethod stops with Search_Direction_Becomes_Too_Small when its step falls below
        # min_step_size: at a feasible point that is a converged iterate (the agreement tests
        # check the optimality of such plans).
        if status == "Search_Direction_Becomes_Too_Small":
            return bool(np.max(np.abs(g[self.tr.equality]), initial=0.0) < 1e-8)
        return super()._success(stats, status, w, g)


@register_backend
class FatropBackend(CasadiNLPBackend):
    """fatrop (structure-exploiting interior point) on the interleaved lifted NLP."""

    name = "fatrop"
    solver_plugin = "fatrop"
    fatrop_layout = True
    # fatrop checks no interrupts and has no wall-time limit: its solves run in a stoppable
    # process by default (ocp/backends/worker.py)
    can_hang = True

    # fatrop options verified to be passed through and to act (casadi 3.7); fatrop ignores
    # some unknown names silently, so only these are accepted.
    FATROP_OPTIONS = ("max_iter", "tol", "mu_init", "print_level")
    _STATUS = {0: "Solve_Succeeded", 1: "Maximum_Iterations_Exceeded"}

    def _solver_options(self, user: dict) -> dict:
        fat = {"print_level": 5 if self.verbose else 0, "tol": 1e-8, "mu_init": 1e-7, "max_iter": 200}
        given = dict(user.pop("fatrop", {}))
        for key in [k for k in user if k.startswith("fatrop.")]:
            given[key[len("fatrop."):]] = user.pop(key)
        unknown = sorted(set(given) - set(self.FATROP_OPTIONS))
        if unknown:
            raise ConfigError(f"backend 'fatrop': unknown option(s) {', '.join('fatrop.' + k for k in unknown)}; "
                              f"accepted: {', '.join('fatrop.' + k for k in self.FATROP_OPTIONS)}, verbose, jit "
                              "and the casadi nlpsol options")
        check_fatrop_types(given, "[nmpc.options.fatrop]")
        fat.update(given)
        # fatrop has no wall-time limit: the solver process (ocp/backends/worker.py) enforces it.
        o: dict[str, Any] = {"structure_detection": "auto", "equality": self.tr.equality.tolist(),
                             "print_time": self.verbose, "error_on_fail": False, "fatrop": fat}
        o.update(user)
        return o

    def _apply_iteration_cap(self, solver_opts: dict, cap: int) -> None:
        solver_opts["fatrop"]["max_iter"] = cap

    def _status_text(self, status: Any) -> str:
        try:
            return self._STATUS.get(int(status), f"fatrop_status_{status}")
        except (TypeError, ValueError):
            return str(status)
