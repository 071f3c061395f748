"""Float edges of the wraps and the gate (hypothesis and exact cases): +-pi, one ulp either side,
signed zeros, and a gate threshold met with equality; the numpy filter and the compiled filter step
must agree there."""
from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from uavtrack.estimation.eif import ExtendedInformationFilter, InformationEstimate
from uavtrack.estimation.eif_graph import eif_step_function, eif_step_parameters
from uavtrack.estimation.geometry import wrap_angle
from uavtrack.estimation.innovations import MeasurementStatus
from uavtrack.estimation.sensors import SensorModel
from uavtrack.estimation.target_model import TargetModel

PI = math.pi
EDGES = (PI, -PI, np.nextafter(PI, 0.0), np.nextafter(PI, 4.0), np.nextafter(-PI, 0.0),
         np.nextafter(-PI, -4.0), 0.0, -0.0, 5e-324, -5e-324, 1e-300, -1e-300, 2 * PI, -2 * PI,
         np.nextafter(2 * PI, 0.0), 3 * PI, -3 * PI, 1e6, -1e6)
BOUNDARY = settings(max_examples=200, deadline=None, derandomize=True, database=None)
ANGLES = st.sampled_from(EDGES) | st.floats(min_value=-1e6, max_value=1e6, allow_nan=False)


@BOUNDARY
@given(ANGLES)
def test_the_wrap_lands_in_minus_pi_pi_and_differs_from_its_argument_by_whole_turns(a):
    w = float(wrap_angle(a))
    assert -PI <= w <= PI
    turns = (a - w) / (2 * PI)
    # the modulo is exact; a + pi and the final - pi round once each: a few ulps of max(|a|, pi)
    assert abs(turns - round(turns)) * 2 * PI <= 4 * np.spacing(max(abs(a), PI)), (a, w)


@pytest.mark.parametrize("a, expected", [
    (PI, -PI), (-PI, -PI), (3 * PI, -PI), (-3 * PI, -PI),
    (np.nextafter(PI, 0.0), -PI),                   # pi + a rounds to 2 pi: the start of the next turn
    (np.nextafter(PI, 4.0), -PI),
    (np.nextafter(-PI, 0.0), np.nextafter(-PI, 0.0)),
    (0.0, 0.0), (-0.0, 0.0), (2 * PI, 0.0), (-2 * PI, 0.0),
    (0.5, 0.5), (-0.5, -0.5), (PI - 1e-9, PI - 1e-9), (-PI + 1e-9, -PI + 1e-9),
])
def test_the_wrap_at_and_next_to_odd_multiples_of_pi(a, expected):
    """[-pi, pi): +-pi and every odd multiple go to -pi, and so does the float just below pi (the
    sum pi + a rounds up to 2 pi); a wrap that subtracts pi inside the modulo returns +pi there."""
    w = wrap_angle(a)
    assert w == expected and math.copysign(1.0, w) == math.copysign(1.0, expected), (a, float(w))
    assert np.array_equal(wrap_angle(np.array([a, a])), [expected, expected])


@pytest.mark.xfail(strict=True, reason="the float one ulp below -pi wraps to +pi: a + pi is -ulp(pi), whose "
                                       "modulo 2 pi rounds to 2 pi; the documented range is [-pi, pi)")
def test_the_float_just_below_minus_pi_wraps_inside_the_documented_range():
    assert -PI <= wrap_angle(np.nextafter(-PI, -4.0)) < PI


@pytest.mark.xfail(strict=True, reason="on CasADi symbols the wrap is atan2(sin, cos), whose range is (-pi, pi]: "
                                       "+pi where the numpy wrap gives -pi")
def test_the_symbolic_wrap_agrees_with_the_numpy_wrap_at_pi():
    x = ca.SX.sym("a")
    f = ca.Function("wrap", [x], [wrap_angle(x)])
    assert float(f(PI)) == wrap_angle(PI)


@BOUNDARY
@given(st.floats(min_value=-2 * PI, max_value=2 * PI, allow_nan=False))
def test_the_symbolic_wrap_agrees_with_the_numpy_wrap_away_from_the_cut(a):
    w = float(wrap_angle(a))
    if abs(abs(w) - PI) < 1e-12:
        return                                          # the cut: see the test above
    x = ca.SX.sym("a")
    # the numpy wrap rounds a + pi: a few ulps of 2 pi
    assert float(ca.Function("wrap", [x], [wrap_angle(x)])(a)) == pytest.approx(w, abs=4 * np.spacing(2 * PI))


# ------------------------------------------------------------------ the filter at the cut
MODEL = TargetModel(Ts=0.5, q=0.01)
TARGET = np.array([1000.0, 0.0, 2000.0, 0.0])            # at rest: the predicted mean is this mean
UAV = np.array([[1500.0, 2000.0]])                       # due east of the target: predicted bearing pi
BEARINGS = (0.0, -0.0, 5e-324, -5e-324, np.nextafter(0.0, 1.0), -np.spacing(PI), np.spacing(PI), 1e-300,
            PI, -PI, np.nextafter(PI, 0.0), np.nextafter(-PI, 0.0), 3.1, -3.1, 1.0, -1.0)


def _both(z, gate):
    sensors = (SensorModel(),)
    eif = ExtendedInformationFilter(MODEL, sensors, gate_probability=gate)
    f = eif_step_function(sensors, gate is not None)
    par = eif_step_parameters(MODEL, sensors, gate)
    P = np.diag([400.0, 1.0, 400.0, 1.0])
    want, status = eif.update(eif.predict(InformationEstimate.from_moments(TARGET, P)), z, UAV)
    got = [np.array(v).ravel() for v in f(TARGET, P.ravel(), z.ravel(), UAV.ravel(), par)]
    return want, status, got


@BOUNDARY
@given(st.sampled_from(BEARINGS) | st.floats(min_value=-PI, max_value=PI, allow_nan=False), st.booleans())
def test_the_compiled_filter_step_fuses_the_innovation_of_the_numpy_filter_at_the_bearing_cut(bearing, gated):
    """Measured bearings about 0 from a target whose predicted bearing is exactly pi: the innovation
    sits at the wrap's cut (near +-pi), where one ulp of the measurement flips its sign. Both filters
    must take the same side, with the gate on or off."""
    z = np.array([[500.0, bearing]])
    want, status, got = _both(z, 0.9999 if gated else None)
    assert int(got[5][0]) == int(status[0])
    np.testing.assert_allclose(got[0], want.mean, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(got[1], want.y, rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("kind", ["range_bearing", "range", "bearing"])
def test_a_measurement_exactly_on_the_gate_threshold_is_fused_by_both_filters(kind):
    """The gate is d^2 <= threshold, equality included: at gate probability 0 the threshold is 0,
    and a measurement equal to its prediction has d^2 = 0 exactly."""
    sensors = (SensorModel(kind=kind),)
    z = np.full((1, 2), np.nan)
    uav = np.array([[-2000.0, 500.0]])
    z[0, list(sensors[0].columns)] = sensors[0].measure(TARGET[[0, 2]], uav[0])
    eif = ExtendedInformationFilter(MODEL, sensors, gate_probability=0.0)
    P = np.diag([400.0, 1.0, 400.0, 1.0])
    _, status = eif.update(eif.predict(InformationEstimate.from_moments(TARGET, P)), z, uav)
    assert status.tolist() == [MeasurementStatus.USED]
    f = eif_step_function(sensors, True)
    out = f(TARGET, P.ravel(), z.ravel(), uav.ravel(), eif_step_parameters(MODEL, sensors, 0.0))
    assert int(out[5]) == MeasurementStatus.USED
    # a hair away from the prediction (1e-12 relative; an ulp of a bearing is lost in the wrap's + pi):
    # d^2 > 0 = threshold, gated by both
    c = list(sensors[0].columns)[0]
    z[0, c] *= 1.0 + 1e-12
    _, status = eif.update(eif.predict(InformationEstimate.from_moments(TARGET, P)), z, uav)
    out = f(TARGET, P.ravel(), z.ravel(), uav.ravel(), eif_step_parameters(MODEL, sensors, 0.0))
    assert status.tolist() == [MeasurementStatus.GATED] == [int(out[5])]


@pytest.mark.parametrize("offset_ulps", [-1, 0, 1])
def test_the_compiled_plant_wraps_a_measured_bearing_at_pi_as_the_numpy_wrap_does(offset_ulps):
    """A UAV due east of the target (true bearing exactly pi) and a bearing noise of -1, 0 or +1 ulp
    of pi: the compiled plant's measured bearing is the numpy wrap of pi + noise, bit for bit (-pi
    for all three: pi + a rounds to 2 pi for the float just below pi)."""
    from uavtrack.sim.closed_loop.compiled_step import plant_functions

    sensor = SensorModel()
    (_, measure) = plant_functions((sensor,))
    uav = np.array([1500.0, 2000.0, 0.0, 100.0, 0.0])
    noise_rad = offset_ulps * np.spacing(PI)
    par = np.array([sensor.sigma_range, sensor.sigma_bearing, 0.0, 0.0])
    z = np.array(measure(uav, TARGET, [0.0, noise_rad / sensor.sigma_bearing], [1.0], par)).ravel()
    bearing = PI + noise_rad
    assert z[1] == wrap_angle(bearing) == -PI
