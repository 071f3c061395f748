"""One Earth for the 3-D sensor: slant range, elevation and the radar horizon from one geometry.

The sea is a sphere of the effective radius ``R_e = k R`` (``R`` = 6371 km, the mean Earth radius;
``k`` the refraction factor, 4/3 for the standard atmosphere: refraction bends a radar ray down,
and a ray that is straight over a sphere of radius ``k R`` has the same angles and lengths as the
bent one over the real Earth). Plane coordinates ``(x, y)`` are distances along the sea surface
(an azimuthal-equidistant map around the target, enough for the tens to hundreds of km here).

A UAV at height ``h`` (m) above the sea and a target on the surface at ground (arc) distance
``rho`` (m) subtend the angle ``theta = rho / R_e`` at the Earth's centre. In the UAV's vertical
plane through the target, the line of sight runs ``a`` forward and drops ``b``::

    a = R_e sin(theta)                               (m, along the UAV's local horizontal)
    b = h + R_e (1 - cos theta) = h + 2 R_e sin^2(theta / 2)   (m, below it)
    slant range  s = sqrt(a^2 + b^2)
    elevation    atan2(-b, a)                        (rad, <= 0: the depression at the UAV)

and their derivatives with respect to the ground distance, which the Jacobians need::

    ds / drho  = (R_e + h) sin(theta) / s                  (the cosine of the grazing angle at the target)
    del / drho = (h cos(theta) - 2 R_e sin^2(theta / 2)) / s^2

``b - h`` is the textbook drop ``rho^2 / (2 k R)`` to second order (589 m at 100 km). The flat
Earth is the limit ``R_e -> infinity``: ``a = rho``, ``b = h``, ``ds/drho = rho / s``,
``del/drho = h / s^2``; passing ``radius = None`` selects it (kept as an option, for comparison).

The horizon of the same sphere: a ray from height ``h`` grazes the surface at the ground distance
``R_e atan(sqrt(h (2 R_e + h)) / R_e)`` (about ``sqrt(2 R_e h)``, 4.12 km per sqrt(m) for k = 4/3);
a target of height ``h_t`` is seen up to the sum of the two grazing distances. Every function works
on numpy values and CasADi symbols (:mod:`estimation.mathns`); the geometry is written once here.
"""
from __future__ import annotations

import math

from .mathns import namespace

EARTH_RADIUS_M = 6_371_000.0
"""m, the mean Earth radius R."""

STANDARD_REFRACTION = 4.0 / 3.0
"""The refraction factor k of the standard atmosphere (the 4/3-Earth model)."""

RHO_FLOOR = 1e-9
"""m, the ground distance below which the per-metre gains are evaluated at the floor (finite)."""

EARTHS = ("curved", "flat")
"""The geometries a 3-D sensor can use: ``curved`` (a sphere of radius k R) or ``flat``."""


def effective_radius(refraction_k: float = STANDARD_REFRACTION, earth: str = "curved") -> float | None:
    """``k R`` in m for the curved Earth, ``None`` for the flat one; ``k`` must be > 0."""
    if earth not in EARTHS:
        raise ValueError(f"earth = {earth!r}: must be one of {', '.join(EARTHS)}")
    if not (isinstance(refraction_k, (int, float)) and math.isfinite(refraction_k) and refraction_k > 0):
        raise ValueError(f"refraction_k = {refraction_k!r}: must be a finite number > 0 (4/3 for the standard "
                         "atmosphere, 1 for no refraction)")
    return None if earth == "flat" else refraction_k * EARTH_RADIUS_M


def sphere_radius(refraction_k: float = STANDARD_REFRACTION) -> float:
    """``k R`` in m, the radius of the sphere whose horizon bounds what is seen (either Earth)."""
    radius = effective_radius(refraction_k, "curved")
    assert radius is not None
    return radius


def line_of_sight(rho2, h, radius: float | None):
    """``(s, a, b)``: slant range, forward run and drop of the line of sight (m), from the squared
    ground distance ``rho2`` (m^2) and the UAV height ``h`` (m); ``radius`` from :func:`effective_radius`."""
    ns = namespace(rho2, h)
    if radius is None:
        return ns.sqrt(rho2 + h * h), ns.sqrt(rho2), h
    theta = ns.sqrt(rho2) / radius
    half = ns.sin(0.5 * theta)
    a = radius * ns.sin(theta)
    b = h + 2.0 * radius * half * half
    # s^2 = a^2 + b^2 = h^2 + 4 R_e (R_e + h) sin^2(theta / 2), written without the cancellation
    return ns.sqrt(h * h + 4.0 * radius * (radius + h) * half * half), a, b


def slant_range(rho2, h, radius: float | None):
    """Slant range ``s`` (m) to a target on the sea surface."""
    return line_of_sight(rho2, h, radius)[0]


def elevation(rho2, h, radius: float | None):
    """Elevation of the line of sight at the UAV (rad, <= 0 for a target below it): ``atan2(-b, a)``."""
    ns = namespace(rho2, h)
    _, a, b = line_of_sight(rho2, h, radius)
    return ns.atan2(-b, a)


def gains_per_metre(rho2, h, radius: float | None):
    """``((ds/drho) / rho, (del/drho) / rho)`` (1/m and rad/m^2): the Jacobian rows of slant range and
    elevation with respect to the target's ground position are these times ``(dx, dy)``.

    ``rho`` is floored at :data:`RHO_FLOOR` in the divisions, so both stay finite over the target.
    """
    ns = namespace(rho2, h)
    s, _, _ = line_of_sight(rho2, h, radius)
    s2 = s * s
    if radius is None:
        rho = ns.sqrt(ns.fmax(rho2, RHO_FLOOR**2))
        return 1.0 / s, h / (s2 * rho)
    rho = ns.sqrt(ns.fmax(rho2, RHO_FLOOR**2))
    theta = rho / radius
    half = ns.sin(0.5 * theta)
    g_range = (radius + h) * ns.sin(theta) / s
    g_elev = (h * ns.cos(theta) - 2.0 * radius * half * half) / s2
    return g_range / rho, g_elev / rho


def grazing_distance(h, radius: float):
    """m along the surface from below a point at height ``h`` (m; negative counts as 0) to where a ray
    from it grazes the sphere of radius ``radius``."""
    ns = namespace(h)
    hp = ns.fmax(h, 0.0)
    return radius * ns.atan2(ns.sqrt(hp * (2.0 * radius + hp)), radius)
