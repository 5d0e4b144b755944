"""Answer models of the Open Inference Protocol v2 routes (``service/oip_routes.py``), as the
protocol names its JSON objects; the request is ``oip_tensors.InferRequestIn``, and the
OpenAPI document states it exactly for the served bundle (``service/oip_openapi.py``)."""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel, Field

from artemis.service.settings import MAX_ERROR_MESSAGE_CHARS


class OipError(BaseModel):
    """Every failure under ``/v2``: the protocol's ``$inference_error_response``."""

    error: str = Field(max_length=MAX_ERROR_MESSAGE_CHARS, description="starts with the field")


class ServerMetadata(BaseModel):
    name: str
    version: str
    extensions: list[str] = Field(description="protocol extensions: binary_tensor_data")


class LiveResponse(BaseModel):
    live: bool


class ReadyResponse(BaseModel):
    ready: bool


class ModelReadyResponse(BaseModel):
    name: str
    ready: bool


class TensorMetadata(BaseModel):
    name: str
    datatype: str
    shape: list[int] = Field(description="-1 where the size varies")


class ModelMetadata(BaseModel):
    name: str = Field(description="the bundle's manifest name")
    versions: list[str] = Field(description="the bundle's manifest version")
    platform: str
    inputs: list[TensorMetadata]
    outputs: list[TensorMetadata] = Field(
        description="every output; proposals, samples, bev_semantic and agents only where "
        "the request's parameters ask for them"
    )


class TensorOutput(BaseModel):
    name: str
    datatype: str
    shape: list[int]
    parameters: dict[str, int] | None = Field(
        default=None, description="binary_data_size: the data follows the JSON"
    )
    data: list[Any] | None = Field(default=None, description="flat, row-major")


class InferResponse(BaseModel):
    model_name: str
    model_version: str
    id: str
    parameters: dict[str, str] = Field(description="request_id: the X-Request-ID")
    outputs: list[TensorOutput]
