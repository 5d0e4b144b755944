"""The binary ``/plan`` body in-process: framing, validation, and the same plan as JSON."""

from __future__ import annotations

import base64
import json
import re
import time
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient
from service_bundle import BundleFiles, binary_body, plan_body, poses

from artemis.core.config import CAMERA_NAMES
from artemis.service.app import create_app
from artemis.service.errors import ApiError
from artemis.service.parsing import (
    HEADER_LENGTH,
    BinaryPlanRequest,
    parse_binary_plan_request,
    parse_plan_request,
)
from artemis.service.settings import ServiceSettings

EGO = {"velocity": [3.0, 0.0], "acceleration": [0.0, 0.0], "driving_command": "left"}


def small_body() -> dict:
    points = np.arange(12, dtype="<f4").reshape(4, 3)
    return {
        "ego": EGO,
        "cameras": {
            n: base64.b64encode(bytes([i + 1]) * (10 + i)).decode()
            for i, n in enumerate(CAMERA_NAMES)
        },
        "lidar": {"points": base64.b64encode(points.tobytes()).decode(), "num_fields": 3},
        "options": {"proposals": True},
    }


def rejected(body: bytes, length: str | None) -> ApiError:
    with pytest.raises(ApiError) as info:
        parse_binary_plan_request(body, length)
    return info.value


def test_binary_body_carries_the_json_bodys_parts() -> None:
    body = small_body()
    raw, headers = binary_body(body, order=("cam_r0", "cam_l0", "cam_f0"))
    parsed = parse_binary_plan_request(raw, headers[HEADER_LENGTH])
    reference = parse_plan_request(json.dumps(body).encode())
    assert isinstance(parsed, BinaryPlanRequest)
    assert list(parsed.cameras) == ["cam_r0", "cam_l0", "cam_f0"]
    for name, text in reference.cameras.items():
        assert parsed.cameras[name] == base64.b64decode(text)
    assert parsed.lidar.points == base64.b64decode(reference.lidar.points)
    assert parsed.lidar.num_fields == 3
    assert parsed.ego == reference.ego and parsed.options == reference.options


@pytest.mark.parametrize(
    ("length", "status", "pattern"),
    [
        (None, 400, "needs the Inference-Header-Content-Length header"),
        ("abc", 400, "must be a byte count"),
        ("-3", 400, "must be a byte count"),
        ("0", 400, r"outside 1\.\."),
        ("99999999", 400, r"outside 1\.\."),
        ("5", 400, "invalid JSON"),
    ],
)
def test_bad_header_length_is_a_clear_400(length: str | None, status: int, pattern: str) -> None:
    raw, _ = binary_body(small_body())
    error = rejected(raw, length)
    assert error.status_code == status
    assert error.code in {"invalid_binary_body", "invalid_json"}
    assert re.search(pattern, error.message), error.message


@pytest.mark.parametrize("extra", [b"", b"x", b"\x00" * 7])
def test_sizes_must_add_up_to_the_binary_section(extra: bytes) -> None:
    raw, headers = binary_body(small_body())
    cut = raw[:-1] if not extra else raw + extra
    error = rejected(cut, headers[HEADER_LENGTH])
    assert error.status_code == 400 and error.code == "invalid_binary_body"
    assert "binary section holds" in error.message


@pytest.mark.parametrize(
    ("change", "field"),
    [
        (lambda h: h["cameras"]["cam_f0"].update(binary_data_size=0), "cameras.cam_f0"),
        (lambda h: h["lidar"].update(num_fields=2), "lidar.num_fields"),
        (lambda h: h["lidar"].pop("binary_data_size"), "lidar.binary_data_size"),
        (lambda h: h["lidar"].update(points="AAAA"), "lidar.points"),
        (lambda h: h["ego"].update(driving_command="reverse"), "ego.driving_command"),
    ],
)
def test_header_schema_errors_name_the_field(change, field: str) -> None:
    raw, headers = binary_body(small_body())
    length = int(headers[HEADER_LENGTH])
    header = json.loads(raw[:length])
    change(header)
    head = json.dumps(header).encode()
    error = rejected(head + raw[length:], str(len(head)))
    assert error.status_code == 422 and error.message.startswith(field), error.message


@pytest.fixture(scope="module")
def client(bundle_files: BundleFiles) -> TestClient:
    settings = ServiceSettings(bundle=bundle_files.bundle, workers=1, queue_size=4)
    with TestClient(create_app(settings)) as test_client:
        for _ in range(300):
            if test_client.get("/readyz").status_code == 200:
                break
            time.sleep(0.1)
        yield test_client


def test_binary_body_plans_what_the_json_body_plans(client: TestClient, scene_dir: Path) -> None:
    body = plan_body(scene_dir, proposals=True)
    raw, headers = binary_body(body, order=("cam_f0", "cam_r0", "cam_l0"))
    from_json = client.post("/plan", json=body)
    from_binary = client.post("/plan", content=raw, headers=headers)
    assert from_json.status_code == from_binary.status_code == 200, from_binary.text
    a, b = from_json.json(), from_binary.json()
    np.testing.assert_array_equal(poses(a["trajectory"]), poses(b["trajectory"]))
    for pa, pb in zip(a["proposals"], b["proposals"], strict=True):
        np.testing.assert_array_equal(poses(pa["trajectory"]), poses(pb["trajectory"]))
    assert a["routing"] == b["routing"]


def test_binary_body_errors_over_http(client: TestClient, scene_dir: Path) -> None:
    body = plan_body(scene_dir)
    raw, headers = binary_body(body)
    missing = client.post("/plan", content=raw, headers={"Content-Type": headers["Content-Type"]})
    assert missing.status_code == 400
    assert missing.json()["error"]["code"] == "invalid_binary_body"
    length = int(headers[HEADER_LENGTH])
    size = json.loads(raw[:length])["cameras"]["cam_l0"]["binary_data_size"]
    garbage = raw[:length] + b"\xff" * size + raw[length + size :]
    broken = client.post("/plan", content=garbage, headers=headers)
    assert broken.status_code == 422
    assert broken.json()["error"]["message"].startswith("cameras.cam_l0"), broken.text
    other = client.post("/plan", content=raw, headers={**headers, "Content-Type": "text/plain"})
    assert other.status_code == 415
    assert "application/octet-stream" in other.json()["error"]["message"]
    assert client.post("/plan", content=raw, headers=headers).status_code == 200
