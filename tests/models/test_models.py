"""The model protocols and their built-ins: Jacobians against finite differences, numpy against
CasADi, declared labels, bounds and bad input."""
from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest

from uavtrack.core.errors import ConfigError
from uavtrack.estimation.sensors import SensorModel as PaperSensor
from uavtrack.estimation.target_model import TargetModel
from uavtrack.ocp.models import sensors as S
from uavtrack.ocp.models import targets as T
from uavtrack.ocp.models import vehicles as V
from uavtrack.ocp.models.checks import check_sensor, check_target, check_vehicle
from uavtrack.ocp.models.loading import BUILT_INS, build_model, check_finite_jacobians, model_class
from uavtrack.ocp.uav_model import UAVParams, euler_step

RNG = np.random.default_rng(7)

VEHICLE_POINTS = [
    (V.UnicycleLag(), [10.0, -20.0, 0.4, 101.0, 0.02], [105.0, -0.2]),
    (V.UnicycleLag3D(), [10.0, -20.0, 0.4, 101.0, 0.02, 900.0, 1.5], [95.0, 0.3, -4.0]),
    (V.DoubleIntegrator(), [3.0, 4.0, 5.0, -2.0], [1.5, -2.5]),
]
TARGET_POINTS = [
    (T.ConstantVelocity(q=0.02), [80000.0, 8.5, 80000.0, -1.0]),
    (T.CoordinatedTurn(), [80000.0, 8.5, 80000.0, -1.0, math.radians(0.5)]),
    (T.CoordinatedTurn(), [80000.0, 8.5, 80000.0, -1.0, 0.0]),         # the Taylor branch at omega = 0
    (T.CoordinatedTurn(), [80000.0, 8.5, 80000.0, -1.0, -3e-5]),       # inside the small-turn band
]
SENSORS = [S.RangeBearing(), S.Range(), S.Bearing(), S.SlantRadar(), S.SlantRadar(elevation=True),
           S.Camera(), S.Camera(elevation=True, fov_deg=90.0)]


@pytest.mark.parametrize("model, x, u", VEHICLE_POINTS, ids=lambda v: type(v).__name__ if hasattr(v, "nx") else "")
def test_vehicle_jacobians_match_finite_differences_and_numpy_matches_casadi(model, x, u):
    assert check_vehicle(model, np.array(x), np.array(u)) <= 1.0


@pytest.mark.parametrize("model, x", TARGET_POINTS)
def test_target_jacobians_match_finite_differences_and_numpy_matches_casadi(model, x):
    assert check_target(model, np.array(x)) <= 1.0


@pytest.mark.parametrize("sensor", SENSORS, ids=lambda s: type(s).__name__)
@pytest.mark.parametrize("target, x", TARGET_POINTS[:2])
def test_sensor_jacobians_match_finite_differences_on_random_geometry(sensor, target, x):
    for _ in range(5):
        pose = np.array([RNG.uniform(-5e4, 5e4), RNG.uniform(-5e4, 5e4), RNG.uniform(0, 3000), RNG.uniform(-3, 3)])
        assert check_sensor(sensor, target, np.array(x) + RNG.normal(0, 100, len(x)) * (np.arange(len(x)) % 2 == 0),
                            pose) <= 1.0


def test_a_wrong_jacobian_is_caught():
    class Wrong(V.DoubleIntegrator):
        def step(self, x, u, Ts):
            out = super().step(x, u, Ts)
            return out + 1e-3 * (x * x if not isinstance(x, ca.SX) else x * x)   # numpy and CasADi agree
    wrong = Wrong()
    # the AD Jacobian is right for this step; a hand-written one that forgets the extra term is not
    A_hand = np.eye(4) + np.diag([0.5, 0.5], 2)
    A_ad, _ = wrong.jacobians(np.array([3.0, 4.0, 5.0, -2.0]), np.zeros(2), 0.5)
    assert not np.allclose(A_ad, A_hand)
    with pytest.raises(AssertionError, match="numpy step"):
        class Drift(V.DoubleIntegrator):
            def step(self, x, u, Ts):
                out = super().step(x, u, Ts)
                return out if isinstance(x, ca.SX) else out + 1e-6
        check_vehicle(Drift(), np.array([3.0, 4.0, 5.0, -2.0]), np.zeros(2))


def test_unicycle_is_the_paper_model_bit_for_bit():
    params = UAVParams()
    model = V.UnicycleLag.from_params(params)
    x, u = np.array([10.0, -20.0, 0.4, 101.0, 0.02]), np.array([105.0, -0.2])
    assert np.array_equal(model.step(x, u, 0.5), euler_step(x, u, 0.5, params.tau_v, params.tau_w))
    lo, hi = model.control_bounds()
    assert np.array_equal(lo, params.control_lower) and np.array_equal(hi, params.control_upper)


def test_constant_velocity_is_the_paper_target():
    paper = TargetModel(Ts=0.5, q=0.01)
    cv = T.ConstantVelocity(q=0.01)
    x = np.array([80000.0, 8.5, 80000.0, -1.0])
    assert np.array_equal(cv.transition_matrix(x, 0.5), paper.F)
    assert np.array_equal(cv.process_noise(x, 0.5), paper.Q)
    np.testing.assert_allclose(cv.transition(x, 0.5), paper.F @ x, rtol=0, atol=1e-10)
    assert np.array_equal(np.asarray(cv.functions(0.5)["F"](x)), paper.F)


def test_coordinated_turn_turns_the_velocity_and_reduces_to_cv_without_turn():
    ct = T.CoordinatedTurn()
    w = math.radians(0.5)
    x = np.array([0.0, 10.0, 0.0, 0.0, w])
    for _ in range(int(round(2 * math.pi / w / 0.5))):   # one full circle
        x = ct.transition(x, 0.5)
    np.testing.assert_allclose(x[[0, 2]], [0.0, 0.0], atol=1e-6)          # back where it started
    np.testing.assert_allclose(x[[1, 3]], [10.0, 0.0], atol=1e-9)
    radius = 10.0 / w
    y = ct.transition(np.array([0.0, 10.0, 0.0, 0.0, w]), 0.5)
    assert abs(math.hypot(y[0], y[2] - radius) - radius) < 1e-9         # on the circle of radius v / omega
    x0 = np.array([1.0, 2.0, 3.0, 4.0, 0.0])
    np.testing.assert_allclose(ct.transition(x0, 0.5)[:4], T.ConstantVelocity().transition(x0[:4], 0.5), atol=1e-15)


def test_paper_sensor_and_range_bearing_model_agree():
    paper = PaperSensor()
    model = S.RangeBearing()
    p, pose = np.array([80000.0, 79000.0]), np.array([100.0, -50.0, 0.0, 0.3])
    np.testing.assert_allclose(model.measure(p, pose), paper.measure(p, pose[:2]), rtol=1e-15)
    np.testing.assert_allclose(model.noise_covariance(), paper.R, rtol=1e-15)
    H = np.asarray(model.functions(T.ConstantVelocity())["H"](np.array([p[0], 1.0, p[1], 2.0]), pose))
    np.testing.assert_allclose(H, paper.jacobian_target(np.array([p[0], 1.0, p[1], 2.0]), pose[:2]), rtol=1e-12)


def test_camera_sees_only_inside_its_field_of_view():
    cam = S.Camera(fov_deg=60.0)
    pose = np.array([0.0, 0.0, 100.0, 0.0])                        # looking east
    at = [np.array([1000.0 * math.cos(a), 1000.0 * math.sin(a)]) for a in np.radians([0.0, 29.9, 30.1, -29.9, -30.1, 180.0])]
    assert [bool(cam.valid(p, pose)) for p in at] == [True, True, False, True, False, False]
    weights = [float(cam.visibility(p, pose)) for p in at]
    assert weights[0] > 0.99 and weights[-1] < 1e-6 and 0.3 < weights[1] < 0.7
    assert not bool(cam.valid(np.array([60000.0, 0.0]), pose))     # beyond max_range


def test_slant_radar_stops_at_the_radar_horizon():
    radar = S.SlantRadar()
    pose = np.array([0.0, 0.0, 900.0, 0.0])
    R = 4.0 / 3.0 * 6_371_000.0                       # the standard 4/3 Earth: the grazing distance of 900 m
    d = R * math.atan(math.sqrt(900.0 * (2.0 * R + 900.0)) / R)
    assert d == pytest.approx(4121.8 * math.sqrt(900.0), rel=1e-4)
    assert bool(radar.valid(np.array([d - 1.0, 0.0]), pose)) and not bool(radar.valid(np.array([d + 1.0, 0.0]), pose))
    assert bool(S.SlantRadar(horizon=False).valid(np.array([d + 1.0, 0.0]), pose))


def test_double_integrator_admissible_control_keeps_speed_and_bounds():
    di = V.DoubleIntegrator(a_max=3.0, v_max=20.0)
    for _ in range(200):
        v = RNG.normal(0, 12, 2)
        if np.hypot(*v) > 20.0:
            v *= 19.9 / np.hypot(*v)
        x = np.array([0.0, 0.0, *v])
        u = RNG.normal(0, 6, 2)
        a = di.admissible_control(x, u, 0.5)
        assert np.all(np.abs(a) <= 3.0 + 1e-12)
        assert np.all(np.abs(a) <= np.abs(np.clip(u, -3, 3)) + 1e-12)   # never more than the command
        assert np.hypot(*di.step(x, a, 0.5)[2:]) <= 20.0 + 1e-9


@pytest.mark.parametrize("fov", [0.0, -10.0, 360.0001, 720.0])
def test_a_camera_field_of_view_outside_0_360_is_refused(fov):
    with pytest.raises(ConfigError, match=r"fov_deg = .*\(0, 360\]"):
        S.Camera.from_table({"fov_deg": fov}, "[sensor]")


def test_models_are_found_by_name_entry_point_or_path():
    assert model_class("sensor", "camera", "[sensor]") is S.Camera
    assert model_class("target", "uavtrack.ocp.models.targets:CoordinatedTurn", "[target]") is T.CoordinatedTurn
    assert isinstance(build_model("vehicle", {"model": "double_integrator", "a_max": 2.0}, "[vehicle]"), V.DoubleIntegrator)
    assert set(BUILT_INS["sensor"]) == {"range_bearing", "range", "bearing", "slant_radar", "camera"}


@pytest.mark.parametrize("name, message", [
    ("no_such_model", r"\[sensor\] model = 'no_such_model' is not a known sensor model; known: .*camera"),
    ("no.such.module:Thing", r"module 'no.such.module' does not import \(ModuleNotFoundError"),
    ("uavtrack.ocp.models.sensors:Nothing", r"has no 'Nothing'"),
    ("uavtrack.ocp.models.targets:ConstantVelocity", r"is not a sensor model"),
    (5, r"must be a model name"),
])
def test_a_model_that_cannot_be_found_gets_one_line(name, message):
    with pytest.raises(ConfigError, match=message) as err:
        model_class("sensor", name, "[sensor]")
    assert "\n" not in str(err.value)


def test_a_class_missing_a_protocol_member_is_named():
    import types, sys
    from uavtrack.ocp.models.base import SensorModel

    class NoNames(SensorModel):
        def measure(self, p, pose):
            return p

        def noise_covariance(self):
            return np.eye(1)

        def valid(self, p, pose):
            return True

    class NoNoise(SensorModel):
        measurement_names = ("a",)
        angles = (False,)

        def measure(self, p, pose):
            return p

        def valid(self, p, pose):
            return True

    mod = types.ModuleType("uavtrack_test_models")
    mod.NoNames, mod.NoNoise = NoNames, NoNoise
    sys.modules[mod.__name__] = mod
    try:
        with pytest.raises(ConfigError, match="NoNames does not declare measurement_names"):
            model_class("sensor", "uavtrack_test_models:NoNames", "[sensor]")
        with pytest.raises(ConfigError, match="NoNoise does not implement noise_covariance"):
            model_class("sensor", "uavtrack_test_models:NoNoise", "[sensor]")
    finally:
        del sys.modules[mod.__name__]


def test_a_nan_jacobian_at_the_initial_state_is_refused():
    class Sqrt(V.DoubleIntegrator):
        def step(self, x, u, Ts):
            from uavtrack.estimation.mathns import namespace
            return super().step(x, u, Ts) + 1e-9 * namespace(x).sqrt(x)
    with pytest.raises(ConfigError, match=r"\[uav.1\]: the Jacobian of Sqrt at the initial state is not finite"):
        check_finite_jacobians(Sqrt(), "[uav.1]", x=np.array([0.0, 1.0, 1.0, 1.0]))


def test_model_parameters_are_checked_by_their_declaration():
    with pytest.raises(ConfigError, match="a_max"):
        build_model("vehicle", {"model": "double_integrator", "a_max": -1.0}, "[vehicle]")
    with pytest.raises(ConfigError, match="unknown key"):
        build_model("target", {"model": "coordinated_turn", "turn_rate": 1.0}, "[target]")
    with pytest.raises(ConfigError, match="sigma_range"):
        build_model("sensor", {"model": "range", "sigma_range": float("nan")}, "[sensor]")
