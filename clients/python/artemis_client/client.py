"""``ArtemisClient`` (sync) and ``AsyncArtemisClient`` over one shared core."""

from __future__ import annotations

import asyncio
import time
from typing import Any

import httpx

from artemis_client._core import (
    ClientSettings,
    Retries,
    RetryPolicy,
    check_response,
    not_ready,
)
from artemis_client.binary import binary_plan_body
from artemis_client.builders import PlanRequestBuilder
from artemis_client.errors import ArtemisError
from artemis_client.models import ExpertsResponse, HealthResponse, PlanRequest, PlanResponse

PlanInput = PlanRequest | PlanRequestBuilder | dict[str, Any]


UNSUPPORTED_MEDIA_TYPE = 415


def _built(request: PlanInput) -> PlanRequest | dict[str, Any]:
    return request.build() if isinstance(request, PlanRequestBuilder) else request


def _plan_body(request: PlanRequest | dict[str, Any], binary: bool) -> dict[str, Any]:
    """httpx arguments of ``POST /plan``: the binary body for a built request where
    ``binary``, JSON otherwise (a plain dict is always sent as the JSON it is)."""
    if isinstance(request, PlanRequest):
        if binary:
            body, headers = binary_plan_body(request)
            return {"content": body, "headers": headers}
        return {"json": request.model_dump(mode="json")}
    return {"json": dict(request)}


def _binary_refused(error: ArtemisError, binary: bool) -> bool:
    """A server from before the binary body answers it 415: send JSON from then on."""
    return binary and error.status == UNSUPPORTED_MEDIA_TYPE


class _Base:
    def __init__(
        self,
        base_url: str,
        *,
        api_key: str | None = None,
        connect_timeout_s: float = 5.0,
        timeout_s: float = 60.0,
        retry: RetryPolicy | None = None,
        binary: bool = True,
    ) -> None:
        """``binary``: send ``plan`` requests as the binary body (raw camera files and
        points after a JSON header) instead of JSON with base64 (see ``binary.py``); a server
        that answers it 415 (one from before the binary body) gets JSON from then on."""
        self.settings = ClientSettings(
            base_url=base_url.rstrip("/"),
            api_key=api_key,
            connect_timeout_s=connect_timeout_s,
            timeout_s=timeout_s,
            retry=retry or RetryPolicy(),
        )
        self.binary = binary


class ArtemisClient(_Base):
    """Blocking client. Use as a context manager or call ``close()``."""

    def __init__(self, base_url: str, **kwargs: Any) -> None:
        super().__init__(base_url, **kwargs)
        s = self.settings
        self._http = httpx.Client(base_url=s.base_url, timeout=s.timeout(), headers=s.headers())

    def __enter__(self) -> ArtemisClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self._http.close()

    def _request(self, method: str, path: str, **kwargs: Any) -> Any:
        retries = Retries(self.settings.retry)
        while True:
            try:
                return check_response(self._http.request(method, path, **kwargs))
            except (httpx.HTTPError, ArtemisError) as exc:
                failure = exc
            time.sleep(retries.wait_after(failure))

    def plan(self, request: PlanInput) -> PlanResponse:
        request = _built(request)
        try:
            body = self._request("POST", "/plan", **_plan_body(request, self.binary))
        except ArtemisError as error:
            if not _binary_refused(error, self.binary and isinstance(request, PlanRequest)):
                raise
            self.binary = False
            body = self._request("POST", "/plan", **_plan_body(request, False))
        return PlanResponse.model_validate(body)

    def experts(self) -> ExpertsResponse:
        return ExpertsResponse.model_validate(self._request("GET", "/experts"))

    def model(self) -> dict[str, Any]:
        return self._request("GET", "/model")

    def health(self) -> HealthResponse:
        return HealthResponse.model_validate(self._request("GET", "/healthz"))

    def ready(self, wait: float = 0.0, poll_s: float = 0.2) -> bool:
        """Whether ``/readyz`` answers 200; with ``wait`` > 0, poll until ready or raise:
        :class:`ConnectionFailedError` naming the URL where nothing answered at all,
        :class:`TimeoutError` where the service answered but never became ready."""
        deadline = time.monotonic() + wait
        while True:
            try:
                check_response(self._http.get("/readyz"))
                return True
            except (ArtemisError, httpx.HTTPError) as exc:
                if time.monotonic() >= deadline:
                    if wait > 0:
                        raise not_ready(exc, wait) from None
                    return False
            time.sleep(poll_s)


class AsyncArtemisClient(_Base):
    """Asyncio client with the same methods as ``ArtemisClient``, awaited."""

    def __init__(self, base_url: str, **kwargs: Any) -> None:
        super().__init__(base_url, **kwargs)
        s = self.settings
        self._http = httpx.AsyncClient(
            base_url=s.base_url, timeout=s.timeout(), headers=s.headers()
        )

    async def __aenter__(self) -> AsyncArtemisClient:
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    async def close(self) -> None:
        await self._http.aclose()

    async def _request(self, method: str, path: str, **kwargs: Any) -> Any:
        retries = Retries(self.settings.retry)
        while True:
            try:
                return check_response(await self._http.request(method, path, **kwargs))
            except (httpx.HTTPError, ArtemisError) as exc:
                failure = exc
            await asyncio.sleep(retries.wait_after(failure))

    async def plan(self, request: PlanInput) -> PlanResponse:
        request = _built(request)
        try:
            body = await self._request("POST", "/plan", **_plan_body(request, self.binary))
        except ArtemisError as error:
            if not _binary_refused(error, self.binary and isinstance(request, PlanRequest)):
                raise
            self.binary = False
            body = await self._request("POST", "/plan", **_plan_body(request, False))
        return PlanResponse.model_validate(body)

    async def experts(self) -> ExpertsResponse:
        return ExpertsResponse.model_validate(await self._request("GET", "/experts"))

    async def model(self) -> dict[str, Any]:
        return await self._request("GET", "/model")

    async def health(self) -> HealthResponse:
        return HealthResponse.model_validate(await self._request("GET", "/healthz"))

    async def ready(self, wait: float = 0.0, poll_s: float = 0.2) -> bool:
        loop = asyncio.get_running_loop()
        deadline = loop.time() + wait
        while True:
            try:
                check_response(await self._http.get("/readyz"))
                return True
            except (ArtemisError, httpx.HTTPError) as exc:
                if loop.time() >= deadline:
                    if wait > 0:
                        raise not_ready(exc, wait) from None
                    return False
            await asyncio.sleep(poll_s)
