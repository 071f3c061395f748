"""A backend's solves in a child process that can be stopped: a real time limit, a hang watchdog.

:class:`SolverProcess` wraps a constructed backend. Everything cheap and safe stays in this
process (normalization probes, warm-start shifting, description); every :meth:`solve` is sent
to a child process holding a copy of the same backend, forked from this process (the NLP is
not built again). While the child solves, this process waits in Python in short slices
(``POLL`` s), so that

* ``time_limit`` (s, > 0, ``[nmpc] time_limit``) is a real bound: when it passes, the child is
  killed, the step gets ``success=False, status="time_limit"`` and the controller falls back
  at once (a fresh child is forked for the next step);
* a solve that never returns (a solver stuck in C code) is killed after ``hang_limit`` s and
  reported as ``status="watchdog"``;
* SIGINT and SIGTERM stop the wait at once (:mod:`uavtrack.core.interrupts`): the child is
  killed and :class:`~uavtrack.core.interrupts.Interrupted` propagates, so an interrupted step
  is never a solver failure.

The child ignores SIGINT (a terminal's Ctrl-C reaches the whole process group; this process
decides), dies with this process (``PR_SET_PDEATHSIG`` on Linux; killed at interpreter exit).
The warm-start data (multipliers) travels with every request and reply, so a killed child
loses nothing the next solve needs. The child returns the same numbers the backend computes
in this process: the mechanism changes when a step ends, never what a solve returns.

The cost per step is one round trip over a pipe (the instance, the warm start and the
solution, pickled); it is reported per step as ``extra["worker_overhead"]`` (s: the wall time
of the round trip minus the child's own time), measured in docs/reliability.md ("Solvers").
"""
from __future__ import annotations

import atexit
import math
import multiprocessing as mp
import os
import signal
import sys
import time
import weakref
from multiprocessing.connection import Connection
from multiprocessing.process import BaseProcess
from typing import Any

import numpy as np

from ...core.interrupts import raise_if_interrupted
from .base import Backend, BackendSolution, PlanningInstance, WarmStart

POLL = 0.02
"""s between two looks of the waiting process at the clock (signals act at once)."""
HANG_LIMIT = 30.0
"""s after which a solve without a time limit counts as hung (default of the option ``hang_limit``)."""

_LIVE: "weakref.WeakSet[SolverProcess]" = weakref.WeakSet()


@atexit.register
def _kill_all() -> None:
    for backend in list(_LIVE):
        backend.close()


def _die_with_parent() -> None:
    if sys.platform.startswith("linux"):
        try:
            import ctypes
            ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGKILL))     # PR_SET_PDEATHSIG
        except (OSError, AttributeError):
            pass


def _serve(backend: Backend, conn) -> None:
    """The child's loop: answer solve requests until the pipe closes."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    _die_with_parent()
    while True:
        try:
            request = conn.recv()
        except (EOFError, OSError):
            return
        if request is None:
            return
        t0 = time.perf_counter()
        instance, warm, cache = request
        if cache is not None:
            backend.adopt_solve_cache(cache)
        try:
            sol = backend.solve(instance, warm)
        except Exception as err:             # reported to the parent, which raises it there
            conn.send(err)
            continue
        sol.extra["worker_busy"] = time.perf_counter() - t0
        conn.send(sol)


class SolverProcess(Backend):
    """``inner``'s solves in a stoppable child process (see the module docstring).

    Parameters
    ----------
    inner : a constructed backend; its problem, options and name are this backend's.
    time_limit : s of wall time per solve, counted by this process from the request
        (0: none, only the watchdog).
    hang_limit : s after which a solve counts as hung and is killed (> 0).
    """

    def __init__(self, inner: Backend, time_limit: float = 0.0, hang_limit: float = HANG_LIMIT):
        # no Backend.__init__: the options were validated by ``inner``
        self.inner = inner
        self.problem = inner.problem
        self.options = inner.options
        self.settings = inner.settings
        self.name = inner.name                                   # type: ignore[misc]  # the inner one's, per instance
        self.hard_bounds = inner.hard_bounds                     # type: ignore[misc]
        self.supported_constraints = inner.supported_constraints  # type: ignore[misc]
        self.normalizes_in_solve = bool(getattr(inner, "normalizes_in_solve", False))
        self.time_limit = float(time_limit)
        self.hang_limit = float(hang_limit)
        self.restarts = 0
        self._ctx = mp.get_context("fork")
        self._proc: BaseProcess | None = None
        self._conn: Connection | None = None
        _LIVE.add(self)
        self._start()          # forked now, so that no step pays for it

    def __getattr__(self, attr: str) -> Any:
        """Anything else (the transcription, the solver's description) is the inner backend's."""
        inner = self.__dict__.get("inner")
        if inner is None:
            raise AttributeError(attr)
        return getattr(inner, attr)

    # ------------------------------------------------------------ the child
    def _start(self) -> None:
        parent, child = self._ctx.Pipe()
        proc = self._ctx.Process(target=_serve, args=(self.inner, child), name=f"uavtrack-{self.name}-solver",
                                 daemon=True)
        proc.start()
        child.close()
        self._proc, self._conn = proc, parent

    def _kill(self) -> None:
        proc, conn = self._proc, self._conn
        self._proc = self._conn = None
        if proc is not None:
            if proc.is_alive() and proc.pid is not None:       # alive: started, so it has a pid
                try:
                    os.kill(proc.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
            proc.join()
        if conn is not None:
            conn.close()

    def close(self) -> None:
        """End the child (also done at interpreter exit)."""
        if self._conn is not None:
            try:
                self._conn.send(None)
            except OSError:
                pass
            if self._proc is not None:
                self._proc.join(1.0)
        self._kill()

    def __del__(self):
        try:
            self._kill()
        except Exception:
            pass

    # ------------------------------------------------------------ Backend
    def probe_objectives(self, instance: PlanningInstance) -> np.ndarray:
        return self.inner.probe_objectives(instance)

    def normalization(self, instance: PlanningInstance):
        return self.inner.normalization(instance)

    def shift_warm(self, data: Any) -> Any:
        return self.inner.shift_warm(data)

    def describe(self) -> dict[str, Any]:
        d = self.inner.describe()
        d["solver_process"] = {"time_limit": self.time_limit, "hang_limit": self.hang_limit}
        return d

    def _stopped(self, plan: np.ndarray, status: str, t0: float) -> BackendSolution:
        self._kill()
        self.restarts += 1
        self._start()          # a fresh child for the next step, forked now
        return BackendSolution(plan=np.full_like(plan, np.nan), objective=math.nan, success=False, status=status,
                               iterations=0, solve_time=time.perf_counter() - t0)

    def solve(self, instance: PlanningInstance, warm: WarmStart) -> BackendSolution:
        """The inner backend's solve, run in the child; stopped at ``time_limit`` or ``hang_limit``."""
        plan = self.check_warm_start(warm)
        t0 = time.perf_counter()
        if self.time_limit > 0:
            deadline, why = t0 + self.time_limit, "time_limit"
        else:
            deadline, why = t0 + self.hang_limit, f"watchdog: no answer in {self.hang_limit:g} s"
        try:
            if self._proc is None or not self._proc.is_alive():
                self._kill()
                self._start()
            conn = self._conn
            assert conn is not None                   # _start made it
            conn.send((instance, WarmStart(plan=plan, data=warm.data), self.inner.solve_cache()))
            while not conn.poll(min(POLL, max(deadline - time.perf_counter(), 0.0))):
                if time.perf_counter() >= deadline:
                    return self._stopped(plan, why, t0)
            reply = conn.recv()
        except (EOFError, OSError):                   # the child died (killed from outside)
            raise_if_interrupted()
            return self._stopped(plan, "solver process died", t0)
        except BaseException:                         # a signal (or anything else) while the child solves
            self._kill()
            raise
        if isinstance(reply, Exception):
            raise reply
        busy = reply.extra.pop("worker_busy", math.nan)
        reply.extra["worker_overhead"] = time.perf_counter() - t0 - busy
        return reply


def wants_solver_process(backend: Backend, setting: Any, time_limit: float) -> bool:
    """Whether ``backend`` runs in a :class:`SolverProcess` for the option ``solver_process``
    (true, false or "auto": a backend that can hang, or any backend with a time limit)."""
    if setting == "auto":
        return bool(backend.can_hang) or (time_limit > 0 and not getattr(backend, "prepares", False))
    return bool(setting)
