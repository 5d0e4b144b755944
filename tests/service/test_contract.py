"""The strict contract in-process: parsing, bounded errors, image headers, the OpenAPI document.

Regression tests for the defects of issue 13 that need no server process (the live-server
versions are in tests/reliability).
"""

from __future__ import annotations

import base64
import json
from collections.abc import Iterator
from typing import Any

import pytest
from fastapi.testclient import TestClient
from hostile_payloads import encoded, jpeg_claiming, png_claiming
from service_bundle import BundleFiles, wait_ready

from artemis.service.app import create_app
from artemis.service.decode import decode_cameras, decode_image
from artemis.service.errors import ApiError, bounded, error_body, name_list
from artemis.service.image_header import image_header
from artemis.service.parsing import is_json_media_type, parse_plan_request
from artemis.service.request_features import status_features
from artemis.service.settings import MAX_ERROR_MESSAGE_CHARS, ServiceSettings

CAMS = ("cam_l0", "cam_f0", "cam_r0")
MAX_SAMPLES = 3


def request(**changes: Any) -> dict[str, Any]:
    body: dict[str, Any] = {
        "ego": {"velocity": [3, 0.5], "acceleration": [0, 0], "driving_command": "left"},
        "cameras": dict.fromkeys(CAMS, "AAAA"),
        "lidar": {"points": "AAAA", "num_fields": 3},
        "options": {"proposals": True, "samples": 1, "seed": 4},
    }
    for path, value in changes.items():
        section, key = path.split("__")
        body[section][key] = value
    return body


def rejected(body: bytes | dict[str, Any]) -> ApiError:
    raw = body if isinstance(body, bytes) else json.dumps(body).encode()
    with pytest.raises(ApiError) as info:
        parse_plan_request(raw)
    return info.value


def test_a_valid_body_parses() -> None:
    parsed = parse_plan_request(json.dumps(request()).encode())
    assert parsed.ego.velocity == [3.0, 0.5] and parsed.options.seed == 4


@pytest.mark.parametrize(
    ("path", "value"),
    [
        ("ego__velocity", [True, False]),
        ("ego__velocity", ["8", "0"]),
        ("lidar__num_fields", "6"),
        ("lidar__num_fields", 6.0),
        ("options__proposals", "yes"),
        ("options__proposals", 1),
        ("options__seed", "42"),
        ("options__seed", True),
        ("options__seed", 1.0),
        ("ego__velocity", [1e39, 0]),
        ("ego__velocity", [3.5e38, 0]),
        ("ego__acceleration", [-3.5e38, 0]),
        ("ego__acceleration", [1e308, 0]),
        ("ego__velocity", ["1e39", 0]),
        ("ego__velocity", [100.001, 0]),
        ("ego__acceleration", [0, 50.001]),
    ],
)
def test_wrong_types_and_out_of_bounds_are_422(path: str, value: Any) -> None:
    """Issue 13.1 and 13.3: lax types and float32 overflow are 422 naming the field."""
    error = rejected(request(**{path: value}))
    assert (error.status_code, error.code) == (422, "validation_error")
    assert error.message.startswith(path.replace("__", ".")), error.message


def test_bounds_are_inclusive() -> None:
    body = request(ego__velocity=[100, -100], ego__acceleration=[50, -50.0])
    assert parse_plan_request(json.dumps(body).encode()).ego.acceleration == [50.0, -50.0]


@pytest.mark.parametrize(
    ("raw", "says"),
    [
        (b'{"ego": 1, "ego": 2}', "duplicate key(s) ['ego']"),
        (b"[" * 50_000, "nested too deeply"),
        (b'{"ego": ', "invalid JSON"),
        (b'{"a": "\xff"}', "UTF-8"),
        (b"", "invalid JSON"),
        (b'{"x": ' + b"9" * 5000 + b"}", "invalid JSON"),
    ],
)
def test_malformed_json_is_400(raw: bytes, says: str) -> None:
    error = rejected(raw)
    assert (error.status_code, error.code) == (400, "invalid_json") and says in error.message


def test_validation_messages_are_bounded() -> None:
    options = {f"{'k' * 5000}{i}": i for i in range(500)}
    error = rejected(request(options__proposals=False) | {"options": options})
    assert len(error.message) < MAX_ERROR_MESSAGE_CHARS and "more error(s)" in error.message


def test_error_bodies_are_bounded_and_clean() -> None:
    """Issue 13.5: no object reprs, capped length, lone surrogates encodable."""
    text = bounded("cannot identify image file <_io.BytesIO object at 0x7f3a2c1b9e50> " * 100)
    assert "0x7f" not in text and len(text) == MAX_ERROR_MESSAGE_CHARS
    body = json.dumps(error_body("x", "key \ud800 " + "y" * 10**6, "id"), ensure_ascii=False)
    assert len(body.encode("utf-8")) < 4096
    assert name_list(["a" * 100, *map(str, range(99_999))]).endswith("and 99995 more")


def test_unknown_camera_list_is_capped() -> None:
    cameras = {**dict.fromkeys(CAMS, "AAAA"), **{f"bogus_{i}": "AAAA" for i in range(100_000)}}
    with pytest.raises(ApiError) as info:
        decode_cameras(cameras, CAMS, 10_000)
    assert info.value.code == "unknown_camera" and len(info.value.message) < 400
    assert "and 99995 more" in info.value.message


@pytest.mark.parametrize(
    ("data", "claim"),
    [
        (png_claiming(20000, 20000), ("PNG", 20000, 20000)),
        (jpeg_claiming(65500, 65500), ("JPEG", 65500, 65500)),
        (encoded("JPEG", size=(33, 17)), ("JPEG", 33, 17)),
        (encoded("PNG", "P", (5, 9)), ("PNG", 5, 9)),
        (b"GIF89a", None),
        (b"\xff\xd8\xff", None),
    ],
)
def test_image_header_claims(data: bytes, claim: tuple[str, int, int] | None) -> None:
    assert image_header(data) == claim


def test_decompression_bombs_are_422_from_the_header() -> None:
    """Issue 13.2: the claimed size is named; Pillow never decodes (or refuses) the bomb."""
    assert len(png_claiming(20000, 20000)) == 45
    for data, claim in (
        (png_claiming(20000, 20000), "20000×20000"),
        (jpeg_claiming(65500, 65500), "65500×65500"),
    ):
        with pytest.raises(ApiError) as info:
            decode_image(base64.b64encode(data).decode(), "cameras.cam_f0", 4096 * 4096)
        assert info.value.code == "invalid_image"
        assert info.value.message.startswith("cameras.cam_f0: ") and claim in info.value.message
    # Above the service's limit, Pillow's own DecompressionBombError is a 422 too.
    with pytest.raises(ApiError) as info:
        decode_image(base64.b64encode(png_claiming(20000, 20000)).decode(), "cameras.cam_r0", 10**9)
    assert info.value.code == "invalid_image" and "cameras.cam_r0" in info.value.message


def test_float32_overflow_in_features_is_422() -> None:
    """Issue 13.1, behind the schema: a float64 that float32 cannot hold never reaches ORT."""
    with pytest.raises(ApiError) as info:
        status_features([3.5e38, 0], [0, 0], "left")
    assert (info.value.status_code, info.value.code) == (422, "validation_error")
    assert info.value.message.startswith("ego:")


@pytest.mark.parametrize(
    ("content_type", "ok"),
    [
        (None, True),
        ("application/json; charset=utf-8", True),
        ("application/problem+json", True),
        ("text/json", False),
        ("text/plain", False),
    ],
)
def test_json_media_types(content_type: str | None, ok: bool) -> None:
    assert is_json_media_type(content_type) is ok


@pytest.fixture(scope="module")
def client(bundle_files: BundleFiles) -> Iterator[TestClient]:
    settings = ServiceSettings(bundle=bundle_files.bundle, threads=1, max_samples=MAX_SAMPLES)
    with TestClient(create_app(settings)) as test_client:
        wait_ready(test_client)
        yield test_client


def test_openapi_describes_the_real_contract(client: TestClient) -> None:
    """Issue 13.4: required cameras, base64 content, ranges, /metrics as text, no 429."""
    doc = client.get("/openapi.json").json()
    schemas = doc["components"]["schemas"]
    cameras = schemas["PlanRequest"]["properties"]["cameras"]
    assert cameras["required"] == list(CAMS) and cameras["additionalProperties"] is False
    image = cameras["properties"]["cam_f0"]
    assert image["contentEncoding"] == "base64"
    assert [a["contentMediaType"] for a in image["anyOf"]] == ["image/jpeg", "image/png"]
    points = schemas["LidarIn"]["properties"]["points"]
    assert (points["contentEncoding"], points["contentMediaType"]) == (
        "base64",
        "application/octet-stream",
    )
    fields = schemas["LidarIn"]["properties"]["num_fields"]
    assert (fields["minimum"], fields["maximum"]) == (3, 64)
    velocity = schemas["EgoIn"]["properties"]["velocity"]["items"]
    assert (velocity["minimum"], velocity["maximum"]) == (-100, 100)
    assert schemas["OptionsIn"]["properties"]["samples"]["maximum"] == MAX_SAMPLES
    metrics = doc["paths"]["/metrics"]["get"]["responses"]["200"]["content"]
    assert list(metrics) == ["text/plain"]
    assert client.get("/metrics").headers["content-type"].startswith("text/plain")
    statuses = {
        s for path in doc["paths"].values() for op in path.values() for s in op["responses"]
    }
    assert "429" not in statuses
    assert {"400", "408", "413", "415", "422", "503"} <= set(
        doc["paths"]["/plan"]["post"]["responses"]
    )
    assert "securitySchemes" not in doc["components"]


def test_openapi_example_is_answered_200(client: TestClient) -> None:
    doc = client.get("/openapi.json").json()
    body = doc["paths"]["/plan"]["post"]["requestBody"]
    assert body["required"] is True
    example = body["content"]["application/json"]["example"]
    response = client.post("/plan", json=example)
    assert response.status_code == 200, response.text


def test_openapi_declares_bearer_auth_with_a_key(bundle_files: BundleFiles) -> None:
    app = create_app(ServiceSettings(bundle=bundle_files.bundle, api_key="k"))
    doc = app.openapi()  # before start-up: the default camera names
    assert doc["components"]["securitySchemes"]["bearer"]["scheme"] == "bearer"
    assert doc["paths"]["/plan"]["post"]["security"] == [{"bearer": []}]
    assert "security" not in doc["paths"]["/healthz"]["get"]
    assert doc["components"]["schemas"]["PlanRequest"]["properties"]["cameras"]["required"] == list(
        CAMS
    )
