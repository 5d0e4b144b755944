"""Open Inference Protocol v2 requests of a scene, framed by hand (JSON and the binary tensor
extension, as Triton's HTTP client frames them), and their answers decoded: what the
in-process tests send where the official clients (tests/e2e/test_oip_http.py) cannot run."""

from __future__ import annotations

import base64
import io
import json
import struct
from pathlib import Path
from typing import Any

import httpx
import numpy as np
from PIL import Image
from service_bundle import CAMERAS, scene_points

HEADER_LENGTH = "Inference-Header-Content-Length"
DTYPES = {"FP32": "<f4", "INT64": "<i8", "UINT8": "u1"}


def scene_tensors(folder: Path) -> dict[str, Any]:
    """The scene's inputs: each camera's file (bytes), the points [N, 6] float32, the ego
    velocity and acceleration float32 [2], and the driving command (text)."""
    ego = json.loads((folder / "ego.json").read_text())
    tensors: dict[str, Any] = {n: (folder / f"{n.upper()}.jpg").read_bytes() for n in CAMERAS}
    tensors["lidar"] = scene_points(folder)
    tensors["velocity"] = np.asarray(ego["velocity"], dtype=np.float32)
    tensors["acceleration"] = np.asarray(ego["acceleration"], dtype=np.float32)
    tensors["driving_command"] = ego["driving_command"]
    return tensors


def _spec(name: str, value: Any) -> tuple[str, list[int]]:
    if isinstance(value, (bytes, str)):
        return "BYTES", [1]
    return "FP32", list(np.shape(value))


def json_request(
    tensors: dict[str, Any],
    parameters: dict[str, Any] | None = None,
    outputs: list[dict[str, Any]] | None = None,
) -> dict[str, Any]:
    """The JSON form: camera files as base64 text, numbers as flat lists."""
    inputs = []
    for name, value in tensors.items():
        datatype, shape = _spec(name, value)
        if isinstance(value, bytes):
            data = [base64.b64encode(value).decode("ascii")]
        elif isinstance(value, str):
            data = [value]
        else:
            data = np.asarray(value).ravel().tolist()
        inputs.append({"name": name, "shape": shape, "datatype": datatype, "data": data})
    body: dict[str, Any] = {"inputs": inputs}
    if parameters is not None:
        body["parameters"] = parameters
    if outputs is not None:
        body["outputs"] = outputs
    return body


def _raw(value: Any) -> bytes:
    if isinstance(value, (bytes, str)):
        data = value if isinstance(value, bytes) else value.encode()
        return struct.pack("<I", len(data)) + data
    return np.ascontiguousarray(value, dtype="<f4").tobytes()


def binary_request(
    tensors: dict[str, Any],
    parameters: dict[str, Any] | None = None,
    outputs: list[dict[str, Any]] | None = None,
    json_inputs: tuple[str, ...] = (),
) -> tuple[bytes, dict[str, str]]:
    """The binary tensor extension: every input but ``json_inputs`` as raw data after the
    JSON (BYTES elements length-prefixed), and the request headers."""
    body = json_request({k: v for k, v in tensors.items() if k in json_inputs}, parameters, outputs)
    raw = []
    for name, value in tensors.items():
        if name in json_inputs:
            continue
        datatype, shape = _spec(name, value)
        data = _raw(value)
        body["inputs"].append(
            {
                "name": name,
                "shape": shape,
                "datatype": datatype,
                "parameters": {"binary_data_size": len(data)},
            }
        )
        raw.append(data)
    head = json.dumps(body).encode()
    return b"".join([head, *raw]), {HEADER_LENGTH: str(len(head))}


def _bytes_elements(raw: bytes) -> list[str]:
    elements, offset = [], 0
    while offset < len(raw):
        (size,) = struct.unpack_from("<I", raw, offset)
        elements.append(raw[offset + 4 : offset + 4 + size].decode())
        offset += 4 + size
    return elements


def outputs_of(response: httpx.Response) -> dict[str, np.ndarray]:
    """The answer's outputs by name, from its JSON or its binary data."""
    length = response.headers.get(HEADER_LENGTH)
    content = response.content
    head = json.loads(content[: int(length)] if length else content)
    offset = int(length) if length else len(content)
    arrays = {}
    for output in head["outputs"]:
        size = (output.get("parameters") or {}).get("binary_data_size")
        if size is None:
            values = np.array(output["data"], dtype=DTYPES.get(output["datatype"], object))
        else:
            raw = content[offset : offset + size]
            offset += size
            if output["datatype"] == "BYTES":
                values = np.array(_bytes_elements(raw), dtype=object)
            else:
                values = np.frombuffer(raw, dtype=DTYPES[output["datatype"]])
        arrays[output["name"]] = values.reshape(output["shape"])
    return arrays


def native_arrays(plan: dict[str, Any]) -> dict[str, np.ndarray]:
    """A ``/plan`` answer as the OIP's outputs would hold it (float32 where FP32)."""

    def poses(items: list[dict[str, float]]) -> np.ndarray:
        return np.array([[p["x"], p["y"], p["heading"]] for p in items], dtype=np.float32)

    arrays = {
        "trajectory": poses(plan["trajectory"]),
        "initial_trajectory": poses(plan["initial_trajectory"]),
        "uncertainty": poses(plan["uncertainty"]),
        "router_weights": np.array([s["weights"] for s in plan["routing"]], dtype=np.float32),
        "top_k": np.array([s["top_k"] for s in plan["routing"]], dtype=np.int64),
        "top_k_experts": np.array([s["experts"] for s in plan["routing"]], dtype=object),
    }
    if plan.get("proposals"):
        arrays["proposals"] = np.stack([poses(p["trajectory"]) for p in plan["proposals"]])
    if plan.get("samples"):
        arrays["samples"] = np.stack([poses(s) for s in plan["samples"]])
    if plan.get("perception"):
        png = base64.b64decode(plan["perception"]["bev_semantic"]["png"])
        with Image.open(io.BytesIO(png)) as image:
            arrays["bev_semantic"] = np.asarray(image, dtype=np.uint8)
        fields = ("x", "y", "heading", "length", "width", "score")
        agents = plan["perception"]["agents"]
        arrays["agents"] = np.array([[a[f] for f in fields] for a in agents], dtype=np.float32)
    return arrays
