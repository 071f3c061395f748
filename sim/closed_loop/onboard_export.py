"""A scenario's onboard step as a self-contained C library (``uavtrack export-controller``).

:func:`export_controller` writes into a new directory:

* ``uavtrack_onboard.c`` / ``.h``: CasADi's generated C of
  :func:`~uavtrack.ocp.backends.casadi.onboard.onboard_functions` (the filter update, one rti
  iteration with qrqp, the fallbacks), plain C99 and libm: no Python, no CasADi runtime;
* ``uavtrack_controller.h`` / ``.c``: the interface, init / set-measurements / step /
  get-commands / get-estimate, on one statically sized struct (no allocation), with the
  scenario's filter parameters built in; the header documents units and array shapes;
* ``main.c``: replays a recorded run (``replay.csv``) through the library and reports how far its
  commands and estimates are from the recorded ones, and the time per step;
* ``replay.csv``: a run of the scenario flown by the Python loop, as text (inputs and outputs of
  every sample time; ``%.17g``, so every number reads back exactly);
* ``Makefile``: ``make`` builds ``libuavtrack_controller.a`` and ``replay``; ``make check`` replays.

The library steps exactly as the closed loop's onboard path (:mod:`~uavtrack.sim.closed_loop.onboard`)
with one addition of its own: a measurement update that fails (a failed factorization or a
non-finite result, where the Python loop hands the step to the numpy filter) is replaced by the
time update alone, and the step says so.
"""
from __future__ import annotations

import os
import shutil
import string
import tempfile
from pathlib import Path

import casadi as ca
import numpy as np

from ...core.compile_cache import find_compiler
from ...core.errors import ConfigError
from ...ocp.backends.casadi import onboard as _graph
from . import compiled_step as _compiled
from . import onboard as _onboard

PREFIX = "uavtrack_"
FILES = ("uavtrack_onboard.c", "uavtrack_onboard.h", "uavtrack_controller.h", "uavtrack_controller.c", "main.c",
         "replay.csv", "Makefile")


def export_problem(scenario, name: str, controller=None) -> str | None:
    """Why the controller ``name`` flying ``scenario`` cannot be exported as C, or None; with the built
    ``controller``, its options are checked too."""
    from ..config.scenario import Scenario

    if not isinstance(scenario, Scenario):
        return ("a scenario of pluggable models ([vehicle], [target] or [sensor] model tables) cannot be "
                "exported: only the paper's planar models, eq. (1)-(6), are written as C")
    if scenario.three_d is not None:
        return "a 3-D scenario cannot be exported: only planar runs are written as C"
    if not _compiled.applies(scenario):
        return "its sensors are not all the range/bearing sensors of eq. (6); a plug-in sensor has no C version"
    if name != "rti":
        return (f"its controller {name!r} cannot be generated as C; only rti can "
                "(set [controller] name = \"rti\" or pass --controller rti)")
    return None if controller is None else _onboard.unsupported(scenario, controller)


def export_controller(scenario, controller, out: Path, *, steps: int = 200, seed: int | None = None) -> list[Path]:
    """Write the C library of ``controller`` (rti) on ``scenario`` into the new directory ``out``.

    ``steps``: sample times of the recorded run in ``replay.csv`` (flown by the Python loop with
    ``seed``, default the scenario's). ConfigError, with nothing written, if the scenario or its
    controller cannot be exported, ``out`` exists, or there is no C compiler. Returns the files written.
    """
    why = export_problem(scenario, getattr(controller, "name", "?"), controller)
    if why:
        raise ConfigError(f"{scenario.name}: {why}")
    out = Path(out)
    if out.exists() or out.is_symlink():
        raise ConfigError(f"{out}: already exists; choose a new --out directory")
    if find_compiler() is None:
        raise ConfigError("no C compiler found (gcc, cc or $CC): the exported library could not be built or "
                          "checked here; install one or set CC")
    if not 1 <= steps <= 100000:
        raise ConfigError(f"--steps {steps}: must be from 1 to 100000")
    backend = controller.backend
    record = _recorded_run(scenario, seed, steps)
    parent = out.parent if str(out.parent) else Path(".")
    parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=parent))
    try:
        functions = _graph.onboard_functions(backend, scenario.sensors, scenario.gate_probability is not None,
                                             prefix=PREFIX)
        _generate(functions, tmp)
        sizes = {k: max(getattr(f, k)() for f in functions) for k in ("sz_arg", "sz_res", "sz_iw", "sz_w")}
        (tmp / "uavtrack_controller.h").write_text(_header(scenario, backend, sizes))
        (tmp / "uavtrack_controller.c").write_text(_source(scenario, backend))
        (tmp / "main.c").write_text(MAIN_C)
        (tmp / "Makefile").write_text(MAKEFILE)
        (tmp / "replay.csv").write_text(_replay_text(scenario, record))
        os.rename(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return [out / f for f in FILES]


def _recorded_run(scenario, seed: int | None, steps: int):
    """The Python loop's run of ``steps`` samples, and the prior the filter started from."""
    from .plant import Plant
    from .runner import build_controller, run_closed_loop

    flown = scenario.replace({"nmpc.options.rti.onboard": False})
    seed = scenario.seed if seed is None else seed
    result = run_closed_loop(flown, build_controller(flown), seed=seed, duration=steps * scenario.Ts)
    prior = Plant(flown, seed).initial_estimate
    return result, np.asarray(prior, dtype=float), np.asarray(scenario.prior_covariance, dtype=float)


def _generate(functions, directory: Path) -> None:
    cg = ca.CodeGenerator("uavtrack_onboard.c", {"with_header": True, "casadi_int": "long long int",
                                                 "casadi_real": "double"})
    for f in functions:
        cg.add(f)
    cwd = os.getcwd()
    try:
        os.chdir(directory)
        cg.generate()
    finally:
        os.chdir(cwd)


def _numbers(values) -> str:
    return ", ".join(repr(float(v)) for v in np.asarray(values, dtype=float).ravel())


def _row(values) -> str:
    return ",".join(_text(v) for v in np.asarray(values, dtype=float).ravel())


def _text(v: float) -> str:
    if np.isnan(v):
        return "nan"
    if np.isinf(v):
        return "inf" if v > 0 else "-inf"
    return f"{v:.17g}"


def _replay_text(scenario, record) -> str:
    result, prior_mean, prior_cov = record
    n, K = scenario.n_uavs, result.meta["steps"]
    lines = [f"# uavtrack replay: scenario {scenario.name}, seed {result.meta['seed']}, {K} sample times of "
             f"Ts = {scenario.Ts:g} s, {n} UAVs, flown by the Python loop",
             "# line 'prior': the filter's prior mean [4] and covariance [16, row-major]",
             f"# then one line per sample time k: k, z [{2 * n}], uav_state [{5 * n}], and the recorded "
             f"commands [{2 * n}], estimate mean [4] and covariance [16] (units: uavtrack_controller.h)",
             "prior," + _row(prior_mean) + "," + _row(prior_cov)]
    arr = result.arrays
    for k in range(K):
        lines.append(",".join([str(k), _row(arr["measurement"][k]), _row(arr["uav_state"][k]),
                               _row(arr["control_cmd"][k]), _row(arr["target_estimate"][k]),
                               _row(arr["target_covariance"][k])]))
    return "\n".join(lines) + "\n"


def _describe(scenario, backend) -> str:
    from ..results.provenance import toolkit_version

    v = toolkit_version()
    sensors = ", ".join(s.kind for s in scenario.sensors)
    p = backend.problem
    gate = (f"innovation gate at probability {scenario.gate_probability:g}" if scenario.gate_probability is not None
            else "no innovation gate")
    return (f" * Scenario {scenario.name!r}: {scenario.n_uavs} UAVs (sensors: {sensors}), sample time Ts = "
            f"{scenario.Ts:g} s,\n * {gate}; NMPC objective {p.objective}, horizon {p.horizon} stages of "
            f"{p.stage_span} sample(s).\n * Written by uavtrack {v['version']}"
            + (f" (commit {v['git_commit'][:12]})" if v.get("git_commit") else "") + ".")


def _header(scenario, backend, sizes: dict) -> str:
    n = scenario.n_uavs
    lay = _graph.MemoryLayout(backend.model.nu)
    return string.Template(HEADER).substitute(
        describe=_describe(scenario, backend), n=n, horizon=backend.problem.horizon, mem=lay.size,
        npar=len(_graph.filter_parameters(_filter(scenario))), stats=_graph.N_STATS,
        sz_arg=sizes["sz_arg"], sz_res=sizes["sz_res"], sz_iw=max(sizes["sz_iw"], 1), sz_w=max(sizes["sz_w"], 1),
        Ts=repr(float(scenario.Ts)), box_tol=f"{_graph.QP_BOX_TOL:g}")


def _filter(scenario):
    from .runner import make_filter
    return make_filter(scenario)


def _source(scenario, backend) -> str:
    cruise = np.array([u.params.cruise_control for u in scenario.uavs], dtype=float)
    return string.Template(SOURCE).substitute(par=_numbers(_graph.filter_parameters(_filter(scenario))),
                                              cruise=_numbers(cruise))


HEADER = r"""/* uavtrack_controller.h: the onboard step of uavtrack's rti controller, as C (generated; do not edit).
 *
 * Once per sample time the step fuses the UAVs' range/bearing measurements into the target
 * estimate (extended information filter with its innovation gate), then plans the team's
 * commands with one real-time iteration of the information-entropy NMPC (QP solver qrqp) and
 * keeps the plan to warm start the next step. Plain C99 and libm: no Python, no CasADi, no
 * allocation (everything lives in one uavtrack_controller struct).
 *
$describe
 *
 * Use, per team:
 *
 *     static uavtrack_controller c;
 *     uavtrack_init(&c, prior_mean, prior_covariance);
 *     at every sample time k = 0, 1, 2, ... (t = k Ts):
 *         uavtrack_set_measurements(&c, z, uav_state);
 *         int outcome = uavtrack_step(&c);
 *         uavtrack_get_commands(&c, u);          fly u over [t, t + Ts)
 *         uavtrack_get_estimate(&c, mean, cov);  the estimate at t, after fusing z
 *
 * The first step after uavtrack_init fuses into the prior as it is; every later one first
 * predicts the estimate one sample time ahead (eq. 7-8 of the paper).
 *
 * Units and shapes (all double, matrices row-major; i = 0 .. UAVTRACK_N_UAVS - 1):
 *   target mean [4]        x (m, east), vx (m/s), y (m, north), vy (m/s)
 *   covariance [16]        4 x 4 covariance of that mean (m^2, m^2/s, m^2/s^2)
 *   z [2 N]                UAV i's range (m) at 2 i and bearing (rad, atan2 of the north and east
 *                          offsets from the UAV to the target) at 2 i + 1; NaN where absent (a
 *                          range-only or bearing-only sensor: the other entry is ignored)
 *   uav_state [5 N]        UAV i at 5 i: x (m), y (m), heading psi (rad), speed v (m/s), yaw rate omega (rad/s)
 *   u [2 N]                UAV i's commands at 2 i: speed u_v (m/s), yaw rate u_omega (rad/s), inside
 *                          the bounds of eq. (2)
 *   measurement status [N] per UAV: 0 fused, 1 missing, 2 non-finite, 3 rejected by the gate, 4 too close
 */
#ifndef UAVTRACK_CONTROLLER_H
#define UAVTRACK_CONTROLLER_H

#define UAVTRACK_N_UAVS $n
#define UAVTRACK_HORIZON $horizon
#define UAVTRACK_TS $Ts
#define UAVTRACK_MEMORY $mem
#define UAVTRACK_N_PARAMETERS $npar

/* Outcomes of uavtrack_step (the Python loop's status texts in parentheses). */
#define UAVTRACK_PLANNED 0              /* the commands of the new plan ("rti") */
#define UAVTRACK_OVER_TARGET 1          /* a UAV within its sensor's floor of the estimate: previous plan flown */
#define UAVTRACK_NONFINITE_LINEARIZATION 2
#define UAVTRACK_NORMALIZATION_FAILED 3
#define UAVTRACK_NONFINITE_QP_SOLUTION 4
#define UAVTRACK_NONFINITE_PLAN 5
#define UAVTRACK_BOUNDS_VIOLATED 6
#define UAVTRACK_QP_FAILED 7            /* qrqp returned an error or stopped at its iteration cap */
#define UAVTRACK_QP_OUTSIDE_BOUNDS 8    /* qrqp's step lies more than $box_tol outside the QP's own bounds */
/* Outcomes 1-8 fly the fallback: the previous plan shifted one stage, or cruise before any plan.
   After a QP stopped at its cap the next QP starts from zero multipliers (the Python loop starts it
   from the capped QP's multipliers). */
#define UAVTRACK_MEASUREMENTS_DISCARDED 16  /* added to the outcome: the measurement update failed, only
                                               the time update was applied */
#define UAVTRACK_FAILED (-1)            /* even the time update failed: estimate and plan unchanged,
                                           cruise commanded */

typedef struct {
    double mean[4], covariance[16];              /* the current estimate */
    double information[16], information_vector[4], entropy;
    double z[2 * $n], uav_state[5 * $n];
    double memory[$mem];                          /* the stored plan, its multipliers, its age */
    double predict;                               /* 0 before the first step, then 1 */
    double u[2 * $n];
    double outcome_stats[$stats];                 /* outcome, UAV over the target, Phi, step size,
                                                     J_hold, sigma, bound violation, iterations,
                                                     excess of the QP step over its bounds */
    double status[$n];
    /* work space of the generated functions */
    double o_mean[4], o_y[4], o_Y[16], o_P[16], o_entropy, o_status[$n], o_ok, o_u[2 * $n], o_memory[$mem],
        o_stats[$stats];
    const double *arg[$sz_arg];
    double *res[$sz_res];
    long long int iw[$sz_iw];
    double w[$sz_w];
} uavtrack_controller;

/* Start a run: the prior mean [4] and covariance [16]; forgets any plan. */
void uavtrack_init(uavtrack_controller *c, const double mean[4], const double covariance[16]);

/* This sample time's measurements z [2 N] (NaN where absent) and the UAVs' states [5 N]. */
void uavtrack_set_measurements(uavtrack_controller *c, const double z[2 * $n], const double uav_state[5 * $n]);

/* Fuse, plan, keep the plan; returns the outcome (UAVTRACK_PLANNED ... above). */
int uavtrack_step(uavtrack_controller *c);

/* The commands [2 N] to fly until the next sample time. */
void uavtrack_get_commands(const uavtrack_controller *c, double u[2 * $n]);

/* The estimate after the last step: mean [4], covariance [16]; either may be NULL. */
void uavtrack_get_estimate(const uavtrack_controller *c, double mean[4], double covariance[16]);

/* The estimate's entropy (nats, eq. 17) and the per-UAV measurement status [N] of the last step. */
double uavtrack_get_entropy(const uavtrack_controller *c);
void uavtrack_get_measurement_status(const uavtrack_controller *c, int status[$n]);

#endif
"""

SOURCE = r"""/* uavtrack_controller.c: the interface of uavtrack_controller.h on the generated step (do not edit). */
#include <math.h>
#include <string.h>

#include "uavtrack_controller.h"
#include "uavtrack_onboard.h"

#define N UAVTRACK_N_UAVS

static const double filter_parameters[UAVTRACK_N_PARAMETERS] = {$par};
static const double cruise[2 * N] = {$cruise};

typedef int (*step_function)(const casadi_real **, casadi_real **, casadi_int *, casadi_real *, int);

void uavtrack_init(uavtrack_controller *c, const double mean[4], const double covariance[16]) {
    int i;
    memset(c, 0, sizeof *c);
    memcpy(c->mean, mean, sizeof c->mean);
    memcpy(c->covariance, covariance, sizeof c->covariance);
    for (i = 0; i < 2 * N; ++i) c->z[i] = NAN;
    memcpy(c->u, cruise, sizeof c->u);
    c->predict = 0.0;
}

void uavtrack_set_measurements(uavtrack_controller *c, const double z[2 * N], const double uav_state[5 * N]) {
    memcpy(c->z, z, sizeof c->z);
    memcpy(c->uav_state, uav_state, sizeof c->uav_state);
}

/* One evaluation; 0 if it ran and its filter update succeeded. */
static int evaluate(uavtrack_controller *c, step_function f, const double *z) {
    c->arg[0] = c->mean; c->arg[1] = c->covariance; c->arg[2] = z; c->arg[3] = c->uav_state;
    c->arg[4] = c->memory; c->arg[5] = filter_parameters; c->arg[6] = &c->predict;
    c->res[0] = c->o_mean; c->res[1] = c->o_y; c->res[2] = c->o_Y; c->res[3] = c->o_P; c->res[4] = &c->o_entropy;
    c->res[5] = c->o_status; c->res[6] = &c->o_ok; c->res[7] = c->o_u; c->res[8] = c->o_memory;
    c->res[9] = c->o_stats;
    if (f(c->arg, c->res, (casadi_int *)c->iw, c->w, 0) != 0) return 1;
    return c->o_ok == 1.0 ? 0 : 1;
}

/* The step, or its fallback when the QP fails. */
static int attempt(uavtrack_controller *c, const double *z) {
    if (evaluate(c, uavtrack_onboard_step, z) == 0) return 0;
    return evaluate(c, uavtrack_onboard_fallback, z);
}

int uavtrack_step(uavtrack_controller *c) {
    int flags = 0, i;
    if (attempt(c, c->z) != 0) {
        double none[2 * N];
        for (i = 0; i < 2 * N; ++i) none[i] = NAN;
        if (attempt(c, none) != 0) {
            memcpy(c->u, cruise, sizeof c->u);
            return UAVTRACK_FAILED;
        }
        flags = UAVTRACK_MEASUREMENTS_DISCARDED;
    }
    memcpy(c->mean, c->o_mean, sizeof c->mean);
    memcpy(c->covariance, c->o_P, sizeof c->covariance);
    memcpy(c->information, c->o_Y, sizeof c->information);
    memcpy(c->information_vector, c->o_y, sizeof c->information_vector);
    c->entropy = c->o_entropy;
    memcpy(c->status, c->o_status, sizeof c->status);
    memcpy(c->memory, c->o_memory, sizeof c->memory);
    memcpy(c->u, c->o_u, sizeof c->u);
    memcpy(c->outcome_stats, c->o_stats, sizeof c->outcome_stats);
    c->predict = 1.0;
    return (int)c->o_stats[0] + flags;
}

void uavtrack_get_commands(const uavtrack_controller *c, double u[2 * N]) {
    memcpy(u, c->u, sizeof c->u);
}

void uavtrack_get_estimate(const uavtrack_controller *c, double mean[4], double covariance[16]) {
    if (mean) memcpy(mean, c->mean, sizeof c->mean);
    if (covariance) memcpy(covariance, c->covariance, sizeof c->covariance);
}

double uavtrack_get_entropy(const uavtrack_controller *c) {
    return c->entropy;
}

void uavtrack_get_measurement_status(const uavtrack_controller *c, int status[N]) {
    int i;
    for (i = 0; i < N; ++i) status[i] = (int)c->status[i];
}
"""

MAIN_C = r"""/* main.c: replay a recorded run through the exported controller (generated; see uavtrack_controller.h).
 *
 *     ./replay replay.csv [out.csv [repeats]]
 *
 * Steps the controller through every sample time of replay.csv, writes its commands, estimate,
 * entropy, outcome and line-search step size per step to out.csv (if given), and prints on stderr the largest
 * difference from the recorded commands and estimates (relative to max(1, |recorded|)) and the
 * median and largest time per step over `repeats` replays (default 1). Exit status 0 if every
 * difference is at most 1e-9, 1 if not, 2 on a bad file.
 */
#define _POSIX_C_SOURCE 199309L
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "uavtrack_controller.h"

#define N UAVTRACK_N_UAVS
#define N_INPUT (2 * N + 5 * N)
#define N_RECORDED (2 * N + 4 + 16)
#define N_COLUMNS (1 + N_INPUT + N_RECORDED)

static int parse(char *line, double *values, int expected) {
    int count = 0;
    char *p = line, *end;
    while (count < expected) {
        values[count++] = strtod(p, &end);
        if (end == p) return -1;
        p = end;
        while (*p == ' ') ++p;
        if (*p != ',') break;
        ++p;
    }
    return count;
}

static double now_us(void) {
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return t.tv_sec * 1e6 + t.tv_nsec * 1e-3;
}

static int by_value(const void *a, const void *b) {
    double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

static double difference(double value, double recorded) {
    if (isnan(recorded) || isnan(value)) return isnan(recorded) && isnan(value) ? 0.0 : INFINITY;
    return fabs(value - recorded) / fmax(1.0, fabs(recorded));
}

int main(int argc, char **argv) {
    static uavtrack_controller c;
    static char line[1 << 16];
    double prior[20], *rows = NULL, *times, worst_u = 0.0, worst_x = 0.0, u[2 * N], mean[4], cov[16];
    long steps = 0, capacity = 0, k, r, repeats = argc > 3 ? atol(argv[3]) : 1;
    int have_prior = 0, i;
    FILE *in, *out = NULL;
    if (argc < 2 || repeats < 1) {
        fprintf(stderr, "usage: %s replay.csv [out.csv [repeats]]\n", argv[0]);
        return 2;
    }
    in = fopen(argv[1], "r");
    if (!in) { perror(argv[1]); return 2; }
    while (fgets(line, sizeof line, in)) {
        if (line[0] == '#' || line[0] == '\n') continue;
        if (strncmp(line, "prior,", 6) == 0) {
            if (parse(line + 6, prior, 20) != 20) { fprintf(stderr, "%s: bad prior line\n", argv[1]); return 2; }
            have_prior = 1;
            continue;
        }
        if (steps == capacity) {
            capacity = capacity ? 2 * capacity : 256;
            rows = realloc(rows, (size_t)capacity * N_COLUMNS * sizeof *rows);
            if (!rows) { fprintf(stderr, "out of memory\n"); return 2; }
        }
        if (parse(line, rows + steps * N_COLUMNS, N_COLUMNS) != N_COLUMNS) {
            fprintf(stderr, "%s: line of sample time %ld has not %d numbers\n", argv[1], steps, N_COLUMNS);
            return 2;
        }
        ++steps;
    }
    fclose(in);
    if (!have_prior || steps == 0) { fprintf(stderr, "%s: no prior or no sample times\n", argv[1]); return 2; }
    if (argc > 2) {
        out = fopen(argv[2], "w");
        if (!out) { perror(argv[2]); return 2; }
        fprintf(out, "k");
        for (i = 0; i < 2 * N; ++i) fprintf(out, ",u%d", i);
        for (i = 0; i < 4; ++i) fprintf(out, ",mean%d", i);
        for (i = 0; i < 16; ++i) fprintf(out, ",cov%d", i);
        fprintf(out, ",entropy,outcome,step_size\n");
    }
    times = malloc((size_t)(steps * repeats) * sizeof *times);
    if (!times) { fprintf(stderr, "out of memory\n"); return 2; }
    for (r = 0; r < repeats; ++r) {
        uavtrack_init(&c, prior, prior + 4);
        for (k = 0; k < steps; ++k) {
            const double *row = rows + k * N_COLUMNS, *rec = row + 1 + N_INPUT;
            double t0, t1;
            int outcome;
            uavtrack_set_measurements(&c, row + 1, row + 1 + 2 * N);
            t0 = now_us();
            outcome = uavtrack_step(&c);
            t1 = now_us();
            times[r * steps + k] = t1 - t0;
            if (r > 0) continue;
            uavtrack_get_commands(&c, u);
            uavtrack_get_estimate(&c, mean, cov);
            for (i = 0; i < 2 * N; ++i) worst_u = fmax(worst_u, difference(u[i], rec[i]));
            for (i = 0; i < 4; ++i) worst_x = fmax(worst_x, difference(mean[i], rec[2 * N + i]));
            for (i = 0; i < 16; ++i) worst_x = fmax(worst_x, difference(cov[i], rec[2 * N + 4 + i]));
            if (out) {
                fprintf(out, "%ld", k);
                for (i = 0; i < 2 * N; ++i) fprintf(out, ",%.17g", u[i]);
                for (i = 0; i < 4; ++i) fprintf(out, ",%.17g", mean[i]);
                for (i = 0; i < 16; ++i) fprintf(out, ",%.17g", cov[i]);
                fprintf(out, ",%.17g,%d,%.17g\n", uavtrack_get_entropy(&c), outcome, c.outcome_stats[3]);
            }
        }
    }
    if (out) fclose(out);
    qsort(times, (size_t)(steps * repeats), sizeof *times, by_value);
    fprintf(stderr, "replayed %ld sample times: commands within %.3g, estimates within %.3g of the recorded run "
            "(relative); per step %.2f us median, %.2f us max over %ld x %ld steps\n", steps, worst_u, worst_x,
            times[(steps * repeats) / 2], times[steps * repeats - 1], repeats, steps);
    free(times);
    free(rows);
    return worst_u <= 1e-9 && worst_x <= 1e-9 ? 0 : 1;
}
"""

MAKEFILE = """# Builds the exported controller (generated by uavtrack export-controller).
#   make           libuavtrack_controller.a and the replay program
#   make check     replay replay.csv and compare with the recorded run
CC ?= cc
CFLAGS ?= -O2 -std=c99 -ffp-contract=off
OBJECTS = uavtrack_controller.o uavtrack_onboard.o

all: libuavtrack_controller.a replay

libuavtrack_controller.a: $(OBJECTS)
\tar rcs $@ $(OBJECTS)

uavtrack_controller.o: uavtrack_controller.c uavtrack_controller.h uavtrack_onboard.h
\t$(CC) $(CFLAGS) -c uavtrack_controller.c -o $@

uavtrack_onboard.o: uavtrack_onboard.c
\t$(CC) $(CFLAGS) -c uavtrack_onboard.c -o $@

replay: main.c uavtrack_controller.h libuavtrack_controller.a
\t$(CC) $(CFLAGS) main.c libuavtrack_controller.a -lm -o $@

check: replay
\t./replay replay.csv replayed.csv 5

clean:
\trm -f $(OBJECTS) libuavtrack_controller.a replay replayed.csv

.PHONY: all check clean
"""
