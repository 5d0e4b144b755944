"""The manifest gate: schema, missing files and checksums each give a BundleError naming the problem."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from artemis.core.manifest import (
    GRAPH_NAMES,
    MANIFEST_FILE,
    MANIFEST_FORMAT,
    BundleError,
    Manifest,
    bundle_digest,
    load_bundle_manifest,
    parse_manifest,
    sha256_file,
)


def _graph(path: Path) -> dict:
    return {
        "file": path.name,
        "sha256": sha256_file(path),
        "inputs": [{"name": "x", "shape": ["batch", 3], "dtype": "float32"}],
        "outputs": [{"name": "y", "shape": ["batch", 3], "dtype": "float32"}],
    }


@pytest.fixture()
def bundle(tmp_path: Path) -> Path:
    """A bundle whose graph files are arbitrary bytes: the manifest layer only checks hashes."""
    graphs: dict = {"experts": {}}
    experts = [f"expert_{i}" for i in range(5)] + ["shared_0"]
    for i, name in enumerate([*GRAPH_NAMES, *experts]):
        path = tmp_path / f"{name}.onnx"
        path.write_bytes(bytes([i]) * (100 + i))
        (graphs["experts"] if name in experts else graphs)[name] = _graph(path)
    data = {
        "format": MANIFEST_FORMAT,
        "name": "artemis-demo",
        "version": "0.1.0",
        "created": "2025-01-01T00:00:00Z",
        "model_config": {"name": "demo"},
        "preprocessing": {"camera": {"width": 256}},
        "trajectory": {"num_poses": 8, "interval_s": 0.5},
        "experts": {
            "names": experts[:5],
            "shared_names": ["shared_0"],
            "num_private": 5,
            "num_shared": 1,
            "top_k": 2,
            "command_to_expert": {"left": 0, "straight": 1, "right": 2, "unknown": 3},
        },
        "graphs": graphs,
        "precision": {"perception": "int8", "calibration": "random feature tensors"},
        "execution": {"perception": {"provider": "openvino", "precision": "bf16"}},
        "provenance": {"data": "random", "seed": 0, "commit": "abc", "checkpoint": "c.pt"},
    }
    (tmp_path / MANIFEST_FILE).write_text(json.dumps(data))
    return tmp_path


def _edit(bundle: Path, change) -> None:
    path = bundle / MANIFEST_FILE
    data = json.loads(path.read_text())
    change(data)
    path.write_text(json.dumps(data))


def test_valid_bundle_loads_and_round_trips(bundle: Path) -> None:
    manifest = load_bundle_manifest(bundle)
    assert manifest.config == {"name": "demo"}
    assert manifest.precision.perception == "int8"
    assert manifest.experts.top_k == 2
    assert manifest.experts.all_names[-1] == "shared_0"
    assert manifest.execution.for_graph("perception").precision == "bf16"
    assert manifest.execution.for_graph("expert_3").provider == "cpu"
    assert [name for name, _ in manifest.graphs.items()][-1] == "shared_0"
    again = parse_manifest(manifest.to_json())
    assert again == manifest
    assert json.loads(manifest.to_json())["model_config"] == {"name": "demo"}
    assert bundle_digest(bundle) == sha256_file(bundle / MANIFEST_FILE)


def test_tampered_graph_is_detected(bundle: Path) -> None:
    path = bundle / "expert_2.onnx"
    data = bytearray(path.read_bytes())
    data[10] ^= 0xFF
    path.write_bytes(bytes(data))
    with pytest.raises(BundleError, match=r"checksum mismatch for the expert_2 graph"):
        load_bundle_manifest(bundle)
    assert load_bundle_manifest(bundle, verify=False).name == "artemis-demo"


def test_missing_graph_file_is_named(bundle: Path) -> None:
    (bundle / "refinement.onnx").unlink()
    with pytest.raises(BundleError, match=r"lacks the refinement graph file 'refinement.onnx'"):
        load_bundle_manifest(bundle)


def test_missing_manifest_and_directory(tmp_path: Path) -> None:
    with pytest.raises(BundleError, match=r"has no manifest.json"):
        load_bundle_manifest(tmp_path)
    with pytest.raises(BundleError, match=r"does not exist"):
        load_bundle_manifest(tmp_path / "nope")


def test_invalid_json_is_reported(bundle: Path) -> None:
    (bundle / MANIFEST_FILE).write_text("{not json")
    with pytest.raises(BundleError, match=r"not valid JSON"):
        load_bundle_manifest(bundle)


@pytest.mark.parametrize(
    ("change", "field"),
    [
        (lambda d: d["graphs"].pop("refinement"), r"sparse-moe layout .* missing \[.refinement.\]"),
        (lambda d: d["graphs"]["perception"].update(sha256="xyz"), r"graphs\.perception\.sha256"),
        (lambda d: d["trajectory"].update(num_poses=0), r"trajectory\.num_poses"),
        (lambda d: d["precision"].update(perception="fp8"), r"precision\.perception"),
        (lambda d: d["experts"].update(top_k=9), r"top_k 9 exceeds num_private 5"),
        (lambda d: d["experts"]["command_to_expert"].update(left=7), r"command_to_expert"),
        (
            lambda d: d["experts"]["command_to_expert"].pop("unknown"),
            r"command_to_expert must map exactly.*missing \['unknown'\]",
        ),
        (
            lambda d: d["experts"]["command_to_expert"].update(reverse=0),
            r"unknown \['reverse'\]",
        ),
        (lambda d: d.update(surprise=1), r"surprise: Extra inputs are not permitted"),
        (lambda d: d["graphs"]["perception"].update(file="../x.onnx"), r"plain name"),
        (lambda d: d.update(format=99), r"unsupported manifest format 99"),
        (lambda d: d.update(format=1), r"format 1 .* no longer served; re-export"),
        (lambda d: d.update(format=2), r"format 2 .* no longer served; re-export"),
        (lambda d: d["graphs"]["experts"].pop("expert_4"), r"missing \['expert_4'\]"),
        (lambda d: d["experts"].update(shared_names=[]), r"shared_names has 0 entries"),
        (
            lambda d: d["execution"].update(decoder={"provider": "cpu", "precision": "bf16"}),
            r"CPU execution provider computes in fp32 only",
        ),
    ],
)
def test_malformed_manifest_names_the_field(bundle: Path, change, field: str) -> None:
    _edit(bundle, change)
    with pytest.raises(BundleError, match=field):
        load_bundle_manifest(bundle)


def test_graph_spec_lookup(bundle: Path) -> None:
    manifest: Manifest = load_bundle_manifest(bundle)
    assert manifest.graphs.perception.input("x").shape == ("batch", 3)
    with pytest.raises(KeyError, match="no output named 'z'"):
        manifest.graphs.perception.output("z")
