"""The binary ``/plan`` body: a JSON header, then the raw camera files and LiDAR points.

The framing of the OIP/Triton binary tensor extension: the header is JSON whose size in bytes
goes in the ``Inference-Header-Content-Length`` request header; each camera and the LiDAR
announce their ``binary_data_size``, and their bytes follow the header in that order, without
padding. Next to the JSON body it saves the base64 on both sides (a third of the size) and
the JSON encoding and parsing of megabytes of text.
"""

from __future__ import annotations

import base64
import json
from collections.abc import Mapping
from typing import Any

from artemis_client.models import PlanRequest

BINARY_MEDIA_TYPE = "application/octet-stream"
HEADER_LENGTH = "Inference-Header-Content-Length"


def binary_body(
    ego: Mapping[str, Any],
    cameras: Mapping[str, bytes],
    points: bytes,
    num_fields: int,
    options: Mapping[str, Any],
) -> tuple[bytes, dict[str, str]]:
    """The body and request headers of raw parts: each camera's JPEG/PNG file (in the
    mapping's order) and the points (N×``num_fields`` little-endian float32 bytes)."""
    header = {
        "ego": dict(ego),
        "cameras": {name: {"binary_data_size": len(data)} for name, data in cameras.items()},
        "lidar": {"num_fields": num_fields, "binary_data_size": len(points)},
        "options": dict(options),
    }
    head = json.dumps(header, separators=(",", ":")).encode()
    body = b"".join([head, *cameras.values(), points])
    return body, {"Content-Type": BINARY_MEDIA_TYPE, HEADER_LENGTH: str(len(head))}


def binary_plan_body(request: PlanRequest) -> tuple[bytes, dict[str, str]]:
    """The body and the request headers (Content-Type, header length) of ``request``."""
    return binary_body(
        request.ego.model_dump(mode="json"),
        {name: base64.b64decode(data) for name, data in request.cameras.items()},
        base64.b64decode(request.lidar.points),
        request.lidar.num_fields,
        request.options.model_dump(mode="json"),
    )
