"""Pure ASGI middleware: request context (id, access log, metrics), body limit and API key.

They are pure ASGI (not ``BaseHTTPMiddleware``) so that the body limit can answer 413 from
``Content-Length`` before any of the body is read, and count streamed bytes otherwise. The
request context also answers a request that uvicorn cancels when the shutdown grace period
ends with the envelope (503 ``shutting_down``), not uvicorn's plain-text 500.
"""

from __future__ import annotations

import asyncio
import hmac
import json
import re
import time
import uuid
from collections.abc import Awaitable, Callable, Collection
from typing import Any

from artemis.service.errors import ApiError, error_payload
from artemis.service.logging import log_access
from artemis.service.metrics import ServiceMetrics

Scope = dict[str, Any]
Message = dict[str, Any]
Receive = Callable[[], Awaitable[Message]]
Send = Callable[[Message], Awaitable[None]]
ASGIApp = Callable[[Scope, Receive, Send], Awaitable[None]]

REQUEST_ID_HEADER = "x-request-id"
REQUEST_ID_PATTERN = re.compile(r"^[A-Za-z0-9._:\-]{1,128}$")
# Logged and counted for a request whose client went away before it was answered (nginx's).
CLIENT_CLOSED_STATUS = 499


def request_id_of(scope: Scope) -> str | None:
    return scope.get("state", {}).get("request_id")


async def send_error(
    send: Send,
    scope: Scope,
    status: int,
    code: str,
    message: str,
    headers: dict[str, str] | None = None,
) -> None:
    """Answer with the error body of the request's route straight from ASGI (the envelope, or
    the OIP's form under ``/v2``)."""
    payload = error_payload(scope.get("path", ""), code, message, request_id_of(scope))
    body = json.dumps(payload).encode()
    raw_headers = [
        (b"content-type", b"application/json"),
        (b"content-length", str(len(body)).encode()),
    ]
    raw_headers += [(k.lower().encode(), v.encode()) for k, v in (headers or {}).items()]
    await send({"type": "http.response.start", "status": status, "headers": raw_headers})
    await send({"type": "http.response.body", "body": body})


def _header(scope: Scope, name: bytes) -> str | None:
    for key, value in scope.get("headers", []):
        if key == name:
            return value.decode("latin-1")
    return None


class RequestContextMiddleware:
    """Gives each request an id (echoing a valid ``X-Request-ID``), logs it and counts it."""

    def __init__(self, app: ASGIApp, metrics: ServiceMetrics, retry_after_s: int = 1) -> None:
        self.app = app
        self.metrics = metrics
        self.retry_after_s = retry_after_s

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        incoming = _header(scope, REQUEST_ID_HEADER.encode())
        request_id = (
            incoming if incoming and REQUEST_ID_PATTERN.match(incoming) else uuid.uuid4().hex
        )
        scope.setdefault("state", {})["request_id"] = request_id
        status: dict[str, int | None] = {"code": None}
        start = time.perf_counter()

        async def send_with_id(message: Message) -> None:
            if message["type"] == "http.response.start":
                status["code"] = message["status"]
                headers = [h for h in message.get("headers", []) if h[0].lower() != b"x-request-id"]
                message = {**message, "headers": [*headers, (b"x-request-id", request_id.encode())]}
            await send(message)

        try:
            await self.app(scope, receive, send_with_id)
        except asyncio.CancelledError:
            # uvicorn cancels the requests still running when the shutdown grace period ends.
            if status["code"] is not None:
                raise
            await send_error(
                send_with_id,
                scope,
                503,
                "shutting_down",
                "the service shut down before this request was answered; retry",
                {"retry-after": str(self.retry_after_s), "connection": "close"},
            )
        finally:
            elapsed = time.perf_counter() - start
            route = scope.get("route")
            route_path = getattr(route, "path", None) or "unmatched"
            code = CLIENT_CLOSED_STATUS if status["code"] is None else status["code"]
            self.metrics.observe_request(route_path, scope["method"], code, elapsed)
            log_access(request_id, scope["method"], scope["path"], code, elapsed * 1000.0)


class BodyTooLarge(ApiError):
    def __init__(self, limit: int, seen: int | None = None) -> None:
        size = f"{seen} bytes or more" if seen is not None else "the declared Content-Length"
        super().__init__(
            413,
            "body_too_large",
            f"request body: {size} exceeds the limit of {limit} bytes",
            headers={"Connection": "close"},
        )


class BodyLimitMiddleware:
    """413 when ``Content-Length`` exceeds the limit, or once streamed bytes pass it."""

    def __init__(self, app: ASGIApp, max_body_bytes: int) -> None:
        self.app = app
        self.limit = max_body_bytes

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        declared = _header(scope, b"content-length")
        if declared is not None:
            if not declared.isdigit():
                await send_error(
                    send,
                    scope,
                    400,
                    "bad_request",
                    "Content-Length is not a number",
                    {"connection": "close"},
                )
                return
            if int(declared) > self.limit:
                error = BodyTooLarge(self.limit)
                await send_error(send, scope, 413, error.code, error.message, error.headers)
                return
        seen = 0

        async def counted_receive() -> Message:
            nonlocal seen
            message = await receive()
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                if seen > self.limit:
                    raise BodyTooLarge(self.limit, seen)
            return message

        await self.app(scope, counted_receive, send)


class ApiKeyMiddleware:
    """With a key configured, ``protected`` paths, and paths that one of ``patterns`` matches
    in full, need ``Authorization: Bearer <key>``."""

    def __init__(
        self,
        app: ASGIApp,
        api_key: str | None,
        protected: Collection[str],
        patterns: Collection[re.Pattern[str]] = (),
    ) -> None:
        self.app = app
        self.key = api_key.encode() if api_key else None
        self.protected = frozenset(protected)
        self.patterns = tuple(patterns)

    def is_protected(self, path: str) -> bool:
        return path in self.protected or any(p.fullmatch(path) for p in self.patterns)

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or self.key is None or not self.is_protected(scope["path"]):
            await self.app(scope, receive, send)
            return
        header = _header(scope, b"authorization") or ""
        scheme, _, token = header.partition(" ")
        if scheme.lower() != "bearer" or not hmac.compare_digest(token.strip().encode(), self.key):
            reason = "missing" if not header else "invalid"
            await send_error(
                send,
                scope,
                401,
                "unauthorized",
                f"Authorization: {reason} bearer token",
                {"www-authenticate": "Bearer"},
            )
            return
        await self.app(scope, receive, send)
