"""The SDK's retry policy, offline: the sync and async clients retry the same failures, wait
the same (exponential backoff with jitter, ``Retry-After`` capped at ``max_backoff_s``), count
the same attempts and give up with the same typed error."""

from __future__ import annotations

import asyncio
import random
from collections.abc import Callable

import httpx
import pytest

from artemis_client import client as client_module
from artemis_client._core import RetryPolicy
from artemis_client.client import ArtemisClient, AsyncArtemisClient
from artemis_client.errors import (
    ArtemisError,
    ConnectionFailedError,
    InternalServerError,
    OverloadedError,
    TimeoutError,
)

URL = "http://artemis.test"
Step = Callable[[httpx.Request], httpx.Response]


def refused(request: httpx.Request) -> httpx.Response:
    raise httpx.ConnectError("connection refused", request=request)


def timed_out(request: httpx.Request) -> httpx.Response:
    raise httpx.ReadTimeout("read timed out", request=request)


def status(code: int, retry_after: str | None = None) -> Step:
    headers = {"retry-after": retry_after} if retry_after is not None else {}
    body = {"error": {"code": f"c{code}", "message": f"m{code}", "request_id": "r"}}
    return lambda request: httpx.Response(code, json=body, headers=headers)


def served(request: httpx.Request) -> httpx.Response:
    return httpx.Response(200, json={"name": "ok"})


def run(steps: list[Step], policy: RetryPolicy, sync: bool, monkeypatch) -> tuple[object, list]:
    """What ``model()`` gives over the scripted answers, the waits and the requests sent."""
    script, sent, waits = iter(steps), [], []

    def handler(request: httpx.Request) -> httpx.Response:
        sent.append(request.url.path)
        return next(script)(request)

    async def async_sleep(seconds: float) -> None:
        waits.append(seconds)

    monkeypatch.setattr(client_module.time, "sleep", waits.append)
    monkeypatch.setattr(client_module.asyncio, "sleep", async_sleep)
    transport = httpx.MockTransport(handler)
    try:
        if sync:
            with ArtemisClient(URL, retry=policy) as client:
                client._http.close()
                client._http = httpx.Client(base_url=URL, transport=transport)
                outcome: object = client.model()
        else:

            async def call() -> object:
                async with AsyncArtemisClient(URL, retry=policy) as client:
                    await client._http.aclose()
                    client._http = httpx.AsyncClient(base_url=URL, transport=transport)
                    return await client.model()

            outcome = asyncio.run(call())
    except ArtemisError as error:
        outcome = error
    return outcome, [len(sent), *waits]


def both(steps: list[Step], monkeypatch, **policy: object) -> tuple[object, list]:
    """The sync and the async client's outcome and waits, checked to be the same."""
    sync = run(steps, RetryPolicy(rng=random.Random(7), **policy), True, monkeypatch)
    async_ = run(steps, RetryPolicy(rng=random.Random(7), **policy), False, monkeypatch)
    assert type(sync[0]) is type(async_[0]) and sync[1] == async_[1]
    assert str(sync[0]) == str(async_[0])
    return sync


FLAKY = [refused, status(503, "0.5"), status(429), served]


def test_retries_connection_errors_and_overload_with_backoff_and_retry_after(
    monkeypatch,
) -> None:
    outcome, (sent, *waits) = both(FLAKY, monkeypatch, jitter=False)
    assert outcome == {"name": "ok"} and sent == 4
    assert waits == [0.2, 0.5, 0.8]  # 0.2·2⁰, Retry-After, 0.2·2²


def test_gives_up_after_max_retries_with_the_last_error(monkeypatch) -> None:
    outcome, (sent, *waits) = both(FLAKY, monkeypatch, jitter=False, max_retries=2)
    assert isinstance(outcome, OverloadedError) and outcome.status == 429 and sent == 3
    assert waits == [0.2, 0.5]
    outcome, (sent, *waits) = both([refused], monkeypatch, max_retries=0)
    assert isinstance(outcome, ConnectionFailedError) and sent == 1 and waits == []


def test_jitter_draws_below_the_ceiling_and_waits_are_capped(monkeypatch) -> None:
    steps = [refused, refused, status(503, "90"), status(503, "-3"), served]
    outcome, (sent, *waits) = both(steps, monkeypatch, max_retries=4, max_backoff_s=10.0)
    assert outcome == {"name": "ok"} and sent == 5
    rng = random.Random(7)
    assert waits == [rng.uniform(0.0, 0.2), rng.uniform(0.0, 0.4), 10.0, 0.0]


@pytest.mark.parametrize(
    ("step", "error"),
    [(timed_out, TimeoutError), (status(500), InternalServerError), (status(422), ArtemisError)],
)
def test_timeouts_and_other_errors_are_not_retried(monkeypatch, step: Step, error: type) -> None:
    outcome, (sent, *waits) = both([step, served], monkeypatch)
    assert isinstance(outcome, error) and sent == 1 and waits == []
