"""The ``/v2`` routes in the OpenAPI document, exact for the served bundle: the model's name
and version as the only path values, and the inference request's JSON form tensor by tensor
(each input's name, datatype, shape and data; the parameters and outputs there are), with an
example that is answered 200. The binary tensor extension is the second media type of the
body, described in words: JSON Schema cannot state its framing.
"""

from __future__ import annotations

import base64
from typing import Any

import numpy as np
from pydantic.json_schema import models_json_schema

from artemis.core.config import DRIVING_COMMANDS
from artemis.service.oip import OipModel, TensorSpec
from artemis.service.oip_tensors import BINARY_DATA, BINARY_DATA_OUTPUT, InferRequestIn
from artemis.service.parsing import BINARY_MEDIA_TYPE, HEADER_LENGTH
from artemis.service.schemas import (
    BASE64_PATTERN,
    IMAGE_MEDIA_TYPES,
    MAX_LIDAR_FIELDS,
    MAX_SEED,
    MIN_LIDAR_FIELDS,
)
from artemis.service.settings import EGO_MAX_ACCEL_MPS2, EGO_MAX_SPEED_MPS

REF = "#/components/schemas/{model}"
REQUEST = "OipInferRequest"
EGO_BOUNDS = {"velocity": EGO_MAX_SPEED_MPS, "acceleration": EGO_MAX_ACCEL_MPS2}
BINARY_DESCRIPTION = (
    f"The binary tensor extension (Triton's and KServe's clients send it): the request's JSON, "
    f"`{HEADER_LENGTH}` bytes long (that request header), followed without padding by the raw "
    "data of each input whose `parameters.binary_data_size` gives its length, in the order of "
    "`inputs`: a camera's JPEG/PNG file preceded by its length (4 bytes, little-endian), the "
    "LiDAR as N×C little-endian float32. `application/octet-stream`, or no Content-Type."
)


def _nullable(schema: dict[str, Any]) -> dict[str, Any]:
    """``schema`` or null: the server takes a null optional field as an absent one."""
    return {"anyOf": [schema, {"type": "null"}]}


def _const_tensor(spec: TensorSpec, data: dict[str, Any]) -> dict[str, Any]:
    # In the JSON form an input has no parameters (binary_data_size is the binary body's).
    no_parameters = {"type": "object", "additionalProperties": False, "maxProperties": 0}
    return {
        "type": "object",
        "additionalProperties": False,
        "required": ["name", "shape", "datatype", "data"],
        "properties": {
            "name": {"const": spec.name},
            "shape": {"const": list(spec.shape)},
            "datatype": {"const": spec.datatype},
            "parameters": _nullable(no_parameters),
            "data": data,
        },
    }


def _single(items: dict[str, Any]) -> dict[str, Any]:
    return {"type": "array", "minItems": 1, "maxItems": 1, "items": items}


def input_schema(spec: TensorSpec, max_points: int) -> dict[str, Any]:
    """The JSON form of one of the model's inputs."""
    if spec.name == "lidar":
        shape = {
            "type": "array",
            "prefixItems": [
                {"type": "integer", "minimum": 1, "maximum": max_points},
                {"type": "integer", "minimum": MIN_LIDAR_FIELDS, "maximum": MAX_LIDAR_FIELDS},
            ],
            "items": False,
            "minItems": 2,
            "description": "[N, C]: N points of C values, x y z first",
        }
        data = {
            "type": "array",
            "items": {"type": "number"},
            "minItems": 3,
            "description": "N×C finite numbers, row-major (flat, or nested as the shape)",
        }
        schema = _const_tensor(spec, data)
        schema["properties"]["shape"] = shape
        return schema
    if spec.name in EGO_BOUNDS:
        bound = EGO_BOUNDS[spec.name]
        number = {"type": "number", "minimum": -bound, "maximum": bound}
        return _const_tensor(spec, {"type": "array", "minItems": 2, "maxItems": 2, "items": number})
    if spec.name == "driving_command":
        return _const_tensor(spec, _single({"enum": list(DRIVING_COMMANDS)}))
    image = {
        "type": "string",
        "contentEncoding": "base64",
        "pattern": BASE64_PATTERN,
        "anyOf": [{"contentMediaType": media} for media in IMAGE_MEDIA_TYPES],
        "description": "the camera's JPEG/PNG file as base64 (standard alphabet, padded)",
    }
    return _const_tensor(spec, _single(image))


def request_schemas(model: OipModel, max_samples: int, max_points: int) -> dict[str, Any]:
    """The component schemas of an inference request's JSON form."""
    inputs = [input_schema(spec, max_points) for spec in model.inputs]
    parameters = {
        "type": "object",
        "additionalProperties": False,
        "description": "/plan's options, and the binary extension's binary_data_output",
        "properties": {
            "proposals": {"type": "boolean"},
            "samples": {"type": "integer", "minimum": 0, "maximum": max_samples},
            "seed": {"type": "integer", "minimum": 0, "maximum": MAX_SEED},
            "perception": {"type": "boolean"},
            BINARY_DATA_OUTPUT: {"type": "boolean"},
        },
    }
    output = {
        "type": "object",
        "additionalProperties": False,
        "required": ["name"],
        "properties": {
            "name": {"enum": [spec.name for spec in model.outputs]},
            "parameters": _nullable(
                {
                    "type": "object",
                    "additionalProperties": False,
                    "properties": {BINARY_DATA: {"type": "boolean"}},
                }
            ),
        },
    }
    return {
        REQUEST: {
            "type": "object",
            "additionalProperties": False,
            "required": ["inputs"],
            "properties": {
                "id": _nullable({"type": "string", "maxLength": 256}),
                "model_name": _nullable({"const": model.name}),
                "parameters": _nullable({"$ref": REF.format(model="OipInferParameters")}),
                "inputs": {
                    "type": "array",
                    "prefixItems": inputs,
                    "items": False,
                    "minItems": len(inputs),
                    "description": "every input once (any order is accepted)",
                },
                "outputs": _nullable(
                    {
                        "type": "array",
                        "items": {"$ref": REF.format(model="OipRequestedOutput")},
                        "maxItems": len(model.outputs),
                        "description": "each output once; proposals, samples, bev_semantic and "
                        "agents only with the parameter that computes them (default: all "
                        "computed)",
                    }
                ),
            },
        },
        "OipInferParameters": parameters,
        "OipRequestedOutput": output,
    }


def example_request(model: OipModel, cameras: dict[str, str], points: np.ndarray) -> dict:
    """A small valid inference request (the ``/plan`` example's images and points)."""
    data = {name: [text] for name, text in cameras.items()}
    data.update(
        lidar=np.asarray(points, dtype=np.float32).ravel().tolist(),
        velocity=[5.0, 0.0],
        acceleration=[0.0, 0.0],
        driving_command=["straight"],
    )
    shapes = {"lidar": list(points.shape)}
    inputs = [
        {
            "name": spec.name,
            "shape": shapes.get(spec.name, list(spec.shape)),
            "datatype": spec.datatype,
            "data": data[spec.name],
        }
        for spec in model.inputs
    ]
    return {"inputs": inputs, "parameters": {"proposals": False}}


def decoded_points(text: str, fields: int) -> np.ndarray:
    return np.frombuffer(base64.b64decode(text), dtype="<f4").reshape(-1, fields)


def document_paths(
    doc: dict[str, Any],
    model: OipModel | None,
    example: dict[str, Any] | None,
    max_samples: int,
    max_points: int,
) -> None:
    """The bundle's model in the ``/v2`` paths: the only path values, the infer bodies and
    their schemas. Before start-up (no bundle yet) the bodies are the generic request."""
    schemas = doc["components"]["schemas"]
    if model is None:
        _, top = models_json_schema([(InferRequestIn, "validation")], ref_template=REF)
        schemas.update(top["$defs"])
        request = REF.format(model="InferRequestIn")
    else:
        schemas.update(request_schemas(model, max_samples, max_points))
        request = REF.format(model=REQUEST)
    values = {} if model is None else {"model_name": model.name, "model_version": model.version}
    for path, operations in doc["paths"].items():
        if not path.startswith("/v2/models/"):
            continue
        for method, operation in operations.items():
            for parameter in operation.get("parameters", []):
                if parameter["in"] == "path" and parameter["name"] in values:
                    parameter["schema"] = {"type": "string", "enum": [values[parameter["name"]]]}
            if method == "post":
                operation["requestBody"] = infer_body(request, example)


def infer_body(request: str, example: dict[str, Any] | None) -> dict[str, Any]:
    """An infer route's body: the JSON form (with an example answered 200), or binary."""
    json_form: dict[str, Any] = {"schema": {"$ref": request}}
    if example is not None:
        json_form["example"] = example
    return {
        "required": True,
        "description": "The inference request: JSON, or the binary tensor extension.",
        "content": {
            "application/json": json_form,
            BINARY_MEDIA_TYPE: {
                "schema": {
                    "type": "string",
                    "contentMediaType": BINARY_MEDIA_TYPE,
                    "description": BINARY_DESCRIPTION,
                }
            },
        },
    }
