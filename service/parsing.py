"""A ``/plan`` body (bytes) → a validated ``PlanRequest``, with bounded error messages.

It runs on an admission worker thread, never on the event loop. JSON is parsed with the
standard library (duplicate keys are refused: which value would win is not defined), then
validated by the strict pydantic models.
"""

from __future__ import annotations

import json
from collections import Counter
from collections.abc import Sequence
from typing import Any

from pydantic import ValidationError

from artemis.service.errors import ApiError, name_list
from artemis.service.schemas import PlanRequest
from artemis.service.settings import MAX_ERROR_ITEMS, MAX_ERROR_NAME_CHARS

JSON_MEDIA_SUFFIX = "+json"


def is_json_media_type(content_type: str | None) -> bool:
    """Missing, ``application/json`` or ``*/*+json`` (parameters such as charset ignored)."""
    if not content_type:
        return True
    media = content_type.split(";", 1)[0].strip().lower()
    return media == "application/json" or media.endswith(JSON_MEDIA_SUFFIX)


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


def parse_plan_request(body: bytes) -> PlanRequest:
    """Parse and validate; raises 400/422 ``ApiError`` whose message names the field."""
    data = parse_json(body)
    try:
        return PlanRequest.model_validate(data)
    except ValidationError as exc:
        errors = exc.errors(include_url=False, include_input=False, include_context=False)
        raise ApiError(422, "validation_error", validation_message(errors)) from None
