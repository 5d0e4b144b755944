"""The OpenAPI document as the service really behaves: what a request must be to get 200.

FastAPI documents what the routes declare; ``/plan`` reads its own body (admission first, see
``app.py``), so its request schema is added here from the strict pydantic models, with what
only the bundle and the settings know: the camera names (all required, no others), the
``options.samples`` limit and, with an API key, the bearer scheme on the protected routes. The
body carries an example that is answered 200, so the docs' "try it out" and schema-driven
fuzzers have a valid request to start from.
"""

from __future__ import annotations

import base64
import io
from collections.abc import Sequence
from typing import Any

import numpy as np
from fastapi import FastAPI
from fastapi.openapi.utils import get_openapi
from PIL import Image
from pydantic.json_schema import models_json_schema

from artemis.service.parsing import BINARY_MEDIA_TYPE, HEADER_LENGTH
from artemis.service.schemas import PlanBinaryHeader, PlanRequest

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


# The binary body is described in words (and its header as a component schema) but not listed
# as a second media type: JSON Schema cannot state its framing, so a schema-driven client or
# fuzzer would take any bytes for a valid body.
BINARY_BODY_DESCRIPTION = (
    "JSON (`PlanRequest`), or the binary body: `Content-Type: "
    f"{BINARY_MEDIA_TYPE}` with the `{HEADER_LENGTH}` request header; the body is "
    f"`PlanBinaryHeader` as JSON, `{HEADER_LENGTH}` bytes long, followed by the raw parts it "
    "announces without padding: each camera's JPEG/PNG file in the header's camera order, "
    "then the LiDAR points (little-endian float32, N×num_fields). No base64: the smaller and "
    "faster form for large payloads."
)


def build_openapi(
    app: FastAPI,
    cameras: Sequence[str],
    max_samples: int,
    protected: Sequence[str] = (),
) -> dict[str, Any]:
    """The whole document: FastAPI's routes plus the ``/plan`` request body and security."""
    doc = get_openapi(
        title=app.title, version=app.version, description=app.description, routes=app.routes
    )
    components = doc.setdefault("components", {})
    components.setdefault("schemas", {}).update(request_schemas(cameras, max_samples))
    plan = doc["paths"]["/plan"]["post"]
    plan["requestBody"] = {
        "required": True,
        "description": BINARY_BODY_DESCRIPTION,
        "content": {
            "application/json": {
                "schema": {"$ref": REF_TEMPLATE.format(model="PlanRequest")},
                "example": example_request(cameras),
            },
        },
    }
    if protected:
        components["securitySchemes"] = {BEARER: {"type": "http", "scheme": "bearer"}}
        for path in protected:
            for operation in doc["paths"].get(path, {}).values():
                operation["security"] = [{BEARER: []}]
    return doc
