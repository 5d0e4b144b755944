"""The Transfuser-style baseline is exported and served like ARTEMIS: its ``transfuser`` bundle
layout (perception + one trajectory graph), the runtime's plan against PyTorch, and a real
``artemis serve`` answering ``/plan`` and ``/experts`` for it."""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path

import httpx
import numpy as np
import pytest
import torch
from service_bundle import plan_body, poses
from service_server import serve_until_done

from artemis.core.manifest import TRANSFUSER_EXPERT, BundleError, parse_manifest
from artemis.export.build import ExportOptions, export_bundle
from artemis.export.parity import calibrate_batchnorm, random_inputs, torch_reference
from artemis.model.artemis_model import ArtemisModel
from artemis.model.config import resolve_config
from artemis.service.runtime import PlannerRuntime


@pytest.fixture(scope="module")
def model() -> ArtemisModel:
    torch.manual_seed(0)
    return calibrate_batchnorm(ArtemisModel(resolve_config("demo-transfuser"))).eval()


@pytest.fixture(scope="module")
def bundle(model: ArtemisModel, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("transfuser") / "bundle"
    export_bundle(model, out, ExportOptions(name="transfuser-test", data="random weights"))
    return out


@pytest.fixture(scope="module")
def server(bundle: Path, tmp_path_factory: pytest.TempPathFactory) -> Iterator:
    log = tmp_path_factory.mktemp("transfuser-log") / "server.log"
    yield from serve_until_done(bundle, log)


def test_the_bundle_has_the_transfuser_layout(bundle: Path) -> None:
    manifest = json.loads((bundle / "manifest.json").read_text())
    assert manifest["layout"] == "transfuser"
    assert sorted(p.name for p in bundle.glob("*.onnx")) == ["perception.onnx", "trajectory.onnx"]
    assert [k for k, v in manifest["graphs"].items() if v] == ["perception", "trajectory"]
    assert manifest["experts"]["names"] == [TRANSFUSER_EXPERT]
    assert manifest["parity"]["max_abs_trajectory"] < 1e-4
    outputs = [o["name"] for o in manifest["graphs"]["perception"]["outputs"]]
    assert "plan_queries" not in outputs and "semantic_features" not in outputs


def test_a_sparse_graph_in_a_transfuser_manifest_is_refused(bundle: Path) -> None:
    data = json.loads((bundle / "manifest.json").read_text())
    data["graphs"]["refinement"] = data["graphs"]["trajectory"]
    with pytest.raises(BundleError, match=r"transfuser layout must be .*unknown \['refinement'\]"):
        parse_manifest(json.dumps(data))


def test_the_runtime_plans_as_pytorch_does(model: ArtemisModel, bundle: Path) -> None:
    runtime = PlannerRuntime(bundle, intra_op_threads=1)
    camera, lidar, status = random_inputs(model, 3, seed=5)
    result = runtime.plan(camera, lidar, status, proposals=True, samples=2, seed=1)
    reference = torch_reference(model, camera, lidar, status)
    np.testing.assert_allclose(result.trajectory, reference["trajectory"], atol=1e-4)
    assert result.proposals.shape == (3, 1, 8, 3) and result.samples.shape == (3, 2, 8, 3)
    np.testing.assert_array_equal(result.samples[:, 1], result.trajectory)
    assert (result.topk_indices == 0).all() and (result.router_weights == 1).all()
    assert runtime.serving_info()["layout"] == "transfuser"


def test_the_service_serves_it(server, scene_dir: Path, bundle: Path) -> None:
    body = plan_body(scene_dir, proposals=True, samples=1)
    response = httpx.post(server.url + "/plan", json=body, timeout=60)
    assert response.status_code == 200, response.text
    plan = response.json()
    assert len(plan["trajectory"]) == 8
    assert [p["expert"] for p in plan["proposals"]] == [TRANSFUSER_EXPERT]
    assert poses(plan["proposals"][0]["trajectory"]).tolist() == poses(plan["trajectory"]).tolist()
    assert all(step["experts"] == [TRANSFUSER_EXPERT] for step in plan["routing"])
    assert {"perception", "decoder"} <= set(plan["timing_ms"])
    experts = server.get("/experts").json()
    assert experts["layout"]["names"] == [TRANSFUSER_EXPERT]
    assert experts["routing"]["overall"]["experts"][0]["activation_share"] == 1.0
    assert server.get("/model").json()["layout"] == "transfuser"


def test_the_int8_decoder_quantizes_the_trajectory_graph(
    model: ArtemisModel, bundle: Path, tmp_path: Path
) -> None:
    out = tmp_path / "int8"
    result = export_bundle(model, out, ExportOptions(decoder_precision="int8"))
    assert result.manifest.precision.decoder == "int8"
    assert "trajectory graph" in result.manifest.precision.method
    assert result.parity.max_abs["trajectory"] < 1.0  # random weights: plans tens of metres long
    int8, fp32 = ((b / "trajectory.onnx").stat().st_size for b in (out, bundle))
    assert int8 < 0.7 * fp32, (int8, fp32)
