"""The Open Inference Protocol v2 routes (KServe's and Triton's HTTP clients), beside the
native API: health, server and model metadata, model readiness, and inference.

``POST /v2/models/{name}/infer`` goes the way ``POST /plan`` goes (:mod:`.request_flow`):
ready, model (404), Content-Type (415), admission (503), the body within the read timeout
(408, 413); then on an admission worker thread the protocol's JSON (400), its binary framing
(400), the tensors (422), and ``/plan``'s own validation, decoding and planning; the plan is
answered as tensors (:mod:`.oip`). The API key, the body limit, the metrics and the request
ids are the middleware's, as for every route; errors are ``{"error": message}`` here.
"""

from __future__ import annotations

import importlib.metadata
import re
import threading
from typing import Any

from fastapi import APIRouter, Request
from fastapi.responses import Response

from artemis.service.errors import ApiError
from artemis.service.oip import OipModel, Wanted, missing_model
from artemis.service.oip_schemas import (
    InferResponse,
    LiveResponse,
    ModelMetadata,
    ModelReadyResponse,
    OipError,
    ReadyResponse,
    ServerMetadata,
)
from artemis.service.oip_tensors import Encoded, encode_response, parse_infer_body
from artemis.service.parsing import (
    BINARY_MEDIA_TYPE,
    HEADER_LENGTH,
    is_binary_media_type,
    is_json_media_type,
)
from artemis.service.request_flow import not_ready, run_admitted
from artemis.service.routes import error_responses
from artemis.service.state import ServiceState, state_of

SERVER_NAME = "artemis"
EXTENSIONS = ["binary_tensor_data"]
# The inference routes need the API key, as /plan does.
INFER_PATH = re.compile(r"/v2/models/[^/]+(?:/versions/[^/]+)?/infer")
router = APIRouter(prefix="/v2", tags=["open inference protocol"])


def oip_errors(*statuses: int) -> dict[int | str, dict[str, Any]]:
    return error_responses(*statuses, model=OipError)


def server_version() -> str:
    try:
        return importlib.metadata.version("artemis-planner")
    except importlib.metadata.PackageNotFoundError:
        return "unknown"


def oip_model(state: ServiceState) -> OipModel | None:
    """The served bundle as a protocol model (None before start-up)."""
    if state.manifest is None or state.planner is None:
        return None
    return OipModel(state.manifest, state.planner.feature_config)


def served(request: Request, name: str, version: str | None) -> OipModel:
    """The model the path names: 503 before start-up, 404 for another name or version."""
    state = state_of(request)
    model = oip_model(state)
    if model is None:
        headers = {"Retry-After": str(state.settings.retry_after_s)}
        raise ApiError(503, "not_ready", "warming up", headers)
    if not model.serves(name, version):
        raise missing_model(model, name, version)
    return model


@router.get("", response_model=ServerMetadata, summary="Server metadata")
async def server_metadata() -> ServerMetadata:
    """The server's name, version and protocol extensions."""
    return ServerMetadata(name=SERVER_NAME, version=server_version(), extensions=EXTENSIONS)


@router.get("/health/live", response_model=LiveResponse, summary="Server live")
async def server_live() -> LiveResponse:
    """Liveness: the process answers (``/healthz``)."""
    return LiveResponse(live=True)


@router.get(
    "/health/ready", response_model=ReadyResponse, responses=oip_errors(503), summary="Server ready"
)
async def server_ready(request: Request) -> Any:
    """Readiness: the bundle is loaded and warmed up (``/readyz``)."""
    state = state_of(request)
    if not state.ready.is_set():
        return not_ready(request, state)
    return ReadyResponse(ready=True)


@router.get(
    "/models/{model_name}",
    response_model=ModelMetadata,
    responses=oip_errors(404, 503),
    summary="Model metadata",
)
async def model_metadata(request: Request, model_name: str) -> Any:
    """The model's inputs and outputs: names, datatypes and shapes."""
    return served(request, model_name, None).metadata()


@router.get(
    "/models/{model_name}/versions/{model_version}",
    response_model=ModelMetadata,
    responses=oip_errors(404, 503),
    summary="Model version metadata",
)
async def model_version_metadata(request: Request, model_name: str, model_version: str) -> Any:
    """The model's inputs and outputs, for its version."""
    return served(request, model_name, model_version).metadata()


async def _model_ready(request: Request, name: str, version: str | None) -> Any:
    model = served(request, name, version)
    state = state_of(request)
    if not state.ready.is_set():
        return not_ready(request, state)
    return ModelReadyResponse(name=model.name, ready=True)


@router.get(
    "/models/{model_name}/ready",
    response_model=ModelReadyResponse,
    responses=oip_errors(404, 503),
    summary="Model ready",
)
async def model_ready(request: Request, model_name: str) -> Any:
    """The model is loaded and warmed up."""
    return await _model_ready(request, model_name, None)


@router.get(
    "/models/{model_name}/versions/{model_version}/ready",
    response_model=ModelReadyResponse,
    responses=oip_errors(404, 503),
    summary="Model version ready",
)
async def model_version_ready(request: Request, model_name: str, model_version: str) -> Any:
    """The model's version is loaded and warmed up."""
    return await _model_ready(request, model_name, model_version)


def is_binary_infer_body(request: Request) -> bool:
    """Whether the body uses the binary tensor extension (the header length is given, or the
    body is ``application/octet-stream``); 415 for a Content-Type neither JSON nor that."""
    content_type = request.headers.get("content-type")
    binary = is_binary_media_type(content_type)
    if not binary and not is_json_media_type(content_type):
        raise ApiError(
            415,
            "unsupported_media_type",
            f"body: Content-Type {content_type!r}; send application/json, or the binary "
            f"tensor extension ({HEADER_LENGTH} header; {BINARY_MEDIA_TYPE} or no Content-Type)",
        )
    return binary or HEADER_LENGTH.lower() in request.headers


def infer_blocking(
    state: ServiceState,
    model: OipModel,
    body: bytes,
    length_header: str | None,
    binary: bool,
    request_id: str,
    admitted_at: float,
    gone: threading.Event,
) -> Encoded:
    """One inference request on an admission worker thread: the protocol's body → the plan
    request → ``/plan``'s pipeline → the answer's tensors."""
    wanted: list[Wanted] = []

    def parse() -> Any:
        plan_request, asked = model.plan_request(parse_infer_body(body, length_header, binary))
        wanted.append(asked)
        return plan_request

    plan = state.respond_blocking(parse, request_id, admitted_at, gone)
    asked = wanted[0]
    header = model.response_header(plan, asked)
    return encode_response(header, model.outputs_of(plan, asked), set(asked.binary))


INFER_ERRORS = oip_errors(400, 404, 408, 415, 422, 500, 503)
INFER_RESPONSES = {
    200: {
        "content": {BINARY_MEDIA_TYPE: {}},
        "description": "the outputs (binary data: after "
        "the JSON, whose length is the Inference-Header-Content-Length header)",
    },
    **INFER_ERRORS,
}


async def _infer(request: Request, name: str, version: str | None) -> Response:
    state = state_of(request)
    if not state.ready.is_set():
        return not_ready(request, state)
    model = served(request, name, version)
    binary = is_binary_infer_body(request)
    length = request.headers.get(HEADER_LENGTH)

    def work(body: bytes, request_id: str, admitted_at: float, gone: threading.Event) -> Encoded:
        return infer_blocking(state, model, body, length, binary, request_id, admitted_at, gone)

    answer = await run_admitted(request, state, work)
    if isinstance(answer, Response):
        return answer
    return Response(answer.content, media_type=answer.media_type, headers=answer.headers)


@router.post(
    "/models/{model_name}/infer",
    response_model=InferResponse,
    responses=INFER_RESPONSES,
    summary="Model inference",
)
async def infer(request: Request, model_name: str) -> Response:
    """Plan from tensors: the cameras, the LiDAR and the ego state (``POST /plan``'s
    pipeline, limits and validation); the outputs as tensors."""
    return await _infer(request, model_name, None)


@router.post(
    "/models/{model_name}/versions/{model_version}/infer",
    response_model=InferResponse,
    responses=INFER_RESPONSES,
    summary="Model version inference",
)
async def infer_version(request: Request, model_name: str, model_version: str) -> Response:
    """Inference on the model's version."""
    return await _infer(request, model_name, model_version)
