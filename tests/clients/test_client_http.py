"""The SDK against real ``artemis serve`` processes: sync and async, builders, retries, errors,
the CLI with its plot, and the typed models checked against the server's OpenAPI document."""

from __future__ import annotations

import asyncio
import http.server
import json
import pickle
import re
import shlex
import subprocess
import sys
import threading
from pathlib import Path
from typing import ClassVar

import httpx
import numpy as np
import pytest
from PIL import Image
from schema_types import property_types
from service_bundle import CAMERAS, SCENE_SPLIT, offline_plan, scene_points
from service_server import ServerProcess, free_port

from artemis_client import (
    ArtemisClient,
    AsyncArtemisClient,
    AuthenticationError,
    BadRequestError,
    ConnectionFailedError,
    OverloadedError,
    PayloadTooLargeError,
    PlanRequestBuilder,
    request_from_scene,
)
from artemis_client import models as client_models
from artemis_client._core import RetryPolicy
from artemis_client.cli import main as cli_main

WORLD_SUBDIR = "world"


def scene_token(scene_dir: Path) -> str:
    (log,) = sorted((scene_dir / WORLD_SUBDIR / "navsim_logs" / SCENE_SPLIT).glob("*.pkl"))
    with log.open("rb") as handle:
        return pickle.load(handle)[3]["token"]


def builder_from_files(scene_dir: Path) -> PlanRequestBuilder:
    ego = json.loads((scene_dir / "ego.json").read_text())
    builder = PlanRequestBuilder().ego(ego["velocity"], ego["acceleration"], ego["driving_command"])
    builder.cameras({name: scene_dir / f"{name.upper()}.jpg" for name in CAMERAS})
    return builder.lidar(scene_dir / "lidar.pcd")


def test_sync_plan_from_scene_token_matches_offline_pipeline(
    server: ServerProcess, scene_dir: Path, bundle_files
) -> None:
    request = request_from_scene(scene_dir / WORLD_SUBDIR, SCENE_SPLIT, scene_token(scene_dir))
    with ArtemisClient(server.url) as client:
        plan = client.plan(request.options(proposals=True))
        assert client.health().status == "ok"
        assert client.ready()
        model = client.model()
    expected, _ = offline_plan(bundle_files.bundle, scene_dir, proposals=True)
    np.testing.assert_allclose(plan.trajectory_array(), expected.trajectory[0], atol=1e-5)
    assert plan.router_weights().shape == expected.router_weights[0].shape
    assert len(plan.proposals) == expected.proposals.shape[1]
    assert plan.model.name == model["name"]
    assert plan.request_id


@pytest.mark.parametrize("asynchronous", [False, True])
def test_binary_and_json_bodies_plan_alike(
    server: ServerProcess, scene_dir: Path, asynchronous: bool
) -> None:
    """The SDK sends the binary body by default; ``binary=False`` sends JSON: same plan."""
    request = builder_from_files(scene_dir).options(proposals=True).build()

    async def both_async() -> list:
        plans = []
        for binary in (True, False):
            async with AsyncArtemisClient(server.url, binary=binary) as client:
                plans.append(await client.plan(request))
        return plans

    if asynchronous:
        binary_plan, json_plan = asyncio.run(both_async())
    else:
        with ArtemisClient(server.url) as client, ArtemisClient(server.url, binary=False) as other:
            binary_plan, json_plan = client.plan(request), other.plan(request)
    np.testing.assert_array_equal(binary_plan.trajectory_array(), json_plan.trajectory_array())
    assert binary_plan.routing == json_plan.routing
    assert [p.trajectory for p in binary_plan.proposals] == [
        p.trajectory for p in json_plan.proposals
    ]


def _reply_json(handler: http.server.BaseHTTPRequestHandler, status: int, content: bytes) -> None:
    handler.send_response(status)
    handler.send_header("Content-Type", "application/json")
    handler.send_header("Content-Length", str(len(content)))
    handler.end_headers()
    handler.wfile.write(content)


class _JsonOnlyProxy(http.server.BaseHTTPRequestHandler):
    """In front of the real server, what a server from before the binary body does: 415
    for ``application/octet-stream``, everything else forwarded."""

    upstream = ""
    seen: ClassVar[list[str]] = []

    def do_POST(self) -> None:
        body = self.rfile.read(int(self.headers["Content-Length"]))
        media = self.headers.get("Content-Type", "")
        type(self).seen.append(media)
        if media.startswith("application/octet-stream"):
            answer = json.dumps(
                {
                    "error": {
                        "code": "unsupported_media_type",
                        "message": "body: send application/json",
                        "request_id": "old",
                    }
                }
            )
            status, content = 415, answer.encode()
        else:
            response = httpx.post(
                self.upstream + self.path,
                content=body,
                headers={"Content-Type": media},
                timeout=60,
            )
            status, content = response.status_code, response.content
        _reply_json(self, status, content)

    def log_message(self, *args: object) -> None:
        return


def test_a_server_without_the_binary_body_gets_json(server: ServerProcess, scene_dir: Path) -> None:
    _JsonOnlyProxy.upstream, _JsonOnlyProxy.seen = server.url, []
    proxy = http.server.ThreadingHTTPServer(("127.0.0.1", 0), _JsonOnlyProxy)
    thread = threading.Thread(target=proxy.serve_forever, daemon=True)
    thread.start()
    try:
        url = f"http://127.0.0.1:{proxy.server_address[1]}"
        with ArtemisClient(url) as old, ArtemisClient(server.url) as new:
            first = old.plan(builder_from_files(scene_dir))
            second = old.plan(builder_from_files(scene_dir))
            direct = new.plan(builder_from_files(scene_dir))
            assert old.binary is False and new.binary is True
    finally:
        proxy.shutdown()
        proxy.server_close()
    assert _JsonOnlyProxy.seen[0].startswith("application/octet-stream")
    assert all(media.startswith("application/json") for media in _JsonOnlyProxy.seen[1:])
    assert len(_JsonOnlyProxy.seen) == 3
    np.testing.assert_array_equal(first.trajectory_array(), direct.trajectory_array())
    np.testing.assert_array_equal(second.trajectory_array(), direct.trajectory_array())


def test_builders_from_files_arrays_and_pil_agree(server: ServerProcess, scene_dir: Path) -> None:
    images = {n: Image.open(scene_dir / f"{n.upper()}.jpg").convert("RGB") for n in CAMERAS}
    ego = json.loads((scene_dir / "ego.json").read_text())
    with ArtemisClient(server.url) as client:
        from_files = client.plan(builder_from_files(scene_dir))
        from_pil = client.plan(
            PlanRequestBuilder()
            .ego(ego["velocity"], ego["acceleration"], ego["driving_command"])
            .cameras({n: img for n, img in images.items()})
            .lidar(scene_points(scene_dir))
        )
        from_arrays = client.plan(
            PlanRequestBuilder()
            .ego(ego["velocity"], ego["acceleration"], ego["driving_command"])
            .cameras({n: np.asarray(img) for n, img in images.items()})
            .lidar(scene_points(scene_dir))
        )
    # Re-encoding the JPEG changes pixels slightly; the plan may move by little.
    np.testing.assert_allclose(from_pil.trajectory_array(), from_arrays.trajectory_array())
    assert np.abs(from_files.trajectory_array() - from_pil.trajectory_array()).max() < 0.5


def test_async_client(server: ServerProcess, scene_dir: Path) -> None:
    async def run() -> tuple:
        async with AsyncArtemisClient(server.url) as client:
            assert await client.ready(wait=10)
            plans = await asyncio.gather(
                *[
                    client.plan(builder_from_files(scene_dir).options(samples=2, seed=3))
                    for _ in range(2)
                ]
            )
            return plans, await client.experts(), (await client.health()).status

    plans, experts, health = asyncio.run(run())
    assert health == "ok"
    assert len(plans[0].samples) == 2
    np.testing.assert_allclose(
        client_models.poses_to_array(plans[0].samples[1]),
        client_models.poses_to_array(plans[1].samples[1]),
    )
    assert experts.model_dump()


def test_errors_are_typed_and_carry_the_request_id(
    server: ServerProcess, secured_server: ServerProcess, scene_dir: Path, api_key: str
) -> None:
    body = builder_from_files(scene_dir).build().model_dump(mode="json")
    with ArtemisClient(server.url, retry=RetryPolicy(max_retries=0)) as client:
        bad = dict(body, lidar={"points": "not base64!", "num_fields": 6})
        with pytest.raises(BadRequestError) as excinfo:
            client.plan(bad)
        assert excinfo.value.status in (400, 422) and excinfo.value.request_id
        assert "lidar" in excinfo.value.message
        huge = dict(body, cameras={**body["cameras"], "cam_f0": "A" * (5 * 2**20)})
        with pytest.raises(PayloadTooLargeError) as excinfo:
            client.plan(huge)
        assert excinfo.value.status == 413
    with ArtemisClient(secured_server.url) as client:
        with pytest.raises(AuthenticationError) as excinfo:
            client.experts()
        assert excinfo.value.status == 401 and excinfo.value.request_id
    with ArtemisClient(secured_server.url, api_key=api_key) as client:
        assert client.plan(body).trajectory
    with (
        ArtemisClient(
            f"http://127.0.0.1:{free_port()}",
            connect_timeout_s=0.5,
            retry=RetryPolicy(max_retries=1, backoff_base_s=0.01),
        ) as client,
        pytest.raises(ConnectionFailedError),
    ):
        client.health()


class _WarmingUp(http.server.BaseHTTPRequestHandler):
    """A service that answers but never gets ready: ``/readyz`` is 503, as during warm-up."""

    def do_GET(self) -> None:
        _reply_json(self, 503, b'{"status": "warming up"}')

    def log_message(self, *args: object) -> None:
        return


def test_ready_tells_nothing_listening_from_not_ready() -> None:
    """``ready(wait=...)`` names the URL where nothing answers, and says "not ready" only
    where a service answered and stayed unready."""
    nowhere = f"http://127.0.0.1:{free_port()}"
    with ArtemisClient(nowhere) as client:
        with pytest.raises(ConnectionFailedError, match=f"cannot reach the service at {nowhere}"):
            client.ready(wait=0.3)
        assert client.ready() is False
    warming = http.server.ThreadingHTTPServer(("127.0.0.1", 0), _WarmingUp)
    threading.Thread(target=warming.serve_forever, daemon=True).start()
    try:
        url = f"http://127.0.0.1:{warming.server_address[1]}"
        with (
            ArtemisClient(url) as client,
            pytest.raises(TimeoutError, match=r"service not ready after 0\.3 s"),
        ):
            client.ready(wait=0.3)
    finally:
        warming.shutdown()
        warming.server_close()


def test_retries_on_503_until_served(
    server: ServerProcess, scene_dir: Path, max_samples: int
) -> None:
    body = builder_from_files(scene_dir).options(samples=max_samples, proposals=True, seed=1)
    request = body.build()

    def burst(policy: RetryPolicy) -> list[object]:
        results: list[object] = []
        lock = threading.Lock()

        def fire() -> None:
            with ArtemisClient(server.url, retry=policy, timeout_s=120) as client:
                try:
                    outcome: object = client.plan(request)
                except OverloadedError as exc:
                    outcome = exc
            with lock:
                results.append(outcome)

        threads = [threading.Thread(target=fire) for _ in range(5)]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join(300)
        return results

    refused = [r for r in burst(RetryPolicy(max_retries=0)) if isinstance(r, OverloadedError)]
    assert refused, "five concurrent requests on 1 worker + 1 queue slot must shed some"
    assert all(r.status == 503 and r.retry_after == 1.0 for r in refused)
    served = burst(RetryPolicy(max_retries=30, max_backoff_s=1.0))
    assert all(isinstance(r, client_models.PlanResponse) for r in served), served


def _cli_plan_args(server: ServerProcess, scene_dir: Path, *extra: str) -> list[str]:
    root = scene_dir / WORLD_SUBDIR
    return [
        "plan",
        "--url",
        server.url,
        "--scene",
        str(root),
        scene_token(scene_dir),
        "--split",
        SCENE_SPLIT,
        *extra,
    ]


def test_cli_plan_prints_a_summary_and_the_plot_path(
    server: ServerProcess, scene_dir: Path, tmp_path: Path, capsys
) -> None:
    out = tmp_path / "plan.png"
    assert cli_main(_cli_plan_args(server, scene_dir, "--plot", str(out))) == 0
    printed = capsys.readouterr().out
    lines = printed.splitlines()
    assert len(lines) < 20 and len(printed) < 3000, printed
    assert lines[0].startswith("plan of artemis-demo-test") and "command" in lines[0]
    assert sum(1 for line in lines if line.lstrip().startswith(("0.5 ", "4.0 "))) == 2
    routing = next(line for line in lines if line.startswith("routing (top-2 per step): "))
    assert re.fullmatch(
        r"routing \(top-2 per step\): (expert_\d\+expert_\d \d\.\d(–\d\.\d)? s(, )?)+", routing
    ), routing
    assert " 0.5" in routing and routing.endswith("4.0 s")
    assert any(line.startswith("perception: ") for line in lines), "--plot asks for perception"
    assert lines[-1] == f"plot: {out}"
    assert out.stat().st_size > 50_000
    with Image.open(out) as image:
        assert image.size[0] > 1500


def test_cli_plan_prints_json_only_when_asked(
    server: ServerProcess, scene_dir: Path, capsys
) -> None:
    assert cli_main(_cli_plan_args(server, scene_dir, "--json", "--perception")) == 0
    printed = json.loads(capsys.readouterr().out)
    assert len(printed["trajectory"]) == 8 and "proposals" not in printed
    assert len(printed["perception"]["agents"]) == 30
    assert printed["perception"]["bev_semantic"]["png"]


def test_cli_plan_folder_matches_scene_token(
    server: ServerProcess, scene_dir: Path, capsys
) -> None:
    # scene_dir is a scene folder as request_from_folder reads it (cameras, lidar, scene.json).
    assert cli_main(["plan", "--url", server.url, "--folder", str(scene_dir), "--json"]) == 0
    by_folder = json.loads(capsys.readouterr().out)
    assert cli_main([*_cli_plan_args(server, scene_dir), "--json"]) == 0
    by_token = json.loads(capsys.readouterr().out)
    assert by_folder["trajectory"] == by_token["trajectory"]


def test_cli_wrong_token_is_a_plain_message(server: ServerProcess, scene_dir: Path, capsys) -> None:
    root = scene_dir / WORLD_SUBDIR
    args = ["plan", "--url", server.url, "--scene", str(root), "0" * 16, "--split", SCENE_SPLIT]
    assert cli_main(args) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"artemis-client: token {'0' * 16} is not a frame of split"), err
    assert "artemis world tokens --data" in err and "KeyError" not in err and "'token" not in err


@pytest.mark.parametrize("mode", ["summary", "json"])
def test_cli_output_into_a_closed_pipe_ends_quietly(
    server: ServerProcess, scene_dir: Path, mode: str
) -> None:
    extra = ["--json"] if mode == "json" else []
    command = " ".join(
        shlex.quote(a)
        for a in [
            sys.executable,
            "-m",
            "artemis_client.cli",
            *_cli_plan_args(server, scene_dir),
            *extra,
        ]
    )
    # `true` leaves before the plan arrives, so every write meets a closed pipe (as `| head`
    # does once it has its lines).
    result = subprocess.run(
        ["bash", "-c", f"{command} | true; exit ${{PIPESTATUS[0]}}"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 141, result.stderr
    assert result.stderr == "", result.stderr


def _resolve(schema: dict, spec: dict) -> dict:
    while "$ref" in schema:
        schema = spec["components"]["schemas"][schema["$ref"].split("/")[-1]]
    return schema


@pytest.mark.parametrize(
    "name",
    [
        "PlanRequest",
        "EgoIn",
        "LidarIn",
        "OptionsIn",
        "PlanResponse",
        "Pose",
        "RoutingStep",
        "Proposal",
        "ModelInfo",
        "ErrorResponse",
        "ErrorDetail",
        "HealthResponse",
        "PerceptionOut",
        "BevSemanticOut",
        "AgentOut",
    ],
)
def test_client_models_match_the_server_openapi(server: ServerProcess, name: str) -> None:
    spec = server.get("/openapi.json").json()
    server_schema = spec["components"]["schemas"].get(name)
    assert server_schema is not None, f"server has no schema {name}"
    client_schema = getattr(client_models, name).model_json_schema()
    assert set(client_schema["properties"]) == set(server_schema["properties"]), name
    assert set(client_schema.get("required", [])) == set(server_schema.get("required", [])), name
    # Types too (tests/clients/schema_types.py): the SDK parses what the server sends, and
    # sends what the server takes, field by field.
    client_types, server_types = property_types(client_schema), property_types(server_schema)
    for field, server_type in server_types.items():
        assert client_types[field] == server_type, f"{name}.{field}"
