"""Campaign reports: Monte Carlo statistics of a campaign directory, per controller.

Reads the runs one at a time (memory: a few (K+1,) accumulators and one
(K+1, 4, 4) information sum per controller plus, per step and run, the solve
times, the position error, the entropy, two NEES, the conditional bound and
the measurement status of each UAV, 56 + n bytes), and computes for each
controller

* the position RMSE over time across runs, ``sqrt(mean_runs |p - p_hat|^2)``
  (the semantics of :func:`estimation.metrics.position_rmse`), and its time
  average (the paper's Figures 4b and 7a), with the mean and the 5th and
  95th percentiles over runs of the position error |p - p_hat| at every time;
* the mean entropy over time (eq. 17; Figures 4c and 7b), with its 5th and
  95th percentiles over runs;
* the final line-of-sight geometry: for every pair of UAVs, the angle
  between their lines of sight from the true target at the last step (deg),
  mean and standard deviation across runs (Figures 3b, 5b, 6);
* per-step controller and solver times (median, p95, max, mean in ms;
  Table 4), solver failures and fallbacks;
* the posterior Cramer-Rao bound (:mod:`estimation.pcrb`): the Monte Carlo
  bound ``sqrt(trace of the position block of J_k^-1)`` over time (the
  per-step average over runs of the measurement information the filter
  fused, then the recursion), the RMS of the runs' conditional bounds, and
  the estimator's efficiency RMSE / bound;
* the filter's consistency (:mod:`estimation.consistency`): the average
  NEES over runs at every step with its chi-square 95 % band, the fraction
  of steps inside the band, and the count of gated measurements against
  the count a consistent filter's gate rejects. A campaign of one run gets
  the mean without a band, and its summary says so;
* ``planner_comparison``: for every pair of controllers, the paired
  difference over common seeds of the per-run RMS error and of the per-run
  RMS conditional bound, each with its standard error. The bound depends on
  the trajectories flown and not on the noise draw, so its difference has
  the smaller standard error.

Writes ``summary.json``, ``timeseries.csv`` (means and bands over time),
``runs.csv`` (one row per run) and four figures (PNG, or the formats asked
for: position RMSE, entropy, RMSE against the PCRB, average NEES), drawn by :func:`uavtrack.sim.report.figures.band_figure` in the
toolkit's one style. Everything but the ``timing`` entries of
``summary.json`` (and the figure bytes, which depend on the matplotlib
version) is a deterministic function of the runs.
"""
from __future__ import annotations

import csv
import io
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ...core.errors import ConfigError
from ...core.progress import plural
from ...estimation.consistency import BAND_PROBABILITY, anees_summary, gate_summary
from ...estimation.innovations import MeasurementStatus
from ...estimation.metrics import nees
from ...estimation.pcrb import measurement_information, pcrb_along_run, pcrb_recursion, position_sigma
from ...estimation.target_model import POSITION_INDEX
from ..config.scenario import Scenario
from ..campaign.manifest import load_verified_run, manifest_tasks, read_manifest
from .content import below_bound_note, nees_axis_limits, share_below_bound
from .figures import band_figure
from .time_to_accuracy import accuracy_statistics, run_row
from .geometry_time import (deadline_criterion, deadline_row, deadline_statistics, geometry_optimum, geometry_row,
                            geometry_statistics)
from .style import DEFAULT_DPI, check_dpi, figure_bytes, parse_formats
from ..results.io import strict_json, write_files
from ..results.run_result import ResultsError
from ..results.summary import time_stats_ms
from ...estimation.geometry import pairwise_los_angles

SUMMARY_FILE = "summary.json"
TIMESERIES_FILE = "timeseries.csv"
RUNS_FILE = "runs.csv"
RMSE_FIGURE = "position_rmse.png"
ENTROPY_FIGURE = "entropy.png"
PCRB_FIGURE = "pcrb.png"
NEES_FIGURE = "nees.png"
REPORT_SCHEMA_VERSION = 1
BAND_PERCENTILES = (5.0, 95.0)
"""Percentiles over runs of the bands in ``timeseries.csv`` and the figures."""


@dataclass(frozen=True)
class _BoundModel:
    """What the PCRB and the gate count of a campaign need from its scenario."""

    sensors: tuple
    target_model: Any
    P0: np.ndarray
    gate_probability: float | None


def _bound_model(manifest: dict[str, Any]) -> tuple[_BoundModel | None, str]:
    """The campaign's sensors, target model, prior and gate, or None and a one-line reason."""
    try:
        scenario = Scenario.from_dict(manifest["scenario"])
    except KeyError:
        return None, "no PCRB and no gate count: the campaign manifest holds no scenario"
    except ConfigError as err:
        return None, f"no PCRB and no gate count: the campaign's scenario is not valid ({err.problems[0]})"
    return _BoundModel(tuple(scenario.sensors), scenario.target_model, scenario.prior_covariance,
                       scenario.gate_probability), ""


@dataclass
class _Accumulator:
    """Running sums of one controller's runs."""

    t: np.ndarray | None = None
    sum_sq_error: np.ndarray | None = None    # (K+1,) m^2
    sum_entropy: np.ndarray | None = None     # (K+1,) nats
    final_angles: list[np.ndarray] = field(default_factory=list)
    solve_time: list[np.ndarray] = field(default_factory=list)
    solver_time: list[np.ndarray] = field(default_factory=list)
    run_rmse: list[float] = field(default_factory=list)
    errors: list[np.ndarray] = field(default_factory=list)      # per run, (K+1,) m
    entropies: list[np.ndarray] = field(default_factory=list)   # per run, (K+1,) nats
    rows: list[dict[str, Any]] = field(default_factory=list)    # per run, runs.csv
    failures: int = 0
    fallbacks: int = 0
    runs_with_failures: int = 0
    seeds: list[int] = field(default_factory=list)
    missing: list[tuple[int, str]] = field(default_factory=list)
    bounds: "_BoundModel | None" = None
    sum_info: np.ndarray | None = None        # (K+1, 4, 4) summed fused measurement information
    bound_sigmas: list[np.ndarray] = field(default_factory=list)   # per run, (K+1,) conditional PCRB (m)
    nees_state: list[np.ndarray] = field(default_factory=list)     # per run, (K+1,)
    nees_position: list[np.ndarray] = field(default_factory=list)  # per run, (K+1,)
    statuses: list[np.ndarray] = field(default_factory=list)       # per run, (K+1, n) int8
    bound_note: str = ""
    criterion: dict | None = None             # the scenario's [deadline] accuracy, deadline and hold

    def add_bounds(self, result, e2: np.ndarray) -> dict[str, Any]:
        """The PCRB and NEES pieces of one run; the runs.csv columns they give."""
        truth, est = result["target_state"], result["target_estimate"]
        status = np.asarray(result["measurement_status"])
        self.statuses.append(status.astype(np.int8))
        self.nees_state.append(nees(truth, est, result["target_covariance"]))
        pos = list(POSITION_INDEX)
        self.nees_position.append(nees(truth[:, pos], est[:, pos],
                                       np.asarray(result["target_covariance"])[:, pos][:, :, pos]))
        row = {"nees_time_average": float(np.mean(self.nees_state[-1])),
               "gated": int(np.sum(status == MeasurementStatus.GATED))}
        b = self.bounds
        if b is None:
            return row
        info = measurement_information(truth, result["uav_state"], b.sensors, status)
        self.sum_info = info if self.sum_info is None else self.sum_info + info
        stored = result["pcrb_position_sigma"] if "pcrb_position_sigma" in result else None
        if stored is None or not np.all(np.isfinite(stored)):
            stored = pcrb_along_run(truth, result["uav_state"], b.sensors, b.target_model, b.P0, status).position_sigma
        self.bound_sigmas.append(np.asarray(stored, dtype=float))
        row["pcrb_rms_sigma_m"] = float(np.sqrt(np.mean(self.bound_sigmas[-1] ** 2)))
        row["efficiency"] = float(np.sqrt(np.mean(e2)) / row["pcrb_rms_sigma_m"])
        return row

    def add(self, seed: int, result, directory: Path) -> None:
        p_true = result["target_state"][:, list(POSITION_INDEX)]
        p_est = result["target_estimate"][:, list(POSITION_INDEX)]
        e2 = np.sum((p_true - p_est) ** 2, axis=1)
        if self.t is None:
            self.t = np.array(result["t"])
            self.sum_sq_error = np.zeros_like(e2)
            self.sum_entropy = np.zeros_like(e2)
        elif not np.array_equal(self.t, result["t"]):
            raise ResultsError(f"{directory}: its time axis differs from the campaign's other runs")
        self.sum_sq_error += e2
        self.sum_entropy += result["entropy"]
        self.final_angles.append(np.degrees(pairwise_los_angles(result["uav_state"][-1, :, :2], p_true[-1])))
        self.solve_time.append(np.asarray(result["solve_time"], dtype=float))
        self.solver_time.append(np.asarray(result["solver_time"], dtype=float))
        self.run_rmse.append(float(np.sqrt(np.mean(e2))))
        self.errors.append(np.sqrt(e2))
        self.entropies.append(np.array(result["entropy"], dtype=float))
        fails = int(np.sum(~result["solver_success"]))
        err = np.sqrt(e2)
        row: dict[str, Any] = {"seed": seed, "position_error_final_m": float(err[-1]), "position_error_mean_m": float(np.mean(err)),
               "position_rmse_m": float(np.sqrt(np.mean(e2))), "entropy_final_nats": float(result["entropy"][-1]),
               "entropy_mean_nats": float(np.mean(result["entropy"])),
               "solver_failures": fails, "fallbacks": int(np.sum(result["fallback"]))}
        for (i, j), angle in zip(np.transpose(np.triu_indices(result["uav_state"].shape[1], k=1)),
                                 self.final_angles[-1]):
            row[f"final_los_angle_{i + 1}_{j + 1}_deg"] = float(angle)
        row.update(self.add_bounds(result, e2))
        row.update(run_row(result["t"], result["target_covariance"]))   # time to accuracy, sigma at 600 / 1500 s
        row.update(geometry_row(result["t"], result["uav_state"], result["target_state"]))   # time to 89 / 90 deg
        if self.criterion is not None:
            row.update(deadline_row(result["t"], result["target_covariance"], self.criterion))
        self.rows.append(row)
        self.failures += fails
        self.fallbacks += int(np.sum(result["fallback"]))
        self.runs_with_failures += int(fails > 0)
        self.seeds.append(seed)


def _time_stats_ms(chunks: list[np.ndarray]) -> dict[str, float | None]:
    return time_stats_ms(np.concatenate(chunks) if chunks else None)


@dataclass
class CampaignReport:
    """The aggregated statistics of a campaign.

    ``summary``: JSON-able dict (see module docstring); ``t``: (K+1,) s;
    ``position_rmse``, ``entropy_mean`` and ``position_error_mean``:
    controller -> (K+1,) arrays (m, nats, m); ``position_error_band`` and
    ``entropy_band``: controller -> (5th, 95th) percentiles over runs, each
    (K+1,); ``runs``: controller -> one dict per run (the rows of
    ``runs.csv``); ``pcrb_sigma``: controller -> (K+1,) Monte Carlo PCRB
    position sigma (m; absent without a readable scenario); ``anees``:
    controller -> :class:`~uavtrack.estimation.consistency.NEESSummary` of the
    full state. A controller without any complete run is absent.
    """

    summary: dict[str, Any]
    t: np.ndarray | None
    position_rmse: dict[str, np.ndarray]
    entropy_mean: dict[str, np.ndarray]
    missing: dict[str, list[tuple[int, str]]] = field(default_factory=dict)   # controller -> [(seed, why)]
    position_error_mean: dict[str, np.ndarray] = field(default_factory=dict)
    position_error_band: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)
    entropy_band: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)
    runs: dict[str, list[dict[str, Any]]] = field(default_factory=dict)
    pcrb_sigma: dict[str, np.ndarray] = field(default_factory=dict)    # controller -> (K+1,) Monte Carlo PCRB (m)
    anees: dict[str, Any] = field(default_factory=dict)               # controller -> NEESSummary of the state


def _scenario(manifest: dict[str, Any]) -> Scenario | None:
    try:
        return Scenario.from_dict(manifest["scenario"])
    except (KeyError, ConfigError):
        return None


def aggregate_campaign(directory: str | Path, optimum: bool = True) -> CampaignReport:
    """Aggregate every complete run of the campaign in ``directory``, one run at a time.

    Runs listed in the manifest but missing or not verifying are counted as
    missing (with the reason) and left out of the statistics. ``optimum``: also solve for the
    geometry's kinematic optimum (:mod:`~uavtrack.sim.report.geometry_time`; seconds to minutes
    for a 1500-s scenario).
    """
    d = Path(directory)
    manifest = read_manifest(d)
    steps = int(manifest["steps"])
    bounds, bound_note = _bound_model(manifest)
    scenario = _scenario(manifest)
    criterion = deadline_criterion(scenario) if scenario is not None else None
    acc = {c: _Accumulator(bounds=bounds, bound_note=bound_note, criterion=criterion) for c in manifest["controllers"]}
    for task in manifest_tasks(manifest):
        run_dir = d / task.relative_dir
        try:
            result = load_verified_run(run_dir, task, steps)
        except ResultsError as err:
            acc[task.controller].missing.append((task.seed, str(err)))
            continue
        acc[task.controller].add(task.seed, result, run_dir)
        del result

    t = next((a.t for a in acc.values() if a.t is not None), None)
    best = None
    if optimum and scenario is not None and scenario.n_uavs >= 2 and any(a.seeds for a in acc.values()):
        best = geometry_optimum(scenario, float(manifest["duration"]))
    rmse: dict[str, np.ndarray] = {}
    entropy: dict[str, np.ndarray] = {}
    per_controller: dict[str, Any] = {}
    err_mean: dict[str, np.ndarray] = {}
    err_band: dict[str, Any] = {}
    ent_band: dict[str, Any] = {}
    runs: dict[str, Any] = {}
    pcrb_sigma: dict[str, np.ndarray] = {}
    anees: dict[str, Any] = {}
    for name, a in acc.items():
        n = len(a.seeds)
        entry: dict[str, Any] = {"runs": n, "runs_missing": len(a.missing),
                                 "seeds_missing": [s for s, _ in a.missing]}
        if n:
            assert a.sum_sq_error is not None and a.sum_entropy is not None   # set by the first run added
            rmse[name] = np.sqrt(a.sum_sq_error / n)
            entropy[name] = a.sum_entropy / n
            errors, ents = np.array(a.errors), np.array(a.entropies)
            err_mean[name] = np.mean(errors, axis=0)
            lo, hi = np.percentile(errors, BAND_PERCENTILES, axis=0)
            err_band[name] = (lo, hi)
            lo, hi = np.percentile(ents, BAND_PERCENTILES, axis=0)
            ent_band[name] = (lo, hi)
            runs[name] = a.rows
            angles = np.array(a.final_angles)          # (runs, pairs)
            pairs = np.transpose(np.triu_indices(int(manifest["n_uavs"]), k=1)) + 1
            entry.update({
                "position_rmse_m": {"time_average": float(np.mean(rmse[name])),
                                    "final": float(rmse[name][-1]),
                                    "max": float(np.max(rmse[name]))},
                "per_run_position_rmse_m": {"mean": float(np.mean(a.run_rmse)),
                                            "std": float(np.std(a.run_rmse)),
                                            "min": float(np.min(a.run_rmse)),
                                            "max": float(np.max(a.run_rmse))},
                "entropy_nats": {"initial": float(entropy[name][0]), "final": float(entropy[name][-1]),
                                 "time_average": float(np.mean(entropy[name]))},
                "final_line_of_sight_angles_deg": {
                    "pairs": pairs.tolist(),
                    "mean": np.mean(angles, axis=0).tolist(),
                    "std": np.std(angles, axis=0).tolist()},
                "solver": {"failures": a.failures, "fallbacks": a.fallbacks,
                           "runs_with_failures": a.runs_with_failures, "steps": n * steps},
                "accuracy": accuracy_statistics(a.rows),
                "geometry_time_s": geometry_statistics(a.rows, best),
                **({"deadline_criterion": deadline_statistics(a.rows, criterion)} if criterion else {}),
                "timing": {"controller_time_ms": _time_stats_ms(a.solve_time),
                           "solver_time_ms": _time_stats_ms(a.solver_time)},
            })
            bound, entry["pcrb"] = _pcrb_entry(a, rmse[name])
            if bound is not None:
                pcrb_sigma[name] = bound
            anees[name], entry["consistency"] = _consistency_entry(a)
        per_controller[name] = entry
    summary = {
        "report_schema_version": REPORT_SCHEMA_VERSION,
        "scenario_name": manifest["scenario_name"],
        "scenario_hash": manifest["scenario_hash"],
        "duration_s": manifest["duration"],
        "steps": steps,
        "Ts_s": manifest["Ts"],
        "n_uavs": manifest["n_uavs"],
        "seeds": manifest["seeds"],
        "controllers": per_controller,
        "planner_comparison": _planner_comparison(acc),
        "geometry_optimum_s": best,
    }
    return CampaignReport(summary=summary, t=t, position_rmse=rmse, entropy_mean=entropy,
                          missing={name: list(a.missing) for name, a in acc.items()},
                          position_error_mean=err_mean, position_error_band=err_band, entropy_band=ent_band,
                          runs=runs, pcrb_sigma=pcrb_sigma, anees=anees)


def _pcrb_entry(a: _Accumulator, rmse: np.ndarray) -> tuple[np.ndarray | None, dict[str, Any]]:
    """The Monte Carlo PCRB of one controller's runs (m, (K+1,)) and its summary entry."""
    if a.bounds is None or a.sum_info is None:
        return None, {"note": a.bound_note or "no PCRB"}
    n = len(a.seeds)
    sigma = position_sigma(pcrb_recursion(a.sum_info / n, a.bounds.target_model, a.bounds.P0))
    cond_rms = np.sqrt(np.mean(np.array(a.bound_sigmas) ** 2, axis=0))
    entry = {
        "position_sigma_m": {"time_average": float(np.mean(sigma)), "final": float(sigma[-1])},
        "conditional_rms_sigma_m": {"time_average": float(np.mean(cond_rms)), "final": float(cond_rms[-1])},
        "efficiency": {"time_average": float(np.mean(rmse) / np.mean(sigma)),
                       "final": float(rmse[-1] / sigma[-1]),
                       "median_per_step": float(np.median(rmse / sigma))},
        "definition": "Monte Carlo PCRB: sqrt(trace of the position block of J_k^-1), J_k from the per-step "
                      "average over runs of the measurement information the filter fused; efficiency = "
                      "time-averaged RMSE / time-averaged bound",
    }
    if n < 2:
        entry["note"] = (f"only {n} run: the Monte Carlo bound is that run's conditional bound, "
                         "a floor for the trajectory flown, not for one noise draw's error")
    return sigma, entry


def _nees_entry(s) -> dict[str, Any]:
    out = {"dim": s.dim, "runs": s.runs, "time_average": s.time_average,
           "band_probability": BAND_PROBABILITY,
           "band": list(s.band) if s.band is not None else None,
           "fraction_inside": s.fraction_inside, "flagged": s.flagged}
    if s.note:
        out["note"] = s.note
    return out


def _consistency_entry(a: _Accumulator):
    """ANEES of the full state (returned for the figure) and the consistency entry of one controller."""
    state = anees_summary(np.array(a.nees_state), 4)
    position = anees_summary(np.array(a.nees_position), 2)
    entry: dict[str, Any] = {"state_nees": _nees_entry(state), "position_nees": _nees_entry(position)}
    if a.bounds is None:
        entry["gate"] = {"note": a.bound_note}
    elif a.bounds.gate_probability is None:
        entry["gate"] = {"note": "the filter has no innovation gate"}
    else:
        g = gate_summary(np.concatenate(a.statuses, axis=0), a.bounds.gate_probability)
        assert g is not None   # a gate probability is set
        entry["gate"] = {"gate_probability": g.gate_probability, "gate_tests": g.gate_tests, "gated": g.gated,
                         "expected": g.expected, "bounds_95": list(g.bounds), "flagged": g.flagged}
    return state, entry


def _paired(values: np.ndarray) -> dict[str, float | None]:
    n = values.size
    return {"mean": float(np.mean(values)) if n else None,
            "standard_error": float(np.std(values, ddof=1) / np.sqrt(n)) if n >= 2 else None}


def _planner_comparison(acc: dict[str, _Accumulator]) -> list[dict[str, Any]]:
    """Paired differences (first minus second controller) over common seeds of the per-run RMS
    position error and of the per-run RMS conditional PCRB (m), with their standard errors."""
    names = [c for c, a in acc.items() if a.seeds and len(a.bound_sigmas) == len(a.seeds)]
    out = []
    for i, first in enumerate(names):
        for second in names[i + 1:]:
            A, B = acc[first], acc[second]
            ia, ib = {s: k for k, s in enumerate(A.seeds)}, {s: k for k, s in enumerate(B.seeds)}
            common = [s for s in A.seeds if s in ib]

            def rms_bound(a, k):
                return float(np.sqrt(np.mean(a.bound_sigmas[k] ** 2)))
            de = np.array([A.run_rmse[ia[s]] - B.run_rmse[ib[s]] for s in common])
            db = np.array([rms_bound(A, ia[s]) - rms_bound(B, ib[s]) for s in common])
            entry: dict[str, Any] = {"controllers": [first, second], "paired_seeds": len(common),
                     "rms_error_difference_m": _paired(de), "rms_bound_difference_m": _paired(db)}
            se_e, se_b = entry["rms_error_difference_m"]["standard_error"], entry["rms_bound_difference_m"]["standard_error"]
            entry["standard_error_ratio"] = se_e / se_b if se_e is not None and se_b else None
            if len(common) < 2:
                entry["note"] = f"{len(common)} paired seed: no standard error (needs at least 2)"
            out.append(entry)
    return out


def strip_timing(summary: dict[str, Any]) -> dict[str, Any]:
    """A copy of ``summary`` without its wall-clock (``timing``) entries."""
    out = json.loads(json.dumps(summary))
    for campaign in out.get("campaigns", [out]):
        for entry in campaign.get("controllers", {}).values():
            entry.pop("timing", None)
    return out


# ---------------------------------------------------------------- writing
def timeseries_csv(report: CampaignReport, campaign: str | None = None) -> str:
    """Long-format CSV, one row per controller and step.

    Columns ``controller,t_s,position_rmse_m,entropy_mean_nats``, then the
    mean and the 5th and 95th percentiles over runs of the position error
    (``position_error_mean_m``, ``position_error_p05_m``,
    ``position_error_p95_m``) and of the entropy (``entropy_p05_nats``,
    ``entropy_p95_nats``), the Monte Carlo PCRB position sigma
    (``pcrb_sigma_m``), the average NEES of the full state over runs
    (``anees``) and its chi-square 95 % band (``anees_band_low``,
    ``anees_band_high``; empty with fewer than 2 runs, as ``pcrb_sigma_m`` is
    without a readable scenario); preceded by ``campaign`` when ``campaign``
    (a label) is given.
    """
    return _csv([(campaign, report)], with_campaign=campaign is not None)


def _csv(reports: list[tuple[str | None, CampaignReport]], with_campaign: bool) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow((["campaign"] if with_campaign else []) + ["controller", "t_s", "position_rmse_m",
                                                          "entropy_mean_nats", "position_error_mean_m",
                                                          "position_error_p05_m", "position_error_p95_m",
                                                          "entropy_p05_nats", "entropy_p95_nats", "pcrb_sigma_m",
                                                          "anees", "anees_band_low", "anees_band_high"])
    for label, report in reports:
        for name, rmse in report.position_rmse.items():
            assert report.t is not None   # a controller with an RMSE curve had a complete run
            blank = np.full(rmse.shape, np.nan)
            s = report.anees.get(name)
            band = s.band if s is not None and s.band is not None else (np.nan, np.nan)
            cols = (report.t, rmse, report.entropy_mean[name], report.position_error_mean[name],
                    *report.position_error_band[name], *report.entropy_band[name],
                    report.pcrb_sigma.get(name, blank), s.anees if s is not None else blank,
                    np.full(rmse.shape, band[0]), np.full(rmse.shape, band[1]))
            for values in zip(*cols):
                w.writerow(([label] if with_campaign else []) + [name]
                           + [repr(float(v)) if np.isfinite(v) else "" for v in values])
    return buf.getvalue()


def runs_csv(reports: list[tuple[str | None, CampaignReport]], with_campaign: bool = False) -> str:
    """One row per complete run: campaign (in a comparison), controller, seed, final and mean
    position error, RMSE over time, final and mean entropy, solver failures and fallbacks, and
    the final angle between every pair of lines of sight (deg). Deterministic (no wall times)."""
    rows = []
    for label, report in reports:
        for name, runs in report.runs.items():
            for r in runs:
                rows.append({**({"campaign": label} if with_campaign else {}), "controller": name, **r})
    names: list[str] = []
    for r in rows:
        names.extend(k for k in r if k not in names)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(names)
    for r in rows:
        w.writerow(["" if r.get(k) is None else (repr(r[k]) if isinstance(r[k], float) else r[k]) for k in names])
    return buf.getvalue()


def _band_curves(reports: list[tuple[str | None, CampaignReport]], quantity: str) -> list[dict[str, Any]]:
    out = []
    for label, report in reports:
        for name in report.position_rmse:
            runs = report.summary["controllers"][name]["runs"]
            text = f"{label}: {name} ({runs} runs)" if label else f"{name} ({runs} runs)"
            if quantity == "error":
                lo, hi = report.position_error_band[name]
                out.append({"t": report.t, "label": f"{text}, RMSE", "center": report.position_rmse[name], "low": lo, "high": hi,
                            "dashed": report.position_error_mean[name], "dashed_label": f"{text}, mean error"})
            else:
                lo, hi = report.entropy_band[name]
                out.append({"t": report.t, "label": f"{text}, mean", "center": report.entropy_mean[name], "low": lo, "high": hi})
    return out


def _bound_curves(reports: list[tuple[str | None, CampaignReport]]) -> list[dict[str, Any]]:
    """RMSE (solid) against the Monte Carlo PCRB (dashed), per campaign and controller."""
    out = []
    for label, report in reports:
        for name, sigma in report.pcrb_sigma.items():
            c = report.summary["controllers"][name]
            text = f"{label}: {name}" if label else name
            eff = c["pcrb"]["efficiency"]["time_average"]
            out.append({"t": report.t, "label": f"{text} ({plural(c['runs'], 'run')}), RMSE",
                        "center": report.position_rmse[name], "dashed": sigma,
                        "dashed_label": f"{text}, PCRB (RMSE / bound {eff:.3f})"})
    return out


def _nees_curves(reports: list[tuple[str | None, CampaignReport]]) -> list[dict[str, Any]]:
    """The ANEES of the full state over time with its chi-square band, per campaign and controller."""
    out = []
    for label, report in reports:
        for name, s in report.anees.items():
            c = report.summary["controllers"][name]
            text = f"{label}: {name}" if label else name
            gate = c["consistency"]["gate"]
            gated = (f"; gated {gate['gated']} of {gate['gate_tests']}, {gate['expected']:.1f} expected"
                     if "gated" in gate else "")
            if s.band is None:
                out.append({"t": report.t, "center": s.anees,
                            "label": f"{text} ({plural(s.runs, 'run')}, no band), ANEES {s.time_average:.2f}{gated}"})
            else:
                out.append({"t": report.t, "center": s.anees, "low": np.full(s.anees.shape, s.band[0]),
                            "high": np.full(s.anees.shape, s.band[1]),
                            "label": f"{text} ({plural(s.runs, 'run')}), ANEES {s.time_average:.2f}, "
                                     f"{100 * s.fraction_inside:.0f} % of steps in band{gated}"})
    return out


def campaign_figures(reports: list[tuple[str | None, CampaignReport]], title: str) -> dict[str, Any]:
    """The report figures (matplotlib Figures), keyed by their file stem: position RMSE with
    the mean error and the 5-95 % band of the error over runs; the mean entropy with its
    5-95 % band; the RMSE against the Monte Carlo PCRB; and the average NEES of the full state
    with its chi-square 95 % band (a campaign of one run: the mean without a band, and the
    title says so)."""
    t = next(r.t for _, r in reports if r.t is not None)
    errors = _band_curves(reports, "error")
    positive = all(np.all(np.asarray(c["low"]) > 0) for c in errors)
    bounds = _bound_curves(reports)
    bounds_positive = all(np.all(np.asarray(c["center"]) > 0) and np.all(np.asarray(c["dashed"]) > 0)
                          for c in bounds)
    nees_curves = _nees_curves(reports)
    bands = [(float(c["low"][0]), float(c["high"][0])) for c in nees_curves if c.get("low") is not None]
    nees_ylim = nees_axis_limits(max(bands, key=lambda b: b[1]) if bands else None,
                                 [np.asarray(c["center"]) for c in nees_curves])
    shares = [share_below_bound(c["center"], c["dashed"]) for c in bounds]
    runs = min((r.summary["controllers"][n]["runs"] for _, r in reports for n in r.pcrb_sigma), default=1)
    bound_note = below_bound_note(max(shares, default=0.0), runs)
    no_band = [c for c in nees_curves if c.get("low") is None]
    nees_title = f"{title}: average NEES of the full state (4 dof) over runs"
    if no_band:
        nees_title += "; fewer than 2 runs: no band"
    return {
        Path(RMSE_FIGURE).stem: band_figure(t, errors, ylabel="position error (m)", log=positive,
                                            title=f"{title}: target position error over runs"),
        Path(ENTROPY_FIGURE).stem: band_figure(t, _band_curves(reports, "entropy"), ylabel="entropy (nats)",
                                               title=f"{title}: entropy of the estimate, eq. (17)"),
        Path(PCRB_FIGURE).stem: band_figure(t, bounds, ylabel="position RMSE and bound (m)", log=bounds_positive,
                                            title=f"{title}: RMSE against the posterior Cramer-Rao bound",
                                            note=bound_note),
        Path(NEES_FIGURE).stem: band_figure(t, nees_curves, ylabel="average NEES", title=nees_title,
                                            band_label="chi-square 95 % band", ylim=nees_ylim),
    }


def _write_files(dest: Path, summary: dict[str, Any], csv_text: str,
                 reports: list[tuple[str | None, CampaignReport]], title: str, formats: tuple[str, ...],
                 dpi: int, with_campaign: bool) -> list[Path]:
    if not any(r.t is not None for _, r in reports):
        missing = [f"{name} seed {seed}: {why}" for _, r in reports for name, runs in r.missing.items()
                   for seed, why in runs]
        first = f" (first: {missing[0]})" if missing else ""
        raise ResultsError(f"{dest}: no complete run to report{first}; nothing written")
    files = {SUMMARY_FILE: (strict_json(summary, indent=2, sort_keys=True) + "\n").encode(),
             TIMESERIES_FILE: csv_text.encode(), RUNS_FILE: runs_csv(reports, with_campaign).encode()}
    try:   # drawn before anything is written: a report that cannot be drawn leaves nothing behind
        for stem, fig in campaign_figures(reports, title).items():
            for fmt in formats:
                files[f"{stem}.{fmt}"] = figure_bytes(fig, fmt, dpi)
    except (ValueError, ArithmeticError) as err:
        text = str(err).splitlines()[0] if str(err) else type(err).__name__
        raise ResultsError(f"{dest}: the campaign's statistics cannot be drawn ({type(err).__name__}: {text})") from None
    return write_files(dest, files, "the report")


def write_report(directory: str | Path, out: str | Path | None = None, *,
                 formats: tuple[str, ...] | str = ("png",), dpi: int = DEFAULT_DPI,
                 optimum: bool = True) -> tuple[CampaignReport, list[Path]]:
    """Aggregate the campaign in ``directory`` and write its report files.

    ``out`` defaults to ``directory/report``; the files written there
    (``summary.json``, ``timeseries.csv``, ``runs.csv``, ``position_rmse.<fmt>``,
    ``entropy.<fmt>``, ``pcrb.<fmt>``, ``nees.<fmt>`` for each of ``formats``: png, pdf, svg;
    PNG at ``dpi``)
    replace earlier reports atomically. Returns the report and the paths
    written. The matplotlib backend and settings of the caller are left
    as they were. ``optimum``: as in :func:`aggregate_campaign`.
    """
    formats, dpi = parse_formats(formats, "formats"), check_dpi(dpi, "dpi")
    report = aggregate_campaign(directory, optimum=optimum)
    dest = Path(out) if out is not None else Path(directory) / "report"
    written = _write_files(dest, report.summary, timeseries_csv(report), [(None, report)],
                           report.summary["scenario_name"], formats, dpi, with_campaign=False)
    return report, written


def campaign_labels(summaries: list[dict[str, Any]], directories: list[Path]) -> list[str]:
    """A distinct label per campaign: its scenario name, else its directory name, else a number."""
    names = [s["scenario_name"] for s in summaries]
    if len(set(names)) == len(names):
        return names
    dirs = [d.resolve().name for d in directories]
    if len(set(dirs)) == len(dirs):
        return dirs
    return [f"campaign {i + 1}" for i in range(len(directories))]


def write_comparison(directories: list[str | Path], out: str | Path, *, formats: tuple[str, ...] | str = ("png",),
                     dpi: int = DEFAULT_DPI, optimum: bool = True) -> tuple[dict[str, Any], list[Path]]:
    """One report over several campaigns, e.g. 2 to 5 UAVs as in the paper's Figure 7.

    Writes to ``out`` a ``summary.json`` listing each campaign's summary
    (with its ``label``), a ``timeseries.csv`` and a ``runs.csv`` with a
    leading ``campaign`` column, and figures with one curve and band per
    campaign and controller (``formats``, ``dpi`` as in :func:`write_report`).
    Returns that summary and the paths written.
    """
    formats, dpi = parse_formats(formats, "formats"), check_dpi(dpi, "dpi")
    dirs = [Path(d) for d in directories]
    reports = [aggregate_campaign(d, optimum=optimum) for d in dirs]
    labels = campaign_labels([r.summary for r in reports], dirs)
    pairs: list[tuple[str | None, CampaignReport]] = list(zip(labels, reports))
    summary = {"report_schema_version": REPORT_SCHEMA_VERSION,
               "campaigns": [{"label": lab, **r.summary} for lab, r in pairs]}
    written = _write_files(Path(out), summary, _csv(pairs, with_campaign=True), pairs, "comparison", formats, dpi,
                           with_campaign=True)
    return summary, written
