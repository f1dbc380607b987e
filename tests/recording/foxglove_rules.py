"""Foxglove's (and Lichtblick's) JSON-schema reader, rule for rule, in Python.

The reader is `parseJsonSchema` in Foxglove's message-definition code (the same file in
Lichtblick's fork). It walks a channel's schema and throws on the first field outside its
subset, and the app then drops the whole channel ("Error in topic ..."). This port keeps its
checks in its order and returns the same kind of message, so a test can name the field.
"""

from __future__ import annotations

from typing import Any


class Rejected(Exception):
    """The reader would throw on this schema; the message is the field and why."""


def check_schema(root: dict[str, Any], type_name: str = "root") -> dict[str, list[tuple[str, str]]]:
    """Walk `root` as the reader does; returns {type name: [(field, definition type), ...]}.

    Raises:
        Rejected: where the reader throws.
    """
    datatypes: dict[str, list[tuple[str, str]]] = {}

    def walk(schema: Any, name: str, key_path: list[str]) -> None:
        if not isinstance(schema, dict) or schema.get("type") != "object":
            got = schema.get("type") if isinstance(schema, dict) else schema
            raise Rejected(f'Expected "type": "object" for schema {name}, got {got!r}')
        props = schema.get("properties")
        if not isinstance(props, dict):  # Object.entries(undefined) throws a TypeError
            raise Rejected(f"{'.'.join(key_path) or name}: object without properties")
        fields: list[tuple[str, str]] = []
        for field, fs in props.items():
            where = ".".join([*key_path, field])
            if not isinstance(fs, dict):
                raise Rejected(f"Unsupported type for {where}: not a schema object")
            if isinstance(fs.get("oneOf"), list):
                alts = fs["oneOf"]
                if all(isinstance(a, dict) and isinstance(a.get("const"), int | float)
                       and not isinstance(a.get("const"), bool) for a in alts):
                    fields.append((field, "uint32"))
                    continue
                raise Rejected(f"Unsupported type for {where}: oneOf alternatives must have number values")
            t = fs.get("type")
            if t == "boolean":
                fields.append((field, "bool"))
            elif t == "string":
                enc = fs.get("contentEncoding")
                if enc is None:
                    fields.append((field, "string"))
                elif enc == "base64":
                    fields.append((field, "uint8[]"))
                else:
                    raise Rejected(f"Unsupported contentEncoding {enc!r} in {where}")
            elif t in ("number", "integer"):
                fields.append((field, "float64"))
            elif t == "object":
                walk(fs, f"{name}.{field}", [*key_path, field])
                fields.append((field, f"{name}.{field}"))
            elif t == "array":
                item = fs.get("items")
                it = item.get("type") if isinstance(item, dict) else None
                if it == "boolean":
                    fields.append((field, "bool[]"))
                elif it == "string":
                    if item.get("contentEncoding") is not None:  # type: ignore[union-attr]
                        raise Rejected(f"Unsupported contentEncoding {item['contentEncoding']!r} "  # type: ignore[index]
                                       f"for array item {where}")
                    fields.append((field, "string[]"))
                elif it in ("number", "integer"):
                    fields.append((field, "float64[]"))
                elif it == "object":
                    walk(item, f"{name}.{field}", [*key_path, field])
                    fields.append((field, f"{name}.{field}[]"))
                else:
                    raise Rejected(f"Unsupported type {it!r} for array item {where}")
            else:
                raise Rejected(f"Unsupported type {t!r} for {where}")
        datatypes[name] = fields
    walk(root, type_name, [])
    return datatypes
