"""The transport-independent core shared by the sync and async clients.

It builds requests, maps responses to typed results or typed errors, and decides retries:
exponential backoff with full jitter on connection errors, 429 and 503, honouring
``Retry-After`` (never waiting longer than ``max_backoff_s``). Both clients' request loops
only send and sleep; :class:`Retries` does the rest.
"""

from __future__ import annotations

import random
from dataclasses import dataclass, field
from typing import Any

import httpx

from artemis_client.errors import (
    ArtemisError,
    ConnectionFailedError,
    OverloadedError,
    TimeoutError,
    error_for_status,
)

RETRY_STATUSES = frozenset({429, 503})


@dataclass
class RetryPolicy:
    max_retries: int = 3
    backoff_base_s: float = 0.2
    max_backoff_s: float = 10.0
    jitter: bool = True
    rng: random.Random = field(default_factory=random.Random, repr=False)

    def delay(self, attempt: int, error: ArtemisError) -> float:
        """Seconds to wait before retry number ``attempt`` (0-based) after ``error``."""
        if error.retry_after is not None:
            return min(max(error.retry_after, 0.0), self.max_backoff_s)
        ceiling = min(self.backoff_base_s * (2**attempt), self.max_backoff_s)
        return self.rng.uniform(0.0, ceiling) if self.jitter else ceiling

    def should_retry(self, attempt: int, error: ArtemisError) -> bool:
        if attempt >= self.max_retries:
            return False
        return isinstance(error, ConnectionFailedError | OverloadedError) and not isinstance(
            error, TimeoutError
        )


@dataclass
class Retries:
    """One call's retries under ``policy``: it counts the attempts and, after a failed one,
    gives the wait before the next, or raises the typed error where the policy gives up."""

    policy: RetryPolicy
    attempt: int = 0

    def wait_after(self, failure: httpx.HTTPError | ArtemisError) -> float:
        error = transport_error(failure) if isinstance(failure, httpx.HTTPError) else failure
        if not self.policy.should_retry(self.attempt, error):
            raise error
        delay = self.policy.delay(self.attempt, error)
        self.attempt += 1
        return delay


@dataclass
class ClientSettings:
    base_url: str
    api_key: str | None = None
    connect_timeout_s: float = 5.0
    timeout_s: float = 60.0
    retry: RetryPolicy = field(default_factory=RetryPolicy)

    def timeout(self) -> httpx.Timeout:
        return httpx.Timeout(self.timeout_s, connect=self.connect_timeout_s)

    def headers(self) -> dict[str, str]:
        headers = {"Accept": "application/json", "User-Agent": "artemis-client/0.1"}
        if self.api_key:
            headers["Authorization"] = f"Bearer {self.api_key}"
        return headers


def parse_retry_after(value: str | None) -> float | None:
    if value is None:
        return None
    try:
        return float(value)
    except ValueError:
        return None


def check_response(response: httpx.Response) -> Any:
    """The decoded JSON body of a 2xx answer, else the typed error carrying the envelope."""
    if response.is_success:
        return response.json()
    request_id = response.headers.get("x-request-id")
    code, message = f"http_{response.status_code}", response.reason_phrase or "error"
    try:
        envelope = response.json().get("error", {})
        code = envelope.get("code", code)
        message = envelope.get("message", message)
        request_id = envelope.get("request_id") or request_id
    except (ValueError, AttributeError):
        pass
    raise error_for_status(response.status_code)(
        message,
        status=response.status_code,
        code=code,
        request_id=request_id,
        retry_after=parse_retry_after(response.headers.get("retry-after")),
    )


def not_ready(last: Exception, wait_s: float) -> ArtemisError:
    """Why ``ready(wait=...)`` gave up: nothing listening at the URL, or a service that
    answered but never became ready."""
    if isinstance(last, httpx.TransportError) and not isinstance(last, httpx.TimeoutException):
        return transport_error(last)
    return TimeoutError(f"service not ready after {wait_s:.1f} s (last answer: {last})")


def transport_error(exc: httpx.HTTPError) -> ArtemisError:
    """The typed error of a transport failure, naming the URL it tried."""
    try:
        url = str(exc.request.url)
    except RuntimeError:  # an httpx error raised without its request
        url = "its URL"
    if isinstance(exc, httpx.TimeoutException):
        return TimeoutError(f"timed out calling {url}: {exc}")
    return ConnectionFailedError(
        f"cannot reach the service at {url}: {exc} (is `artemis serve` running there?)"
    )
