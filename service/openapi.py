"""The OpenAPI document as the service really behaves: what a request must be to get 200, and
every error status each route can answer.

FastAPI documents what the routes declare; ``/plan`` and the ``/v2`` infer routes read their
own bodies (admission first, ``service/request_flow.py``), so their request schemas are added
here, with what only the bundle and the settings know: the camera names (all required, no
others), the ``options.samples`` limit, the model's name, version and tensors
(``service/oip_openapi.py``) and, with an API key, the bearer scheme on the protected routes.
Base64 fields carry ``contentEncoding`` and ``contentMediaType``; the binary bodies are the
``application/octet-stream`` media type beside JSON. Each JSON body carries an example that is
answered 200, so the docs' "try it out" and schema-driven fuzzers have a valid request to
start from. Each operation lists the error statuses its handler declares and those the
middleware answers on it (:func:`document_errors`), and no other.
"""

from __future__ import annotations

import base64
import io
import json
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from fastapi import APIRouter, FastAPI
from fastapi.openapi.utils import get_openapi
from fastapi.routing import APIRoute
from PIL import Image
from pydantic.json_schema import models_json_schema

from artemis.service.errors import is_oip_path
from artemis.service.oip_openapi import decoded_points, document_paths
from artemis.service.oip_openapi import example_request as oip_example
from artemis.service.oip_routes import oip_model
from artemis.service.parsing import BINARY_MEDIA_TYPE, HEADER_LENGTH
from artemis.service.routes import ERROR_DESCRIPTIONS
from artemis.service.schemas import PlanBinaryHeader, PlanRequest
from artemis.service.state import ServiceState

REF_TEMPLATE = "#/components/schemas/{model}"
BEARER = "bearer"
EXAMPLE_IMAGE_SIZE = (64, 36)
EXAMPLE_POINTS = 16


def _example_jpeg(shade: int) -> str:
    buffer = io.BytesIO()
    Image.new("RGB", EXAMPLE_IMAGE_SIZE, (shade, shade, shade)).save(buffer, format="JPEG")
    return base64.b64encode(buffer.getvalue()).decode("ascii")


def example_request(cameras: Sequence[str]) -> dict[str, Any]:
    """A small valid ``/plan`` body: grey JPEGs and a few points ahead of the ego."""
    rng = np.random.default_rng(0)
    low, high = (2.0, -5.0, 0.5), (30.0, 5.0, 2.0)  # x, y, z of points ahead of the ego
    points = rng.uniform(low, high, (EXAMPLE_POINTS, 3)).astype("<f4")
    return {
        "ego": {"velocity": [5.0, 0.0], "acceleration": [0.0, 0.0], "driving_command": "straight"},
        "cameras": {name: _example_jpeg(96 + 32 * i) for i, name in enumerate(cameras)},
        "lidar": {"points": base64.b64encode(points.tobytes()).decode("ascii"), "num_fields": 3},
        "options": {"proposals": False, "samples": 0, "seed": None},
    }


def request_schemas(cameras: Sequence[str], max_samples: int) -> dict[str, Any]:
    """The request models' component schemas, with the bundle's cameras and the limits."""
    models = [(PlanRequest, "validation"), (PlanBinaryHeader, "validation")]
    _, top = models_json_schema(models, ref_template=REF_TEMPLATE)
    schemas = top["$defs"]
    for model in ("PlanRequest", "PlanBinaryHeader"):
        cameras_schema = schemas[model]["properties"]["cameras"]
        part = cameras_schema.pop("additionalProperties")
        cameras_schema.update(
            properties={name: part for name in cameras},
            required=list(cameras),
            additionalProperties=False,
        )
    schemas["OptionsIn"]["properties"]["samples"]["maximum"] = max_samples
    return schemas


BINARY_BODY_DESCRIPTION = (
    "JSON (`PlanRequest`), or the binary body: `Content-Type: "
    f"{BINARY_MEDIA_TYPE}` with the `{HEADER_LENGTH}` request header; the body is "
    f"`PlanBinaryHeader` as JSON, `{HEADER_LENGTH}` bytes long, followed by the raw parts it "
    "announces without padding: each camera's JPEG/PNG file in the header's camera order, "
    "then the LiDAR points (little-endian float32, N×num_fields). No base64: the smaller and "
    "faster form for large payloads."
)
# Answered by the middleware on every route, whatever its handler: a Content-Length above the
# body limit (413, before the body is read); 401 on the protected routes when a key is set.
MIDDLEWARE_ERRORS = (413,)
AUTH_ERROR = 401
UNUSED_COMPONENTS = ("HTTPValidationError", "ValidationError")


def plan_body(cameras: Sequence[str]) -> dict[str, Any]:
    """``/plan``'s body: the JSON form (with an example answered 200), or the binary body."""
    return {
        "required": True,
        "description": BINARY_BODY_DESCRIPTION,
        "content": {
            "application/json": {
                "schema": {"$ref": REF_TEMPLATE.format(model="PlanRequest")},
                "example": example_request(cameras),
            },
            BINARY_MEDIA_TYPE: {
                "schema": {
                    "type": "string",
                    "contentMediaType": BINARY_MEDIA_TYPE,
                    "description": "`PlanBinaryHeader` as JSON, then the parts it announces",
                }
            },
        },
    }


def declared_errors(routers: Sequence[APIRouter]) -> dict[tuple[str, str], set[int]]:
    """The error statuses each operation's handler declares (its ``responses``)."""
    declared: dict[tuple[str, str], set[int]] = {}
    for router in routers:
        for route in router.routes:
            if isinstance(route, APIRoute):
                codes = {int(code) for code in route.responses if int(code) >= 400}
                for method in route.methods:
                    declared[(method.lower(), route.path)] = codes
    return declared


def document_errors(
    doc: dict[str, Any],
    declared: dict[tuple[str, str], set[int]],
    is_protected: Callable[[str], bool],
) -> None:
    """Each operation's error responses: its handler's and the middleware's, and no other
    (FastAPI's automatic 422 for path parameters goes: a string parameter is never refused)."""
    for path, operations in doc["paths"].items():
        model = "OipError" if is_oip_path(path) else "ErrorResponse"
        for method, operation in operations.items():
            codes = declared.get((method, path), set()) | set(MIDDLEWARE_ERRORS)
            if is_protected(path):
                codes.add(AUTH_ERROR)
            responses = {s: r for s, r in operation["responses"].items() if int(s) < 400}
            for code in codes:
                responses[str(code)] = {
                    "description": ERROR_DESCRIPTIONS[code],
                    "content": {
                        "application/json": {"schema": {"$ref": REF_TEMPLATE.format(model=model)}}
                    },
                }
            operation["responses"] = dict(sorted(responses.items()))
    text = json.dumps(doc["paths"])
    for name in UNUSED_COMPONENTS:
        if REF_TEMPLATE.format(model=name) not in text:
            doc["components"]["schemas"].pop(name, None)


def build_openapi(
    app: FastAPI,
    state: ServiceState,
    routers: Sequence[APIRouter],
    is_protected: Callable[[str], bool],
    secured: bool,
) -> dict[str, Any]:
    """The whole document: FastAPI's routes, the request bodies as the served bundle and the
    settings make them, each operation's error statuses, and with a key the bearer scheme."""
    settings = state.settings
    cameras = state.cameras
    doc = get_openapi(
        title=app.title, version=app.version, description=app.description, routes=app.routes
    )
    components = doc.setdefault("components", {})
    components.setdefault("schemas", {}).update(request_schemas(cameras, settings.max_samples))
    doc["paths"]["/plan"]["post"]["requestBody"] = plan_body(cameras)
    model = oip_model(state)
    example = None
    max_points = state.planner.max_points if state.planner is not None else 0
    if model is not None:
        plan_example = example_request(cameras)
        points = decoded_points(
            plan_example["lidar"]["points"], plan_example["lidar"]["num_fields"]
        )
        example = oip_example(model, plan_example["cameras"], points)
    document_paths(doc, model, example, settings.max_samples, max_points)
    document_errors(doc, declared_errors(routers), is_protected if secured else lambda _: False)
    if secured:
        components["securitySchemes"] = {BEARER: {"type": "http", "scheme": "bearer"}}
        for path, operations in doc["paths"].items():
            if is_protected(path):
                for operation in operations.values():
                    operation["security"] = [{BEARER: []}]
    return doc
