"""The hostile catalogue: malformed, hostile or merely odd requests against a real server.

Each case states the status and ``code`` it must get (odd but valid input must plan: 200),
every error comes in the envelope with the request id and stays ≤ 4 KB, and afterwards the
server is healthy: ``/healthz`` answers and a valid ``/plan`` still gets 200. Each defect of
issue 13 is one or more cases here (marked "issue 13.N").
"""

from __future__ import annotations

import base64
import json
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
from hostile_payloads import encoded, jpeg_claiming, png_claiming
from rawhttp import RawResponse, exchange, request_head
from service_bundle import BundleFiles, plan_body
from service_server import ServerProcess, serve_until_done

MAX_BODY = 4 * 2**20
MAX_POINTS = 50_000
MAX_SAMPLES = 4
READ_TIMEOUT_S = 1.5
MAX_ERROR_BODY = 4096
MARK = 12345.5  # a number in the body that a case replaces with a raw JSON literal


@dataclass(frozen=True)
class Case:
    name: str
    send: Callable[[ServerProcess, dict[str, Any]], RawResponse | None]
    status: int | None  # None: the client leaves, there is no answer to check
    code: str | None = None  # None with 200
    says: str = ""  # must appear in the message


def b64(data: bytes) -> str:
    return base64.b64encode(data).decode("ascii")


def changed(body: dict[str, Any], path: str, value: Any) -> dict[str, Any]:
    """A deep copy of ``body`` with ``path`` (dotted) set to ``value`` (``KeyError``: deleted)."""
    body = json.loads(json.dumps(body))
    *parents, last = path.split(".")
    node = body
    for key in parents:
        node = node[key]
    index: Any = int(last) if isinstance(node, list) else last
    if value is KeyError:
        del node[index]
    else:
        node[index] = value
    return body


def post(
    server: ServerProcess,
    content: bytes | Iterator[bytes],
    headers: dict[str, str] | None = None,
    method: str = "POST",
    path: str = "/plan",
) -> RawResponse:
    response = httpx.request(
        method,
        server.url + path,
        content=content,
        headers={
            "content-type": "application/json",
            "x-request-id": "hostile-1",
            **(headers or {}),
        },
        timeout=60.0,
    )
    return RawResponse(response.status_code, dict(response.headers), response.content)


def body_case(name: str, path: str, value: Any, status: int, code: str | None, says: str = ""):
    def send(server: ServerProcess, base: dict[str, Any]) -> RawResponse:
        return post(server, json.dumps(changed(base, path, value)).encode())

    return Case(name, send, status, code, says)


def literal_case(name: str, path: str, literal: str, status: int, code: str, says: str = ""):
    """``path`` set to a raw JSON literal (NaN, 1e400, …) that ``json.dumps`` will not write."""

    def send(server: ServerProcess, base: dict[str, Any]) -> RawResponse:
        text = json.dumps(changed(base, path, MARK)).replace(str(MARK), literal, 1)
        return post(server, text.encode())

    return Case(name, send, status, code, says)


def text_case(name: str, make: Callable[[dict[str, Any]], bytes], status: int, code: str, says=""):
    return Case(name, lambda server, base: post(server, make(base)), status, code, says)


def header_case(name: str, headers: dict[str, str], status: int, code: str | None, says=""):
    return Case(
        name,
        lambda server, base: post(server, json.dumps(base).encode(), headers),
        status,
        code,
        says,
    )


def method_case(method: str, path: str, status: int, code: str) -> Case:
    def send(server: ServerProcess, base: dict[str, Any]) -> RawResponse:
        return post(server, b"", method=method, path=path)

    return Case(f"{method} {path}", send, status, code)


def raw_case(
    name: str,
    make: Callable[[ServerProcess, dict[str, Any]], list[bytes]],
    status: int | None,
    code: str | None,
    says: str = "",
    pause_s: float = 0.0,
    leave: bool = False,
) -> Case:
    def send(server: ServerProcess, base: dict[str, Any]) -> RawResponse | None:
        return exchange(server.port, make(server, base), pause_s=pause_s, close_after_send=leave)

    return Case(name, send, status, code, says)


def _head(length: int | None, **headers: str) -> bytes:
    return request_head(
        "POST",
        "/plan",
        {"Content-Type": "application/json", "X-Request-ID": "hostile-1", **headers},
        length,
    )


def _chunked(data: bytes, size: int = 65536) -> list[bytes]:
    parts = [
        b"%x\r\n%s\r\n" % (len(data[i : i + size]), data[i : i + size])
        for i in range(0, len(data), size)
    ]
    return [*parts, b"0\r\n\r\n"]


def _points(rows: int, fields: int, fill: float | None = None) -> dict[str, Any]:
    cloud = np.random.default_rng(0).uniform(-20, 20, (rows, fields)).astype("<f4")
    if fill is not None:
        cloud[rows // 2, 1] = fill
    return {"points": b64(cloud.tobytes()), "num_fields": fields}


def _many_cameras(base: dict[str, Any]) -> bytes:
    body = changed(
        base, "cameras", {**base["cameras"], **{f"bogus_{i}": "AAAA" for i in range(100_000)}}
    )
    return json.dumps(body).encode()


def _duplicate_camera(base: dict[str, Any]) -> bytes:
    text = json.dumps(base)
    first = f'"cam_f0": "{base["cameras"]["cam_f0"]}"'
    return text.replace(first, f'{first}, "cam_f0": "{b64(encoded("PNG"))}"', 1).encode()


def _nested_value(depth: int) -> Callable[[dict[str, Any]], bytes]:
    def make(base: dict[str, Any]) -> bytes:
        text = json.dumps(changed(base, "options.seed", MARK))
        return text.replace(str(MARK), "[" * depth + "1" + "]" * depth, 1).encode()

    return make


CATALOGUE: list[Case] = [
    # issue 13.3: lax types
    body_case(
        "velocity bools", "ego.velocity", [True, False], 422, "validation_error", "ego.velocity.0"
    ),
    body_case(
        "velocity strings", "ego.velocity", ["8", "0"], 422, "validation_error", "ego.velocity.0"
    ),
    body_case(
        "num_fields string", "lidar.num_fields", "6", 422, "validation_error", "lidar.num_fields"
    ),
    literal_case(
        "num_fields 6.0", "lidar.num_fields", "6.0", 422, "validation_error", "lidar.num_fields"
    ),
    body_case(
        "proposals 'yes'", "options.proposals", "yes", 422, "validation_error", "options.proposals"
    ),
    body_case("proposals 1", "options.proposals", 1, 422, "validation_error", "options.proposals"),
    body_case("seed '42'", "options.seed", "42", 422, "validation_error", "options.seed"),
    body_case("seed true", "options.seed", True, 422, "validation_error", "options.seed"),
    literal_case("seed 1.0", "options.seed", "1.0", 422, "validation_error", "options.seed"),
    body_case("seed 2**64", "options.seed", 2**64, 422, "validation_error", "options.seed"),
    body_case("samples -1", "options.samples", -1, 422, "validation_error", "options.samples"),
    body_case(
        "samples over limit",
        "options.samples",
        MAX_SAMPLES + 1,
        422,
        "too_many_samples",
        "options.samples",
    ),
    body_case(
        "command 'LEFT'",
        "ego.driving_command",
        "LEFT",
        422,
        "validation_error",
        "ego.driving_command",
    ),
    body_case(
        "velocity of 3", "ego.velocity", [1.0, 0.0, 0.0], 422, "validation_error", "ego.velocity"
    ),
    body_case("ego missing", "ego", KeyError, 422, "validation_error", "ego"),
    # issue 13.1: float32 overflow and the physical bounds
    literal_case(
        "velocity 1e39", "ego.velocity.0", "1e39", 422, "validation_error", "ego.velocity.0"
    ),
    literal_case(
        "acceleration 1e308",
        "ego.acceleration.1",
        "1e308",
        422,
        "validation_error",
        "ego.acceleration.1",
    ),
    literal_case(
        "velocity 3.5e38", "ego.velocity.1", "3.5e38", 422, "validation_error", "ego.velocity.1"
    ),
    literal_case(
        "velocity -3.5e38", "ego.velocity.0", "-3.5e38", 422, "validation_error", "ego.velocity.0"
    ),
    body_case(
        "velocity '1e39'", "ego.velocity", ["1e39", 0.0], 422, "validation_error", "ego.velocity.0"
    ),
    body_case(
        "speed 100.5 m/s",
        "ego.velocity",
        [100.5, 0.0],
        422,
        "validation_error",
        "less than or equal to 100",
    ),
    body_case(
        "accel -50.5 m/s²",
        "ego.acceleration",
        [0.0, -50.5],
        422,
        "validation_error",
        "ego.acceleration.1",
    ),
    body_case("speed at the bound", "ego.velocity", [100.0, -100.0], 200, None),
    # NaN and infinities
    literal_case("velocity NaN", "ego.velocity.0", "NaN", 422, "validation_error", "finite"),
    literal_case(
        "velocity Infinity", "ego.velocity.0", "Infinity", 422, "validation_error", "ego.velocity.0"
    ),
    literal_case(
        "acceleration -Infinity",
        "ego.acceleration.0",
        "-Infinity",
        422,
        "validation_error",
        "ego.acceleration.0",
    ),
    literal_case(
        "velocity 1e400", "ego.velocity.0", "1e400", 422, "validation_error", "ego.velocity.0"
    ),
    body_case(
        "LiDAR NaN", "lidar", _points(100, 3, float("nan")), 422, "invalid_lidar", "non-finite"
    ),
    body_case(
        "LiDAR inf", "lidar", _points(100, 4, float("inf")), 422, "invalid_lidar", "non-finite"
    ),
    # issue 13.2: image bombs, odd modes and sizes
    body_case(
        "PNG bomb 20000²",
        "cameras.cam_f0",
        b64(png_claiming(20000, 20000)),
        422,
        "invalid_image",
        "cameras.cam_f0: PNG header claims 20000×20000",
    ),
    body_case(
        "JPEG bomb 65500²",
        "cameras.cam_l0",
        b64(jpeg_claiming(65500, 65500)),
        422,
        "invalid_image",
        "cameras.cam_l0: JPEG header claims 65500×65500",
    ),
    body_case(
        "PNG claims 0×0",
        "cameras.cam_r0",
        b64(png_claiming(0, 0)),
        422,
        "invalid_image",
        "cameras.cam_r0",
    ),
    body_case(
        "PNG header only",
        "cameras.cam_f0",
        b64(png_claiming(64, 36)),
        422,
        "invalid_image",
        "cameras.cam_f0",
    ),
    body_case(
        "truncated JPEG",
        "cameras.cam_f0",
        b64(encoded("JPEG")[:300]),
        422,
        "invalid_image",
        "cameras.cam_f0",
    ),
    body_case("GIF", "cameras.cam_f0", b64(encoded("GIF")), 422, "invalid_image", "GIF"),
    body_case(
        "random bytes",
        "cameras.cam_r0",
        b64(bytes(range(256)) * 4),
        422,
        "invalid_image",
        "cameras.cam_r0",
    ),
    body_case(
        "cameras of two sizes",
        "cameras.cam_f0",
        b64(encoded("PNG", size=(64, 36))),
        422,
        "invalid_image",
        "differ in size",
    ),
    body_case(
        "base64 with newlines",
        "cameras.cam_f0",
        base64.encodebytes(encoded("PNG")).decode(),
        422,
        "invalid_base64",
        "cameras.cam_f0",
    ),
    body_case(
        "base64 url-safe",
        "cameras.cam_f0",
        base64.urlsafe_b64encode(b"\xfb\xff" * 30).decode(),
        422,
        "invalid_base64",
        "cameras.cam_f0",
    ),
    body_case("empty image", "cameras.cam_l0", "", 422, "invalid_base64", "cameras.cam_l0"),
    *[
        body_case(
            f"{fmt} {mode} cameras plan",
            "cameras",
            {name: b64(encoded(fmt, mode, (33, 17))) for name in ("cam_l0", "cam_f0", "cam_r0")},
            200,
            None,
        )
        for fmt, mode in (
            ("JPEG", "CMYK"),
            ("JPEG", "L"),
            ("PNG", "I;16"),
            ("PNG", "P"),
            ("PNG", "1"),
            ("PNG", "LA"),
        )
    ],
    body_case(
        "1×1 cameras plan",
        "cameras",
        {n: b64(encoded("PNG", size=(1, 1))) for n in ("cam_l0", "cam_f0", "cam_r0")},
        200,
        None,
    ),
    # LiDAR byte and field counts
    body_case(
        "LiDAR 13 bytes", "lidar.points", b64(b"\0" * 13), 422, "invalid_lidar", "not a multiple"
    ),
    body_case("LiDAR fields 2", "lidar.num_fields", 2, 422, "validation_error", "lidar.num_fields"),
    body_case(
        "LiDAR fields 65", "lidar.num_fields", 65, 422, "validation_error", "lidar.num_fields"
    ),
    body_case(
        "LiDAR too many points",
        "lidar",
        _points(MAX_POINTS + 1, 3),
        422,
        "too_many_points",
        "lidar.points",
    ),
    body_case("LiDAR empty", "lidar.points", "", 422, "invalid_base64", "lidar.points"),
    body_case("LiDAR 64 fields plan", "lidar", _points(500, 64), 200, None),
    body_case("LiDAR one point plans", "lidar", _points(1, 3), 200, None),
    # issue 13.5: unknown, duplicate and unicode keys; bounded messages
    body_case(
        "unknown camera", "cameras.cam_b0", b64(encoded("PNG")), 422, "unknown_camera", "cam_b0"
    ),
    text_case("100k unknown cameras", _many_cameras, 422, "unknown_camera", "and 99995 more"),
    body_case("missing camera", "cameras.cam_r0", KeyError, 422, "missing_camera", "cam_r0"),
    text_case("duplicate camera key", _duplicate_camera, 400, "invalid_json", "duplicate"),
    text_case(
        "duplicate top-level key",
        lambda b: json.dumps(b).replace('{"ego"', '{"ego": 1, "ego"', 1).encode(),
        400,
        "invalid_json",
        "'ego'",
    ),
    body_case(
        "unicode camera key",
        "cameras",
        {"cäm_f0": "AAAA", "cam_l0": "AAAA", "cam_r0": "AAAA"},
        422,
        "missing_camera",
        "cam_f0",
    ),
    text_case(
        "lone surrogate key",
        lambda b: json.dumps(changed(b, "options", {"\ud800x": 1})).encode(),
        422,
        "validation_error",
        "options",
    ),
    body_case("unknown option", "options.turbo", True, 422, "validation_error", "options.turbo"),
    body_case("1 MB key", "options", {"k" * 2**20: 1}, 422, "validation_error", "options.kkkk"),
    # deep nesting, wrong JSON
    text_case(
        "100k open brackets", lambda b: b"[" * 100_000, 400, "invalid_json", "nested too deeply"
    ),
    text_case(
        "nested 5000 deep in a field", _nested_value(5000), 400, "invalid_json", "nested too deeply"
    ),
    text_case(
        "nested 50 deep in a field", _nested_value(50), 422, "validation_error", "options.seed"
    ),
    text_case("top-level array", lambda b: b"[]", 422, "validation_error", "body"),
    text_case("top-level null", lambda b: b"null", 422, "validation_error", "body"),
    text_case("empty body", lambda b: b"", 400, "invalid_json", "body"),
    text_case(
        "truncated JSON", lambda b: json.dumps(b).encode()[:5000], 400, "invalid_json", "body"
    ),
    text_case("invalid UTF-8", lambda b: b'{"ego": "\xff\xfe"}', 400, "invalid_json", "body"),
    Case(
        "UTF-8 BOM is tolerated",
        lambda server, b: post(server, b"\xef\xbb\xbf" + json.dumps(b).encode()),
        200,
    ),
    # truncated, oversized and chunked bodies
    text_case("over the limit", lambda b: b" " * (MAX_BODY + 1), 413, "body_too_large", "exceeds"),
    Case(
        "over the limit, streamed",
        lambda server, base: post(server, iter([b" " * 65536] * (MAX_BODY // 65536 + 2))),
        413,
        "body_too_large",
        "exceeds",
    ),
    raw_case(
        "chunked body plans",
        lambda s, b: [
            _head(None, **{"Transfer-Encoding": "chunked"}),
            *_chunked(json.dumps(b).encode()),
        ],
        200,
        None,
    ),
    raw_case(
        "half a body, then silence",
        lambda s, b: [_head(len(json.dumps(b))), json.dumps(b).encode()[:1000]],
        408,
        "read_timeout",
        "1.5 s",
    ),
    raw_case(
        "trickled body",
        lambda s, b: [
            _head(len(json.dumps(b))),
            *[json.dumps(b).encode()[i : i + 1] for i in range(6)],
        ],
        408,
        "read_timeout",
        pause_s=0.4,
    ),
    raw_case(
        "client leaves mid-body",
        lambda s, b: [_head(len(json.dumps(b))), json.dumps(b).encode()[:1000]],
        None,
        None,
        leave=True,
    ),
    # content types and methods
    header_case(
        "text/plain", {"content-type": "text/plain"}, 415, "unsupported_media_type", "text/plain"
    ),
    header_case(
        "form", {"content-type": "application/x-www-form-urlencoded"}, 415, "unsupported_media_type"
    ),
    header_case(
        "multipart",
        {"content-type": "multipart/form-data; boundary=x"},
        415,
        "unsupported_media_type",
    ),
    header_case(
        "+json media type plans",
        {"content-type": "application/vnd.artemis+json; charset=utf-8"},
        200,
        None,
    ),
    header_case(
        "hostile request id", {"x-request-id": "../../etc/passwd;<script>" * 20}, 200, None
    ),
    method_case("GET", "/plan", 405, "method_not_allowed"),
    method_case("PUT", "/plan", 405, "method_not_allowed"),
    method_case("DELETE", "/plan", 405, "method_not_allowed"),
    method_case("POST", "/healthz", 405, "method_not_allowed"),
    method_case("GET", "/nowhere", 404, "not_found"),
]


@pytest.fixture(scope="module")
def server(
    bundle_files: BundleFiles, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[ServerProcess]:
    yield from serve_until_done(
        bundle_files.bundle,
        tmp_path_factory.mktemp("hostile") / "server.log",
        ARTEMIS_MAX_BODY_BYTES=str(MAX_BODY),
        ARTEMIS_MAX_POINTS=str(MAX_POINTS),
        ARTEMIS_MAX_SAMPLES=str(MAX_SAMPLES),
        ARTEMIS_READ_TIMEOUT_S=str(READ_TIMEOUT_S),
    )


@pytest.fixture(scope="module")
def base_body(scene_dir: Path) -> dict[str, Any]:
    return plan_body(scene_dir)


def test_catalogue_is_large_enough() -> None:
    assert len(CATALOGUE) >= 40 and len({case.name for case in CATALOGUE}) == len(CATALOGUE)


@pytest.mark.parametrize("case", CATALOGUE, ids=[case.name for case in CATALOGUE])
def test_hostile_request(server: ServerProcess, base_body: dict[str, Any], case: Case) -> None:
    response = case.send(server, base_body)
    if case.status is None:
        assert response is None
    else:
        assert response is not None and response.status == case.status, (
            response.status if response else None,
            response.body[:500] if response else None,
        )
        if case.status == 200:
            assert len(json.loads(response.body)["trajectory"]) == 8
        else:
            assert len(response.body) <= MAX_ERROR_BODY, len(response.body)
            error = json.loads(response.body)["error"]
            assert set(error) == {"code", "message", "request_id"}
            assert error["code"] == case.code, error
            assert case.says in error["message"], error
            assert " at 0x" not in error["message"], error
            assert error["request_id"] == response.headers["x-request-id"]
    assert server.get("/healthz").status_code == 200
    ok = httpx.post(server.url + "/plan", json=base_body, timeout=60.0)
    assert ok.status_code == 200, ok.text[:500]
    assert server.process.poll() is None


def test_http_framing_errors_are_refused_and_harmless(server: ServerProcess) -> None:
    """A request line the HTTP parser cannot read never reaches the app: uvicorn answers its
    own 400 (no envelope is possible before there is a request) and the server stays up."""
    for request in (
        b"BREW /plan HTCPCP/1.0 nonsense\r\n\r\n",
        b"POST /plan HTTP/1.1\r\nHost: x\r\nContent-Length: 12abc\r\n\r\n{}",
        b"POST /plan HTTP/1.1\r\nHost: x\r\nContent-Length: 2\r\nContent-Length: 3\r\n\r\n{}",
    ):
        response = exchange(server.port, [request], timeout_s=10)
        assert response is not None and response.status == 400, request
        assert server.get("/healthz").status_code == 200
