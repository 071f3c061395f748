"""The physics a scenario flies: vehicle, target-motion and sensor models (:mod:`.base`).

Built-ins: :mod:`.vehicles` (the paper's unicycle with lags in 2-D and 3-D, a double
integrator for multirotors), :mod:`.targets` (constant velocity, coordinated turn) and
:mod:`.sensors` (range-bearing, range, bearing, slant range/azimuth/elevation, a camera).
:mod:`.loading` finds a model by name, entry point or ``"package.module:Class"``;
:mod:`.checks` holds the tests a model's author runs.
"""
