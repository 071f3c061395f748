"""Section 4.2 of the paper: the NMPC against Lyapunov vector-field guidance, on the same seeds.

Flies each controller on the 2-UAV scenario (``examples/two_uavs.toml``)
for every seed — the plant draws the same target track and noise for a seed
whatever the controller, so the runs are paired — and draws the three
panels of the paper's Figure 4:

* ``trajectories.png``: UAV tracks and the true target track, one panel per
  controller (first seed);
* ``rmse.png``: target position RMSE over time, across seeds
  (:func:`estimation.metrics.position_rmse`);
* ``entropy.png``: EIF entropy (eq. 17) over time, mean and range over seeds;

plus ``summary.json`` with the numbers behind them. Run from the repository
root::

    python examples/compare_lvfg.py --controllers ipopt,lvfg --seeds 0-19 --out runs/compare_lvfg

``--controllers`` takes any registered names (``python -m uavtrack controllers``).
The output directory is written atomically and never silently replaced.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from uavtrack.estimation.metrics import position_error, position_rmse  # noqa: E402
from uavtrack.core.errors import ConfigError  # noqa: E402
from uavtrack.sim.results.run_result import ResultsError  # noqa: E402

DEFAULT_SCENARIO = REPO / "examples" / "two_uavs.toml"
DEFAULT_CONTROLLERS = "ipopt,lvfg"
FIGURES = ("trajectories.png", "rmse.png", "entropy.png")
_KEEP = ("t", "uav_state", "target_state", "target_estimate", "entropy", "solve_time",
         "stat_saturated", "solver_success", "fallback")


class UserError(Exception):
    """A mistake in the request; printed as one line."""


# ------------------------------------------------------------------ parsing
def parse_seeds(text: str) -> list[int]:
    """``"0-9"``, ``"0,3,7"`` or a mix (``"0-4,10"``) -> sorted unique seeds >= 0."""
    seeds: set[int] = set()
    for part in text.split(","):
        part = part.strip()
        try:
            if "-" in part:
                lo, hi = (int(p) for p in part.split("-", 1))
                if hi < lo:
                    raise ValueError
                seeds.update(range(lo, hi + 1))
            else:
                seeds.add(int(part))
        except ValueError:
            raise UserError(f"--seeds {text!r}: {part!r} is not a seed or a range; "
                            "use e.g. 0-9 or 0,3,7 (integers >= 0)") from None
    if not seeds or min(seeds) < 0:
        raise UserError(f"--seeds {text!r}: seeds must be integers >= 0")
    return sorted(seeds)


def parse_controllers(text: str, known: list[str]) -> list[str]:
    names = [n.strip() for n in text.split(",") if n.strip()]
    if not names:
        raise UserError(f"--controllers {text!r}: give at least one name; known controllers: {', '.join(known)}")
    unknown = [n for n in names if n not in known]
    if unknown:
        raise UserError(f"--controllers: unknown controller {unknown[0]!r}; known controllers: {', '.join(known)}")
    if len(set(names)) != len(names):
        raise UserError(f"--controllers {text!r}: a controller is listed twice")
    return names


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description="Paired comparison of controllers on the 2-UAV scenario "
                                            "(paper, section 4.2 / Figure 4).")
    p.add_argument("--scenario", default=str(DEFAULT_SCENARIO), help="scenario TOML (default: %(default)s)")
    p.add_argument("--controllers", default=DEFAULT_CONTROLLERS,
                   help="comma-separated controller names (default: %(default)s)")
    p.add_argument("--seeds", default="0-9", help="seeds, e.g. 0-19 or 0,3,7 (default: %(default)s)")
    p.add_argument("--duration", type=float, help="simulated time in s (default: the scenario's)")
    p.add_argument("--out", default="runs/compare_lvfg", help="output directory (default: %(default)s)")
    p.add_argument("--force", action="store_true", help="replace an existing output directory")
    p.add_argument("--jobs", type=int, default=1, help="parallel processes (default: %(default)s)")
    p.add_argument("--save-runs", action="store_true",
                   help="also keep every run's results directory under OUT/runs/")
    return p


# ------------------------------------------------------------------ running
def _run_one(scenario_path: str, controller: str, seed: int, duration: float | None):
    from uavtrack.sim.closed_loop.runner import build_controller
    from uavtrack.sim.closed_loop.runner import run_closed_loop
    from uavtrack.sim.config.scenario import load_scenario

    scenario = load_scenario(scenario_path).replace(controller=controller)
    return run_closed_loop(scenario, build_controller(scenario), seed=seed, duration=duration,
                           progress=False)


def run_all(scenario_path: str, controllers: list[str], seeds: list[int], duration: float | None,
            jobs: int) -> dict[str, list]:
    """All runs, as ``{controller: [RunResult per seed]}`` in seed order."""
    tasks = [(c, s) for c in controllers for s in seeds]
    if jobs <= 1:
        results = [_run_one(scenario_path, c, s, duration) for c, s in tasks]
    else:
        with ProcessPoolExecutor(max_workers=jobs) as pool:
            futures = [pool.submit(_run_one, scenario_path, c, s, duration) for c, s in tasks]
            results = [f.result() for f in futures]
    out: dict[str, list] = {c: [] for c in controllers}
    for (c, _), res in zip(tasks, results):
        out[c].append(res)
    return out


def summarize(runs: dict[str, list], seeds: list[int]) -> dict:
    """The numbers behind the figures, per controller (plain JSON types)."""
    summary: dict = {"seeds": seeds, "controllers": {}}
    for name, results in runs.items():
        truth = np.stack([r["target_state"] for r in results])
        est = np.stack([r["target_estimate"] for r in results])
        t = results[0]["t"]
        rmse = position_rmse(truth, est, axis=0)
        entropy = np.stack([r["entropy"] for r in results])
        err = position_error(truth, est)
        at = {f"{x:g}": int(np.argmin(np.abs(t - x))) for x in (300.0, 1000.0, t[-1]) if x <= t[-1]}
        entry = {
            "time_average_rmse_m": float(np.mean(rmse)),
            "final_rmse_m": float(rmse[-1]),
            "rmse_at_s_m": {k: float(rmse[i]) for k, i in at.items()},
            "mean_entropy_at_s_nats": {k: float(np.mean(entropy[:, i])) for k, i in at.items()},
            "final_entropy_mean_nats": float(np.mean(entropy[:, -1])),
            "mean_abs_error_m": float(np.mean(err)),
            "controller_time_mean_ms": float(np.mean([np.mean(r["solve_time"]) for r in results]) * 1e3),
            "solver_failures": int(sum(np.sum(~r["solver_success"]) for r in results)),
            "fallbacks": int(sum(np.sum(r["fallback"]) for r in results)),
            "describe": results[0].meta["controller"],
        }
        if all("stat_saturated" in r for r in results):
            entry["saturated_fraction_mean"] = float(np.mean([np.mean(r["stat_saturated"]) for r in results]))
        final_range = [np.hypot(*(r["uav_state"][-1, :, :2] - r["target_state"][-1, [0, 2]]).T)
                       for r in results]
        entry["final_range_m_mean"] = [float(v) for v in np.mean(final_range, axis=0)]
        summary["controllers"][name] = entry
    return summary


# ------------------------------------------------------------------ figures
def draw_figures(runs: dict[str, list], directory: Path) -> list[Path]:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(runs)
    paths = []

    fig, axes = plt.subplots(1, len(names), figsize=(5.2 * len(names), 5), squeeze=False)
    for ax, name in zip(axes[0], names):
        res = runs[name][0]
        xs = res["uav_state"]
        for i in range(xs.shape[1]):
            ax.plot(xs[:, i, 0] / 1e3, xs[:, i, 1] / 1e3, lw=1.2, label=f"UAV {i + 1}")
            ax.plot(xs[0, i, 0] / 1e3, xs[0, i, 1] / 1e3, "o", color=ax.lines[-1].get_color(), ms=4)
        tgt = res["target_state"]
        ax.plot(tgt[:, 0] / 1e3, tgt[:, 2] / 1e3, "k-", lw=2, label="target (true)")
        ax.plot(tgt[0, 0] / 1e3, tgt[0, 2] / 1e3, "k^", ms=6)
        ax.set_title(f"{name} (seed {res.meta['seed']})")
        ax.set_xlabel("x (km)")
        ax.set_ylabel("y (km)")
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="best")
    fig.suptitle("Trajectories")
    fig.tight_layout()
    paths.append(directory / FIGURES[0])
    fig.savefig(paths[-1], dpi=120)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(7, 4.5))
    for name in names:
        truth = np.stack([r["target_state"] for r in runs[name]])
        est = np.stack([r["target_estimate"] for r in runs[name]])
        ax.plot(runs[name][0]["t"], position_rmse(truth, est, axis=0), lw=1.2, label=name)
    ax.set_yscale("log")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("position RMSE (m)")
    ax.set_title(f"Target position RMSE over {len(runs[names[0]])} seeds")
    ax.grid(alpha=0.3, which="both")
    ax.legend()
    fig.tight_layout()
    paths.append(directory / FIGURES[1])
    fig.savefig(paths[-1], dpi=120)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(7, 4.5))
    for name in names:
        h = np.stack([r["entropy"] for r in runs[name]])
        t = runs[name][0]["t"]
        line, = ax.plot(t, h.mean(axis=0), lw=1.2, label=f"{name} (mean)")
        ax.fill_between(t, h.min(axis=0), h.max(axis=0), color=line.get_color(), alpha=0.2, lw=0)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("entropy (nats)")
    ax.set_title("EIF entropy, eq. (17): mean and range over seeds")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    paths.append(directory / FIGURES[2])
    fig.savefig(paths[-1], dpi=120)
    plt.close(fig)
    return paths


# --------------------------------------------------------------------- main
def _prepare_output(out: Path, force: bool) -> Path:
    if out.exists() and not out.is_dir():
        raise UserError(f"--out {out}: exists and is not a directory")
    if out.exists() and not force:
        raise UserError(f"--out {out}: already exists; use --force to replace it, or choose another --out")
    parent = out.parent if str(out.parent) else Path(".")
    try:
        parent.mkdir(parents=True, exist_ok=True)
        return Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-", dir=parent))
    except OSError as err:
        raise UserError(f"--out {out}: cannot write here: {err.strerror or err}") from None


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        from uavtrack.sim.planners.registry import known_controllers
        from uavtrack.sim.config.scenario import load_scenario

        scenario = load_scenario(args.scenario)
        controllers = parse_controllers(args.controllers, known_controllers())
        seeds = parse_seeds(args.seeds)
        if args.duration is not None and not args.duration >= scenario.Ts:
            raise UserError(f"--duration {args.duration:g}: must be at least one sample time ({scenario.Ts:g} s)")
        if args.jobs < 1:
            raise UserError(f"--jobs {args.jobs}: must be >= 1")
        for name in controllers:          # refuse bad [table] settings before running anything
            scenario.replace(controller=name)
        out = Path(args.out)
        tmp = _prepare_output(out, args.force)
        try:
            runs = run_all(args.scenario, controllers, seeds, args.duration, args.jobs)
            if args.save_runs:
                for name, results in runs.items():
                    for seed, res in zip(seeds, results):
                        res.save(tmp / "runs" / f"{name}-seed{seed}")
            draw_figures(runs, tmp)
            summary = summarize(runs, seeds)
            summary.update(scenario=str(args.scenario), duration=float(runs[controllers[0]][0]["t"][-1]))
            (tmp / "summary.json").write_text(json.dumps(summary, indent=2, sort_keys=True) + "\n")
            if out.exists():
                shutil.rmtree(out)
            os.replace(tmp, out)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
    except (ConfigError, ResultsError, UserError) as err:
        print(f"compare_lvfg: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("compare_lvfg: interrupted; nothing was written", file=sys.stderr)
        return 130

    print(f"{scenario.name}: {', '.join(controllers)} on seeds {args.seeds} ({len(seeds)} runs each)")
    for name, e in summary["controllers"].items():
        sat = f", saturated {100 * e['saturated_fraction_mean']:.1f} % of commands" \
            if "saturated_fraction_mean" in e else ""
        print(f"  {name:10s} RMSE time-average {e['time_average_rmse_m']:.2f} m, final {e['final_rmse_m']:.2f} m; "
              f"final entropy {e['final_entropy_mean_nats']:.3f} nats; "
              f"{e['controller_time_mean_ms']:.2f} ms/step{sat}")
    for f in FIGURES + ("summary.json",):
        print(f"  wrote {out / f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
