"""The documented types of the solver options, and a check that refuses anything else.

A solver option of the wrong type is never converted: ``"ipopt.max_iter" = 5.5``,
``"ipopt.tol" = true`` or ``"fatrop.max_iter" = "x"`` are refused when the backend is built,
with one line naming the option, the value, and the type the solver documents.

Where the types come from:

* CasADi's own options (those of ``nlpsol`` and of the plugin, e.g. sqpmethod's ``max_iter``):
  ``casadi.nlpsol_option_type``;
* IPOPT's options (``ipopt.*``): the documentation the installed IPOPT prints of itself
  (``print_options_documentation``), read once per process;
* fatrop's options (``fatrop.*``): the four this toolkit passes on (their types in fatrop's
  option registry).

An integer is accepted where a real number is documented (it converts exactly); a bool is
never a number.
"""
from __future__ import annotations

import contextlib
import functools
import io
import os
import re
import tempfile
from numbers import Integral, Real
from typing import Any, Mapping

import casadi as ca

from ....core.errors import ConfigError

FATROP_TYPES = {"max_iter": "integer", "tol": "real", "mu_init": "real", "print_level": "integer"}
"""The fatrop options this toolkit accepts, with the types fatrop's option registry gives them."""

# CasADi's type names -> the kind checked here
_CASADI_KINDS = {"OT_INT": "integer", "OT_DOUBLE": "real", "OT_BOOL": "bool", "OT_STRING": "string",
                 "OT_DICT": "table", "OT_INTVECTOR": "integer list", "OT_DOUBLEVECTOR": "real list",
                 "OT_BOOLVECTOR": "bool list", "OT_STRINGVECTOR": "string list"}
# IPOPT options that work but are not in its printed documentation
_IPOPT_UNDOCUMENTED = {"sb": ("string", ("yes", "no"))}


def _is_kind(value: Any, kind: str) -> bool:
    if kind == "integer":
        return isinstance(value, Integral) and not isinstance(value, bool)
    if kind == "real":
        return isinstance(value, Real) and not isinstance(value, bool)
    if kind == "bool":
        return isinstance(value, bool)
    if kind == "string":
        return isinstance(value, str)
    if kind == "table":
        return isinstance(value, Mapping)
    if kind.endswith(" list"):
        return isinstance(value, (list, tuple)) and all(_is_kind(v, kind[:-5]) for v in value)
    return True          # a type this check does not know (e.g. a function): left to the solver


def _refuse(where: str, name: str, value: Any, kind: str, values: tuple[str, ...] | None = None) -> ConfigError:
    what = {"integer": "an integer", "real": "a real number", "bool": "true or false", "string": "a string",
            "table": "a table"}.get(kind, f"a {kind}")
    if values:
        what = "one of " + ", ".join(f'"{v}"' for v in values)
    return ConfigError(f"{where} {name} = {value!r}: the solver documents this option as {kind}; "
                       f"must be {what} (values are not converted)")


@functools.lru_cache(maxsize=1)
def ipopt_option_types() -> dict[str, tuple[str, tuple[str, ...] | None]]:
    """IPOPT's options as the installed IPOPT documents them: name -> (kind, allowed strings or None).

    kind is ``"integer"``, ``"real"`` or ``"string"``. Obtained by solving a one-variable NLP with
    ``print_options_documentation`` (its output caught in a scratch file); about 0.1 s, once.
    """
    x = ca.SX.sym("x")
    opts: dict[str, Any] = {"ipopt.print_options_documentation": "yes", "ipopt.print_options_mode": "doxygen",
            "ipopt.print_advanced_options": "yes", "ipopt.print_level": 5, "ipopt.sb": "yes",
            "ipopt.max_iter": 0, "print_time": False}
    # IPOPT writes through CasADi, which writes to sys.stdout or to file descriptor 1
    with tempfile.TemporaryFile(mode="w+b") as sink, contextlib.redirect_stdout(io.StringIO()) as py_out:
        saved = os.dup(1)
        try:
            os.dup2(sink.fileno(), 1)
            ca.nlpsol("ipopt_doc", "ipopt", {"x": x, "f": x * x}, opts)(x0=1.0)
        finally:
            from .c_stdio import flush_c_stdio
            flush_c_stdio()
            os.dup2(saved, 1)
            os.close(saved)
        sink.seek(0)
        text = sink.read().decode("utf-8", "replace") + py_out.getvalue()
    out: dict[str, tuple[str, tuple[str, ...] | None]] = dict(_IPOPT_UNDOCUMENTED)
    for block in text.split("\\anchor OPT_")[1:]:
        name = block.split("\n", 1)[0].strip()
        m = re.search(r"this (integer|real|string) option", block)
        if not name or m is None:
            continue
        values = None
        if m.group(1) == "string" and "Possible values:" in block:
            listed = re.findall(r"^ - ([^:\s]+):", block.split("Possible values:", 1)[1], flags=re.M)
            # "*" stands for any string (e.g. file names)
            values = tuple(listed) if listed and "*" not in listed else None
        out[name] = (m.group(1), values)
    return out


def check_option_types(plugin: str, options: Mapping[str, Any], where: str) -> None:
    """Refuse (ConfigError) a CasADi-level or IPOPT option of ``plugin`` whose value is not of
    its documented type. ``options``: the user's table, flat (``"ipopt.tol"``) or nested
    (``ipopt = {tol = 1e-6}``). Unknown names are left to the solver's own refusal."""
    for name, value in options.items():
        if plugin == "ipopt" and (name == "ipopt" and isinstance(value, Mapping)):
            for sub, v in value.items():
                _check_ipopt(f"ipopt.{sub}", sub, v, where)
            continue
        if plugin == "ipopt" and name.startswith("ipopt."):
            _check_ipopt(name, name[len("ipopt."):], value, where)
            continue
        try:
            kind = _CASADI_KINDS.get(ca.nlpsol_option_type(plugin, name))
        except RuntimeError:
            continue
        if kind is not None and not _is_kind(value, kind):
            raise _refuse(where, name, value, kind)


def _check_ipopt(full: str, name: str, value: Any, where: str) -> None:
    documented = ipopt_option_types().get(name)
    if documented is None:
        return
    kind, values = documented
    if not _is_kind(value, kind):
        raise _refuse(where, full, value, kind, values)
    if values is not None and value.lower() not in {v.lower() for v in values}:
        raise _refuse(where, full, value, kind, values)


def check_fatrop_types(options: Mapping[str, Any], where: str) -> None:
    """Refuse a fatrop option (names already checked) whose value is not of its documented type."""
    for name, value in options.items():
        kind = FATROP_TYPES.get(name)
        if kind is not None and not _is_kind(value, kind):
            raise _refuse(where, f"fatrop.{name}", value, kind)


def check_qp_option_types(plugin: str, options: Mapping[str, Any], where: str) -> None:
    """Refuse (ConfigError) a QP solver option whose value is not of the type ``casadi.conic_option_type``
    documents. Unknown names are left to the solver's own refusal."""
    for name, value in options.items():
        try:
            kind = _CASADI_KINDS.get(ca.conic_option_type(plugin, name))
        except RuntimeError:
            continue
        if kind is not None and not _is_kind(value, kind):
            raise _refuse(where, name, value, kind)
