"""What a JSON schema says a value's type is, with constraints and annotations left out, so
that the SDK's models and the server's OpenAPI components can be compared type for type.

Two spellings of one type compare equal: a fixed-length array (``minItems`` = ``maxItems`` =
n, or ``prefixItems``) is an n-tuple; an object whose named properties all have one type and
no others is a mapping to that type (the server names the bundle's camera keys, the SDK takes
any); ``anyOf`` entries that only annotate (``contentMediaType``) are not types; ``const`` is
an enum of one.
"""

from __future__ import annotations

import json
from typing import Any

TypeOf = Any  # a hashable description: "integer", ("list", ...), ("union", (...)), ...
SCALARS = ("string", "number", "integer", "boolean", "null")


def _is_type(schema: dict[str, Any]) -> bool:
    return any(key in schema for key in ("type", "$ref", "enum", "const", "anyOf", "oneOf"))


def _union(kinds: list[TypeOf]) -> TypeOf:
    unique = sorted(set(kinds), key=repr)
    return unique[0] if len(unique) == 1 else ("union", tuple(unique))


def _array(schema: dict[str, Any]) -> TypeOf:
    if "prefixItems" in schema:
        return ("tuple", tuple(type_of(item) for item in schema["prefixItems"]))
    items = type_of(schema.get("items", {}))
    size = schema.get("minItems")
    if size is not None and size == schema.get("maxItems"):
        return ("tuple", (items,) * size)
    return ("list", items)


def _object(schema: dict[str, Any]) -> TypeOf:
    extra = schema.get("additionalProperties")
    if isinstance(extra, dict):
        return ("dict", type_of(extra))
    properties = schema.get("properties", {})
    values = {type_of(value) for value in properties.values()}
    if extra is False and len(values) == 1:
        return ("dict", values.pop())
    return ("object", tuple(sorted((k, type_of(v)) for k, v in properties.items())))


def type_of(schema: dict[str, Any]) -> TypeOf:
    """The type ``schema`` describes (``$ref`` by the referenced component's name)."""
    if "$ref" in schema:
        return ("ref", schema["$ref"].rsplit("/", 1)[-1])
    if "const" in schema:
        return ("enum", (json.dumps(schema["const"]),))
    if "enum" in schema:
        return ("enum", tuple(sorted(json.dumps(v) for v in schema["enum"])))
    options = [o for o in schema.get("anyOf", schema.get("oneOf", [])) if _is_type(o)]
    if options:
        return _union([type_of(option) for option in options])
    kind = schema.get("type")
    if isinstance(kind, list):
        return _union([type_of({**schema, "type": k}) for k in kind])
    if kind == "array":
        return _array(schema)
    if kind == "object":
        return _object(schema)
    if kind in SCALARS:
        return kind
    return "any"


def property_types(schema: dict[str, Any]) -> dict[str, TypeOf]:
    """Each property's type of an object schema."""
    return {name: type_of(value) for name, value in schema.get("properties", {}).items()}
