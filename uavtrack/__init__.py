"""uavtrack: information-driven trajectory optimization of UAV teams tracking a ship at sea.

The public API, in the order a study uses it::

    import uavtrack

    scenario = uavtrack.load_scenario("examples/two_uavs.toml")
    scenario = scenario.replace({"nmpc.horizon": 12}, controller="fatrop")   # any nested setting
    result = uavtrack.simulate(scenario, duration=100.0, seed=1)             # -> RunResult
    uavtrack.plot_run(result, "figures/")

    plan = uavtrack.plan_campaign(scenario, runs=20, controllers=["fatrop", "lvfg"])
    uavtrack.run_campaign(plan, "campaigns/two_uavs", workers=2)
    uavtrack.write_report("campaigns/two_uavs")

Every error the toolkit raises for a user's mistake is a :class:`UavtrackError` (and also the
built-in that fits: ``ValueError``, ``FileNotFoundError``, ``ImportError``).

Your own planner plugs in with :func:`register_controller` (or an entry point, see
``docs/controllers.md``), your own NMPC solver with :func:`register_backend`. Names are loaded
on first use, so ``import uavtrack`` itself is quick.
"""
from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

# The sub-packages ``uavtrack.core``, ``uavtrack.estimation``, ``uavtrack.ocp`` and ``uavtrack.sim``
# are the top-level folders of the repository. Installed, they sit inside this package; in a
# source checkout, ``uavtrack/core`` and its siblings are symbolic links to those folders, so
# that Python, type checkers and editors resolve ``uavtrack.ocp`` without installing.

_EXPORTS = {
    # scenarios
    "Scenario": "uavtrack.sim.config.scenario", "load_scenario": "uavtrack.sim.config.scenario",
    # errors: every one a UavtrackError
    "UavtrackError": "uavtrack.core.errors", "ConfigError": "uavtrack.core.errors",
    "ScenarioNotFoundError": "uavtrack.core.errors", "MissingDependency": "uavtrack.core.errors",
    "StorageError": "uavtrack.sim.results.io", "ResultsNotFoundError": "uavtrack.sim.results.run_result",
    "CampaignError": "uavtrack.sim.campaign.plan", "CampaignNotFoundError": "uavtrack.sim.campaign.plan", "RunAborted": "uavtrack.sim.closed_loop.watch",
    # flying
    "simulate": "uavtrack.sim.closed_loop.runner", "run_closed_loop": "uavtrack.sim.closed_loop.runner",
    "build_controller": "uavtrack.sim.closed_loop.runner",
    "RunResult": "uavtrack.sim.results.run_result", "ResultsError": "uavtrack.sim.results.run_result",
    # campaigns and reports
    "plan_campaign": "uavtrack.sim.campaign.plan", "run_campaign": "uavtrack.sim.campaign.execute",
    "aggregate_campaign": "uavtrack.sim.report.campaign_report", "write_report": "uavtrack.sim.report.campaign_report",
    # figures
    "plot_run": "uavtrack.sim.report.figures", "figure": "uavtrack.sim.report.figures",
    # extending
    "register_controller": "uavtrack.sim.planners.registry", "known_controllers": "uavtrack.sim.planners.registry",
    "PlannerContext": "uavtrack.sim.planners.registry",
    "Controller": "uavtrack.ocp.protocol", "ControlStats": "uavtrack.ocp.protocol",
    "register_backend": "uavtrack.ocp.backends", "Backend": "uavtrack.ocp.backends",
    "Settings": "uavtrack.core.settings",
}

# Written out, so that type checkers read the public names (a test checks it against _EXPORTS).
__all__ = [
    "Backend", "CampaignError", "CampaignNotFoundError", "ConfigError", "ControlStats", "Controller",
    "MissingDependency", "PlannerContext", "ResultsError", "ResultsNotFoundError", "RunAborted", "RunResult",
    "Scenario", "ScenarioNotFoundError", "Settings", "StorageError", "UavtrackError",
    "aggregate_campaign", "build_controller", "figure", "known_controllers", "load_scenario", "plan_campaign",
    "plot_run", "register_backend", "register_controller", "run_campaign", "run_closed_loop", "simulate",
    "write_report",
    "__version__",
]

if TYPE_CHECKING:   # the names as type checkers and editors see them; at run time they load on first use
    from uavtrack.core.errors import ConfigError, MissingDependency, ScenarioNotFoundError, UavtrackError
    from uavtrack.core.settings import Settings
    from uavtrack.ocp.backends import Backend, register_backend
    from uavtrack.ocp.protocol import Controller, ControlStats
    from uavtrack.sim.campaign.execute import run_campaign
    from uavtrack.sim.campaign.plan import CampaignError, CampaignNotFoundError, plan_campaign
    from uavtrack.sim.closed_loop.runner import build_controller, run_closed_loop, simulate
    from uavtrack.sim.config.scenario import Scenario, load_scenario
    from uavtrack.sim.planners.registry import PlannerContext, known_controllers, register_controller
    from uavtrack.sim.report.campaign_report import aggregate_campaign, write_report
    from uavtrack.sim.report.figures import figure, plot_run
    from uavtrack.sim.closed_loop.watch import RunAborted
    from uavtrack.sim.results.io import StorageError
    from uavtrack.sim.results.run_result import ResultsError, ResultsNotFoundError, RunResult

    __version__: str


def __getattr__(name: str):
    if name == "__version__":   # setuptools-scm's version: of the build if installed, of git in a checkout
        from uavtrack.sim.results.provenance import toolkit_version
        return toolkit_version()["version"]
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'uavtrack' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__():
    return __all__
