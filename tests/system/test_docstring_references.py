"""Every Sphinx-style cross-reference in the library's docstrings names something that exists.

``:mod:`...```, ``:func:`...```, ``:class:`...```, ``:meth:`...```, ``:attr:`...``` and
``:exc:`...``` are resolved against the module they are written in: a dotted name is tried as
``uavtrack.<name>``, as written, and then as an attribute path starting from the module's own
names. A reference to a module that moved, or to a function that was renamed, fails here.
"""
from __future__ import annotations

import ast
import builtins
import importlib
import re
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
ROLE = re.compile(r":(mod|func|class|meth|attr|exc|data|obj):`~?([A-Za-z_][\w.]*)(?:\(\))?`")


def _library_files() -> list[Path]:
    files = [REPO / "uavtrack" / "__init__.py"]
    for top in ("core", "estimation", "ocp", "sim"):
        files += sorted((REPO / top).rglob("*.py"))
    return files


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(REPO).with_suffix("").parts)
    if parts[0] == "uavtrack":
        parts = parts[1:]
    if parts and parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(["uavtrack"] + parts)


def _docstrings(path: Path) -> list[tuple[str | None, str]]:
    """(enclosing class name or None, docstring) of every docstring in a file."""
    tree = ast.parse(path.read_text())
    out: list[tuple[str | None, str]] = []

    def visit(node, cls):
        if isinstance(node, (ast.Module, ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            doc = ast.get_docstring(node, clean=False)
            if doc:
                out.append((node.name if isinstance(node, ast.ClassDef) else cls, doc))
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.Expr) and isinstance(child.value, ast.Constant) and isinstance(child.value.value, str):
                out.append((cls, child.value.value))   # attribute docstrings below assignments
            visit(child, node.name if isinstance(node, ast.ClassDef) else cls)

    visit(tree, None)
    return out


def _top_level_names() -> dict[str, object]:
    """Classes and functions defined at the top of any library module, by name."""
    names: dict[str, object] = {}
    for path in _library_files():
        module = importlib.import_module(_module_name(path))
        for key, value in vars(module).items():
            if getattr(value, "__module__", None) == module.__name__:
                names.setdefault(key, value)
    return names


_INSTANCE_ATTRIBUTES: set[str] = set()


def _instance_attributes() -> set[str]:
    """Names the library's methods assign as ``self.<name> = ...`` (attributes of instances)."""
    if not _INSTANCE_ATTRIBUTES:
        for path in _library_files():
            _INSTANCE_ATTRIBUTES.update(re.findall(r"self\.([A-Za-z_]\w*)\s*(?::[^=]*)?=(?!=)", path.read_text()))
    return _INSTANCE_ATTRIBUTES


def _resolve_dotted(name: str) -> bool:
    parts = name.split(".")
    for cut in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:cut]))
        except ImportError:
            continue
        try:
            for attr in parts[cut:]:
                obj = getattr(obj, attr)
        except AttributeError:
            continue
        return True
    return False


def _resolve_in(module, name: str) -> bool:
    obj = module
    for attr in name.split("."):
        if not hasattr(obj, attr):
            return False
        obj = getattr(obj, attr)
    return True


def _resolves(module, cls: str | None, role: str, name: str, library: dict[str, object]) -> bool:
    if name.startswith("uavtrack."):
        return _resolve_dotted(name)
    first = name.split(".")[0]
    if _resolve_dotted("uavtrack." + name) or _resolve_in(module, name) or _resolve_in(builtins, name):
        return True
    if cls is not None and _resolve_in(module, f"{cls}.{name}"):
        return True
    if first in library:                      # a class or function of another library module
        return _resolve_in(library[first], name.partition(".")[2]) if "." in name else True
    if "." not in name and role in ("meth", "attr"):   # a member of some library class
        return (any(isinstance(obj, type) and hasattr(obj, name) for obj in library.values())
                or role == "attr" and name in _instance_attributes())
    return _resolve_dotted(name)


def test_every_docstring_reference_resolves():
    broken = []
    library = _top_level_names()
    for path in _library_files():
        module = importlib.import_module(_module_name(path))
        for cls, doc in _docstrings(path):
            for role, name in ROLE.findall(doc):
                if not _resolves(module, cls, role, name, library):
                    broken.append(f"{path.relative_to(REPO)}: :{role}:`{name}`")
    assert not broken, "docstring references that name nothing:\n" + "\n".join(sorted(set(broken)))


@pytest.mark.parametrize("name, ok", [("uavtrack.estimation.eif", True), ("uavtrack.estimation.nowhere", False),
                                      ("uavtrack.sim.results.run_result.RunResult.save", True),
                                      ("uavtrack.sim.results.RunResult", False)])
def test_the_resolver_tells_a_moved_module_from_a_present_one(name, ok):
    assert _resolve_dotted(name) is ok
