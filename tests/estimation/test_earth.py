"""One Earth: slant range, elevation and their Jacobians on the k R sphere, against the flat Earth at
short range, the textbook drop at 100 km, finite differences, CasADi and the model-layer radar."""
from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest

from uavtrack.estimation.earth import (EARTH_RADIUS_M, effective_radius, elevation, gains_per_metre,
                                       line_of_sight, slant_range)
from uavtrack.estimation.horizon import STANDARD_RADIUS_M, horizon_distance
from uavtrack.estimation.sensors import SensorModel
from uavtrack.estimation.slant_sensor import SlantSensor
from uavtrack.ocp.models import sensors as S

R = STANDARD_RADIUS_M


def test_the_effective_radius_is_k_times_the_earth_and_flat_has_none():
    assert effective_radius() == pytest.approx(4.0 / 3.0 * 6_371_000.0, rel=1e-15)
    assert effective_radius(1.0) == EARTH_RADIUS_M and effective_radius(2.0, "flat") is None


@pytest.mark.parametrize("k", [0.0, -1.0, float("nan"), float("inf")])
def test_a_refraction_factor_that_is_not_positive_and_finite_is_refused_in_one_line(k):
    with pytest.raises(ValueError) as err:
        effective_radius(k)
    assert str(err.value).startswith(f"refraction_k = {k!r}: must be a finite number > 0") and "\n" not in str(err.value)
    with pytest.raises(ValueError, match="refraction_k"):
        SlantSensor(SensorModel(), refraction_k=k)


def test_at_100_km_the_line_of_sight_drops_by_the_textbook_d2_over_2kR():
    """``b - h = R_e (1 - cos theta) = d^2 / (2 k R) (1 - theta^2 / 12 + ...)``: 588.6 m at 100 km."""
    d, h = 100_000.0, 900.0
    _, a, b = line_of_sight(d * d, h, R)
    textbook = d * d / (2.0 * 4.0 / 3.0 * EARTH_RADIUS_M)
    assert textbook == pytest.approx(588.6, abs=0.1)
    assert b - h == pytest.approx(textbook, rel=(d / R) ** 2 / 12.0 * 1.01)
    assert b - h < textbook
    # the depression at the UAV: atan2(h + drop, a), 0.853 deg against 0.516 deg on the flat Earth
    assert -math.degrees(elevation(d * d, h, R)) == pytest.approx(math.degrees(math.atan2(h + textbook, d)), abs=1e-4)
    assert -math.degrees(elevation(d * d, h, None)) == pytest.approx(math.degrees(math.atan2(h, d)), rel=1e-15)
    # the slant range is the straight line to the dropped point
    assert slant_range(d * d, h, R) == pytest.approx(math.hypot(a, b), rel=1e-15)


@pytest.mark.parametrize("h", [50.0, 300.0, 3000.0])
def test_curved_and_flat_agree_to_first_order_at_short_range(h):
    """With theta = rho / R_e small: ``s_c^2 - s_f^2 = h rho^2 / R_e - rho^4 / (12 R_e^2) + ...``, so the
    slant ranges agree to first order in theta; the elevations differ by ``-theta / 2 cos^2(el)`` (the
    drop rho^2 / (2 R_e) seen from rho away); the per-metre gains by ``h / R_e`` and ``rho^2 / (2 R_e h)``."""
    for rho in (100.0, 1000.0, 5000.0):
        theta = rho / R
        s_flat, s_curved = slant_range(rho**2, h, None), slant_range(rho**2, h, R)
        assert s_curved - s_flat == pytest.approx((h * rho**2 / R - rho**4 / (12 * R**2)) / (2.0 * s_flat),
                                                  rel=1e-3)
        assert abs(s_curved - s_flat) / s_flat < theta * (h + rho) / s_flat
        el_flat, el_curved = elevation(rho**2, h, None), elevation(rho**2, h, R)
        assert el_curved - el_flat == pytest.approx(-0.5 * theta * math.cos(el_flat) ** 2, rel=1e-3)
        g_flat, g_curved = np.array(gains_per_metre(rho**2, h, None)), np.array(gains_per_metre(rho**2, h, R))
        np.testing.assert_allclose(g_curved, g_flat, rtol=2.0 * (theta + h / R + rho * theta / h))


@pytest.mark.parametrize("earth", ["curved", "flat"])
def test_the_per_metre_gains_are_the_derivatives_of_slant_range_and_elevation(earth):
    radius = effective_radius(earth=earth)
    rng = np.random.default_rng(3)
    for _ in range(30):
        rho, h = rng.uniform(50.0, 1.5e5), rng.uniform(0.0, 6000.0)
        eps = 1e-4 * rho
        fd_s = (slant_range((rho + eps) ** 2, h, radius) - slant_range((rho - eps) ** 2, h, radius)) / (2 * eps)
        fd_e = (elevation((rho + eps) ** 2, h, radius) - elevation((rho - eps) ** 2, h, radius)) / (2 * eps)
        g_s, g_e = gains_per_metre(rho**2, h, radius)
        assert g_s * rho == pytest.approx(fd_s, rel=1e-7)
        scale = (h + rho * rho / R) / (rho * rho + h * h)        # the size of either term of del/drho
        assert g_e * rho == pytest.approx(fd_e, rel=1e-6, abs=1e-7 * scale)


@pytest.mark.parametrize("earth", ["curved", "flat"])
def test_numpy_and_casadi_evaluate_the_same_geometry(earth):
    radius = effective_radius(earth=earth)
    r2, h = ca.SX.sym("r2"), ca.SX.sym("h")
    f = ca.Function("f", [r2, h], [slant_range(r2, h, radius), elevation(r2, h, radius),
                                   *gains_per_metre(r2, h, radius), horizon_distance(h)])
    for rho, hh in ((1.0e3, 300.0), (1.0e5, 900.0), (1.13e5, 3000.0)):
        got = [float(v) for v in f(rho**2, hh)]
        want = [slant_range(rho**2, hh, radius), elevation(rho**2, hh, radius),
                *gains_per_metre(rho**2, hh, radius), horizon_distance(hh)]
        np.testing.assert_allclose(got, want, rtol=1e-14)


@pytest.mark.parametrize("earth", ["curved", "flat"])
@pytest.mark.parametrize("elev", [False, True])
def test_the_model_layer_radar_measures_what_the_3d_sensor_measures(earth, elev):
    radar = S.SlantRadar(elevation=elev, sigma_elevation_deg=0.3, earth=earth)
    sensor = SlantSensor(SensorModel(), elevation=elev, earth=earth)
    rng = np.random.default_rng(5)
    for _ in range(10):
        t, u, h = rng.normal(0, 5e4, 2), rng.normal(0, 5e4, 2), rng.uniform(100, 5000)
        np.testing.assert_allclose(radar.measure(t, np.array([u[0], u[1], h, 0.3])),
                                   sensor.measure(t, np.array([u[0], u[1], h])), rtol=1e-15)
        d = np.hypot(*(t - u))
        assert bool(radar.valid(t, np.array([u[0], u[1], h, 0.0]))) == bool(sensor.visible(t, np.array([*u, h])) &
                                                                              (d > 1.0))


def test_the_model_layer_radars_jacobian_is_the_3d_sensors():
    """CasADi's derivative of the model-layer measurement equals the hand-written rows of the 3-D sensor."""
    radar, sensor = S.SlantRadar(elevation=True), SlantSensor(SensorModel(), elevation=True)
    p, pose = ca.SX.sym("p", 2), ca.SX.sym("pose", 4)
    jac = ca.Function("j", [p, pose], [ca.jacobian(radar.measure(p, pose), p)])
    for t0, u0 in (([8e4, 8e4], [0.0, 0.0, 3000.0]), ([-1e3, 5e2], [2e2, 1e2, 400.0])):
        rows = np.array(sensor.jacobian_rows(t0[0], t0[1], u0[0], u0[1], u0[2]), dtype=float)
        np.testing.assert_allclose(np.asarray(jac(t0, u0 + [0.0])), rows, rtol=1e-10)
