"""The Open Inference Protocol v2 routes of a real ``artemis serve`` through the official
clients: Triton's HTTP client (``tritonclient[http]``, JSON and the binary tensor extension)
and KServe's SDK (``kserve.InferenceRESTClient``), each planning what ``POST /plan`` plans;
and docs/deploy.md's tritonclient example, run as it stands against the shipped bundle."""

from __future__ import annotations

import asyncio
import base64
import contextlib
import io
import os
import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
from oip_payloads import native_arrays, scene_tensors
from service_bundle import BundleFiles, plan_body
from service_server import ROOT, ServerProcess, serve_until_done

httpclient = pytest.importorskip("tritonclient.http")
from tritonclient.utils import InferenceServerException  # noqa: E402

KEY = "oip-e2e-key"


def auth() -> dict[str, str]:
    """The API key's header, a new dict per call: tritonclient adds its own to the one given."""
    return {"Authorization": f"Bearer {KEY}"}


OPTIONS = {"proposals": True, "samples": 2, "seed": 3}
COMPARED = ("trajectory", "uncertainty", "router_weights", "top_k", "proposals", "samples")
DOCS = ROOT / "docs" / "deploy.md"


@pytest.fixture(scope="module")
def server(
    bundle_files: BundleFiles, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[ServerProcess]:
    yield from serve_until_done(
        bundle_files.bundle,
        tmp_path_factory.mktemp("logs") / "server.log",
        ARTEMIS_API_KEY=KEY,
        ARTEMIS_MAX_SAMPLES="2",
    )


@pytest.fixture(scope="module")
def name(server: ServerProcess) -> str:
    return server.get("/model").json()["name"]


@pytest.fixture(scope="module")
def native(server: ServerProcess, scene_dir: Path) -> dict[str, np.ndarray]:
    response = httpx.post(
        server.url + "/plan", json=plan_body(scene_dir, **OPTIONS), headers=auth(), timeout=60
    )
    assert response.status_code == 200, response.text
    return native_arrays(response.json())


def triton(server: ServerProcess) -> Any:
    return httpclient.InferenceServerClient(server.url.removeprefix("http://"))


def triton_inputs(tensors: dict[str, Any], binary: bool) -> list[Any]:
    inputs = []
    for tensor_name, value in tensors.items():
        if isinstance(value, bytes):  # a camera file: raw in binary, base64 text in JSON
            data = value if binary else base64.b64encode(value)
            array, datatype = np.array([data], dtype=object), "BYTES"
        elif isinstance(value, str):
            array, datatype = np.array([value.encode()], dtype=object), "BYTES"
        else:
            array, datatype = np.asarray(value, dtype=np.float32), "FP32"
        item = httpclient.InferInput(tensor_name, list(array.shape), datatype)
        item.set_data_from_numpy(array, binary_data=binary)
        inputs.append(item)
    return inputs


def assert_same_plan(got: dict[str, np.ndarray], native: dict[str, np.ndarray]) -> None:
    for output in COMPARED:
        np.testing.assert_array_equal(got[output], native[output], err_msg=output)


def test_tritonclient_health_and_metadata(server: ServerProcess, name: str) -> None:
    client = triton(server)
    assert client.is_server_live() and client.is_server_ready()
    assert client.is_model_ready(name) and not client.is_model_ready("other")
    assert "binary_tensor_data" in client.get_server_metadata()["extensions"]
    meta = client.get_model_metadata(name)
    assert meta["name"] == name and {t["name"] for t in meta["inputs"]} >= {"lidar", "cam_f0"}
    outputs = {t["name"]: t for t in meta["outputs"]}
    assert outputs["trajectory"]["shape"] == [8, 3]
    assert outputs["router_weights"] == {
        "name": "router_weights",
        "datatype": "FP32",
        "shape": [8, 5],
    }


@pytest.mark.parametrize("binary", [True, False], ids=["binary", "json"])
def test_tritonclient_plans_what_plan_plans(
    server: ServerProcess,
    name: str,
    scene_dir: Path,
    native: dict[str, np.ndarray],
    binary: bool,
) -> None:
    outputs = [httpclient.InferRequestedOutput(o, binary_data=binary) for o in COMPARED]
    result = triton(server).infer(
        name,
        triton_inputs(scene_tensors(scene_dir), binary),
        outputs=outputs,
        parameters=OPTIONS,
        headers=auth(),
        request_id="triton-1",
    )
    assert result.get_response()["id"] == "triton-1"
    assert_same_plan({o: result.as_numpy(o) for o in COMPARED}, native)
    assert result.as_numpy("trajectory").dtype == np.float32
    assert result.as_numpy("top_k").dtype == np.int64


def test_tritonclient_sees_the_services_errors(
    server: ServerProcess, name: str, scene_dir: Path
) -> None:
    client, tensors = triton(server), scene_tensors(scene_dir)
    with pytest.raises(InferenceServerException) as denied:
        client.infer(name, triton_inputs(tensors, True))
    assert denied.value.status() == "401" and "bearer token" in denied.value.message()
    bad = {**tensors, "cam_f0": b"GIF89a not a camera"}
    with pytest.raises(InferenceServerException) as refused:
        client.infer(name, triton_inputs(bad, True), headers=auth())
    assert refused.value.status() == "422"
    assert refused.value.message().startswith("cameras.cam_f0: ")
    with pytest.raises(InferenceServerException) as missing:
        client.infer("other", triton_inputs(tensors, True), headers=auth())
    assert missing.value.status() == "404"


def kserve_request(name: str, tensors: dict[str, Any], binary: bool) -> Any:
    from kserve import InferInput, InferRequest

    inputs = []
    for tensor_name, value in tensors.items():
        if isinstance(value, bytes):
            array = np.array([value if binary else base64.b64encode(value)], dtype=object)
            item = InferInput(tensor_name, [1], "BYTES")
        elif isinstance(value, str):
            array, item = (
                np.array([value.encode()], dtype=object),
                InferInput(tensor_name, [1], "BYTES"),
            )
        else:
            array = np.asarray(value, dtype=np.float32)
            item = InferInput(tensor_name, list(array.shape), "FP32")
        item.set_data_from_numpy(array, binary_data=binary)
        inputs.append(item)
    return InferRequest(model_name=name, infer_inputs=inputs, parameters=OPTIONS, request_id="ks-1")


@pytest.mark.parametrize("binary", [True, False], ids=["binary", "json"])
def test_kserve_client_plans_what_plan_plans(
    server: ServerProcess,
    name: str,
    scene_dir: Path,
    native: dict[str, np.ndarray],
    binary: bool,
) -> None:
    from kserve import InferenceRESTClient, RESTConfig

    async def run() -> Any:
        client = InferenceRESTClient(RESTConfig(protocol="v2", timeout=60))
        try:
            assert await client.is_server_live(server.url)
            assert await client.is_server_ready(server.url)
            assert await client.is_model_ready(server.url, name)
            request = kserve_request(name, scene_tensors(scene_dir), binary)
            return await client.infer(server.url, request, model_name=name, headers=auth())
        finally:
            await client.close()

    response = asyncio.run(run())
    assert response.id == "ks-1" and response.model_name == name
    got = {output.name: output.as_numpy() for output in response.outputs}
    assert set(got) >= set(COMPARED)
    assert_same_plan(got, native)


def test_kserve_client_sees_the_services_errors(
    server: ServerProcess, name: str, scene_dir: Path
) -> None:
    from kserve import InferenceRESTClient, RESTConfig

    async def run() -> httpx.HTTPStatusError:
        client = InferenceRESTClient(RESTConfig(protocol="v2", timeout=60))
        bad = {**scene_tensors(scene_dir), "velocity": np.array([101.0, 0.0], dtype=np.float32)}
        try:
            with pytest.raises(httpx.HTTPStatusError) as info:
                await client.infer(
                    server.url, kserve_request(name, bad, True), model_name=name, headers=auth()
                )
            return info.value
        finally:
            await client.close()

    error = asyncio.run(run())
    assert error.response.status_code == 422
    assert error.response.json()["error"].startswith("velocity.0: ")


def docs_example() -> str:
    """The python block of docs/deploy.md's Open Inference Protocol section."""
    section = DOCS.read_text().split("## Open Inference Protocol v2", 1)[1]
    match = re.search(r"```python\n(.*?)```", section, re.DOTALL)
    assert match, "docs/deploy.md: the OIP section has no python example"
    return match.group(1)


def test_the_docs_tritonclient_example_runs(tmp_path: Path) -> None:
    """The example as it stands, on the shipped bundle and scene, plans what the SDK plans."""
    from artemis_client import ArtemisClient, request_from_folder

    demo = ROOT / "bundles" / "artemis-demo"
    server = ServerProcess(demo, tmp_path / "demo.log")
    try:
        server.wait_ready()
        code = docs_example().replace("127.0.0.1:8000", server.url.removeprefix("http://"))
        namespace: dict[str, Any] = {}
        printed = io.StringIO()
        previous = Path.cwd()
        os.chdir(ROOT)
        try:
            with contextlib.redirect_stdout(printed):
                exec(compile(code, str(DOCS), "exec"), namespace)
        finally:
            os.chdir(previous)
        with ArtemisClient(server.url) as client:
            plan = client.plan(
                request_from_folder(ROOT / "examples" / "scene").options(proposals=True)
            )
        np.testing.assert_array_equal(
            namespace["trajectory"], plan.trajectory_array().astype(np.float32)
        )
        assert namespace["result"].as_numpy("proposals").shape == (5, 8, 3)
        assert "(5, 8, 3)" in printed.getvalue()
    finally:
        assert server.stop() == 0, server.log()
