"""Descriptions stored with a run list every declared setting: derived from the declaration,
so a setting added to NMPCSettings cannot be left out of meta.json."""
from __future__ import annotations

from uavtrack.ocp.problem import NMPCSettings
from uavtrack.sim.closed_loop.runner import build_controller


def test_the_nmpc_description_holds_every_declared_setting(two_uavs):
    controller = build_controller(two_uavs.replace({"nmpc.horizon": 3}), "ipopt")
    described = controller.describe()["nmpc"]
    assert set(described) == set(NMPCSettings.model_fields) - {"options"}
    assert described["horizon"] == 3
