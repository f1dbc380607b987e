"""Settings tables: a dataclass built from a TOML table (or flags) and validated by pydantic.

The one validation vocabulary of the project's settings (`[mqtt]`, `[mocap]`, `[vsl_node]`, ...):

- the types and per-field limits are the dataclass's annotations, with pydantic's constraints
  (`Annotated[float, Field(gt=0)]`, `Literal[...]`, `AfterValidator`), read by a `TypeAdapter`;
- rules across fields live in the dataclass's `__post_init__` (pydantic runs it too), raising
  `ValueError("key: what is wrong and the fix")`;
- `build(cls, data, where)` turns pydantic's errors into one line that names the key
  (`[mocap].vision_rate_hz: 0.0 must be a positive number`) and the fix.

Beyond pydantic's lax mode: `true`/`false` are not numbers, and one text where a list is
expected is a list of one (an environment variable, a flag).
"""

from __future__ import annotations

import dataclasses
import difflib
import functools
import math
import types
import typing
from typing import Annotated, Any, TypeVar

from pydantic import Field, TypeAdapter, ValidationError

T = TypeVar("T")

# The limits most tables need, by name (annotate a field with them: `timeout_s: Positive = 0.5`).
Positive = Annotated[float, Field(gt=0, allow_inf_nan=False)]
NonNegative = Annotated[float, Field(ge=0, allow_inf_nan=False)]


class TableError(ValueError):
    """A settings table is wrong; the message names the key and how to fix it."""


@functools.cache
def _adapter(cls: type[Any]) -> TypeAdapter[Any]:
    return TypeAdapter(cls)


@functools.cache
def _kinds(cls: type[Any]) -> dict[str, set[type]]:
    """Per field, the plain types its annotation allows (Annotated and Optional unwrapped)."""
    out: dict[str, set[type]] = {}
    for name, tp in typing.get_type_hints(cls).items():
        out[name] = _plain(tp)
    return out


def _plain(tp: Any) -> set[type]:
    if typing.get_origin(tp) is typing.Annotated:
        return _plain(typing.get_args(tp)[0])
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        return set().union(*(_plain(a) for a in typing.get_args(tp)))
    origin = typing.get_origin(tp)
    return {origin if isinstance(origin, type) else tp if isinstance(tp, type) else object}


_WHAT = {
    "float_parsing": "expected a number", "float_type": "expected a number",
    "int_parsing": "expected a whole number", "int_type": "expected a whole number",
    "int_from_float": "expected a whole number",
    "bool_parsing": "expected true or false", "bool_type": "expected true or false",
    "string_type": "expected text", "list_type": "expected a list", "tuple_type": "expected a list",
    "dict_type": "expected a table", "dataclass_type": "expected a table",
}


def _message(err: Any, where: str) -> str:
    loc = "".join(f"[{p}]" if isinstance(p, int) else f".{p}" for p in err["loc"])
    key = f"{where}{loc}" if where else loc.lstrip(".") or "config"
    kind, value, ctx = err["type"], err.get("input"), err.get("ctx") or {}
    if kind in _WHAT:
        return f"{key}: {_WHAT[kind]}, got {value!r}"
    if kind == "value_error":
        text = str(ctx.get("error", err["msg"]))
        if loc:
            return f"{key}: {text}"
        return f"{where}.{text}" if where and text[:1].isidentifier() else f"{where or 'config'}: {text}"
    if kind == "finite_number" or (isinstance(value, float) and not math.isfinite(value)):
        return f"{key}: {value!r} must be a finite number"
    if kind == "greater_than":
        gt = ctx.get("gt")
        return (f"{key}: {value!r} must be a positive number" if gt == 0
                else f"{key}: {value!r} is out of range: must be greater than {gt}")
    if kind == "greater_than_equal":
        return f"{key}: {value!r} is out of range: must be at least {ctx.get('ge')}"
    if kind == "less_than":
        return f"{key}: {value!r} is out of range: must be below {ctx.get('lt')}"
    if kind == "less_than_equal":
        return f"{key}: {value!r} is out of range: must be at most {ctx.get('le')}"
    if kind == "literal_error":
        return f"{key}: {value!r} must be {ctx.get('expected')}"
    if kind in ("too_short", "too_long"):
        return f"{key}: {value!r} {err['msg'].removeprefix('List ').removeprefix('Tuple ')}"
    if kind == "missing":
        return f"{key}: required"
    return f"{key}: {err['msg']} (got {value!r})"


def did_you_mean(unknown: list[str], known: Any, fmt: str = "{}") -> str:
    """`"; did you mean X?"` naming the closest known name of each unknown one (difflib), or ""."""
    hints = []
    for name in unknown:
        close = difflib.get_close_matches(str(name), [str(k) for k in known], n=1, cutoff=0.6)
        if close:
            hints.append(fmt.format(close[0]) if len(unknown) == 1 else
                         f"{fmt.format(close[0])} for {fmt.format(name)}")
    return f"; did you mean {', '.join(hints)}?" if hints else ""


def build(cls: type[T], data: Any, where: str) -> T:
    """The dataclass `cls` from a table, validated; TableError naming `where.key` and the fix.

    Args:
        cls: a dataclass whose annotations carry the constraints.
        data: the table (a dict: TOML, flags, environment).
        where: how the message names the table, e.g. "[mocap]"; "" for top-level keys.
    """
    label = where or "config"
    if not isinstance(data, dict):
        raise TableError(f"{label}: expected a table, got {type(data).__name__}")
    kinds = _kinds(cls)  # type: ignore[arg-type]
    names = {f.name for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = sorted(set(data) - names)
    if unknown:
        raise TableError(f"{label}: unknown key(s) {', '.join(unknown)}; known keys: {', '.join(sorted(names))}"
                         + did_you_mean(unknown, names))
    table = dict(data)
    for key, value in data.items():
        allowed = kinds.get(key, {object})
        if isinstance(value, bool) and bool not in allowed and allowed & {int, float}:
            what = "a whole number" if float not in allowed else "a number"
            raise TableError(f"{where + '.' if where else ''}{key}: expected {what}, got {value!r}")
        if isinstance(value, str) and list in allowed and str not in allowed:
            table[key] = [value]
    try:
        return typing.cast(T, _adapter(cls).validate_python(table))  # type: ignore[arg-type]
    except ValidationError as exc:
        raise TableError(_message(exc.errors()[0], where)) from None


def revalidate(obj: T, where: str, **changes: Any) -> T:
    """`obj` (a dataclass) with `changes`, validated as a table (what `dataclasses.replace`
    does, with the table's checks)."""
    data = {f.name: getattr(obj, f.name) for f in dataclasses.fields(obj)}  # type: ignore[arg-type]
    data.update(changes)
    return build(type(obj), data, where)


__all__ = ["NonNegative", "Positive", "TableError", "build", "revalidate"]
