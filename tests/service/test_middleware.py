"""The ASGI middleware on a small real FastAPI app: body limit, API key, request ids."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
from fastapi import FastAPI, Request
from fastapi.testclient import TestClient

from artemis.service.metrics import ServiceMetrics
from artemis.service.middleware import (
    ApiKeyMiddleware,
    BodyLimitMiddleware,
    RequestContextMiddleware,
)

LIMIT = 1000


@pytest.fixture(scope="module")
def client() -> Iterator[TestClient]:
    app = FastAPI()

    @app.post("/plan")
    async def echo(request: Request) -> dict[str, int]:
        return {"bytes": len(await request.body())}

    @app.get("/healthz")
    async def health() -> dict[str, str]:
        return {"status": "ok"}

    from artemis.service.handlers import install_handlers

    install_handlers(app)
    metrics = ServiceMetrics()
    app.add_middleware(ApiKeyMiddleware, api_key="s3cret", protected=["/plan"])
    app.add_middleware(BodyLimitMiddleware, max_body_bytes=LIMIT)
    app.add_middleware(RequestContextMiddleware, metrics=metrics)
    app.state.metrics = metrics
    with TestClient(app) as test_client:
        yield test_client


AUTH = {"Authorization": "Bearer s3cret"}


def test_content_length_over_limit_is_413(client: TestClient) -> None:
    response = client.post("/plan", content=b"x" * (LIMIT + 1), headers=AUTH)
    assert response.status_code == 413
    error = response.json()["error"]
    assert error["code"] == "body_too_large" and str(LIMIT) in error["message"]
    assert error["request_id"] == response.headers["x-request-id"]


def test_streamed_body_over_limit_is_413(client: TestClient) -> None:
    def chunks() -> Iterator[bytes]:
        for _ in range(20):
            yield b"y" * 100

    response = client.post("/plan", content=chunks(), headers=AUTH)
    assert response.status_code == 413 and response.json()["error"]["code"] == "body_too_large"
    small = client.post("/plan", content=iter([b"z" * 10]), headers=AUTH)
    assert small.status_code == 200 and small.json() == {"bytes": 10}


def test_api_key(client: TestClient) -> None:
    assert client.post("/plan", content=b"{}").status_code == 401
    wrong = client.post("/plan", content=b"{}", headers={"Authorization": "Bearer nope"})
    assert wrong.status_code == 401 and wrong.json()["error"]["code"] == "unauthorized"
    assert wrong.headers["www-authenticate"] == "Bearer"
    assert client.post("/plan", content=b"{}", headers=AUTH).status_code == 200
    assert client.get("/healthz").status_code == 200


def test_request_id_echoed_or_generated(client: TestClient) -> None:
    echoed = client.get("/healthz", headers={"X-Request-ID": "abc-123"})
    assert echoed.headers["x-request-id"] == "abc-123"
    generated = client.get("/healthz", headers={"X-Request-ID": "bad id with spaces"})
    assert len(generated.headers["x-request-id"]) == 32
    text = client.app.state.metrics.render().decode()
    assert 'artemis_http_requests_total{method="GET",route="/healthz",status="200"}' in text
