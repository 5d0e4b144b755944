"""An onnxruntime failure mid-request is a 500 for that request only; the service keeps serving.

The bundle's refinement graph is replaced by a real ONNX graph with the same signature that
only runs when the number of stacked runs is a multiple of 7 (a Reshape to [-1, 7·8·3]): the
warm-up (routed + 5 proposals + 1 sample = 7 runs) and such requests succeed, a plain request
(1 run) makes onnxruntime raise.
"""

from __future__ import annotations

import json
import logging
import shutil
import time
from collections.abc import Iterator
from pathlib import Path

import onnx
import pytest
from fastapi.testclient import TestClient
from onnx import helper
from service_bundle import BundleFiles, plan_body

from artemis.core.manifest import sha256_file
from artemis.service.app import create_app
from artemis.service.logging import LOGGER_NAME
from artemis.service.settings import ServiceSettings

RUNS_THAT_WORK = 7


def fragile_refinement(original: Path, target: Path) -> None:
    model = onnx.load(str(original), load_external_data=False)
    graph = model.graph
    trajectory, output = graph.input[0], graph.output[0]
    dims = [d.dim_value for d in trajectory.type.tensor_type.shape.dim[1:]]
    width = RUNS_THAT_WORK * dims[0] * dims[1]
    nodes = [
        helper.make_node(
            "Constant",
            [],
            ["flat_shape"],
            value=helper.make_tensor("c", onnx.TensorProto.INT64, [2], [-1, width]),
        ),
        helper.make_node("Reshape", [trajectory.name, "flat_shape"], ["flat"]),
        helper.make_node("Shape", [trajectory.name], ["shape"]),
        helper.make_node("Reshape", ["flat", "shape"], [output.name]),
    ]
    fragile = helper.make_graph(nodes, "fragile_refinement", list(graph.input), [output])
    onnx.save(
        helper.make_model(fragile, opset_imports=model.opset_import, ir_version=model.ir_version),
        str(target),
    )


@pytest.fixture(scope="module")
def client(
    bundle_files: BundleFiles, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[TestClient]:
    bundle = tmp_path_factory.mktemp("fragile") / "bundle"
    shutil.copytree(bundle_files.bundle, bundle)
    manifest = json.loads((bundle / "manifest.json").read_text())
    spec = manifest["graphs"]["refinement"]
    fragile_refinement(bundle_files.bundle / spec["file"], bundle / spec["file"])
    spec["sha256"] = sha256_file(bundle / spec["file"])
    (bundle / "manifest.json").write_text(json.dumps(manifest))
    with TestClient(
        create_app(ServiceSettings(bundle=bundle, threads=1, max_points=50_000))
    ) as test_client:
        deadline = time.monotonic() + 60
        while test_client.get("/readyz").status_code != 200:
            assert time.monotonic() < deadline, "fragile bundle never became ready"
            time.sleep(0.05)
        yield test_client


def test_runtime_failure_is_a_500_for_that_request_only(
    client: TestClient, scene_dir: Path, caplog: pytest.LogCaptureFixture
) -> None:
    with caplog.at_level(logging.ERROR, logger=LOGGER_NAME):
        failed = client.post("/plan", json=plan_body(scene_dir), headers={"X-Request-ID": "boom"})
    assert failed.status_code == 500
    error = failed.json()["error"]
    assert error["code"] == "runtime_error" and error["request_id"] == "boom"
    assert "planning failed" in error["message"] and "boom" in error["message"]
    # onnxruntime's exception text is logged with the request id, never sent to the client.
    assert "Reshape" not in error["message"] and "Error" not in error["message"]
    logged = [r for r in caplog.records if getattr(r, "request_id", None) == "boom"]
    assert logged and logged[0].exc_info is not None and "Reshape" in caplog.text
    assert client.get("/healthz").status_code == 200
    ok = client.post("/plan", json=plan_body(scene_dir, proposals=True, samples=1, seed=0))
    assert ok.status_code == 200, ok.text
    assert client.post("/plan", json=plan_body(scene_dir)).status_code == 500
    metrics = client.get("/metrics").text
    assert 'artemis_http_requests_total{method="POST",route="/plan",status="500"} 2.0' in metrics
