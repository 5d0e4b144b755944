"""Positive fuzz cases of the binary ``/plan`` body and the ``/v2`` infer routes, made valid.

What a schema cannot state is filled in here, as ``fuzz_hooks.make_valid`` does for the JSON
``/plan`` body: real images for the cameras, LiDAR data that fits its shape, integer literals
where the strict contract wants them, and for a binary body its framing (which JSON Schema
cannot describe at all). ``fuzz_hooks.map_case`` calls these with its images and points.
"""

from __future__ import annotations

import base64
import json
import random
import struct
from typing import Any

import numpy as np

HEADER_LENGTH = "Inference-Header-Content-Length"
COMMANDS = ("left", "straight", "right", "unknown")
OPTION_OUTPUTS = {"proposals": "proposals", "samples": "samples"}
PERCEPTION_OUTPUTS = ("bev_semantic", "agents")


def cloud(points_b64: str, num_fields: int) -> np.ndarray:
    return np.frombuffer(base64.b64decode(points_b64), dtype="<f4").reshape(-1, num_fields)


def ego(rng: random.Random) -> dict[str, Any]:
    return {
        "velocity": [rng.uniform(-30, 30), rng.uniform(-3, 3)],
        "acceleration": [rng.uniform(-5, 5), rng.uniform(-2, 2)],
        "driving_command": rng.choice(COMMANDS),
    }


def binary_plan_body(
    cameras: dict[str, str], points_b64: str, num_fields: int, rng: random.Random
) -> tuple[bytes, dict[str, str]]:
    """A valid binary ``/plan`` body (and its header length) of these cameras and points."""
    parts = {name: base64.b64decode(text) for name, text in cameras.items()}
    points = base64.b64decode(points_b64)
    header = {
        "ego": ego(rng),
        "cameras": {name: {"binary_data_size": len(data)} for name, data in parts.items()},
        "lidar": {"num_fields": num_fields, "binary_data_size": len(points)},
        "options": {"proposals": rng.random() < 0.3},
    }
    head = json.dumps(header).encode()
    return b"".join([head, *parts.values(), points]), {HEADER_LENGTH: str(len(head))}


def _integer(value: Any) -> Any:
    return int(value) if isinstance(value, float) and value.is_integer() else value


def _computed(parameters: dict[str, Any]) -> set[str]:
    names = {out for option, out in OPTION_OUTPUTS.items() if parameters.get(option)}
    return names | (set(PERCEPTION_OUTPUTS) if parameters.get("perception") else set())


def valid_infer_json(
    body: dict[str, Any], cameras: dict[str, str], points_b64: str
) -> dict[str, Any]:
    """A generated JSON infer request with real images, a cloud that fits the LiDAR's shape,
    integer literals, and only outputs the parameters compute, each once."""
    body = dict(body)
    parameters = {k: _integer(v) for k, v in (body.get("parameters") or {}).items()}
    if body.get("parameters") is not None:
        body["parameters"] = parameters
    inputs = []
    for tensor in body.get("inputs", []):
        tensor = {**tensor, "shape": [_integer(d) for d in tensor.get("shape", [])]}
        if tensor.get("name") in cameras:
            tensor["data"] = [cameras[tensor["name"]]]
        elif tensor.get("name") == "lidar":
            fields = tensor["shape"][1]
            points = cloud(points_b64, 3)
            data = np.zeros((len(points), fields), dtype=np.float32)
            data[:, :3] = points
            tensor["shape"] = [len(points), fields]
            tensor["data"] = data.ravel().tolist()
        inputs.append(tensor)
    body["inputs"] = inputs
    if body.get("outputs") is not None:
        seen, outputs = set(), []
        optional = {*OPTION_OUTPUTS.values(), *PERCEPTION_OUTPUTS}
        for output in body["outputs"]:
            name = output.get("name")
            if name in seen or (name in optional and name not in _computed(parameters)):
                continue
            seen.add(name)
            outputs.append(output)
        body["outputs"] = outputs
    return body


def _bytes_part(data: bytes) -> bytes:
    return struct.pack("<I", len(data)) + data


def binary_infer_body(
    cameras: dict[str, str], points_b64: str, rng: random.Random
) -> tuple[bytes, dict[str, str]]:
    """A valid infer request in the binary tensor extension, as Triton's client frames it."""
    points = cloud(points_b64, 3)
    state = ego(rng)
    raw = [
        *(
            (name, "BYTES", [1], _bytes_part(base64.b64decode(text)))
            for name, text in cameras.items()
        ),
        ("lidar", "FP32", list(points.shape), points.astype("<f4").tobytes()),
        ("velocity", "FP32", [2], np.asarray(state["velocity"], "<f4").tobytes()),
        ("acceleration", "FP32", [2], np.asarray(state["acceleration"], "<f4").tobytes()),
        ("driving_command", "BYTES", [1], _bytes_part(state["driving_command"].encode())),
    ]
    inputs = [
        {
            "name": name,
            "datatype": datatype,
            "shape": shape,
            "parameters": {"binary_data_size": len(data)},
        }
        for name, datatype, shape, data in raw
    ]
    request = {"inputs": inputs, "parameters": {"binary_data_output": rng.random() < 0.5}}
    head = json.dumps(request).encode()
    return b"".join([head, *(data for *_, data in raw)]), {HEADER_LENGTH: str(len(head))}
