"""Typed errors mirroring the service's error envelope ``{"error": {code, message, request_id}}``."""

from __future__ import annotations

import builtins


class ArtemisError(Exception):
    """Any failure talking to the service; carries the HTTP status and the request id."""

    def __init__(
        self,
        message: str,
        *,
        status: int | None = None,
        code: str | None = None,
        request_id: str | None = None,
        retry_after: float | None = None,
    ) -> None:
        super().__init__(message)
        self.message = message
        self.status = status
        self.code = code
        self.request_id = request_id
        self.retry_after = retry_after

    def __str__(self) -> str:
        parts = [self.message]
        if self.status is not None:
            parts.append(f"status={self.status}")
        if self.code:
            parts.append(f"code={self.code}")
        if self.request_id:
            parts.append(f"request_id={self.request_id}")
        return " ".join(parts)


class BadRequestError(ArtemisError):
    """400/422: the request was malformed; the message names the field."""


class AuthenticationError(ArtemisError):
    """401: missing or wrong API key."""


class PayloadTooLargeError(ArtemisError):
    """413: the body exceeds the service's limit."""


class OverloadedError(ArtemisError):
    """429/503: the service shed the request; ``retry_after`` says when to come back."""


class InternalServerError(ArtemisError):
    """500 and other 5xx: the service failed on this request."""


class ConnectionFailedError(ArtemisError):
    """The service could not be reached."""


class TimeoutError(ArtemisError, builtins.TimeoutError):
    """The connect or total timeout expired."""


def error_for_status(status: int) -> type[ArtemisError]:
    if status in (400, 404, 405, 422):
        return BadRequestError
    if status in (401, 403):
        return AuthenticationError
    if status == 413:
        return PayloadTooLargeError
    if status in (429, 503):
        return OverloadedError
    if status >= 500:
        return InternalServerError
    return ArtemisError
