"""Property-based tests (hypothesis): controllers, scenario files, EIF vs EKF.

Every test runs a modest, fixed set of examples (``derandomize=True``, no
example database), so the suite is fast and reproducible; the counts are in
docs/reliability.md.
"""
from __future__ import annotations

import contextlib
import copy
import io
import math
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from uavtrack.estimation.innovations import MeasurementStatus
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from uavtrack.estimation.eif import ExtendedInformationFilter, InformationEstimate
from uavtrack.estimation.linalg import symmetrize
from uavtrack.estimation.sensors import SENSOR_KINDS, SensorModel
from uavtrack.estimation.target_model import TargetModel
from uavtrack.core.errors import ConfigError
from uavtrack.sim.cli.main import main as cli_main
from uavtrack.sim.closed_loop.runner import build_controller
from uavtrack.sim.planners.registry import known_controllers
from uavtrack.sim.config.scenario import Scenario, load_scenario
from tests import paper

PROPERTY = settings(max_examples=25, deadline=None, derandomize=True, database=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
REPO = Path(__file__).resolve().parents[2]

finite = dict(allow_nan=False, allow_infinity=False)


def floats(lo, hi):
    return st.floats(lo, hi, **finite)


def log_floats(lo, hi):
    return st.floats(math.log10(lo), math.log10(hi), **finite).map(lambda e: float(10.0 ** e))


# ===================================================== controllers: bounds
FLEETS = {  # two performance envelopes; the controllers are cached per (name, n, fleet)
    "paper": dict(v0=100.0, dv_max=10.0, w_max=0.35, tau_v=0.5, tau_w=0.5),
    "agile": dict(v0=90.0, dv_max=30.0, w_max=1.2, tau_v=2.0, tau_w=0.5),
}
_CONTROLLERS: dict[tuple, tuple] = {}


def scenario_for(n: int, fleet: str) -> Scenario:
    return Scenario.from_dict(dict(
        Ts=0.5, duration=10.0, target=dict(position=[50000.0, 50000.0], speed=8.5),
        fleet=FLEETS[fleet],
        uav=[dict(initial_state=[1000.0 * i, 0.0, 0.0, FLEETS[fleet]["v0"], 0.0]) for i in range(n)]))


def cached_controller(name: str, n: int, fleet: str):
    """(scenario, controller), or (scenario, None) if the controller refuses that fleet (ConfigError)."""
    key = (name, n, fleet)
    if key not in _CONTROLLERS:
        s = scenario_for(n, fleet)
        if name == "deadline":       # the deadline mode needs its accuracy; 5 m by 5 s, kept to the end (10 s)
            s = s.replace({"deadline.accuracy": 5.0, "deadline.deadline": 5.0, "deadline.hold": 5.0})
        try:
            _CONTROLLERS[key] = (s, build_controller(s, name))
        except ConfigError:          # a clear refusal of the configuration is allowed, not a bad command
            _CONTROLLERS[key] = (s, None)
    return _CONTROLLERS[key]


@st.composite
def spd_matrices(draw, lo=1e-8, hi=1e4):
    """Random symmetric positive-definite 4x4 matrices, eigenvalues log-uniform in [lo, hi]."""
    eig = np.array(draw(st.lists(log_floats(lo, hi), min_size=4, max_size=4)))
    seed = draw(st.integers(0, 2**32 - 1))
    V, _ = np.linalg.qr(np.random.default_rng(seed).standard_normal((4, 4)))
    return symmetrize((V * eig) @ V.T)


@st.composite
def planning_instances(draw, max_uavs: int = 3, fleets: tuple[str, ...] = tuple(sorted(FLEETS))):
    n = draw(st.integers(1, max_uavs))
    fleet = draw(st.sampled_from(fleets))
    p = FLEETS[fleet]
    states = []
    for _ in range(n):
        states.append([draw(floats(-2e5, 2e5)), draw(floats(-2e5, 2e5)), draw(floats(-math.pi, math.pi)),
                       draw(floats(p["v0"] - p["dv_max"], p["v0"] + p["dv_max"])),
                       draw(floats(-p["w_max"], p["w_max"]))])
    states = np.array(states)
    if draw(st.booleans()):      # sometimes the estimate sits exactly on a UAV (range 0)
        tx, ty = states[draw(st.integers(0, n - 1)), :2]
    else:
        tx, ty = draw(floats(-2e5, 2e5)), draw(floats(-2e5, 2e5))
    mean = np.array([tx, draw(floats(-30, 30)), ty, draw(floats(-30, 30))])
    return n, fleet, states, mean, draw(spd_matrices()), draw(floats(0.0, 1e4))


# The deadline planner compiles an exact-Hessian NLP of the whole coarse horizon per team size and
# envelope (4-12 s each, 6 of them): its full matrix is in the slow set, and the default suite
# draws its instances for one UAV of the paper's envelope. sqpmethod (exact-Hessian SQP, the slowest
# solver, which the backends' agreement tests compare with ipopt) is in the slow set too.
@pytest.mark.parametrize("name", [pytest.param(c, marks=pytest.mark.slow) if c in ("deadline", "sqpmethod") else c
                                  for c in known_controllers()])
@PROPERTY
@given(instance=planning_instances())
def test_every_controller_returns_finite_commands_inside_the_bounds(name, instance):
    _commands_are_finite_and_inside_the_bounds(name, instance)


@settings(PROPERTY, max_examples=12)
@given(instance=planning_instances(max_uavs=1, fleets=("paper",)))
def test_the_deadline_planner_returns_finite_commands_inside_the_bounds_for_one_uav(instance):
    _commands_are_finite_and_inside_the_bounds("deadline", instance)


def _commands_are_finite_and_inside_the_bounds(name, instance):
    n, fleet, states, mean, Y, t = instance
    scenario, controller = cached_controller(name, n, fleet)
    assume(controller is not None)
    controller.reset()
    u, stats = controller.compute(t, states.copy(), mean.copy(), Y.copy())
    u = np.asarray(u, dtype=float)
    assert u.shape == (n, 2)
    assert np.all(np.isfinite(u))
    assert np.all(u >= scenario.control_lower - 1e-9), (u, scenario.control_lower)
    assert np.all(u <= scenario.control_upper + 1e-9), (u, scenario.control_upper)


# ================================================= scenario files: validity
def _subset(draw, table: dict) -> dict:
    """A random subset of a table's entries (documented optional keys)."""
    return {k: v for k, v in table.items() if draw(st.booleans())}


@st.composite
def sensor_tables(draw):
    return _subset(draw, {"kind": draw(st.sampled_from(SENSOR_KINDS)),
                          "sigma_range": draw(log_floats(0.1, 200.0)),
                          "sigma_bearing_deg": draw(log_floats(0.001, 10.0)),
                          "min_range": draw(floats(0.0, 50.0))})


@st.composite
def fleet_values(draw):
    v0 = draw(floats(10.0, 300.0))
    return _subset(draw, {"v0": v0, "dv_max": draw(floats(0.01, 0.99)) * v0,
                          "w_max": draw(floats(0.01, 2.0)), "tau_v": draw(floats(0.5, 5.0)),
                          "tau_w": draw(floats(0.5, 5.0)), "dropout_probability": draw(floats(0.0, 1.0))})


_FLEET_DEFAULTS = dict(v0=100.0, dv_max=10.0)
_SENSOR_DEFAULT_KIND = "range_bearing"


@st.composite
def valid_scenario_dicts(draw):
    """Random scenario documents covering every documented field (sim/scenario.py, sim/faults.py)."""
    Ts = draw(floats(0.01, 0.5))          # every lag (default 0.5 s, drawn 0.5-5 s) obeys Ts / tau <= 1
    duration = draw(floats(Ts, 5000.0))
    d: dict = {"Ts": Ts, "duration": duration}
    if draw(st.booleans()):
        # any text a directory may be named by (sim/config/limits.py): no separators or control characters,
        # no leading or trailing white space, not '.' or '..'
        d["name"] = draw(st.text(st.characters(codec="utf-8", exclude_categories=("Cs", "Cc", "Zs", "Zl", "Zp"),
                                               exclude_characters="/\\\x7f"), min_size=1, max_size=20)
                         .filter(lambda t: t.strip(".") != "" and t == t.strip()))
    if draw(st.booleans()):
        d["description"] = draw(st.text(max_size=40))
    if draw(st.booleans()):
        d["seed"] = draw(st.integers(0, 2**63 - 1))
    target = {"position": [draw(floats(-2e5, 2e5)), draw(floats(-2e5, 2e5))], "speed": draw(floats(0.0, 40.0))}
    target.update(_subset(draw, {"heading_deg": draw(floats(-720.0, 720.0)),
                                 "process_noise_q": draw(log_floats(1e-8, 10.0))}))
    d["target"] = target
    if draw(st.booleans()):
        filt = _subset(draw, {"initial_estimate": draw(st.sampled_from(["sampled", "truth"])),
                              "gating": draw(st.booleans()),
                              "gate_probability": draw(floats(0.01, 0.999999))})
        prior = draw(st.sampled_from(["none", "diag", "full"]))
        if prior == "diag":
            filt["P0_diag"] = draw(st.lists(log_floats(1e-6, 1e6), min_size=4, max_size=4))
        elif prior == "full":
            filt["P0"] = draw(spd_matrices(1e-3, 1e5)).tolist()
        d["filter"] = filt
    sensor = draw(sensor_tables()) if draw(st.booleans()) else {}
    if sensor:
        d["sensor"] = sensor
    fleet = draw(fleet_values()) if draw(st.booleans()) else {}
    if fleet.get("dv_max", 10.0) >= fleet.get("v0", 100.0):   # keep dv_max < v0 after merging defaults
        fleet["dv_max"] = 0.5 * fleet.get("v0", 100.0)
    if fleet:
        d["fleet"] = fleet
    uavs, kinds = [], []
    for _ in range(draw(st.integers(1, 5))):
        u = {"initial_state": [draw(floats(-2e5, 2e5)), draw(floats(-2e5, 2e5)), draw(floats(-7.0, 7.0)),
                               draw(floats(1.0, 300.0)), draw(floats(-2.0, 2.0))]}
        u.update(draw(fleet_values()) if draw(st.booleans()) else {})
        v0 = u.get("v0", fleet.get("v0", 100.0))
        if u.get("dv_max", fleet.get("dv_max", 10.0)) >= v0:
            u["dv_max"] = 0.5 * v0
        own = draw(sensor_tables()) if draw(st.booleans()) else {}
        if own:
            u["sensor"] = own
        merged = {**sensor, **own}
        assume(math.hypot(u["initial_state"][0] - target["position"][0],
                          u["initial_state"][1] - target["position"][1]) > 60.0)
        kinds.append(merged.get("kind", _SENSOR_DEFAULT_KIND))
        uavs.append(u)
    d["uav"] = uavs
    if draw(st.booleans()):
        d["controller"] = {"name": draw(st.sampled_from(known_controllers()))}
    faults = []
    for _ in range(draw(st.integers(0, 3))):
        if draw(st.booleans()):
            start = draw(floats(0.0, duration - Ts))
            end = draw(floats(start + Ts, duration)) if start + Ts < duration else duration
            assume(math.ceil(end / Ts - 1e-9) > math.ceil(start / Ts - 1e-9))
            who = "all" if draw(st.booleans()) else sorted(draw(st.sets(st.integers(1, len(uavs)), min_size=1, max_size=len(uavs))))
            faults.append({"kind": "dropout", "uavs": who, "start": start, "end": end})
        else:
            i = draw(st.integers(1, len(uavs)))
            f = {"kind": "outlier", "uav": i, "time": draw(floats(0.0, duration))}
            kind = kinds[i - 1]
            if kind != "bearing":
                f["range_offset_sigma"] = draw(floats(-100.0, 100.0).filter(lambda v: v != 0.0))
            if kind != "range" and (kind == "bearing" or draw(st.booleans())):
                f["bearing_offset_sigma"] = draw(floats(-100.0, 100.0).filter(lambda v: v != 0.0))
            faults.append(f)
    if faults:
        d["fault"] = faults
    return d


def parsed_fields(s: Scenario) -> dict:
    """Everything a run depends on, as comparable plain values."""
    return {"name": s.name, "Ts": s.Ts, "duration": s.duration, "seed": s.seed, "target": s.target,
            "P0": s.prior_covariance.tolist(), "initial_estimate": s.filter.initial_estimate,
            "gate": s.gate_probability, "uav_state": s.initial_uav_state.tolist(),
            "params": s.uav_params, "sensors": s.sensors,
            "dropout": [u.dropout_probability for u in s.uavs], "controller": s.controller, "faults": s.faults}


@PROPERTY
@given(d=valid_scenario_dicts())
def test_load_save_load_is_the_identity_for_valid_scenarios(d):
    s = Scenario.from_dict(d)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "saved.toml"
        path.write_text(s.to_toml(), encoding="utf-8")
        again = load_scenario(path)
        path2 = Path(tmp) / "saved_again.toml"
        path2.write_text(again.to_toml(), encoding="utf-8")
        third = load_scenario(path2)
    assert again.to_dict() == s.to_dict()
    assert parsed_fields(again) == parsed_fields(s)
    assert parsed_fields(third) == parsed_fields(s)
    assert Scenario.from_dict(s.to_dict()).to_dict() == s.to_dict()
    assert parsed_fields(Scenario.from_dict(s.to_dict(), source=s.source)) == parsed_fields(s)


# ================================================ scenario files: invalidity
def _set(path):
    """A mutation that sets the value at ``path`` (keys / list indices)."""
    def apply(d, value):
        node = d
        for key in path[:-1]:
            node = node.setdefault(key, {}) if isinstance(key, str) else node[key]
        node[path[-1]] = value
    return apply


def _first_uav(key):
    def apply(d, value):
        d["uav"][0][key] = value
    return apply


def _append_fault(d, value):
    d.setdefault("fault", []).append(value)


# (id, mutation, bad values, words the one-line message must contain)
MUTATIONS = [
    ("Ts", _set(["Ts"]), [-0.5, 0.0, "fast", math.inf, True], ["Ts"]),
    ("duration", _set(["duration"]), [-1.0, "long", math.nan], ["duration"]),
    ("seed", _set(["seed"]), [-1, 1.5, "x"], ["seed"]),
    ("unknown_top_key", _set(["Tss"]), [0.5], ["unknown key 'Tss'"]),
    ("name", _set(["name"]), ["", 3], ["name"]),
    ("target_position", _set(["target", "position"]), [[1.0], [1.0, "a"], "here", [1.0, math.nan]], ["[target]", "position"]),
    ("target_speed", _set(["target", "speed"]), [-1.0, "fast"], ["[target]", "speed"]),
    ("target_q", _set(["target", "process_noise_q"]), [0.0, -1.0], ["[target]", "process_noise_q"]),
    ("target_unknown_key", _set(["target", "heading"]), [0.0], ["[target]", "unknown key 'heading'"]),
    ("P0_diag", _set(["filter", "P0_diag"]), [[1.0, -1.0, 1.0, 1.0], [1.0, 1.0], [1.0, 1.0, 1.0, "x"]], ["[filter]", "P0"]),
    ("P0", _set(["filter", "P0"]), [[[1.0, 2.0, 0.0, 0.0], [2.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0],
                               [0.0, 0.0, 0.0, 1.0]], [[1.0]]], ["[filter]", "P0"]),
    ("gate_probability", _set(["filter", "gate_probability"]), [0.0, 1.0, 1.5], ["[filter]", "gate_probability"]),
    ("gating", _set(["filter", "gating"]), ["yes", 1], ["[filter]", "gating"]),
    ("initial_estimate", _set(["filter", "initial_estimate"]), ["guess"], ["[filter]", "initial_estimate", "sampled, truth"]),
    ("sensor_kind", _set(["sensor", "kind"]), ["lidar", 1], ["[sensor]", "kind", "range_bearing"]),
    ("sigma_range", _set(["sensor", "sigma_range"]), [0.0, -20.0], ["[sensor]", "sigma_range"]),
    ("sigma_bearing_deg", _set(["sensor", "sigma_bearing_deg"]), [0.0, 200.0], ["[sensor]", "sigma_bearing_deg"]),
    ("min_range", _set(["sensor", "min_range"]), [-1.0], ["[sensor]", "min_range"]),
    ("fleet_v0", _set(["fleet", "v0"]), [-5.0, 0.0], ["[fleet]", "v0"]),
    ("dropout_probability", _set(["fleet", "dropout_probability"]), [1.5, -0.1], ["[fleet]", "dropout_probability"]),
    ("w_max", _set(["fleet", "w_max"]), [0.0, math.nan], ["[fleet]", "w_max"]),
    ("fleet_unknown_key", _set(["fleet", "wmax"]), [0.3], ["[fleet]", "unknown key 'wmax'"]),
    ("uav_initial_state", _first_uav("initial_state"), [[0.0, 0.0, 0.0, 100.0], [0.0, 0.0, 0.0, 0.0, 0.0]], ["[uav.1]", "initial_state"]),
    ("uav_tau_v", _first_uav("tau_v"), [0.0, "slow"], ["[uav.1]", "tau_v"]),
    ("uav_unknown_key", _first_uav("colour"), ["red"], ["[uav.1]", "unknown key 'colour'"]),
    ("uav_sensor", _first_uav("sensor"), [{"kind": "sonar"}, {"sigma_range": -1.0}], ["[uav.1.sensor]"]),
    ("uav_list", _set(["uav"]), [[], "drone"], ["uav"]),
    ("controller_name", _set(["controller", "name"]), ["warp_drive"], ["[controller]", "name", "cruise"]),
    ("fault", _append_fault, [{"kind": "jam"}, {"kind": "dropout", "uavs": [99], "start": 0.0, "end": 1.0},
                     {"kind": "outlier", "uav": 1, "time": -5.0, "range_offset_sigma": 1.0}], ["[fault."]),
]


@st.composite
def invalid_scenarios(draw, index: int):
    """A random valid scenario with mutation ``MUTATIONS[index]`` applied; returns (dict, words)."""
    d = copy.deepcopy(draw(valid_scenario_dicts()))
    _, mutate, values, words = MUTATIONS[index]
    mutate(d, copy.deepcopy(draw(st.sampled_from(values))))
    return d, words


def _toml_safe(d) -> bool:
    import tomli_w
    try:
        tomli_w.dumps(d)
        return True
    except (TypeError, ValueError):
        return False


def _mutation_id(index: int) -> str:
    return MUTATIONS[index][0]


@pytest.mark.parametrize("index", range(len(MUTATIONS)), ids=_mutation_id)
@settings(PROPERTY, max_examples=5)
@given(data=st.data())
def test_an_invalid_scenario_gives_one_line_naming_the_field_in_the_api_and_the_cli(index, data):
    d, words = data.draw(invalid_scenarios(index))
    with pytest.raises(ConfigError) as err:
        Scenario.from_dict(d)
    msg = str(err.value)
    assert "\n" not in msg
    for w in words:
        assert w in msg, (w, msg)
    # the same file through the command line: exit 2, one line on stderr, nothing written
    assume(_toml_safe(d))
    import tomli_w
    with tempfile.TemporaryDirectory() as tmp:
        path, out = Path(tmp) / "bad.toml", Path(tmp) / "out"
        path.write_text(tomli_w.dumps(d), encoding="utf-8")
        stderr, stdout = io.StringIO(), io.StringIO()
        with contextlib.redirect_stderr(stderr), contextlib.redirect_stdout(stdout):
            code = cli_main(["run", str(path), "--out", str(out), "--quiet"])
        assert code == 2
        lines = stderr.getvalue().splitlines()
        assert len(lines) == 1 and lines[0].startswith("uavtrack: error: ") and str(path) in lines[0], lines
        assert "Traceback" not in stderr.getvalue()
        assert not out.exists()


@pytest.mark.parametrize("mutation", [
    ("fleet", "v0", -5.0), ("filter", "gate_probability", 2.0), ("sensor", "kind", "lidar"),
])
def test_python_m_sim_run_on_a_bad_file_exits_2_with_one_line(tmp_path, mutation):
    import tomli_w
    d = load_scenario(REPO / "examples" / "two_uavs.toml").to_dict()
    d[mutation[0]][mutation[1]] = mutation[2]
    bad = tmp_path / "bad.toml"
    bad.write_text(tomli_w.dumps(d))
    proc = subprocess.run([sys.executable, "-m", "uavtrack", "run", str(bad), "--out", str(tmp_path / "out")],
                          cwd=REPO, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    lines = proc.stderr.splitlines()
    assert len(lines) == 1 and mutation[1] in lines[0], proc.stderr
    assert "Traceback" not in proc.stderr
    assert not (tmp_path / "out").exists()


# ======================================================== EIF vs EKF forms
@st.composite
def filter_sequences(draw):
    n = draw(st.integers(1, 3))
    sensors = [SensorModel(kind=draw(st.sampled_from(SENSOR_KINDS)), sigma_range=draw(log_floats(1.0, 100.0)),
                           sigma_bearing_deg=draw(log_floats(0.01, 5.0)), min_range=1.0)
               for _ in range(n)]
    model = TargetModel(Ts=draw(floats(0.05, 2.0)), q=draw(log_floats(1e-4, 1.0)))
    P0 = draw(spd_matrices(1e-2, 1e6))
    ops = draw(st.lists(st.sampled_from(["predict", "update"]), min_size=1, max_size=40))
    seed = draw(st.integers(0, 2**32 - 1))
    missing = draw(floats(0.0, 0.5))
    return sensors, model, P0, ops, seed, missing


@PROPERTY
@given(case=filter_sequences())
def test_information_form_and_covariance_form_agree_on_random_sequences(case):
    """The library's EIF against the covariance-form EKF of tests/paper.py (F, Q, h, H, R typed again),
    on random priors, sensors and predict/update sequences, measurements drawn with the paper's h."""
    sensors, model, P0, ops, seed, missing = case
    rng = np.random.default_rng(seed)
    n = len(sensors)
    ref_sensors = [paper.Sensor.like(s) for s in sensors]
    truth = np.array([rng.uniform(-1e5, 1e5), rng.uniform(-20, 20), rng.uniform(-1e5, 1e5), rng.uniform(-20, 20)])
    mean0 = truth + np.linalg.cholesky(P0) @ rng.standard_normal(4)
    eif = ExtendedInformationFilter(model, sensors, gate_probability=None)
    ei = InformationEstimate.from_moments(mean0, P0)
    m, P = mean0.copy(), P0.copy()
    sd0 = np.sqrt(np.diag(P0))
    worst = float(np.linalg.cond(P0 / np.outer(sd0, sd0)))    # the prior is inverted too: its conditioning counts
    for op in ops:
        if op == "predict":
            ei = eif.predict(ei)
            m, P = paper.ekf_predict(m, P, model.Ts, model.q)
            truth = paper.F_matrix(model.Ts) @ truth
        else:
            angle = rng.uniform(-np.pi, np.pi, n)
            dist = rng.uniform(200.0, 5e4, n)
            uav = truth[[0, 2]] + np.stack([dist * np.cos(angle), dist * np.sin(angle)], axis=1)
            z = np.full((n, 2), np.nan)
            for i, s in enumerate(ref_sensors):
                if rng.random() >= missing:
                    clean = s.h((truth[0], truth[2]), uav[i])
                    z[i, s.columns] = clean + rng.standard_normal(len(s.columns)) * np.sqrt(np.diag(s.R))
            ei, st_i = eif.update(ei, z, uav)
            m, P, st_k = paper.ekf_update(m, P, z, uav, ref_sensors, None)
            np.testing.assert_array_equal(st_i, st_k)
        # in units of the standard deviations: the round-off of forms that invert P (or Y = P^-1) is
        # about cond(C) eps, C = the correlation matrix, accumulated over the steps so far
        sd = np.sqrt(np.diag(P))
        kappa = np.linalg.cond(P / np.outer(sd, sd))
        worst = max(worst, kappa)
        bound = TOL_FACTOR * EPS * worst * len(ops)
        # the mean also carries the round-off of its own coordinates, eps |m| per step (large positions)
        assert np.max(np.abs(ei.mean - m) / sd) < bound + TOL_FACTOR * EPS * len(ops) * np.max(np.abs(m) / sd)
        assert np.max(np.abs(ei.covariance - P) / np.outer(sd, sd)) < bound


EPS = float(np.finfo(float).eps)
TOL_FACTOR = 64.0


# ======================================= damaged but loadable result files
DAMAGED = settings(PROPERTY, max_examples=120)


@pytest.fixture(scope="module")
def intact_campaign(tmp_path_factory) -> Path:
    """A one-run campaign directory (cruise, 10 s), built without Dask: the task a worker would run,
    saved where the campaign saves it, next to the manifest."""
    from uavtrack.sim.campaign.execute import execute_run
    from uavtrack.sim.campaign.manifest import write_manifest
    from uavtrack.sim.campaign.plan import plan_campaign
    from uavtrack.sim.results.run_result import RunResult

    out = tmp_path_factory.mktemp("campaign") / "c"
    plan = plan_campaign(load_scenario(REPO / "examples" / "two_uavs.toml"), 1, ["cruise"], 10.0)
    (task,) = plan.tasks()
    out.mkdir()
    write_manifest(out, plan.manifest())
    arrays, meta = execute_run(plan.scenario_dict, task.controller, task.seed, plan.duration, task.config_hash)
    RunResult(arrays=arrays, meta=meta).save(out / task.relative_dir)
    return out


def _stored_arrays(run_dir: Path) -> dict[str, np.ndarray]:
    from uavtrack.sim.results.io import read_npz
    from uavtrack.sim.results.schema import TIMING_FILE, RESULTS_FILE
    return {**read_npz(run_dir / RESULTS_FILE), **read_npz(run_dir / TIMING_FILE)}


_OTHER_KIND = {"f": ["<U6", "complex128", "bool"], "i": ["<U6", "complex128", "float64", "bool"],
               "b": ["<U6", "float64", "complex128"], "U": ["float64", "int64", "bool"]}


@st.composite
def damages(draw, names: tuple[str, ...]):
    """One damage that the schema must refuse: (kind, array name, detail); applied by :func:`_apply_damage`."""
    from uavtrack.sim.results.schema import FINITE, REQUIRED, spec_of

    kind = draw(st.sampled_from(["shape", "length", "dtype", "non-finite", "missing", "zero steps",
                                 "forged header", "time axis", "status code"]))
    if kind == "non-finite":
        name = draw(st.sampled_from([n for n in FINITE if n in names]))
        return kind, name, (draw(st.sampled_from([math.nan, math.inf, -math.inf])), draw(st.integers(0, 10**6)))
    if kind == "missing":
        return kind, draw(st.sampled_from(REQUIRED)), None
    if kind in ("zero steps",):
        return kind, "t", None
    if kind == "time axis":
        return kind, "t", (draw(st.integers(0, 10**6)), draw(st.sampled_from(["swap", "start", "repeat"])))
    if kind == "status code":
        return kind, "measurement_status", (draw(st.integers(0, 10**6)),
                                            draw(st.one_of(st.integers(-128, -1),
                                                           st.integers(max(MeasurementStatus) + 1, 127))))
    name = draw(st.sampled_from(names))
    if kind == "shape":
        return kind, name, tuple(draw(st.lists(st.integers(0, 30), min_size=0, max_size=4)))
    if kind == "length":
        return kind, name, draw(st.sampled_from([-3, -2, -1, 1, 2, 5]))
    if kind == "dtype":
        return kind, name, draw(st.sampled_from(_OTHER_KIND[np.dtype(spec_of(name).dtype).kind]))
    header = draw(st.sampled_from(["huge shape", "long header", "object dtype", "overflowing shape"]))
    return kind, name, header


def _forged_npy(header: str) -> bytes:
    import struct
    text = {"huge shape": "{'descr': '<f8', 'fortran_order': False, 'shape': (10000000000,), }",
            "long header": "{'descr': '<f8', 'fortran_order': False, 'shape': (1,), }" + " " * 100_000,
            "object dtype": "{'descr': '|O', 'fortran_order': False, 'shape': (3,), }",
            "overflowing shape": "{'descr': '<f8', 'fortran_order': False, 'shape': (4294967296, 4294967297), }",
            }[header] + "\n"
    return b"\x93NUMPY\x02\x00" + struct.pack("<I", len(text)) + text.encode("latin1") + b"\0" * 24


def _apply_damage(run_dir: Path, damage) -> bool:
    """Damage ``run_dir``'s files; False if this damage leaves the arrays as the schema allows (skip it)."""
    import zipfile

    from uavtrack.sim.results.io import write_npz
    from uavtrack.sim.results.schema import RESULTS_FILE, TIMING_FILE, TIMING_KEYS, dim_sizes, spec_of

    kind, name, detail = damage
    arrays = _stored_arrays(run_dir)
    steps, n = arrays["t"].shape[0] - 1, arrays["uav_state"].shape[1]
    a = arrays.get(name)
    if kind == "shape":
        sizes = dim_sizes(steps, n)
        if detail == tuple(sizes[d] for d in spec_of(name).dims):
            return False
        arrays[name] = np.zeros(detail, dtype=a.dtype)
    elif kind == "length":
        arrays[name] = a[:detail] if detail < 0 else np.concatenate([a] + [a[-1:]] * detail)
    elif kind == "dtype":
        arrays[name] = np.zeros(a.shape, dtype=detail)
    elif kind == "non-finite":
        value, where = detail
        a = a.copy()
        a.flat[where % a.size] = value
        arrays[name] = a
    elif kind == "missing":
        del arrays[name]
    elif kind == "zero steps":
        arrays = {k: v[:1] if spec_of(k).dims[0] == "time" else v[:0] for k, v in arrays.items()}
    elif kind == "time axis":
        where, how = detail
        t = a.copy()
        i = 1 + where % (t.size - 1)
        if how == "swap":
            t[i - 1], t[i] = t[i], t[i - 1]
        elif how == "start":
            t[0] = 0.25
        else:
            t[i] = t[i - 1]
        arrays[name] = t
    elif kind == "status code":
        where, code = detail
        s = a.copy()
        s.flat[where % s.size] = code
        arrays[name] = s
    forged = kind == "forged header"
    for file, timing in ((RESULTS_FILE, False), (TIMING_FILE, True)):
        write_npz(run_dir / file, {k: v for k, v in arrays.items()
                                   if (k in TIMING_KEYS) == timing and not (forged and k == name)})
    if forged:      # the array's member replaced by one with a forged header
        with zipfile.ZipFile(run_dir / (TIMING_FILE if name in TIMING_KEYS else RESULTS_FILE), "a") as zf:
            zf.writestr(f"{name}.npy", _forged_npy(detail))
    return True


def _files(directory: Path) -> dict[str, bytes | None]:
    return {str(p.relative_to(directory)): (None if p.is_dir() else p.read_bytes())
            for p in sorted(directory.rglob("*"))}


def _one_line_nothing_written(argv: list[str], root: Path) -> None:
    before = _files(root)
    stderr, stdout = io.StringIO(), io.StringIO()
    with contextlib.redirect_stderr(stderr), contextlib.redirect_stdout(stdout):
        code = cli_main(argv)
    lines = stderr.getvalue().splitlines()
    assert code == 2, (code, stderr.getvalue())
    assert len(lines) == 1 and lines[0].startswith("uavtrack: error: "), lines
    assert "Traceback" not in stderr.getvalue() and stdout.getvalue() == ""
    assert _files(root) == before, "something was written"


def _stored_names(campaign: Path) -> tuple[str, ...]:
    run_dir = next((campaign / "runs" / "cruise").iterdir())
    return tuple(sorted(_stored_arrays(run_dir)))


@DAMAGED
@given(data=st.data())
def test_plot_refuses_a_random_damaged_but_loadable_run_with_one_line_and_writes_nothing(intact_campaign, data):
    damage = data.draw(damages(_stored_names(intact_campaign)))
    with tempfile.TemporaryDirectory() as tmp:
        run_dir = Path(shutil.copytree(next((intact_campaign / "runs" / "cruise").iterdir()), Path(tmp) / "run"))
        assume(_apply_damage(run_dir, damage))
        out = [] if data.draw(st.booleans()) else ["--out", str(Path(tmp) / "figures")]
        _one_line_nothing_written(["plot", str(run_dir), *out], Path(tmp))


@DAMAGED
@given(data=st.data())
def test_report_refuses_a_campaign_whose_run_is_damaged_with_one_line_and_writes_nothing(intact_campaign, data):
    damage = data.draw(damages(_stored_names(intact_campaign)))
    with tempfile.TemporaryDirectory() as tmp:
        campaign = Path(shutil.copytree(intact_campaign, Path(tmp) / "c"))
        assume(_apply_damage(next((campaign / "runs" / "cruise").iterdir()), damage))
        out = [] if data.draw(st.booleans()) else ["--out", str(Path(tmp) / "report")]
        _one_line_nothing_written(["report", str(campaign), *out], Path(tmp))
