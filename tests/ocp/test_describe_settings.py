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


def _fields_changed(model):
    """One copy of ``model`` per declared field, with that field moved inside its allowed range."""
    for name, value in model.to_table().items():
        if isinstance(value, bool):
            new = not value
        elif isinstance(value, (int, float)):
            new = value * 1.01 + 0.01 if isinstance(value, float) else value + 1
        elif name == "kind":
            new = "range" if value != "range" else "bearing"
        else:
            continue
        try:
            yield name, model.replace(**{name: new})
        except Exception:       # a move outside the field's range: try the other way
            yield name, model.replace(**{name: value * 0.99 if isinstance(value, float) else value - 1})


def test_every_declared_uav_and_sensor_field_enters_the_compiled_code_key(two_uavs):
    """The cache key of generated code comes from the declarations: no hand-written field list can
    forget a setting (a stale library would load)."""
    from uavtrack.ocp.backends.casadi.codegen import plain_settings

    uav, sensor = two_uavs.uav_params[0], two_uavs.sensors[0]
    for model in (uav, sensor):
        base = plain_settings(model)
        changed = list(_fields_changed(model))
        assert {n for n, _ in changed} == set(type(model).model_fields)   # every field was moved
        for name, other in changed:
            assert plain_settings(other) != base, f"{type(model).__name__}.{name} is not in the key"
