"""Shared fixtures: the repository's paths and the example scenarios, loaded once per session."""
from __future__ import annotations

from pathlib import Path

import pytest

from uavtrack.sim.config.scenario import Scenario, load_scenario

REPO = Path(__file__).resolve().parents[1]
EXAMPLES = REPO / "examples"


@pytest.fixture(scope="session")
def examples() -> Path:
    """The examples directory (scenarios of the paper, the plug-in package)."""
    return EXAMPLES


@pytest.fixture(scope="session")
def two_uavs() -> Scenario:
    """The paper's 2-UAV scenario (examples/two_uavs.toml)."""
    return load_scenario(EXAMPLES / "two_uavs.toml")


@pytest.fixture(scope="session")
def five_uavs() -> Scenario:
    """The paper's 5-UAV scenario (examples/five_uavs.toml)."""
    return load_scenario(EXAMPLES / "five_uavs.toml")
