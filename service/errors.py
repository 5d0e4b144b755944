"""The one error type of the service and its envelopes: ``{"error": {code, message, request_id}}``
on the native routes, the Open Inference Protocol's ``{"error": message}`` under ``/v2``.

``ApiError`` subclasses FastAPI's ``HTTPException`` so that an error raised while the body is
read (the streamed body limit) reaches the envelope handler unchanged. Every message goes
through :func:`bounded`: object reprs are dropped and the length is capped, so an error body
stays small (≤ 4 KB) whatever the input was.
"""

from __future__ import annotations

import re
from collections.abc import Iterable

from fastapi import HTTPException

from artemis.service.settings import MAX_ERROR_MESSAGE_CHARS, MAX_ERROR_NAME_CHARS, MAX_ERROR_NAMES

STATUS_CODES: dict[int, str] = {
    400: "bad_request",
    401: "unauthorized",
    404: "not_found",
    405: "method_not_allowed",
    408: "read_timeout",
    413: "body_too_large",
    415: "unsupported_media_type",
    422: "validation_error",
    500: "internal",
    503: "unavailable",
}
# The Open Inference Protocol's routes (``service/oip_routes.py``): their errors are its form.
OIP_PREFIX = "/v2"
# How a start-up refusal of the bundle begins (``artemis serve`` exits 2 on it).
BAD_BUNDLE = "bad bundle"
OBJECT_REPR = re.compile(r"<[^<>]{0,200}? at 0x[0-9a-fA-F]+>")


class ApiError(HTTPException):
    """An HTTP error with a machine-readable ``code`` and a message naming the bad field."""

    def __init__(
        self,
        status_code: int,
        code: str,
        message: str,
        headers: dict[str, str] | None = None,
    ) -> None:
        super().__init__(status_code=status_code, detail=message, headers=headers)
        self.code = code
        self.message = message


class ClientGone(Exception):
    """The client disconnected before its plan was computed; the work is dropped."""


def bounded(text: str, limit: int = MAX_ERROR_MESSAGE_CHARS) -> str:
    """``text`` without object reprs (``<_io.BytesIO object at 0x…>``), cut to ``limit``."""
    # Lone surrogates (a JSON "\\ud800" in a key) would make the UTF-8 body unencodable.
    text = OBJECT_REPR.sub("<object>", text).encode("utf-8", "backslashreplace").decode("utf-8")
    if len(text) <= limit:
        return text
    suffix = f"… ({len(text) - limit} more characters)"
    return text[: limit - len(suffix)] + suffix


def name_list(names: Iterable[str]) -> str:
    """A few names (each shortened) and how many more: ``['a', 'b'] and 99998 more``."""
    names = list(names)
    shown = [
        name if len(name) <= MAX_ERROR_NAME_CHARS else name[:MAX_ERROR_NAME_CHARS] + "…"
        for name in names[:MAX_ERROR_NAMES]
    ]
    rest = len(names) - len(shown)
    return f"{shown}" + (f" and {rest} more" if rest else "")


def error_body(code: str, message: str, request_id: str | None) -> dict[str, dict[str, object]]:
    """The envelope every failure answers with."""
    return {"error": {"code": code, "message": bounded(message), "request_id": request_id}}


def code_for_status(status_code: int) -> str:
    return STATUS_CODES.get(status_code, "error")


def is_oip_path(path: str) -> bool:
    """Whether ``path`` is an Open Inference Protocol route (``/v2`` and below)."""
    return path == OIP_PREFIX or path.startswith(OIP_PREFIX + "/")


def error_payload(path: str, code: str, message: str, request_id: str | None) -> dict[str, object]:
    """The error body for a request to ``path``: the OIP's ``{"error": message}`` under
    ``/v2`` (the request id stays in the ``X-Request-ID`` header), the envelope elsewhere."""
    if is_oip_path(path):
        return {"error": bounded(message)}
    return error_body(code, message, request_id)
