"""Time-to-accuracy statistics at their edges: a run that reaches the accuracy exactly, percentiles
that fall between a run that got there and one that never did, and which entries of P are used."""
from __future__ import annotations

import numpy as np

from uavtrack.sim.report.time_to_accuracy import position_sigma, spread, time_to_accuracy


def test_sigma_p_is_the_root_of_the_two_position_variances_not_of_a_velocity_variance():
    P = np.diag([9.0, 100.0, 16.0, 400.0])[None]
    assert position_sigma(P).tolist() == [5.0]


def test_an_accuracy_reached_exactly_counts_as_reached():
    t = np.array([0.0, 1.0, 2.0])
    sigma = np.array([12.0, 10.0, 9.0])
    assert time_to_accuracy(t, sigma, 10.0) == 1.0
    assert time_to_accuracy(t, sigma, np.nextafter(10.0, 0.0)) == 2.0


def test_a_percentile_between_a_reached_run_and_a_run_that_never_got_there_is_none():
    s = spread([10.0, None, None])           # sorted: 10, never, never
    # p05 and p25 sit at positions 0.1 and 0.5, between 10 and "never": unknown
    assert s["p05"] is None and s["p25"] is None and s["median"] is None and s["min"] == 10.0 and s["max"] is None
    s = spread([10.0, 20.0, None, None, None])
    assert s["p25"] == 20.0                  # position 1: the second run, reached
    assert s["median"] is None               # position 2: a run that never got there
    assert s["runs"] == 5 and s["runs_reached"] == 2
