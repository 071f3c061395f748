"""A fixed set of hand-written mutants of the toolkit (not part of the default test run).

Each mutant is one small change of the kind a real bug makes (a sign, a factor, a dropped term,
a skipped shift, a widened bound, a standard deviation where a variance belongs). For each one
the script writes the change into an exported copy of the committed tree (``git archive HEAD``;
the working tree is never touched), runs the test selection of the changed module in a fresh
interpreter (``pytest -x``, the default markers, a time limit) and restores the file. A mutant is
*killed* when a test fails (or the time limit is hit), *survives* when the selection passes.
Before the mutants, every distinct selection is run once on the unchanged tree: a selection that
fails there would kill everything and is reported instead.

Usage (from the repository root)::

    python benchmarks/mutation/hand.py --out /tmp/hand                # every mutant, resumable
    python benchmarks/mutation/hand.py --out /tmp/hand --list         # names and changes only
    python benchmarks/mutation/hand.py --out /tmp/hand eif-y-drop-Hx  # chosen mutants
    python benchmarks/mutation/hand.py --out /tmp/hand2 --skip-baseline NAME ...   # re-check survivors

Results: ``<out>/results.jsonl`` (one line per finished mutant or baseline; rerunning skips what is
there) and a table per family on stdout. The per-module test selections are those of ``run.py``
(the Cosmic Ray driver), or of ``EXTRA_TARGETS`` below; each is a part of the default suite (slow
tests are left out), so a mutant that survives its selection may still be killed by another
default test, and the score is a lower bound of the default suite's.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from run import TARGETS, export_tree  # noqa: E402

_B = "tests/estimation/test_float_boundaries.py"
EXTRA_TARGETS = {
    "sim/closed_loop/plant.py": ("tests/sim/test_plant_statistics.py", "tests/sim/test_plant.py"),
    "ocp/backends/casadi/rti.py": ("tests/ocp/test_rti_globalization.py", "tests/ocp/test_rti_backend.py"),
    "ocp/backends/gradient/solver.py": ("tests/ocp/test_gradient_step_rule.py", "tests/ocp/test_gradient_backend.py"),
    "sim/planners/deadline.py": ("tests/sim/test_deadline_phases.py", "tests/sim/test_deadline.py"),
    "ocp/deadline.py": ("tests/sim/test_deadline.py", "tests/sim/test_deadline_phases.py"),
    "sim/closed_loop/three_d.py": ("tests/three_d/test_three_d_plant.py", "tests/three_d/test_three_d_model.py",
                                   "tests/three_d/test_three_d_closed_loop.py"),
    "ocp/uav_model_3d.py": ("tests/three_d/test_three_d_model.py", "tests/three_d/test_three_d_plant.py",
                            "tests/three_d/test_three_d_closed_loop.py"),
    "sim/report/time_to_accuracy.py": ("tests/sim/test_time_to_accuracy.py", "tests/sim/test_deadline.py",
                                       "tests/sim/test_report_bounds.py"),
    "sim/closed_loop/compiled_step.py": ("tests/sim/test_compiled_step.py", _B),
    "estimation/eif_graph.py": ("tests/sim/test_compiled_step.py", _B),
    "estimation/geometry.py": ("tests/estimation/test_geometry.py", "tests/estimation/test_sensors.py", _B),
    "estimation/innovations.py": (_B, *TARGETS["estimation/innovations.py"]),
    "ocp/uav_model.py": ("tests/ocp/test_uav_model.py", "tests/ocp/test_nmpc_prediction.py"),
    "ocp/backends/casadi/stage_model.py": ("tests/ocp/test_nmpc_prediction.py", "tests/ocp/test_nmpc_backends.py"),
}


@dataclass(frozen=True)
class Mutant:
    name: str
    path: str
    old: str
    new: str
    kind: str        # sign, factor, dropped term, skipped shift, bound, wrong quantity, ...


M = Mutant
MUTANTS: tuple[Mutant, ...] = (
    # --- the target model, eq. (4)-(5)
    M("Q-doubled", "estimation/target_model.py", "return q * G @ G.T", "return 2.0 * q * G @ G.T", "factor"),
    M("F-sign", "estimation/target_model.py", "[[1.0, Ts, 0.0, 0.0],", "[[1.0, -Ts, 0.0, 0.0],", "sign"),
    M("G-half-dropped", "estimation/target_model.py", "[[0.5 * Ts**2, 0.0],", "[[Ts**2, 0.0],", "factor"),
    # --- sensors, eq. (6), (9)
    M("R-sigma-not-squared", "estimation/sensors.py", "var.append(self.sigma_bearing**2)",
      "var.append(self.sigma_bearing)", "wrong quantity"),
    M("H-bearing-sign", "estimation/sensors.py", "rows.append([-dy / r2, dx / r2])",
      "rows.append([dy / r2, dx / r2])", "sign"),
    M("I-bearing-cross-sign", "estimation/sensors.py", "ixy - b * dx * dy", "ixy + b * dx * dy", "sign"),
    M("I-range-sigma-not-squared", "estimation/sensors.py", "a = 1.0 / (self.sigma_range**2 * r2)",
      "a = 1.0 / (self.sigma_range * r2)", "wrong quantity"),
    M("residual-not-wrapped", "estimation/sensors.py", "d[..., -1] = wrap_angle(d[..., -1])",
      "d[..., -1] = d[..., -1]", "dropped term"),
    # --- linearization and gate (shared by EIF and EKF)
    M("gate-S-without-R", "estimation/innovations.py", "+ R_rows[j][l] for l in range(dim)]",
      "+ 0.5 * R_rows[j][l] for l in range(dim)]", "factor"),
    M("gate-S-without-HPH", "estimation/innovations.py",
      "S = np.array([[hp[j][0] * rows[l][0] + hp[j][1] * rows[l][1] + R_rows[j][l]",
      "S = np.array([[0.0 * hp[j][0] * rows[l][0] + R_rows[j][l]", "dropped term"),
    M("gate-dimension-2", "estimation/innovations.py", "<= gate_threshold(gate_probability, dim):",
      "<= gate_threshold(gate_probability, 2):", "wrong quantity"),
    M("too-close-check-dropped", "estimation/innovations.py", "        if not ok:\n            status[i] = MeasurementStatus.TOO_CLOSE",
      "        if False:\n            status[i] = MeasurementStatus.TOO_CLOSE", "dropped check"),
    # --- EIF, eq. (7)-(14)
    M("eif-predict-without-Q", "estimation/eif.py", "@ self._F.T + self._Q)", "@ self._F.T)", "dropped term"),
    M("eif-y-drop-Hx", "estimation/eif.py", "y[0] += bx + ixx * px + ixy * py", "y[0] += bx", "dropped term"),
    M("eif-Y-half-information", "estimation/eif.py", "Y[0, 0] += ixx\n", "Y[0, 0] += 0.5 * ixx\n", "factor"),
    M("eif-mean-not-updated", "estimation/eif.py", "x_post = x_pred + spd_solve(Y, np.array([bx, 0.0, by, 0.0]))",
      "x_post = x_pred", "dropped term"),
    # --- EKF (the covariance-form twin)
    M("ekf-joseph-drop-KRK", "estimation/ekf.py", "P_post = I_KH @ P @ I_KH.T + K @ R @ K.T",
      "P_post = I_KH @ P @ I_KH.T", "dropped term"),
    M("ekf-innovation-sign", "estimation/ekf.py", "mean=est.mean + K @ nu", "mean=est.mean - K @ nu", "sign"),
    # --- metrics, eq. (17), NEES
    M("nees-P-not-inverted", "estimation/metrics.py", "ei @ spd_solve(Pi, ei)", "ei @ Pi @ ei", "wrong quantity"),
    M("entropy-info-sign", "estimation/metrics.py", "- logdet_spd(Y))", "+ logdet_spd(Y))", "sign"),
    M("entropy-half-dropped", "estimation/metrics.py", "return 0.5 * (n * np.log(2.0 * np.pi * np.e) + logdet_spd(P))",
      "return n * np.log(2.0 * np.pi * np.e) + logdet_spd(P)", "factor"),
    # --- geometry
    M("wrap-shifted", "estimation/geometry.py", None, None, "off by pi"),        # filled in below
    # --- planner prediction and normalization (ocp/prediction.py)
    M("pred-mean-not-propagated", "ocp/prediction.py", "m1 = F @ m\n", "m1 = m\n", "skipped step"),
    M("pred-without-Q", "ocp/prediction.py", "spd_inverse(F @ spd_inverse(Y) @ F.T + Q)",
      "spd_inverse(F @ spd_inverse(Y) @ F.T)", "dropped term"),
    M("pred-gain-cross-sign", "ocp/prediction.py", "gain[2, 0] += ixy", "gain[2, 0] -= ixy", "sign"),
    M("probe-yaw-low-is-high", "ocp/prediction.py", "out[2, :, :, 1] = lo[:, 1]", "out[2, :, :, 1] = hi[:, 1]",
      "wrong index"),
    M("spread-without-J-hold", "ocp/prediction.py", "np.max(np.abs(J[1:] - J[0]))", "np.max(np.abs(J[1:]))",
      "dropped term"),
    M("smoothing-unscaled", "ocp/prediction.py", "d = (plan - prev) / problem.control_range", "d = (plan - prev)",
      "dropped factor"),
    # --- UAV model, eq. (1)-(3)
    M("uav-yaw-lag-sign", "ocp/uav_model.py", "(uw - w) / tau_w]", "(w - uw) / tau_w]", "sign"),
    # --- the problem
    M("hold-plan-unclipped", "ocp/problem.py",
      "u = np.clip(np.asarray(uav_state)[:, 3:5], self.control_lower, self.control_upper)",
      "u = np.asarray(uav_state)[:, 3:5].copy()", "dropped clip"),
    # --- the NMPC controller
    M("bound-widened-1pc", "ocp/nmpc_controller.py", "self._upper = problem.control_upper",
      "self._upper = problem.control_upper * 1.01", "bound"),
    M("warm-start-unshifted", "ocp/nmpc_controller.py",
      "plan, data = shift_plan(plan), self.backend.shift_warm(data)", "plan, data = plan, self.backend.shift_warm(data)",
      "skipped shift"),
    M("shift-wraps-first-stage", "ocp/nmpc_controller.py", "np.concatenate([plan[1:], plan[-1:]], axis=0)",
      "np.concatenate([plan[1:], plan[:1]], axis=0)", "wrong index"),
    M("bound-tol-1e-3", "ocp/nmpc_controller.py", "BOUND_TOL = 1e-9", "BOUND_TOL = 1e-3", "bound"),
    M("fallback-unclipped", "ocp/nmpc_controller.py", "        return np.clip(plan, self._lower, self._upper)\n",
      "        return plan\n", "dropped clip"),
    M("move-blocking-ignored", "ocp/nmpc_controller.py", "self._age // self.problem.stage_span", "self._age",
      "dropped factor"),
    # --- costate gradient (section 3.3)
    M("costate-without-Q", "ocp/backends/gradient/costate.py", "Ypj = np.linalg.inv(F @ Pj @ FT + Q)",
      "Ypj = np.linalg.inv(F @ Pj @ FT)", "dropped term"),
    M("costate-Bw-dropped", "ocp/backends/gradient/costate.py", "grad_u[..., j, :, 1] = self.Bw * lam[..., 4]",
      "grad_u[..., j, :, 1] = lam[..., 4]", "dropped factor"),
    M("costate-adjoint-no-chain", "ocp/backends/gradient/costate.py",
      "+ np.swapaxes(A, -1, -2) @ lam[..., j + 1, :, :] @ A)", ")", "dropped term"),
    # --- CasADi transcription
    M("transcription-smoothing-dropped", "ocp/backends/casadi/transcription.py",
      "phi = (J - J_hold) * inv_sigma + rho * smooth_sum", "phi = (J - J_hold) * inv_sigma", "dropped term"),
    M("transcription-smoothing-factor", "ocp/backends/casadi/transcription.py",
      "return sum(((u[c] - up[c]) * 0.5) ** 2", "return sum(((u[c] - up[c]) * 1.0) ** 2", "factor"),
    # --- the plant
    M("plant-noise-std-q", "sim/closed_loop/plant.py", "standard_normal(2) * np.sqrt(self._model.q)",
      "standard_normal(2) * self._model.q", "wrong quantity"),
    M("plant-measurement-noise-dropped", "sim/closed_loop/plant.py", "z[i, cols] = clean + noise[i, cols]",
      "z[i, cols] = clean", "dropped term"),
    M("plant-unsaturated", "sim/closed_loop/plant.py", "u = saturate(control_cmd, self._lower, self._upper)",
      "u = np.asarray(control_cmd, dtype=float)", "dropped clip"),
    # --- the real-time iteration's globalization (rti)
    M("rti-armijo-any-decrease", "ocp/backends/casadi/rti.py", "phi <= phi0 + _ARMIJO * alpha * slope + noise",
      "phi <= phi0 + noise", "dropped term"),
    M("rti-rejected-trial-kept", "ocp/backends/casadi/rti.py", "        Utry[:] = U                                       #",
      "        pass                                              #", "dropped step"),
    M("rti-step-clipped-not-plan", "ocp/backends/casadi/rti.py", "np.add(U, du if alpha == 1.0 else alpha * du, out=Utry)",
      "np.add(U, np.clip(alpha * du, -1.0, 1.0), out=Utry)", "wrong quantity"),
    M("rti-step-size-not-recorded", "ocp/backends/casadi/rti.py", "                return alpha, phi\n",
      "                return 1.0, phi\n", "wrong quantity"),
    M("rti-backtrack-quarter", "ocp/backends/casadi/rti.py", "            alpha *= 0.5\n", "            alpha *= 0.25\n",
      "factor"),
    M("rti-slope-unclamped", "ocp/backends/casadi/rti.py", "slope = min(float(self.g.dot(du)), 0.0)",
      "slope = float(self.g.dot(du))", "dropped clip"),
    M("rti-feedback-unclipped", "ocp/backends/casadi/rti.py",
      "        np.add(self.U, self.du, out=self.Utry)\n        self.Utry.clip(-1.0, 1.0, out=self.Utry)\n",
      "        np.add(self.U, self.du, out=self.Utry)\n", "dropped clip"),
    # --- the gradient backend's step rule
    M("gradient-shrink-on-success", "ocp/backends/gradient/solver.py", "                delta = float(steps[a])\n",
      "                delta = float(steps[a]) * alpha\n", "wrong step"),
    M("gradient-cost-of-first-try", "ocp/backends/gradient/solver.py",
      "best, best_cost = cands[a], float(costs[a])", "best, best_cost = cands[a], float(costs[0])", "wrong index"),
    M("gradient-literal-best-is-start", "ocp/backends/gradient/solver.py", "J_min, best = c, u.copy()",
      "J_min, best = c, plan.copy()", "wrong quantity"),
    M("gradient-freeze-wrong-side", "ocp/backends/gradient/solver.py", "(plan >= ev.center + ev.half - tol) & (gz < 0)",
      "(plan >= ev.center + ev.half - tol) & (gz > 0)", "sign"),
    # --- the deadline planner
    M("deadline-time-to-go-fixed", "sim/planners/deadline.py", "return self.deadline - t if self.deadline",
      "return self.deadline if self.deadline", "dropped term"),
    M("deadline-handover-any-uav", "sim/planners/deadline.py", "if np.all(r <= s.handover_range):",
      "if np.any(r <= s.handover_range):", "wrong quantity"),
    M("deadline-accuracy-one-axis", "sim/planners/deadline.py", "math.sqrt(max(P[0, 0] + P[2, 2], 0.0)) <= s.accuracy",
      "math.sqrt(max(P[0, 0], 0.0)) <= s.accuracy", "dropped term"),
    M("deadline-leg-from-run-start", "sim/planners/deadline.py", "np.searchsorted(ends, t - t_plan + 1e-9",
      "np.searchsorted(ends, t + 1e-9", "dropped term"),
    M("deadline-heading-unwrapped", "sim/planners/deadline.py", "err = wrap_angle(sol.headings[leg] - uav_state[:, 2])",
      "err = sol.headings[leg] - uav_state[:, 2]", "dropped term"),
    M("deadline-replan-past-first-leg", "sim/planners/deadline.py",
      "max(min(s.replan_interval, first_leg), self.Ts)", "max(s.replan_interval, self.Ts)", "dropped term"),
    M("deadline-legs-over-leg-count", "ocp/deadline.py", "* (horizon / self.parts)", "* (horizon / self.L)",
      "wrong quantity"),
    M("deadline-noise-velocity-power", "ocp/deadline.py", "c = q * Ts**2 * k", "c = q * Ts * k", "factor"),
    # --- the 3-D plant and model
    M("three-d-climb-up-unsaturated", "sim/closed_loop/three_d.py",
      "np.clip(climb, -self._climb_max, self._climb_max)", "np.clip(climb, -self._climb_max, None)", "dropped clip"),
    M("three-d-climb-down-unsaturated", "sim/closed_loop/three_d.py",
      "np.clip(climb, -self._climb_max, self._climb_max)", "np.clip(climb, None, self._climb_max)", "dropped clip"),
    M("three-d-records-the-command", "sim/closed_loop/three_d.py", "        self.last_climb = climb\n",
      "        self.last_climb = np.zeros(n) if climb_cmd is None else np.asarray(climb_cmd, dtype=float)\n",
      "wrong quantity"),
    M("three-d-climb-lag-sign", "ocp/uav_model_3d.py", "(climb_cmd - hd) / tau_h", "(hd - climb_cmd) / tau_h", "sign"),
    M("three-d-split-drops-climb", "sim/closed_loop/three_d.py", "return u[:, :2].copy(), u[:, 2].copy()",
      "return u[:, :2].copy(), np.zeros(n)", "dropped term"),
    # --- the report (time to accuracy)
    M("report-sigma-velocity-entry", "sim/report/time_to_accuracy.py", "P[:, 0, 0] + P[:, 2, 2]",
      "P[:, 0, 0] + P[:, 1, 1]", "wrong index"),
    M("report-reach-strict", "sim/report/time_to_accuracy.py", "np.asarray(sigma) <= threshold",
      "np.asarray(sigma) < threshold", "bound"),
    M("report-never-dropped", "sim/report/time_to_accuracy.py",
      "np.array([math.inf if x is None else float(x) for x in values], dtype=float)",
      "np.array([float(x) for x in values if x is not None], dtype=float)", "dropped term"),
    M("report-percentile-lower-only", "sim/report/time_to_accuracy.py", "if not math.isfinite(values[hi]):",
      "if not math.isfinite(values[lo]):", "wrong index"),
    # --- the compiled plant and filter step
    M("compiled-filter-wrap-minus-pi", "estimation/eif_graph.py", "m = ca.fmod(nu[-1] + math.pi, 2.0 * math.pi)",
      "m = ca.fmod(nu[-1] - math.pi, 2.0 * math.pi)", "off by pi"),
    M("compiled-gate-strict", "estimation/eif_graph.py", "passes = d2 <= threshold", "passes = d2 < threshold", "bound"),
    M("compiled-filter-without-Q", "estimation/eif_graph.py", "P_pred = ca.mtimes(FP, F.T) + Q",
      "P_pred = ca.mtimes(FP, F.T)", "dropped term"),
    M("compiled-plant-wrap-minus-pi", "sim/closed_loop/compiled_step.py", "m = ca.fmod(row[1] + np.pi, 2.0 * np.pi)",
      "m = ca.fmod(row[1] - np.pi, 2.0 * np.pi)", "off by pi"),
    # --- float boundaries of the numpy wraps and gate
    M("wrap-minus-pi", "estimation/geometry.py", "return (np.asarray(angle, dtype=float) + np.pi) % (2.0 * np.pi) - np.pi",
      "return (np.asarray(angle, dtype=float) - np.pi) % (2.0 * np.pi) - np.pi", "off by pi"),
    M("innovation-wrap-minus-pi", "estimation/innovations.py", "(nu[bearing_at] + math.pi) % (2.0 * math.pi)",
      "(nu[bearing_at] - math.pi) % (2.0 * math.pi)", "off by pi"),
    M("gate-strict", "estimation/innovations.py", "if not _mahalanobis2(S, np.array(nu)) <= gate_threshold",
      "if not _mahalanobis2(S, np.array(nu)) < gate_threshold", "bound"),
)

FAMILIES: dict[str, str] = {
    # family of each mutant: by name prefix, else by module
    "rti-": "rti globalization", "gradient-": "gradient step rule", "deadline-": "deadline planner",
    "three-d-": "3-D plant and model", "report-": "report", "compiled-": "compiled step",
    "wrap-minus-pi": "float boundaries", "innovation-wrap-minus-pi": "float boundaries", "gate-strict": "float boundaries",
    "plant-": "plant",
}


def family(m: "Mutant") -> str:
    """The family a mutant is counted in (docs/testing.md reports the score per family)."""
    for prefix, name in FAMILIES.items():
        if m.name.startswith(prefix):
            return name
    if m.path.startswith("estimation/"):
        return "filter and sensors"
    return "planner core"


def _fill(mutants: tuple[Mutant, ...], tree: Path) -> list[Mutant]:
    """Mutants whose text depends on the file (the wrap) completed from the exported tree."""
    out = []
    for m in mutants:
        if m.name == "wrap-shifted":
            text = (tree / m.path).read_text()
            line = next(ln for ln in text.splitlines() if "% (2" in ln and "pi" in ln)
            m = Mutant(m.name, m.path, line, line.replace("+ np.pi", "+ 0.5 * np.pi", 1)
                       if "+ np.pi" in line else line.replace("+ math.pi", "+ 0.5 * math.pi", 1), m.kind)
        out.append(m)
    return out


def selection(path: str) -> tuple[str, ...]:
    return EXTRA_TARGETS.get(path) or TARGETS[path]


def run_tests(tree: Path, tests: tuple[str, ...], timeout: float, env: dict) -> tuple[str, float, str]:
    cmd = [sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider", "-o", "addopts=",
           "-m", "not slow", *[t for t in tests if (tree / t).exists()]]
    t0 = time.monotonic()
    try:
        r = subprocess.run(cmd, cwd=tree, env=env, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return "timeout", time.monotonic() - t0, ""
    tail = "\n".join((r.stdout + r.stderr).strip().splitlines()[-3:])
    outcome = {0: "passed", 1: "failed"}.get(r.returncode, f"error {r.returncode}")
    return outcome, time.monotonic() - t0, tail


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("names", nargs="*", help="mutants to run (default: all)")
    p.add_argument("--out", required=True, type=Path)
    p.add_argument("--timeout", type=float, default=900.0, help="s per test run (default 900)")
    p.add_argument("--list", action="store_true", help="print the mutants and exit")
    p.add_argument("--skip-baseline", action="store_true",
                   help="do not run the selections on the unchanged tree first (only after a run that did)")
    args = p.parse_args(argv)
    out = args.out.resolve()
    out.mkdir(parents=True, exist_ok=True)
    tree = out / "tree"
    if not tree.exists():
        tree.mkdir()
        (out / "commit.txt").write_text(export_tree(tree) + "\n")
    mutants = _fill(MUTANTS, tree)
    if args.names:
        unknown = set(args.names) - {m.name for m in mutants}
        if unknown:
            p.error(f"unknown mutant(s): {', '.join(sorted(unknown))}")
        mutants = [m for m in mutants if m.name in args.names]
    if args.list:
        for m in mutants:
            print(f"{m.name:34s} {m.kind:15s} {m.path}: {m.old.strip()!r} -> {m.new.strip()!r}")
        return 0
    for pyc in tree.rglob("__pycache__"):
        shutil.rmtree(pyc)
    env = {**os.environ, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
           "PYTHONDONTWRITEBYTECODE": "1", "PYTHONPATH": str(tree), "MPLBACKEND": "Agg"}
    results_file = out / "results.jsonl"
    done = {}
    if results_file.exists():
        for line in results_file.read_text().splitlines():
            rec = json.loads(line)
            done[rec["name"]] = rec

    def record(rec):
        done[rec["name"]] = rec
        with results_file.open("a") as f:
            f.write(json.dumps(rec) + "\n")
        print(f"{rec['name']:34s} {rec['outcome']:8s} {rec['seconds']:7.1f} s", flush=True)

    for tests in () if args.skip_baseline else dict.fromkeys(selection(m.path) for m in mutants):
        key = "baseline:" + ",".join(tests)
        if key not in done:
            outcome, secs, tail = run_tests(tree, tests, args.timeout, env)
            record({"name": key, "outcome": outcome, "seconds": secs, "tail": tail})
        if done[key]["outcome"] != "passed":
            print(f"the unchanged tree fails {tests}: {done[key]['tail']}", file=sys.stderr)
            return 1
    for m in mutants:
        if m.name in done:
            continue
        target = tree / m.path
        original = target.read_text()
        if original.count(m.old) != 1:
            raise SystemExit(f"{m.name}: the text to change occurs {original.count(m.old)} times in {m.path}")
        try:
            target.write_text(original.replace(m.old, m.new))
            outcome, secs, tail = run_tests(tree, selection(m.path), args.timeout, env)
        finally:
            target.write_text(original)
        record({"name": m.name, "path": m.path, "kind": m.kind, "outcome": outcome,
                "killed": outcome != "passed", "seconds": secs, "tail": tail,
                "old": m.old.strip(), "new": m.new.strip()})
    ran = [done[m.name] for m in mutants if m.name in done]
    killed = sum(r["killed"] for r in ran)
    print(f"\n{killed} of {len(ran)} mutants killed (commit {(out / 'commit.txt').read_text().strip()[:12]})")
    by_family: dict[str, list[int]] = {}
    for m in mutants:
        if m.name in done:
            counts = by_family.setdefault(family(m), [0, 0])
            counts[0] += 1
            counts[1] += bool(done[m.name]["killed"])
    print("\n| family | mutants | killed |\n|---|---|---|")
    for name, (n, k) in by_family.items():
        print(f"| {name} | {n} | {k} |")
    print(f"| **total** | **{len(ran)}** | **{killed} ({100.0 * killed / max(len(ran), 1):.0f} %)** |")
    for r in ran:
        if not r["killed"]:
            print(f"  survived: {r['name']} ({r['path']}: {r['old']!r} -> {r['new']!r})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
