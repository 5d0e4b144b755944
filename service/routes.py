"""The native HTTP routes, one module-level router; each reads the :class:`.state.ServiceState`
from ``request.app.state`` (as vLLM's OpenAI server does). The Open Inference Protocol's
``/v2`` routes are :mod:`.oip_routes`.

``POST /plan`` takes a JSON body or the binary one (``service/parsing.py``) and decides in
this order, the cheap checks first: ready, Content-Type (415), admission (503, from the
headers alone), the body within ``read_timeout_s`` (408, 413); then, on an admission worker
thread and never on the event loop: JSON (400), the strict schema (422), decoding (422),
planning and the JSON answer (:mod:`.request_flow`). A client that disconnects while its
request waits is not planned.

Each route declares the error statuses its handler answers (``responses``); the OpenAPI
document adds those of the middleware (``service/openapi.py``).
"""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Request
from fastapi.responses import PlainTextResponse, Response
from pydantic import BaseModel

from artemis.core.manifest import Manifest
from artemis.service.errors import ApiError
from artemis.service.parsing import (
    BINARY_MEDIA_TYPE,
    HEADER_LENGTH,
    is_binary_media_type,
    is_json_media_type,
)
from artemis.service.request_flow import not_ready, run_admitted
from artemis.service.schemas import ErrorResponse, HealthResponse, PlanResponse
from artemis.service.state import state_of

ERROR_DESCRIPTIONS: dict[int, str] = {
    400: "malformed JSON (invalid_json, duplicate keys), a binary body framed otherwise than "
    "its header says (invalid_binary_body) or HTTP framing (bad_request)",
    401: "missing or wrong bearer token (only with ARTEMIS_API_KEY)",
    404: "no such model: the path names another model or version than the bundle's",
    408: "the body did not arrive within the read timeout (read_timeout)",
    413: "the body exceeds the size limit (body_too_large)",
    415: "Content-Type is neither JSON nor application/octet-stream (unsupported_media_type)",
    422: "the body breaks the schema or its content is unusable (the message names the field)",
    500: "this request failed inside the service (runtime_error, internal)",
    503: "overloaded, shutting_down or not_ready; with Retry-After",
}


def error_responses(
    *statuses: int, model: type[BaseModel] = ErrorResponse
) -> dict[int | str, dict[str, Any]]:
    """OpenAPI ``responses`` for the error statuses a route's handler really answers."""
    return {
        status: {"model": model, "description": ERROR_DESCRIPTIONS[status]} for status in statuses
    }


PLAN_ERRORS = error_responses(400, 408, 415, 422, 500, 503)
router = APIRouter()


def public_manifest(manifest: Manifest, digest: str) -> dict[str, Any]:
    """The manifest without local paths: the checkpoint is reduced to its file name."""
    data = manifest.model_dump(mode="json", by_alias=True)
    checkpoint = data.get("provenance", {}).get("checkpoint")
    if checkpoint:
        data["provenance"]["checkpoint"] = checkpoint.replace("\\", "/").rsplit("/", 1)[-1]
    data["digest"] = digest
    return data


def is_binary_body(request: Request) -> bool:
    """Whether the body is the binary encoding (else JSON); 415 for any other Content-Type."""
    content_type = request.headers.get("content-type")
    binary = is_binary_media_type(content_type)
    if not binary and not is_json_media_type(content_type):
        raise ApiError(
            415,
            "unsupported_media_type",
            f"body: Content-Type {content_type!r}; send application/json, or "
            f"{BINARY_MEDIA_TYPE} with the {HEADER_LENGTH} header (binary body)",
        )
    return binary


@router.get("/healthz", response_model=HealthResponse, tags=["health"])
async def healthz() -> HealthResponse:
    """Liveness: the process answers."""
    return HealthResponse(status="ok")


@router.get(
    "/readyz", response_model=HealthResponse, responses=error_responses(503), tags=["health"]
)
async def readyz(request: Request) -> Any:
    """Readiness: the bundle is loaded and warmed up."""
    state = state_of(request)
    if not state.ready.is_set():
        return not_ready(request, state)
    return HealthResponse(status="ready")


@router.post("/plan", response_model=PlanResponse, responses=PLAN_ERRORS, tags=["planner"])
async def plan(request: Request) -> Response:
    """Plan 8 waypoints from three front cameras, the LiDAR sweep and the ego state."""
    state = state_of(request)
    if not state.ready.is_set():
        return not_ready(request, state)
    binary = is_binary_body(request)
    length = request.headers.get(HEADER_LENGTH)

    def work(body: bytes, request_id: str, admitted_at: float, gone: Any) -> bytes:
        return state.plan_blocking(body, request_id, admitted_at, gone, length, binary)

    content = await run_admitted(request, state, work)
    if isinstance(content, Response):
        return content
    return Response(content, media_type="application/json")


@router.get("/experts", tags=["planner"], responses=error_responses(500, 503))
async def experts(request: Request) -> Any:
    """The expert layout and routing statistics since start."""
    state = state_of(request)
    if state.manifest is None or state.diagnostics is None:
        return not_ready(request, state)
    layout = state.manifest.experts.model_dump(mode="json")
    return {
        "layout": layout,
        "since": state.started_at,
        "routing": state.diagnostics.snapshot(),
    }


@router.get("/model", tags=["planner"], responses=error_responses(500, 503))
async def model(request: Request) -> Any:
    """The manifest's public parts and the serving configuration."""
    state = state_of(request)
    if state.manifest is None:
        return not_ready(request, state)
    serving = {**state.threads, **state.runtime.serving_info()}
    return {**public_manifest(state.manifest, state.digest), "serving": serving}


@router.get(
    "/metrics", tags=["health"], response_class=PlainTextResponse, responses=error_responses(500)
)
async def metrics(request: Request) -> Response:
    """Prometheus exposition."""
    service_metrics = state_of(request).metrics
    return Response(service_metrics.render(), media_type=service_metrics.content_type)
