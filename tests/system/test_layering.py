"""The package's imports point downward only: problem -> backends -> controller -> closed loop -> campaign -> report -> CLI."""
from __future__ import annotations

import ast
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]

# From the bottom up; a module may import only from its own layer or the layers before it.
LAYERS = [
    "core",                                   # errors, declared settings
    "estimation",                             # models, filters, metrics, geometry
    "ocp.problem",                            # UAV model, problem description, prediction, planner protocol
    "ocp.backends",                           # solver backends
    "ocp.controller",                         # the NMPC controller, reference optimum
    "sim.planners",                           # registry, cruise, NMPC family, LVFG
    "sim.config",                             # scenario tables and loader
    "sim.results",                            # result schema and storage
    "sim.closed_loop",                        # plant, runner
    "sim.campaign",                           # campaigns on Dask
    "sim.report",                             # figures and reports
    "sim.cli",                                # the command line
    "uavtrack",                               # the public API
]
_OCP_CONTROLLER = {"nmpc_controller", "reference"}


def layer_of_file(path: Path) -> str:
    parts = path.relative_to(REPO).with_suffix("").parts
    if parts[0] == "sim":
        return "sim." + parts[1] if len(parts) > 2 else "sim.planners"
    if parts[0] == "ocp":
        if len(parts) > 2 and parts[1] == "backends" or parts[1:] == ("backends", "__init__"):
            return "ocp.backends"
        return "ocp.controller" if parts[-1] in _OCP_CONTROLLER else "ocp.problem"
    return parts[0]


def layer_of_module(name: str) -> str | None:
    parts = name.split(".")
    if parts[0] != "uavtrack" or len(parts) < 2:
        return None
    sub = parts[1:]
    if sub[0] == "sim":
        return "sim." + sub[1] if len(sub) > 1 else "sim.planners"
    if sub[0] == "ocp":
        if len(sub) > 1 and sub[1] == "backends":
            return "ocp.backends"
        return "ocp.controller" if len(sub) > 1 and sub[1] in _OCP_CONTROLLER else "ocp.problem"
    return sub[0]


def imports(path: Path) -> list[str]:
    out = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.append(node.module)
        elif isinstance(node, ast.Import):
            out.extend(a.name for a in node.names)
    return out


def test_every_import_points_down_the_layers():
    rank = {name: i for i, name in enumerate(LAYERS)}
    upward = []
    for top in ("core", "estimation", "ocp", "sim", "uavtrack"):
        for path in sorted((REPO / top).rglob("*.py")):
            own = layer_of_file(path)
            for module in imports(path):
                target = layer_of_module(module)
                if target is not None and rank[target] > rank[own]:
                    upward.append(f"{path.relative_to(REPO)} ({own}) imports {module} ({target})")
    assert not upward, "imports that point up:\n" + "\n".join(upward)


def test_the_package_installs_one_import_name():
    import tomllib
    config = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]
    assert {p.split(".")[0] for p in config["packages"]} == {"uavtrack"}
    assert all(p.startswith("uavtrack") for p in config["package-dir"])
