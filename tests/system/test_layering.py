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
_OCP_CONTROLLER = {"nmpc_controller", "reference", "model_nmpc"}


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


def package_of_file(path: Path) -> list[str]:
    """The dotted package a module of the checkout belongs to, as a list (``["uavtrack", "ocp"]``)."""
    parts = list(path.relative_to(REPO).with_suffix("").parts)
    if parts[0] == "uavtrack":
        parts = parts[1:]
    return ["uavtrack"] + parts[:-1]


def imports(path: Path) -> list[str]:
    """Absolute names of the modules a file imports; relative imports resolved against its package."""
    out = []
    package = package_of_file(path)
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            if node.level == 0:
                if node.module:
                    out.append(node.module)
                continue
            base = package[:len(package) - node.level + 1]
            assert len(base) >= 1, f"{path}: a relative import reaches above the uavtrack package"
            if node.module:
                out.append(".".join(base + node.module.split(".")))
            else:
                out.extend(".".join(base + [a.name]) for a in node.names)
        elif isinstance(node, ast.Import):
            out.extend(a.name for a in node.names)
    return out


def test_relative_imports_resolve_to_files_of_the_checkout():
    """Every relative import inside the package names a module or package folder that exists, so
    that static tools (type checkers, editors) follow it from the checkout without installing."""
    missing = []
    for top in ("core", "estimation", "ocp", "sim"):
        for path in sorted((REPO / top).rglob("*.py")):
            for module in imports(path):
                if not module.startswith("uavtrack."):
                    continue
                target = REPO.joinpath(*module.split(".")[1:])
                if not (target.with_suffix(".py").is_file() or (target / "__init__.py").is_file()):
                    # ``from .. import name`` may name an attribute of a package, not a module
                    parent = target.parent
                    if (parent / "__init__.py").is_file() or parent.with_suffix(".py").is_file():
                        continue
                    missing.append(f"{path.relative_to(REPO)}: {module}")
    assert not missing, "imports that name no file of the checkout:\n" + "\n".join(missing)


def test_the_library_imports_its_own_modules_relatively():
    """Inside core/, estimation/, ocp/ and sim/ no module imports ``uavtrack.*`` absolutely: a
    relative import is what a static tool resolves against the folder the file sits in."""
    absolute = []
    for top in ("core", "estimation", "ocp", "sim"):
        for path in sorted((REPO / top).rglob("*.py")):
            for node in ast.walk(ast.parse(path.read_text())):
                names = ([node.module] if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module
                         else [a.name for a in node.names] if isinstance(node, ast.Import) else [])
                absolute += [f"{path.relative_to(REPO)}: {n}" for n in names if n.split(".")[0] == "uavtrack"]
    assert not absolute, "absolute imports of the package:\n" + "\n".join(absolute)


def test_checkout_links_the_sub_packages_into_uavtrack():
    """``uavtrack/core`` and its siblings are links to the top-level folders (no ``__path__`` trick)."""
    for name in ("core", "estimation", "ocp", "sim", "examples"):
        link = REPO / "uavtrack" / name
        assert link.is_symlink() and link.resolve() == (REPO / name).resolve(), link
    assert "__path__" not in (REPO / "uavtrack" / "__init__.py").read_text()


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


def test_the_import_graph_ties_ocp_estimation_and_sim_together():
    """The picture of the structure has arrows between the three main folders (not rooms apart)."""
    edges = set()
    for top in ("core", "estimation", "ocp", "sim"):
        for path in sorted((REPO / top).rglob("*.py")):
            for module in imports(path):
                parts = module.split(".")
                if parts[0] == "uavtrack" and len(parts) > 1 and parts[1] != top:
                    edges.add((top, parts[1]))
    assert {("ocp", "estimation"), ("sim", "ocp"), ("sim", "estimation"), ("ocp", "core")} <= edges
    assert ("estimation", "sim") not in edges and ("ocp", "sim") not in edges    # and they point down


def _module_of_file(path: Path) -> str:
    parts = list(path.relative_to(REPO).with_suffix("").parts)
    if parts[0] == "uavtrack":
        parts = parts[1:]
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(["uavtrack"] + parts)


def test_no_two_modules_import_each_other():
    """No two-file import cycle, lazy imports inside functions included."""
    graph: dict[str, set[str]] = {}
    for top in ("core", "estimation", "ocp", "sim"):
        for path in sorted((REPO / top).rglob("*.py")):
            graph[_module_of_file(path)] = set(imports(path))
    cycles = sorted(f"{a} <-> {b}" for a, targets in graph.items() for b in targets
                    if a < b and b in graph and a in graph[b])
    assert not cycles, "modules that import each other:\n" + "\n".join(cycles)
