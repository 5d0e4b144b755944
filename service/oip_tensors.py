"""Tensors of the Open Inference Protocol v2 on the wire: the JSON form and the binary tensor
extension that Triton's and KServe's HTTP clients send.

A request is JSON (``InferRequestIn``), or, with the ``Inference-Header-Content-Length``
header, that JSON followed by the raw data of every input whose ``parameters`` announce a
``binary_data_size``, in the order of ``inputs`` and without padding. Numeric data is
little-endian and row-major; a ``BYTES`` tensor's raw data is its elements one after the
other, each preceded by its length as a 4-byte little-endian integer. In the JSON form a
tensor's ``data`` is its elements flat in row-major order, or nested as its shape.

A response is encoded the same way: outputs asked for in binary carry ``binary_data_size``
in their ``parameters`` and their data after the JSON. Failures are ``ApiError``: 400 for a
body that is not framed as its header says (as for ``/plan``), 422 for a tensor whose
declaration or data is wrong, the message naming the tensor.
"""

from __future__ import annotations

import json
import math
import struct
from collections.abc import Sequence
from dataclasses import dataclass
from itertools import chain
from typing import Annotated, Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from artemis.service.errors import ApiError
from artemis.service.parsing import BINARY_MEDIA_TYPE, HEADER_LENGTH, header_length, parse_json
from artemis.service.parsing import validated as validated_model

BINARY_DATA_SIZE = "binary_data_size"
BINARY_DATA = "binary_data"
BINARY_DATA_OUTPUT = "binary_data_output"
BYTES = "BYTES"
# Datatypes of the tensors this service reads or writes, and their little-endian dtype.
NUMERIC_DTYPES: dict[str, str] = {"FP32": "<f4", "INT64": "<i8", "UINT8": "u1"}
LENGTH_PREFIX = struct.Struct("<I")
MAX_DIMS = 8
ParameterValue = bool | int | float | str


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)


class TensorIn(_Strict):
    """One input tensor of an inference request."""

    name: str = Field(min_length=1, max_length=128)
    shape: list[Annotated[int, Field(ge=0)]] = Field(max_length=MAX_DIMS)
    datatype: str = Field(max_length=16)
    parameters: dict[str, ParameterValue] | None = None
    data: list[Any] | None = None


class RequestedOutputIn(_Strict):
    """An output the request asks for; ``parameters.binary_data``: its data after the JSON."""

    name: str = Field(min_length=1, max_length=128)
    parameters: dict[str, ParameterValue] | None = None


class InferRequestIn(_Strict):
    """The JSON of ``POST /v2/models/{name}/infer`` (the protocol's ``$inference_request``);
    ``model_name`` is what KServe's client adds."""

    id: str | None = Field(default=None, max_length=256)
    model_name: str | None = Field(default=None, max_length=256)
    parameters: dict[str, ParameterValue] | None = None
    inputs: list[TensorIn] = Field(min_length=1, max_length=64)
    outputs: list[RequestedOutputIn] | None = Field(default=None, max_length=64)


@dataclass(frozen=True)
class InferBody:
    """A parsed request: its JSON and each input's raw data (None where it came as JSON)."""

    request: InferRequestIn
    raw: tuple[bytes | None, ...]


def invalid(field: str, message: str) -> ApiError:
    return ApiError(422, "validation_error", f"{field}: {message}")


def _invalid_binary(message: str) -> ApiError:
    return ApiError(400, "invalid_binary_body", f"body: {message}")


def _binary_size(tensor: TensorIn, index: int) -> int | None:
    size = (tensor.parameters or {}).get(BINARY_DATA_SIZE)
    if size is None:
        return None
    if type(size) is not int or size < 0:
        raise invalid(
            f"inputs.{index}.parameters.{BINARY_DATA_SIZE}", f"must be a byte count, got {size!r}"
        )
    return size


def parse_infer_body(body: bytes, length_header: str | None, binary: bool) -> InferBody:
    """The request's JSON (400 malformed, 422 off the schema) and, for a binary body whose
    JSON is ``length_header`` bytes long, each input's raw data (400 when the announced sizes
    do not add up to the bytes after the JSON)."""
    length = header_length(length_header, len(body)) if binary else len(body)
    request: InferRequestIn = validated_model(InferRequestIn, parse_json(body[:length]))
    sizes = [_binary_size(tensor, i) for i, tensor in enumerate(request.inputs)]
    announced, present = sum(size or 0 for size in sizes), len(body) - length
    if announced != present:
        raise _invalid_binary(
            f"the binary section holds {present} bytes, but the inputs' {BINARY_DATA_SIZE} "
            f"values add up to {announced}"
        )
    raw, offset = [], length
    for size in sizes:
        raw.append(None if size is None else body[offset : offset + size])
        offset += size or 0
    return InferBody(request, tuple(raw))


def _flatten(data: list[Any], shape: Sequence[int], field: str) -> list[Any]:
    """``data`` flat in row-major order: given flat already, or nested as ``shape``."""
    count = math.prod(shape)
    if len(data) == count and not any(isinstance(v, list) for v in data):
        return data
    nested = f"holds {len(data)} top-level elements; shape {list(shape)} needs {count} flat"
    if not shape or len(data) != shape[0]:
        raise invalid(field, f"data {nested} or nested as the shape")
    items = data
    for dim in shape[1:]:
        if not all(isinstance(v, list) and len(v) == dim for v in items):
            raise invalid(field, f"data is nested otherwise than shape {list(shape)}")
        items = list(chain.from_iterable(items))
    if any(isinstance(v, list) for v in items):
        raise invalid(field, f"data is nested deeper than shape {list(shape)}")
    return items


def _bytes_elements(raw: bytes, count: int, field: str) -> list[bytes]:
    elements, offset = [], 0
    while offset < len(raw):
        if offset + LENGTH_PREFIX.size > len(raw):
            raise invalid(field, "binary data ends inside an element's 4-byte length")
        (size,) = LENGTH_PREFIX.unpack_from(raw, offset)
        offset += LENGTH_PREFIX.size
        if offset + size > len(raw):
            raise invalid(field, f"binary element {len(elements)} claims {size} bytes past the end")
        elements.append(raw[offset : offset + size])
        offset += size
    if len(elements) != count:
        raise invalid(field, f"binary data holds {len(elements)} elements; the shape needs {count}")
    return elements


def bytes_values(tensor: TensorIn, raw: bytes | None, field: str) -> list[str | bytes]:
    """A ``BYTES`` tensor's elements, flat: ``str`` from JSON data, ``bytes`` from binary."""
    count = math.prod(tensor.shape)
    if raw is not None:
        return list(_bytes_elements(raw, count, field))
    flat = _flatten(tensor.data, tensor.shape, field)
    if not all(type(v) is str for v in flat):
        raise invalid(field, "BYTES data must be strings in JSON")
    return flat


def fp32_raw(tensor: TensorIn, raw: bytes, field: str) -> bytes:
    """An ``FP32`` tensor's binary data, as long as its shape says."""
    size = 4 * math.prod(tensor.shape)
    if len(raw) != size:
        raise invalid(
            field, f"binary data has {len(raw)} bytes; shape {tensor.shape} of FP32 needs {size}"
        )
    return raw


def json_numbers(tensor: TensorIn, field: str) -> list[int | float]:
    """An ``FP32`` tensor's JSON data, flat, as the numbers were written."""
    flat = _flatten(tensor.data, tensor.shape, field)
    if not set(map(type, flat)) <= {int, float}:
        raise invalid(field, "FP32 data must be JSON numbers")
    return flat


def fp32_values(tensor: TensorIn, raw: bytes | None, field: str) -> np.ndarray | bytes:
    """An ``FP32`` tensor's data: its raw little-endian bytes as they came, or the JSON
    numbers as float32 [shape] (beyond float32's range: infinite)."""
    if raw is not None:
        return fp32_raw(tensor, raw, field)
    with np.errstate(over="ignore"):
        numbers = np.asarray(json_numbers(tensor, field), dtype=np.float64)
        return numbers.astype(np.float32).reshape(tensor.shape)


def fp32_numbers(tensor: TensorIn, raw: bytes | None, field: str) -> list[float]:
    """An ``FP32`` tensor's values as Python numbers: the JSON numbers as written (checked
    against bounds as ``/plan`` checks its JSON), or the binary float32 values."""
    if raw is None:
        return json_numbers(tensor, field)
    return np.frombuffer(fp32_raw(tensor, raw, field), dtype="<f4").astype(float).tolist()


def has_data(tensor: TensorIn, raw: bytes | None, field: str) -> None:
    """Exactly one of JSON ``data`` and binary data."""
    if raw is not None and tensor.data is not None:
        raise invalid(field, f"has both data and parameters.{BINARY_DATA_SIZE}")
    if raw is None and tensor.data is None:
        raise invalid(field, f"has no data (neither data nor parameters.{BINARY_DATA_SIZE})")


@dataclass(frozen=True)
class TensorOut:
    """An output tensor: its values as an array of its shape (``BYTES``: of strings)."""

    name: str
    datatype: str
    values: np.ndarray

    @property
    def shape(self) -> list[int]:
        return [int(d) for d in self.values.shape]

    def json_data(self) -> list[Any]:
        return self.values.ravel().tolist()

    def binary_data(self) -> bytes:
        if self.datatype == BYTES:
            elements = [str(s).encode("utf-8") for s in self.values.ravel()]
            return b"".join(LENGTH_PREFIX.pack(len(e)) + e for e in elements)
        dtype = NUMERIC_DTYPES[self.datatype]
        return np.ascontiguousarray(self.values, dtype=dtype).tobytes()


@dataclass(frozen=True)
class Encoded:
    """An answer's body, media type and headers."""

    content: bytes
    media_type: str
    headers: dict[str, str]


def encode_response(
    header: dict[str, Any], outputs: Sequence[TensorOut], binary: set[str]
) -> Encoded:
    """The response: JSON, or with outputs in ``binary``, the JSON (its length in the
    ``Inference-Header-Content-Length`` header) followed by their data."""
    tensors, parts = [], []
    for tensor in outputs:
        entry: dict[str, Any] = {
            "name": tensor.name,
            "datatype": tensor.datatype,
            "shape": tensor.shape,
        }
        if tensor.name in binary:
            data = tensor.binary_data()
            entry["parameters"] = {BINARY_DATA_SIZE: len(data)}
            parts.append(data)
        else:
            entry["data"] = tensor.json_data()
        tensors.append(entry)
    head = json.dumps({**header, "outputs": tensors}, separators=(",", ":")).encode()
    if not parts:
        return Encoded(head, "application/json", {})
    headers = {HEADER_LENGTH: str(len(head))}
    return Encoded(b"".join([head, *parts]), BINARY_MEDIA_TYPE, headers)
