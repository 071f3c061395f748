"""The onboard step (filter update and rti iteration in one compiled call) against the Python path.

The Python path is the reference: the compiled filter step (:class:`CompiledFilter`) and then
:meth:`NMPCController.compute` of the rti backend. Both evaluate the same expression graphs
(the filter's, the condensed model's) and the same QP solver, so they agree to round-off; on
CasADi's virtual machine, where the tests run, they agree bit for bit, which the tolerances do not
assume (1e-9 relative, as the compiled step's own tests).
"""
from __future__ import annotations

import numpy as np
import pytest

from uavtrack.core.errors import ConfigError
from uavtrack.estimation.eif import InformationEstimate
from uavtrack.estimation.innovations import MeasurementStatus
from uavtrack.sim.closed_loop import compiled_step
from uavtrack.sim.closed_loop import onboard as onboard_mod
from uavtrack.sim.closed_loop.compiled_step import CompiledFilter, CompiledPlant
from uavtrack.sim.closed_loop.onboard import OnboardStep
from uavtrack.sim.closed_loop.runner import build_controller, make_filter, run_closed_loop
from uavtrack.sim.config.scenario import Scenario
from tests.scenario_data import close_range_raw
from tests.sim.test_compiled_step import mixed_raw

RTOL = 1e-9
RUN_KEYS = ("control_cmd", "control", "uav_state", "target_estimate", "target_covariance", "target_information",
            "entropy", "objective")


def onboard(raw: dict, **options) -> Scenario:
    raw = dict(raw, controller={"name": "rti"})
    raw["nmpc"] = dict({"min_standoff": 0.0}, **raw.get("nmpc", {}), options={"rti": {"onboard": True, **options}})
    return Scenario.from_dict(raw)


def reference(scenario: Scenario) -> Scenario:
    return scenario.replace({"nmpc.options.rti.onboard": False})


def close(a, b, what: str) -> None:
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    np.testing.assert_array_equal(np.isnan(a), np.isnan(b), err_msg=what)
    finite = np.abs(b[np.isfinite(b)])
    scale = max(float(finite.max(initial=0.0)), 1.0)
    np.testing.assert_allclose(np.nan_to_num(a), np.nan_to_num(b), rtol=0, atol=RTOL * scale, err_msg=what)


def _status(texts):
    """Status texts, those of a failed QP cut to "QP failed" (the Python path quotes CasADi's error)."""
    return ["QP failed" if str(t).startswith("QP failed") else str(t) for t in texts]


def assert_runs_agree(a, b) -> None:
    np.testing.assert_array_equal(a["measurement_status"], b["measurement_status"])
    np.testing.assert_array_equal(_status(a["solver_status"]), _status(b["solver_status"]))
    np.testing.assert_array_equal(a["fallback"], b["fallback"])
    np.testing.assert_array_equal(a["solver_iterations"], b["solver_iterations"])
    for key in RUN_KEYS + tuple(k for k in b.arrays if k.startswith("stat_")):
        close(a[key], b[key], key)
    assert sorted(k for k in a.arrays if k.startswith("stat_")) == sorted(k for k in b.arrays if k.startswith("stat_"))


def fly_both(scenario: Scenario, **kw):
    on = run_closed_loop(scenario, build_controller(scenario), **kw)
    ref = run_closed_loop(reference(scenario), build_controller(reference(scenario)), **kw)
    return on, ref


def two_with_faults() -> dict:
    """Two range-bearing UAVs close to the target, random dropouts, a sensor dropout and an
    outlier; around t = 58 s one step finds no decrease (the guess is kept)."""
    raw = close_range_raw(2, duration=100.0)
    raw["fleet"]["dropout_probability"] = 0.1
    raw["fault"] = [{"kind": "dropout", "uavs": [1], "start": 20.0, "end": 40.0},
                    {"kind": "outlier", "uav": 1, "time": 50.0, "range_offset_sigma": 80.0,
                     "bearing_offset_sigma": 40.0}]
    return raw


@pytest.mark.parametrize("raw, options", [
    pytest.param(two_with_faults(), {}, id="two_range_bearing_dropouts_outlier"),
    pytest.param(mixed_raw(duration=60.0), {}, id="three_kinds_dropouts_outlier_gated"),
    pytest.param(mixed_raw(duration=50.0, gating=False), {"line_search": False}, id="no_gate_no_line_search"),
])
def test_a_run_with_the_onboard_step_is_the_python_run_to_round_off(raw, options):
    scenario = onboard(raw, **options)
    on, ref = fly_both(scenario)
    assert_runs_agree(on, ref)
    st = ref["measurement_status"]
    if "fault" in raw:
        assert (st == MeasurementStatus.MISSING).any() and (st == MeasurementStatus.USED).any()
    if len(raw["uav"]) == 2:      # one step keeps the guess (no trial step decreased Phi)
        assert (ref["stat_step_size"] == 0).any()
    steps = on.meta["loop_step"]
    assert steps["onboard_steps"] == on.meta["steps"] - 1       # every sample but the first
    assert "onboard_steps" not in ref.meta["loop_step"]


def test_the_onboard_step_flies_the_fallbacks_of_the_python_path():
    """The UAVs pass over the target estimate (the previous plan is flown), and every QP stops
    at its iteration cap (qrqp fails: the fallback function gives the step)."""
    raw = close_range_raw(2, duration=60.0)
    raw["sensor"]["min_range"] = 600.0        # the planning floor: the UAVs fly over the target within it
    on, ref = fly_both(onboard(raw))
    assert_runs_agree(on, ref)
    assert any("over the target" in s for s in ref["solver_status"])
    on, ref = fly_both(onboard(close_range_raw(2, duration=20.0), qpsol_options={"max_iter": 1}))
    assert_runs_agree(on, ref)
    assert ref["fallback"].sum() >= 10 and on.meta["loop_step"]["onboard_qp_failures"] >= 10


OUTSIDE = "QP failed: the QP solver 'qrqp' "      # a QP step outside its bounds (a status's first 32 characters)


def _failed_qps(result) -> int:
    """Samples after the first whose QP solver failed in the Python path (cap or error)."""
    return sum(str(t).startswith(("QP failed", "QP iteration cap")) and str(t) != OUTSIDE
               for t in result["solver_status"][1:])


@pytest.mark.parametrize("cap", [2, 4])
def test_the_qp_iteration_cap_and_the_multipliers_it_leaves_agree(cap):
    """qrqp capped at ``cap`` iterations: capped QPs fail with the Python path's status and are
    counted, and the QP after a capped one starts from its multipliers in the compiled step too
    (were they dropped, more compiled QPs would stop at the cap than the Python path's)."""
    on, ref = fly_both(onboard(close_range_raw(2, duration=30.0), qp_iterations=cap))
    assert_runs_agree(on, ref)
    status = [str(t) for t in ref["solver_status"]]
    capped = [k for k, t in enumerate(status) if t == f"QP iteration cap ({cap}) reached"]
    assert len(capped) >= 4 and on.meta["qp_cap_hits"] == ref.meta["qp_cap_hits"] == len(capped)
    assert any(status[k + 1] == "rti" for k in capped if k + 1 < len(status))   # a solve after a capped QP
    assert on.meta["loop_step"]["onboard_qp_failures"] == _failed_qps(ref)


def test_a_qp_step_outside_its_bounds_fails_in_both_paths():
    """qrqp returns without an error but with a step outside its QP's bounds: the compiled step
    finds the excess as the Python path does, flies the same fallback and reports the same
    ``qp_bound_violation`` (the 2-UAV close-range run with faults has such a step)."""
    on, ref = fly_both(onboard(two_with_faults()))
    outside = [k for k, t in enumerate(ref["solver_status"]) if str(t) == OUTSIDE]
    assert len(outside) >= 3 and outside == [k for k, t in enumerate(on["solver_status"]) if str(t) == OUTSIDE]
    assert on.meta["loop_step"]["onboard_qp_failures"] == _failed_qps(ref) == 0    # found inside the graph
    solved = ~ref["fallback"]
    assert np.isfinite(on["stat_qp_bound_violation"][solved]).all()
    assert (on["stat_qp_bound_violation"][solved] <= 1e-6).all()
    close(on["stat_qp_bound_violation"], ref["stat_qp_bound_violation"], "qp_bound_violation")


def test_non_finite_measurements_and_stage_span_two_agree(monkeypatch):
    raw = close_range_raw(2, duration=40.0)
    raw["nmpc"] = {"stage_span": 2, "horizon": 5}
    measure = CompiledPlant.measure

    def spoiled(self):
        z = measure(self)
        k = self.step_index
        if k % 7 == 3:
            z[0, 0] = np.inf
        if k % 11 == 5:
            z[1, 1] = -np.inf
        if k % 13 == 2:
            z[:, :] = np.nan
        return z

    monkeypatch.setattr(CompiledPlant, "measure", spoiled)
    on, ref = fly_both(onboard(raw))
    assert_runs_agree(on, ref)
    st = ref["measurement_status"]
    assert (st == MeasurementStatus.NON_FINITE).any() and (st == MeasurementStatus.MISSING).any()


def test_the_python_path_takes_over_a_sample_and_hands_the_memory_back(monkeypatch):
    """Every fifth compiled call reports a failed filter step: the compiled filter (the reference)
    and the Python controller take those samples, and the compiled step continues from there."""
    calls = {"n": 0}
    step = OnboardStep.step

    def sometimes_refused(self, est, z, positions):
        calls["n"] += 1
        if calls["n"] % 5 == 0:
            return self._reference_filter(est, z, positions)
        return step(self, est, z, positions)

    monkeypatch.setattr(OnboardStep, "step", sometimes_refused)
    on, ref = fly_both(onboard(close_range_raw(2, duration=30.0)))
    assert_runs_agree(on, ref)
    assert 0 < on.meta["loop_step"]["onboard_steps"] < on.meta["steps"] - 5


# ----------------------------------------------------------------- random instances, one step
class _Plant:
    uav_state: np.ndarray


def _random_memory(rng, controller, lower, upper):
    N, n = controller.problem.horizon, controller.problem.n_uavs
    kind = rng.integers(4)
    controller.reset()
    controller.backend._carry = None
    if kind >= 1:
        controller._plan = lower + (upper - lower) * rng.uniform(0, 1, (N, n, 2))
        controller._age = int(rng.integers(0, controller.problem.stage_span))
    if kind == 2:
        controller._warm_data = rng.uniform(-1e-3, 1e-3, 2 * N * n)
    if kind == 3:                  # the multipliers of a QP stopped at its iteration cap
        controller.backend._carry = rng.uniform(-1e-3, 1e-3, 2 * N * n)


@pytest.mark.parametrize("raw", [pytest.param(close_range_raw(2), id="two"),
                                 pytest.param(mixed_raw(duration=60.0), id="three_kinds")])
def test_one_onboard_step_equals_the_python_step_on_random_instances(raw):
    scenario = onboard(raw)
    rng = np.random.default_rng(4)
    functions = compiled_step.step_functions(scenario)
    ref_ctl, on_ctl = build_controller(scenario), build_controller(scenario)
    eif = make_filter(scenario)
    ref_filter = CompiledFilter(eif, functions)
    plant = _Plant()
    step = OnboardStep(scenario, on_ctl, plant, CompiledFilter(eif, functions))
    lower, upper = scenario.control_lower, scenario.control_upper
    n = scenario.n_uavs
    outcomes = set()
    carried = 0
    for case in range(40):
        target = np.array([3000.0, 8.0, 2500.0, 5.0]) + rng.normal(0, [300, 3, 300, 3])
        A = rng.normal(size=(4, 4))
        P = A @ A.T * rng.uniform(1, 400) + np.diag([50.0, 5.0, 50.0, 5.0])
        uav = np.column_stack([rng.uniform(-3000, 6000, n), rng.uniform(-3000, 6000, n), rng.uniform(-3, 3, n),
                               rng.uniform(85, 115, n), rng.uniform(-0.4, 0.4, n)])
        over = case % 6 == 5
        if over:                      # no measurement, and a UAV within 1 m of the predicted mean
            uav[0, :2] = target[[0, 2]] + 0.5 * target[[1, 3]] + rng.uniform(-0.5, 0.5, 2)
        plant.uav_state = uav
        pos = uav[:, :2].copy()
        rel = target[[0, 2]] - pos
        z = np.column_stack([np.hypot(*rel.T), np.arctan2(rel[:, 1], rel[:, 0])]) + rng.normal(0, [30, 0.01], (n, 2))
        z[rng.uniform(size=(n, 2)) < 0.1] = np.nan
        z[rng.uniform(size=(n, 2)) < 0.05] = np.inf
        if case % 4 == 1:
            z[0, 0] += 5000.0          # an outlier for the gate
        if over:
            z[:] = np.nan
        est = InformationEstimate.from_moments(target, P)
        for ctl in (ref_ctl, on_ctl):
            _random_memory(np.random.default_rng(case), ctl, lower, upper)
        carried += ref_ctl.backend._carry is not None
        post_ref, st_ref, h_ref = ref_filter.step(est, z, pos)
        u_ref, s_ref = ref_ctl.compute(0.0, uav, post_ref.mean, post_ref.Y.copy())
        step._mem_current = False
        post, st, h = step.step(est, z, pos)
        u, s = step.compute(0.0, uav, post.mean, post.Y.copy())
        np.testing.assert_array_equal(st, st_ref)
        close(post.mean, post_ref.mean, "mean")
        close(post.Y, post_ref.Y, "Y")
        close(h, h_ref if h_ref is not None else np.nan, "entropy")
        close(u, u_ref, "u")
        assert (s.status, s.success, s.fallback, s.iterations) == (s_ref.status, s_ref.success, s_ref.fallback,
                                                                    s_ref.iterations)
        close(s.objective, s_ref.objective, "objective")
        assert sorted(s.extra) == sorted(s_ref.extra)
        for key in s.extra:
            close(s.extra[key], s_ref.extra[key], key)
        step._memory_to_controller()            # the memory the compiled step leaves
        assert (on_ctl._plan is None) == (ref_ctl._plan is None) and on_ctl._age == ref_ctl._age
        if ref_ctl._plan is not None:
            close(on_ctl._plan, ref_ctl._plan, "plan")
        assert (on_ctl._warm_data is None) == (ref_ctl._warm_data is None)
        if ref_ctl._warm_data is not None:
            close(on_ctl._warm_data, ref_ctl._warm_data, "multipliers")
        carry, carry_ref = on_ctl.backend._carry, ref_ctl.backend._carry
        assert (carry is None) == (carry_ref is None)      # kept over the target, else taken by the QP
        if carry_ref is not None:
            close(carry, carry_ref, "carried multipliers")
        outcomes.add(s.status.split(";")[0][:5])
        outcomes.update(int(v) for v in st)
    assert {"rti", "UAV 1"} <= outcomes and {int(MeasurementStatus.GATED), int(MeasurementStatus.NON_FINITE),
                                              int(MeasurementStatus.MISSING)} <= outcomes
    assert carried >= 3


def test_onboard_refuses_what_it_cannot_write():
    with pytest.raises(ConfigError, match="qpsol = 'daqp'"):
        sc = onboard(close_range_raw(2, duration=5.0), qpsol="daqp")
        run_closed_loop(sc, build_controller(sc))
    raw = close_range_raw(2, duration=5.0)
    raw["nmpc"] = {"time_limit": 0.5}
    with pytest.raises(ConfigError, match="time_limit"):
        sc = onboard(raw)
        run_closed_loop(sc, build_controller(sc))
    sc = onboard(close_range_raw(2, duration=2.0))
    assert onboard_mod.unsupported(sc, build_controller(sc, "cruise")) is not None
    # the numpy reference path (compiled_step = False) flies the Python controller
    result = run_closed_loop(sc, build_controller(sc), compiled_step=False)
    assert "onboard_steps" not in result.meta["loop_step"]
