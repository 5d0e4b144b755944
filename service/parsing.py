"""A ``/plan`` body (bytes) → a validated request, with bounded error messages.

Two encodings: a JSON body (``application/json``: base64 cameras and LiDAR) becomes a
``PlanRequest``; a binary body (``application/octet-stream`` with the
``Inference-Header-Content-Length`` header: a JSON header, then the raw camera files and
points, :class:`~artemis.service.schemas.PlanBinaryHeader`) becomes a
:class:`BinaryPlanRequest` whose parts are bytes. The binary form skips base64 on both sides
and the JSON encoding of megabytes of text: it is what a latency-bound client sends.

It runs on an admission worker thread, never on the event loop. JSON is parsed with the
standard library (duplicate keys are refused: which value would win is not defined), then
validated by the strict pydantic models.
"""

from __future__ import annotations

import json
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from pydantic import BaseModel, ValidationError

from artemis.service.errors import ApiError, name_list
from artemis.service.schemas import EgoIn, OptionsIn, PlanBinaryHeader, PlanRequest
from artemis.service.settings import MAX_ERROR_ITEMS, MAX_ERROR_NAME_CHARS

JSON_MEDIA_SUFFIX = "+json"
BINARY_MEDIA_TYPE = "application/octet-stream"
HEADER_LENGTH = "Inference-Header-Content-Length"
MAX_LENGTH_DIGITS = 20  # a byte count, not a number to parse at any length


@dataclass(frozen=True)
class RawLidar:
    points: bytes
    num_fields: int


@dataclass(frozen=True)
class BinaryPlanRequest:
    """A validated binary ``/plan`` body: the header's fields with each part's raw bytes."""

    ego: EgoIn
    cameras: dict[str, bytes]
    lidar: RawLidar
    options: OptionsIn


def media_type(content_type: str | None) -> str:
    """The media type of a Content-Type header, lower case, without parameters."""
    return (content_type or "").split(";", 1)[0].strip().lower()


def is_json_media_type(content_type: str | None) -> bool:
    """Missing, ``application/json`` or ``*/*+json`` (parameters such as charset ignored)."""
    if not content_type:
        return True
    media = media_type(content_type)
    return media == "application/json" or media.endswith(JSON_MEDIA_SUFFIX)


def is_binary_media_type(content_type: str | None) -> bool:
    """``application/octet-stream``: the binary body (see the module docstring)."""
    return media_type(content_type) == BINARY_MEDIA_TYPE


def _no_duplicates(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    result = dict(pairs)
    if len(result) != len(pairs):
        counts = Counter(key for key, _ in pairs)
        duplicated = [key for key, count in counts.items() if count > 1]
        raise ValueError(f"duplicate key(s) {name_list(duplicated)} in one object")
    return result


def parse_json(body: bytes) -> Any:
    """The body as JSON; 400 ``invalid_json`` for malformed, duplicated or too deep input."""
    try:
        return json.loads(body, object_pairs_hook=_no_duplicates)
    except RecursionError:
        raise ApiError(400, "invalid_json", "body: JSON nested too deeply") from None
    except UnicodeDecodeError:
        raise ApiError(400, "invalid_json", "body: not UTF-8/16/32 text") from None
    except ValueError as exc:  # JSONDecodeError, duplicate keys, integers beyond 4300 digits
        raise ApiError(400, "invalid_json", f"body: invalid JSON ({exc})") from None


def _location(loc: Sequence[Any]) -> str:
    parts = [str(p) for p in loc if p != "body"]
    parts = [p if len(p) <= MAX_ERROR_NAME_CHARS else p[:MAX_ERROR_NAME_CHARS] + "…" for p in parts]
    return ".".join(parts) or "body"


def validation_message(errors: Sequence[dict[str, Any]]) -> str:
    """``field: problem`` for the first few errors, then how many more there are."""
    parts = [f"{_location(e.get('loc', ()))}: {e.get('msg', 'invalid')}" for e in errors]
    message = "; ".join(parts[:MAX_ERROR_ITEMS])
    if len(parts) > MAX_ERROR_ITEMS:
        message += f"; and {len(parts) - MAX_ERROR_ITEMS} more error(s)"
    return message


def validated(model: type[BaseModel], data: Any) -> Any:
    """``data`` validated by ``model``; 422 ``validation_error`` naming the fields."""
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        errors = exc.errors(include_url=False, include_input=False, include_context=False)
        raise ApiError(422, "validation_error", validation_message(errors)) from None


def parse_plan_request(body: bytes) -> PlanRequest:
    """Parse and validate; raises 400/422 ``ApiError`` whose message names the field."""
    return validated(PlanRequest, parse_json(body))


def _invalid_binary(message: str) -> ApiError:
    return ApiError(400, "invalid_binary_body", f"body: {message}")


def header_length(value: str | None, body_size: int) -> int:
    """The ``Inference-Header-Content-Length`` value: the JSON header's size in bytes."""
    if value is None:
        raise _invalid_binary(
            f"an {BINARY_MEDIA_TYPE} body needs the {HEADER_LENGTH} header (the size of its "
            "JSON header in bytes)"
        )
    text = value.strip()
    if not text.isdigit() or len(text) > MAX_LENGTH_DIGITS:
        raise _invalid_binary(f"{HEADER_LENGTH} must be a byte count, got {value[:40]!r}")
    length = int(text)
    if not 0 < length <= body_size:
        raise _invalid_binary(
            f"{HEADER_LENGTH} is {length}, outside 1..{body_size} (the body's size)"
        )
    return length


def parse_binary_plan_request(body: bytes, length_header: str | None) -> BinaryPlanRequest:
    """Parse and validate a binary body (see the module docstring); 400 for a body that is
    not framed as its header says, 422 for a header that breaks the schema."""
    length = header_length(length_header, len(body))
    header: PlanBinaryHeader = validated(PlanBinaryHeader, parse_json(body[:length]))
    sizes = [(f"cameras.{name}", part.binary_data_size) for name, part in header.cameras.items()]
    sizes.append(("lidar", header.lidar.binary_data_size))
    announced, present = sum(size for _, size in sizes), len(body) - length
    if announced != present:
        raise _invalid_binary(
            f"the binary section holds {present} bytes, but the header's binary_data_size "
            f"values add up to {announced}"
        )
    parts, offset = {}, length
    for field, size in sizes:
        parts[field] = body[offset : offset + size]
        offset += size
    return BinaryPlanRequest(
        ego=header.ego,
        cameras={name: parts[f"cameras.{name}"] for name in header.cameras},
        lidar=RawLidar(points=parts["lidar"], num_fields=header.lidar.num_fields),
        options=header.options,
    )
