"""Mutation testing of the estimation and NMPC core with Cosmic Ray (not part of the default test run).

For each target module the script exports the committed tree (``git archive HEAD``) into a
scratch directory, so the working tree is never touched, and runs Cosmic Ray there with one
worker: every mutant is written into the module, the module's own test selection runs in a
fresh interpreter (``pytest -x``, stop at the first failure, per-mutant timeout) and the
original is restored. A mutant counts as killed when a test fails or the time limit is hit.

Usage (from the repository root; needs ``pip install ".[mutation]"``)::

    python benchmarks/mutation/run.py --out /tmp/mutation                 # every target
    python benchmarks/mutation/run.py --out /tmp/mutation estimation/eif.py ocp/problem.py
    python benchmarks/mutation/run.py --out /tmp/mutation --report        # tables of finished sessions

Results: ``<out>/<module>.sqlite`` (the Cosmic Ray session, resumable: an interrupted module
goes on where it stopped), ``<out>/summary.json`` (counts per module and every surviving
mutant with its diff). docs/testing.md explains the operator set and the survivors.
"""
from __future__ import annotations

import argparse
import json
import os
import shlex
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]

# Operators left out: bit operations, shifts, floor division and modulo stand-ins (none of these
# modules does integer or bit arithmetic, so their replacements are almost all equivalent or
# syntax noise), and the random variable insertion / replacement operators.
EXCLUDED_OPERATORS = (
    r"core/ReplaceBinaryOperator_.*_(BitAnd|BitOr|BitXor|LShift|RShift|FloorDiv|Mod)$",
    r"core/ReplaceBinaryOperator_(BitAnd|BitOr|BitXor|LShift|RShift|FloorDiv|Mod)_.*",
    r"core/VariableInserter", r"core/VariableReplacer",
)

_E, _O, _S = "tests/estimation", "tests/ocp", "tests/sim"
TARGETS: dict[str, tuple[str, ...]] = {
    # module: the test modules that check it, fastest and sharpest first (pytest -x stops early)
    "estimation/target_model.py": (f"{_E}/test_target_model.py", f"{_E}/test_eif.py", f"{_S}/test_plant_statistics.py",
                                   f"{_E}/test_pcrb.py"),
    "estimation/sensors.py": (f"{_E}/test_sensors.py", f"{_E}/test_eif.py", f"{_E}/test_gate_calibration.py"),
    "estimation/eif.py": (f"{_E}/test_eif.py", f"{_E}/test_gate_calibration.py", f"{_E}/test_consistency.py"),
    "estimation/ekf.py": (f"{_E}/test_eif.py",),
    "estimation/innovations.py": (f"{_E}/test_innovations.py", f"{_E}/test_eif.py", f"{_E}/test_gate_calibration.py",
                                  f"{_E}/test_consistency.py", "tests/three_d/test_three_d_model.py"),
    "estimation/linalg.py": (f"{_E}/test_linalg.py", f"{_E}/test_eif.py", f"{_E}/test_metrics.py"),
    "estimation/metrics.py": (f"{_E}/test_metrics.py", f"{_E}/test_eif.py", f"{_E}/test_consistency.py"),
    "estimation/mathns.py": (f"{_E}/test_mathns.py", f"{_E}/test_sensors.py", f"{_O}/test_uav_model.py"),
    "estimation/geometry.py": (f"{_E}/test_geometry.py", f"{_E}/test_sensors.py"),
    "estimation/consistency.py": (f"{_E}/test_consistency_rules.py", f"{_E}/test_consistency.py"),
    "estimation/pcrb.py": (f"{_E}/test_pcrb_rules.py", f"{_E}/test_pcrb.py"),
    "estimation/horizon.py": (f"{_E}/test_horizon.py", "tests/three_d/test_three_d_model.py"),
    "estimation/eif_graph.py": (f"{_S}/test_compiled_step.py",),
    "estimation/slant_sensor.py": (f"{_E}/test_slant_sensor.py", "tests/three_d/test_three_d_model.py",
                                   "tests/three_d/test_three_d_closed_loop.py"),
    "ocp/problem.py": (f"{_O}/test_problem.py", f"{_O}/test_transcription_layout.py", f"{_O}/test_nmpc_controller.py",
                       f"{_O}/test_nmpc_prediction.py"),
    "ocp/prediction.py": (f"{_O}/test_nmpc_prediction.py", f"{_O}/test_nmpc_controller.py",
                          f"{_O}/test_gradient_backend.py"),
    "ocp/backends/gradient/costate.py": (f"{_O}/test_costate_model.py", f"{_O}/test_gradient_backend.py"),
    # changed by the real-time work: run last
    "ocp/backends/casadi/transcription.py": (f"{_O}/test_transcription_layout.py", f"{_O}/test_nmpc_prediction.py",
                                             f"{_O}/test_nmpc_backends.py"),
    "ocp/nmpc_controller.py": (f"{_O}/test_nmpc_controller.py", f"{_O}/test_nmpc_fallback.py"),
}


def export_tree(dest: Path) -> str:
    """The committed tree (HEAD) unpacked into ``dest``; returns the commit id."""
    commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=REPO, capture_output=True, text=True,
                            check=True).stdout.strip()
    archive = dest.parent / "tree.tar"
    subprocess.run(["git", "archive", "--format=tar", "-o", str(archive), "HEAD"], cwd=REPO, check=True)
    with tarfile.open(archive) as tar:
        tar.extractall(dest, filter="data")
    archive.unlink()
    return commit


PRELOAD = Path(__file__).resolve().with_name("preload.py")


def config_text(module: str, tests: tuple[str, ...], timeout: float, socket_path: Path | None = None) -> str:
    existing = " ".join(t for t in tests)
    # plain asserts: without a bytecode cache (PYTHONDONTWRITEBYTECODE) pytest would rewrite every
    # test module's asserts again for each mutant, about 3 s of a 5-10 s run
    args = (f"-x -q -p no:cacheprovider -p no:hypothesispytest -p no:xdist --assert=plain -o addopts= "
            f"-m 'not slow' {existing}")
    python = shlex.quote(sys.executable)
    if socket_path is None:
        pytest = f"{python} -m pytest {args}"
    else:   # through the preloading server (preload.py): the same pytest run, without 2 s of imports
        pytest = f"{python} {shlex.quote(str(PRELOAD))} run {shlex.quote(str(socket_path))} -- {args}"
    excluded = ", ".join(json.dumps(e) for e in EXCLUDED_OPERATORS)
    return (f'[cosmic-ray]\nmodule-path = "{module}"\ntimeout = {timeout}\nexcluded-modules = []\n'
            f'test-command = "{pytest}"\n\n[cosmic-ray.distributor]\nname = "local"\n\n'
            f'[cosmic-ray.filters.operators-filter]\nexclude-operators = [{excluded}]\n')


def cosmic(*args, cwd: Path, env: dict) -> None:
    subprocess.run([sys.executable, "-m", "cosmic_ray.cli", *args], cwd=cwd, env=env, check=True)


def restore_module(module: str, tree: Path, out: Path) -> None:
    """Put the committed text of ``module`` back into ``tree`` if a mutant is still in it.

    Cosmic Ray writes each mutant into the module and restores it after the test run; a run
    stopped in between (Ctrl-C, a killed job) leaves the mutant behind, and every later mutant of
    the resumed session would be tested on top of it (the stopped mutant itself has no result and
    runs again).
    """
    commit = (out / "commit.txt").read_text().strip()
    original = subprocess.run(["git", "show", f"{commit}:{module}"], cwd=REPO, capture_output=True,
                              check=True).stdout
    path = tree / module
    if path.read_bytes() != original:
        path.write_bytes(original)
        print(f"restored {module} in {tree}: an interrupted run had left a mutant in it", flush=True)


def run_module(module: str, tree: Path, out: Path, timeout: float, env: dict, preload: bool = True) -> None:
    tests = tuple(t for t in TARGETS[module] if (tree / t).exists())
    name = module.replace("/", ".")
    cfg = out / f"{name}.toml"
    socket_path = Path(tempfile.mkdtemp(prefix="uavtrack-mut-")) / "pytest.sock" if preload else None
    cfg.write_text(config_text(module, tests, timeout, socket_path))
    session = out / f"{name}.sqlite"
    if not session.exists():
        cosmic("init", str(cfg), str(session), cwd=tree, env=env)
        subprocess.run([sys.executable, "-m", "cosmic_ray.tools.filters.operators_filter", str(session), str(cfg)],
                       cwd=tree, env=env, check=True)
    restore_module(module, tree, out)
    server = None
    if socket_path is not None:
        server = subprocess.Popen([sys.executable, str(PRELOAD), "serve", str(socket_path)], cwd=tree, env=env)
        for _ in range(600):                       # up to 60 s for its imports
            if socket_path.exists() or server.poll() is not None:
                break
            time.sleep(0.1)
    try:
        cosmic("exec", str(cfg), str(session), cwd=tree, env=env)
    finally:
        if server is not None:
            server.terminate()
            server.wait()
            socket_path.unlink(missing_ok=True)
            socket_path.parent.rmdir()


def summarize(out: Path) -> dict:
    from cosmic_ray.work_db import WorkDB, use_db
    from cosmic_ray.work_item import WorkerOutcome

    summary = {}
    for module in TARGETS:
        session = out / f"{module.replace('/', '.')}.sqlite"
        if not session.exists():
            continue
        with use_db(str(session), WorkDB.Mode.open) as db:
            done = [(w, r) for w, r in db.completed_work_items if r.worker_outcome != WorkerOutcome.SKIPPED]
            survivors = [{"job": w.job_id, "operator": m.operator_name, "occurrence": m.occurrence,
                          "line": m.start_pos[0], "diff": r.diff}
                         for w, r in done if not r.is_killed for m in w.mutations]
            summary[module] = {"mutants": len(done), "killed": sum(r.is_killed for _, r in done),
                               "pending": db.num_work_items - db.num_results, "survivors": survivors}
    return summary


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("modules", nargs="*", help=f"targets (default: all, in this order: {', '.join(TARGETS)})")
    p.add_argument("--out", required=True, type=Path, help="directory for the sessions and summary.json")
    p.add_argument("--timeout", type=float, default=300.0, help="s per mutant's test run (default 300)")
    p.add_argument("--report", action="store_true", help="only summarize the sessions in --out")
    p.add_argument("--no-preload", action="store_true",
                   help="start every mutant's pytest in a fresh interpreter instead of forking it from a "
                        "server that has the third-party packages imported (preload.py)")
    args = p.parse_args(argv)
    out = args.out.resolve()
    out.mkdir(parents=True, exist_ok=True)
    if not args.report:
        unknown = [m for m in args.modules if m not in TARGETS]
        if unknown:
            p.error(f"unknown target(s) {', '.join(unknown)}; known: {', '.join(TARGETS)}")
        tree = out / "tree"
        if not tree.exists():
            tree.mkdir()
            (out / "commit.txt").write_text(export_tree(tree) + "\n")
        env = {**os.environ, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
               "PYTHONPATH": str(tree)}
        for module in args.modules or list(TARGETS):
            print(f"== {module} (commit {(out / 'commit.txt').read_text().strip()[:12]})", flush=True)
            run_module(module, tree, out, args.timeout, env, preload=not args.no_preload)
    summary = summarize(out)
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    print(f"{'module':40s} {'mutants':>8s} {'killed':>7s} {'survived':>8s} {'pending':>7s} {'score':>6s}")
    for module, s in summary.items():
        score = s["killed"] / s["mutants"] if s["mutants"] else float("nan")
        print(f"{module:40s} {s['mutants']:8d} {s['killed']:7d} {len(s['survivors']):8d} {s['pending']:7d} "
              f"{100 * score:5.1f}%")
    return 0


if __name__ == "__main__":
    sys.exit(main())
