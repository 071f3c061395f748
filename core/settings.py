"""Declared settings: every configuration table is one frozen pydantic model.

A table a user can write (a scenario's ``[fleet]`` or ``[sensor]``, ``[nmpc]``, ``[lvfg]``, a
backend's options) is declared once, as a :class:`Settings` subclass: field names, types,
defaults, bounds and a one-line ``description``. The scenario loader validates with it, the
docs tables are written from it (:func:`markdown_table`), and constructing it in Python checks
the same rules. Values are strict: no silent conversion of ``"5"`` to 5, of ``true`` to 1 or of
5.5 to an integer, and no NaN or infinity.

:func:`problems` turns pydantic's validation errors into this toolkit's one-line messages::

    [uav.1] w_max = -0.35: must be a finite number > 0
    [nmpc] unknown key 'horizn'; allowed keys: horizon, stage_span, ...
"""
from __future__ import annotations

import types
import typing
from typing import Annotated, Any, Iterable, Mapping, Self

from pydantic import AfterValidator, BaseModel, ConfigDict, PlainSerializer, ValidationError
from pydantic_core import PydanticCustomError

from .errors import ConfigError


class Settings(BaseModel):
    """Base of every declared settings table: frozen, unknown keys refused, strict, finite."""

    model_config = ConfigDict(frozen=True, extra="forbid", strict=True, allow_inf_nan=False,
                              validate_default=False, revalidate_instances="never")

    @classmethod
    def from_table(cls, table: Any, where: str = "") -> Self:
        """Validate a table (a dict from TOML or Python); ConfigError listing every problem."""
        try:
            return cls.model_validate(table)
        except ValidationError as err:
            raise ConfigError("\n".join(problems(err, cls, where))) from None

    def to_table(self) -> dict[str, Any]:
        """The settings as plain data (every default filled in; ``None`` values left out, as TOML
        has no null); ``type(s).from_table(s.to_table()) == s``."""
        return _plain(self.model_dump(exclude_none=True))

    def replace(self, **changes: Any) -> Self:
        """A validated copy with some fields changed."""
        return type(self).from_table({**self.to_table(), **changes})


def _plain(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value


# --------------------------------------------------------------- field types
def _vector_of(n: int):
    def check(values: list[float]) -> tuple[float, ...]:
        if len(values) != n:
            raise PydanticCustomError("vector_length", "must be a list of {n} numbers", {"n": n})
        return tuple(values)
    return check


class _Shape:
    """Marks a vector or matrix field with its size (for the docs tables)."""

    def __init__(self, text: str):
        self.text = text


def Vector(n: int):
    """A list of ``n`` finite numbers (m, rad, ... as the field says), stored as a tuple."""
    return Annotated[list[float], AfterValidator(_vector_of(n)), PlainSerializer(list, return_type=list[float]),
                     _Shape(f"list of {n} numbers")]


def _matrix_of(n: int):
    def check(rows: list[list[float]]) -> tuple[tuple[float, ...], ...]:
        if len(rows) != n or any(len(r) != n for r in rows):
            raise PydanticCustomError("matrix_shape", "must be a {n}x{n} list of lists of numbers", {"n": n})
        return tuple(tuple(r) for r in rows)
    return check


def Matrix(n: int):
    """An ``n`` x ``n`` list of lists of finite numbers, stored as nested tuples."""
    return Annotated[list[list[float]], AfterValidator(_matrix_of(n)),
                     PlainSerializer(lambda rows: [list(r) for r in rows], return_type=list[list[float]]),
                     _Shape(f"{n}x{n} list of lists")]


def invalid(field: str, value: Any, text: str) -> PydanticCustomError:
    """The error a model validator raises for a rule between fields, naming the field it blames::

        raise invalid("dv_max", self.dv_max, f"must be < v0 = {self.v0!r}")
    """
    return PydanticCustomError("invalid_field", "{field} = {value}: {text}",
                               {"field": field, "value": repr(value), "text": text})


# ------------------------------------------------------------ error messages
_TYPE_TEXT = {
    "float_type": "must be a number", "int_type": "must be an integer", "bool_type": "must be true or false",
    "string_type": "must be a string", "list_type": "must be a list", "dict_type": "must be a table",
    "model_type": "must be a table", "model_attributes_type": "must be a table",
    "finite_number": "must be a finite number", "int_from_float": "must be an integer",
}
_BOUND_TEXT = {"greater_than": ">", "greater_than_equal": ">=", "less_than": "<", "less_than_equal": "<="}
_BOUND_KEY = {"greater_than": "gt", "greater_than_equal": "ge", "less_than": "lt", "less_than_equal": "le"}


def location(loc: Iterable[Any], prefix: str = "") -> tuple[str, str]:
    """``(where, name)`` of a pydantic error location.

    ``("uav", 0, "sensor", "kind")`` -> ``("[uav.1.sensor]", "kind")``: tables in brackets with
    1-based array indices (as TOML's ``[[uav]]`` are counted), the field after them; an index
    into a list field is written ``position[0]``.
    """
    parts = [p for p in loc if not (isinstance(p, str) and p.startswith("function-"))]
    name, tables = "", list(parts)
    # trailing list indices belong to the field (position[0]); the last string is the field
    suffix = ""
    while tables and isinstance(tables[-1], int):
        suffix = f"[{tables.pop()}]" + suffix
    if tables:
        name = str(tables.pop()) + suffix
    path = []
    for p in tables:
        path.append(str(p + 1) if isinstance(p, int) else str(p))
    where = prefix
    if path:
        where = f"[{prefix.strip('[]') + '.' if prefix else ''}{'.'.join(path)}]"
    return where, name


def _model_at(model: type[BaseModel] | None, loc: Iterable[Any]) -> type[BaseModel] | None:
    """The settings model reached by following ``loc`` from ``model``.

    String parts name fields; integers index lists; a part that is no field but the tag of a
    discriminated union (``"outlier"``) picks that member of the union.
    """
    annotation: Any = model
    for part in loc:
        if isinstance(part, int):
            continue
        current = _first_model(annotation, tag=part)
        if current is not None and part not in current.model_fields and _tagged(annotation, part):
            annotation = current
            continue
        if current is None or part not in current.model_fields:
            return None
        annotation = current.model_fields[part].annotation
    return _first_model(annotation)


def _tagged(annotation: Any, tag: str) -> bool:
    found = _first_model(annotation, tag=tag)
    return found is not None and "kind" in found.model_fields and \
        tag in _literal_choices(found.model_fields["kind"].annotation)


def _field_at(model: type[BaseModel] | None, loc: tuple):
    """The pydantic FieldInfo an error location points at (None if it is not a declared field)."""
    while loc and isinstance(loc[-1], int):
        loc = loc[:-1]
    if not loc:
        return None
    owner = _model_at(model, loc[:-1])
    return owner.model_fields.get(loc[-1]) if owner is not None else None


def _literal_choices(annotation: Any) -> tuple:
    if typing.get_origin(annotation) is typing.Literal:
        return typing.get_args(annotation)
    for arg in typing.get_args(annotation):
        found = _literal_choices(arg)
        if found:
            return found
    return ()


def _first_model(annotation: Any, tag: str | None = None) -> type[BaseModel] | None:
    """The first settings model inside an annotation (the union member whose ``kind`` is ``tag``, if any)."""
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    members = [m for m in (_first_model(arg, tag) for arg in typing.get_args(annotation)) if m is not None]
    if tag is not None:
        for m in members:
            if "kind" in m.model_fields and tag in _literal_choices(m.model_fields["kind"].annotation):
                return m
    return members[0] if members else None


def problems(err: ValidationError, model: type[BaseModel] | None = None, prefix: str = "",
             also_allowed: Iterable[str] = (), tags: Iterable[str] = ()) -> list[str]:
    """One line per error of ``err`` in this toolkit's wording (see the module docstring).

    ``also_allowed``: further keys to name in an "unknown key" line of the top level.
    ``tags``: the tag values of a discriminated union (e.g. a fault's ``kind``), which pydantic
    puts into error locations and which are no table of the file.
    """
    lines = []
    tags = set(tags)
    for e in err.errors(include_url=False):
        kind, value = e["type"], e.get("input")
        full_loc = tuple(e["loc"])
        loc = tuple(p for p in full_loc if p not in tags)
        ctx = e.get("ctx") or {}
        if kind in ("union_tag_invalid", "union_tag_not_found"):
            loc = loc + ("kind",)
        where, name = location(loc, prefix)
        lead = f"{where} " if where else ""
        if kind == "extra_forbidden":
            owner = _model_at(model, full_loc[:-1])
            keys = list(owner.model_fields) if owner is not None else []
            if len(loc) == 1:
                keys += list(also_allowed)
            allowed = ", ".join(keys)
            lines.append(f"{lead}unknown key {name!r}" + (f"; allowed keys: {allowed}" if allowed else ""))
            continue
        field = _field_at(model, full_loc)
        if kind == "invalid_field":
            # the message names its field: the location is the table (minus a field validator's field)
            table_loc = loc[:-1] if field is not None else loc
            table_where = location(table_loc + ("",), prefix)[0]
            lines.append(f"{table_where} {e['msg']}" if table_where else e["msg"])
            continue
        if kind == "missing":
            lines.append(f"{lead}missing required key {name!r}")
            continue
        if kind in _BOUND_TEXT:
            rule = _bounds(field, " and ") if field is not None else ""
            if not rule:
                bound = ctx.get(_BOUND_KEY[kind])
                rule = f"{_BOUND_TEXT[kind]} {bound:g}" if isinstance(bound, (int, float)) else ""
            noun = "an integer" if field is not None and _type_name(field.annotation) == "integer" \
                else "a finite number"
            text = f"must be {noun} {rule}".rstrip()
        elif kind == "finite_number" and field is not None and _bounds(field):
            text = f"must be a finite number {_bounds(field, ' and ')}"
        elif kind == "literal_error":
            choices = _literal_choices(field.annotation) if field is not None else ()
            text = f"unknown; allowed: {', '.join(map(str, choices)) if choices else ctx.get('expected', '')}"
        elif kind == "union_tag_invalid":
            text = f"unknown; allowed: {str(ctx.get('expected_tags', '')).replace(chr(39), '')}"
            value = ctx.get("tag", value)
        elif kind == "union_tag_not_found":
            lines.append(f"{lead}missing required key 'kind'")
            continue
        elif kind in _TYPE_TEXT:
            text = _TYPE_TEXT[kind]
        elif kind == "value_error":
            text = str(ctx.get("error", e["msg"]))
        else:
            text = e["msg"]
        subject = f"{name} = {value!r}: " if name else (f"{value!r}: " if value is not None else "")
        lines.append(f"{lead}{subject}{text}")
    return lines


# ------------------------------------------------------------------- docs
def _type_name(annotation: Any) -> str:
    origin = typing.get_origin(annotation)
    if origin is Annotated:
        base, *meta = typing.get_args(annotation)
        shapes = [m.text for m in meta if isinstance(m, _Shape)]
        return shapes[0] if shapes else _type_name(base)
    if origin is typing.Literal:
        return " \\| ".join(f'`"{a}"`' for a in typing.get_args(annotation))
    if origin in (typing.Union, types.UnionType):
        return " or ".join(_type_name(a) for a in typing.get_args(annotation) if a is not type(None))
    if origin is list:
        (arg,) = typing.get_args(annotation) or (Any,)
        return f"list[{_type_name(arg)}]"
    if origin is dict:
        return "table"
    if isinstance(annotation, type):
        return {"float": "number", "int": "integer", "bool": "true/false", "str": "string"}.get(
            annotation.__name__, annotation.__name__)
    return str(annotation)


def _bounds(field, sep: str = ", ") -> str:
    """The numeric bounds of a field, e.g. ``> 0 and < 180``."""
    out = []
    for m in field.metadata:
        for key, sym in (("gt", ">"), ("ge", ">="), ("lt", "<"), ("le", "<=")):
            v = getattr(m, key, None)
            if v is not None:
                out.append(f"{sym} {v:g}")
    return sep.join(out)


def markdown_table(model: type[BaseModel], extra_rows: Mapping[str, str] | None = None) -> str:
    """A markdown table (key, type, default, allowed, meaning) of a settings model's fields."""
    import json

    rows = ["| key | type | default | allowed | meaning |", "|---|---|---|---|---|"]
    for name, field in model.model_fields.items():
        if field.is_required():
            default = "required"
        else:
            value = field.get_default(call_default_factory=True)
            default = "(none)" if value is None else f"`{json.dumps(_plain(value))}`"
        doc = (field.description or "").replace("|", "\\|")
        shapes = [m.text for m in field.metadata if isinstance(m, _Shape)]
        kind = shapes[0] if shapes else _type_name(field.annotation)
        rows.append(f"| `{name}` | {kind} | {default} | {_bounds(field)} | {doc} |")
    for name, text in (extra_rows or {}).items():
        rows.append(f"| `{name}` | {text} |")
    return "\n".join(rows)
