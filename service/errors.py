"""The one error type of the service and its envelope ``{"error": {code, message, request_id}}``.

``ApiError`` subclasses FastAPI's ``HTTPException`` so that an error raised while FastAPI
reads the body (the streamed body limit) reaches the envelope handler unchanged.
"""

from __future__ import annotations

from fastapi import HTTPException

STATUS_CODES: dict[int, str] = {
    400: "bad_request",
    401: "unauthorized",
    404: "not_found",
    405: "method_not_allowed",
    413: "body_too_large",
    415: "unsupported_media_type",
    422: "validation_error",
    429: "too_many_requests",
    500: "internal",
    503: "unavailable",
}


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


def error_body(code: str, message: str, request_id: str | None) -> dict[str, dict[str, object]]:
    """The envelope every failure answers with."""
    return {"error": {"code": code, "message": message, "request_id": request_id}}


def code_for_status(status_code: int) -> str:
    return STATUS_CODES.get(status_code, "error")
