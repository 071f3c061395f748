"""The paper's scenarios written with the built-in models fly the same truth, draw for draw, and
the model filter agrees with the paper's EIF to round-off."""
from __future__ import annotations

import numpy as np
import pytest

from uavtrack.core.errors import ConfigError
from uavtrack.sim.closed_loop.model_loop import run_model_loop
from uavtrack.sim.closed_loop.runner import simulate
from uavtrack.sim.config.model_scenario import paper_scenario_as_models


def test_the_paper_scenario_as_models_flies_the_same_truth_and_estimate(two_uavs):
    """With the paper's sensor the model loop makes the paper plant's draws in its order (a
    range-only or bearing-only sensor draws one number per UAV there, two in the paper's plant)."""
    paper = two_uavs.replace(controller="cruise")
    a = simulate(paper, seed=7, duration=60.0).arrays
    b = run_model_loop(paper_scenario_as_models(paper), seed=7, duration=60.0).arrays
    assert np.array_equal(a["uav_state"], b["uav_state"])              # the same plant, bit for bit
    assert np.array_equal(a["target_state"], b["target_state"])        # the same target draws
    assert np.array_equal(a["measurement"], b["measurement"], equal_nan=True)
    assert np.array_equal(a["measurement_status"], b["measurement_status"])
    np.testing.assert_allclose(b["target_estimate"], a["target_estimate"], rtol=1e-11, atol=1e-7)
    np.testing.assert_allclose(b["target_covariance"], a["target_covariance"], rtol=1e-7, atol=1e-12)
    np.testing.assert_allclose(b["entropy"], a["entropy"], rtol=0, atol=1e-8)


def test_a_paper_scenario_with_faults_has_no_model_form(two_uavs):
    faulty = two_uavs.replace({"fault": [{"kind": "dropout", "uavs": [1], "start": 1.0, "end": 2.0}]})
    with pytest.raises(ConfigError, match=r"\[\[fault\]\] tables has no model form"):
        paper_scenario_as_models(faulty)
