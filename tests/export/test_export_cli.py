"""``artemis export`` on a demo checkpoint: the bundle's graphs, manifest and failure modes."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import numpy as np
import onnx
import pytest
from export_helpers import EXPORT_SCORES
from onnx import numpy_helper

from artemis.cli import main as artemis_main
from artemis.core.manifest import (
    GRAPH_NAMES,
    MANIFEST_FILE,
    BundleError,
    graph_group,
    graph_io,
    load_bundle_manifest,
)
from artemis.export.attention_heads import has_unfolded_heads
from artemis.export.cli import main as export_main
from artemis.export.cli import read_scores
from artemis.export.onnx_export import ATTENTION_OPSET
from artemis.service.runtime import PlannerRuntime

EXPERT_GRAPHS = (*(f"expert_{i}" for i in range(5)), "shared_0")


def test_bundle_layout_and_manifest(demo_bundle: Path, checkpoint_seed: int) -> None:
    graphs = [*GRAPH_NAMES, *EXPERT_GRAPHS]
    assert sorted(p.name for p in demo_bundle.iterdir()) == sorted(
        [MANIFEST_FILE, *(f"{g}.onnx" for g in graphs)]
    )
    umask = os.umask(0)
    os.umask(umask)
    assert demo_bundle.stat().st_mode & 0o777 == 0o777 & ~umask  # not mkdtemp's private 0700
    manifest = load_bundle_manifest(demo_bundle)
    assert manifest.name == "artemis-demo"
    assert manifest.config["name"] == "demo"
    assert manifest.preprocessing["camera"]["width"] == 256
    assert (manifest.trajectory.num_poses, manifest.trajectory.interval_s) == (8, 0.5)
    assert manifest.experts.num_private == 5 and manifest.experts.top_k == 2
    assert manifest.experts.command_to_expert == {
        "left": 0,
        "straight": 1,
        "right": 2,
        "unknown": 3,
    }
    assert manifest.experts.shared_names == ("shared_0",)
    assert tuple(manifest.graphs.experts) == EXPERT_GRAPHS
    assert manifest.precision.perception == "fp32"
    assert manifest.provenance.seed == checkpoint_seed
    assert manifest.provenance.data == "random weights"
    assert manifest.provenance.checkpoint == "demo.pt"
    assert manifest.provenance.commit
    assert manifest.scores == EXPORT_SCORES
    assert manifest.parity is not None
    assert manifest.parity["max_abs_trajectory"] <= 1e-4
    assert manifest.parity["topk_agreement"] == 1.0


@pytest.mark.parametrize("graph", [*GRAPH_NAMES, "expert_0", "shared_0"])
def test_graphs_check_opset_and_dynamic_batch(demo_bundle: Path, graph: str) -> None:
    path = demo_bundle / f"{graph}.onnx"
    onnx.checker.check_model(str(path), full_check=True)
    model = onnx.load(str(path))
    opset = {o.domain: o.version for o in model.opset_import}[""]
    assert opset >= 18
    spec = dict(load_bundle_manifest(demo_bundle).graphs.items())[graph]
    inputs, outputs = graph_io(graph)
    assert [s.name for s in spec.inputs] == list(inputs)
    assert [s.name for s in spec.outputs] == list(outputs)
    for tensor in (*spec.inputs, *spec.outputs):
        if tensor.name != "step":
            assert tensor.shape[0] == "batch", tensor
    if graph == "step_encoder":
        assert spec.input("step").shape == () and spec.input("step").dtype == "int64"
        # the filled slots and the context rows grow with the step
        assert isinstance(spec.input("filled_queries").shape[1], str)
        assert isinstance(spec.output("context").shape[1], str)
    if graph.startswith(("expert_", "shared_")):
        assert isinstance(spec.input("context").shape[1], str)
        assert spec.output("expert_output").shape[1:] == (64,)
    attention = [n for n in model.graph.node if n.op_type == "Attention"]
    if opset >= ATTENTION_OPSET and graph_group(graph) == "decoder" and graph != "step_head":
        # every step graph's attention takes its operands with the heads merged
        # (attention_heads.py; the refinement's nn.MultiheadAttention exports another chain)
        assert attention
        assert not has_unfolded_heads(model)
        assert all(
            {a.name for a in n.attribute} >= {"q_num_heads", "kv_num_heads"} for n in attention
        )


def _fingerprints(model: onnx.ModelProto) -> set[tuple]:
    prints = set()
    for init in model.graph.initializer:
        array = numpy_helper.to_array(init)
        for view in (array, array.T):
            view = np.ascontiguousarray(view, dtype=np.float32)
            prints.add((view.shape, view.tobytes()))
    return prints


def _holds(prints: set[tuple], name: str, array: np.ndarray) -> bool:
    """``array`` is an initializer as is or transposed (or, for a whole attention input
    projection, as its thirds, its q part or its k/v part, each also transposed)."""
    views = [array, array.T]
    if name.endswith(("in_proj_weight", "in_proj_bias")) and array.shape[0] % 3 == 0:
        d = array.shape[0] // 3
        views += [*np.split(array, 3), array[:d], array[d:]]
        views += [v.T for v in views[2:]]
    return any(
        (np.ascontiguousarray(v).shape, np.ascontiguousarray(v).tobytes()) in prints for v in views
    )


def test_each_expert_graph_holds_its_own_expert(demo_bundle: Path, demo_model) -> None:
    """Sparse layout: every parameter of expert i is in expert_i.onnx (the cross-attention
    key/value projections in bev_kv.onnx instead, stacked into one weight and one bias in
    expert-then-layer order), and no other expert's graph has it."""
    moe = demo_model.planner.moe
    experts = dict(zip(EXPERT_GRAPHS, [*moe.private, *moe.shared], strict=True))
    prints = {g: _fingerprints(onnx.load(str(demo_bundle / f"{g}.onnx"))) for g in EXPERT_GRAPHS}
    kv_prints = _fingerprints(onnx.load(str(demo_bundle / "bev_kv.onnx")))
    missing, shared = [], []
    stacked: dict[str, list[np.ndarray]] = {"in_proj_weight": [], "in_proj_bias": []}
    for graph, expert in experts.items():
        for name, param in expert.named_parameters():
            array = param.detach().numpy()
            if "cross_attn.in_proj" in name:
                d = array.shape[0] // 3
                stacked[name.rsplit(".", 1)[1]].append(array[d:])
                if not _holds(prints[graph], name, array[:d]):
                    missing.append(f"{graph}: {name} (query part)")
                if _holds(prints[graph], name, array[d:]):
                    shared.append(f"{graph} carries {name}'s key/value part (bev_kv's job)")
                continue
            if not _holds(prints[graph], name, array):
                missing.append(f"{graph}: {name}")
            if name.endswith("weight") and array.ndim == 2:
                others = [g for g in EXPERT_GRAPHS if g != graph and _holds(prints[g], name, array)]
                shared += [f"{graph}.{name} also in {others}"] if others else []
    for name, parts in stacked.items():
        if not _holds(kv_prints, "stacked", np.concatenate(parts)):
            missing.append(f"bev_kv: the stacked key/value {name} of every expert layer")
    assert not missing, f"expert weights absent from their graphs: {missing}"
    assert not shared, shared


def test_dispatcher_routes_to_export(demo_checkpoint: Path, tmp_path: Path, capsys) -> None:
    """The top-level ``artemis export`` reaches this CLI and reports a missing checkpoint."""
    code = artemis_main(["export", "--checkpoint", str(tmp_path / "no.pt"), "--out", "x"])
    assert code == 1
    assert "no.pt does not exist" in capsys.readouterr().err


def test_refuses_to_overwrite_without_force(demo_checkpoint: Path, tmp_path: Path, capsys):
    out = tmp_path / "busy"
    out.mkdir()
    (out / "notes.txt").write_text("keep me")
    assert export_main(["--checkpoint", str(demo_checkpoint), "--out", str(out)]) == 1
    assert "not empty; pass --force" in capsys.readouterr().err
    assert export_main(["--checkpoint", str(demo_checkpoint), "--out", str(out), "--force"]) == 1
    assert "holds no manifest.json" in capsys.readouterr().err
    assert (out / "notes.txt").read_text() == "keep me"


def test_bad_checkpoint_is_named(tmp_path: Path, capsys) -> None:
    import torch

    path = tmp_path / "weights.pt"
    torch.save({"model": {}}, path)
    assert export_main(["--checkpoint", str(path), "--out", str(tmp_path / "b")]) == 1
    assert "lacks ['config']" in capsys.readouterr().err
    path.write_bytes(b"not a checkpoint")
    assert export_main(["--checkpoint", str(path), "--out", str(tmp_path / "b")]) == 1
    assert "is unreadable" in capsys.readouterr().err
    assert not (tmp_path / "b").exists()


def test_calibration_flags_are_validated(demo_checkpoint: Path, tmp_path: Path, capsys):
    args = ["--checkpoint", str(demo_checkpoint), "--out", str(tmp_path / "b")]
    assert export_main([*args, "--calibration-data", str(tmp_path)]) == 1
    assert "--calibration-data and --split go together" in capsys.readouterr().err
    assert export_main([*args, "--calibration-data", str(tmp_path), "--split", "t"]) == 1
    assert "only used by --precision int8" in capsys.readouterr().err


@pytest.fixture()
def bundle_copy(demo_bundle: Path, tmp_path: Path) -> Path:
    copy = tmp_path / "bundle"
    shutil.copytree(demo_bundle, copy)
    return copy


def test_runtime_detects_a_tampered_graph(bundle_copy: Path) -> None:
    path = bundle_copy / "refinement.onnx"
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0x01
    path.write_bytes(bytes(data))
    with pytest.raises(BundleError, match="checksum mismatch for the refinement graph"):
        PlannerRuntime(bundle_copy)


def test_runtime_names_a_missing_graph(bundle_copy: Path) -> None:
    (bundle_copy / "perception.onnx").unlink()
    with pytest.raises(BundleError, match=r"lacks the perception graph file 'perception\.onnx'"):
        PlannerRuntime(bundle_copy)


def test_runtime_names_a_malformed_field(bundle_copy: Path) -> None:
    path = bundle_copy / MANIFEST_FILE
    data = json.loads(path.read_text())
    del data["experts"]["top_k"]
    path.write_text(json.dumps(data))
    with pytest.raises(BundleError, match=r"experts\.top_k: Field required"):
        PlannerRuntime(bundle_copy)


def test_runtime_rejects_graphs_swapped_behind_the_manifest(bundle_copy: Path) -> None:
    """Files swapped *and* checksums updated: the I/O check still names the mismatch."""
    path = bundle_copy / MANIFEST_FILE
    data = json.loads(path.read_text())
    graphs = data["graphs"]
    graphs["perception"]["file"], graphs["refinement"]["file"] = (
        "refinement.onnx",
        "perception.onnx",
    )
    graphs["perception"]["sha256"], graphs["refinement"]["sha256"] = (
        graphs["refinement"]["sha256"],
        graphs["perception"]["sha256"],
    )
    path.write_text(json.dumps(data))
    with pytest.raises(BundleError, match="differs from the manifest"):
        PlannerRuntime(bundle_copy)


@pytest.mark.parametrize(
    ("section", "change", "message"),
    [
        ("planner", {"use_moe": False}, "use_moe=False"),
        ("planner", {"autoregressive": False}, "autoregressive=False"),
        ("refinement", {"enabled": False}, "refinement.enabled=False"),
    ],
)
def test_unexportable_ablations_are_refused(
    tmp_path: Path, section: str, change: dict, message: str
) -> None:
    from dataclasses import replace

    from artemis.export.onnx_export import ExportError, export_graphs
    from artemis.model.artemis_model import ArtemisModel
    from artemis.model.config import demo_config

    config = demo_config()
    config = config.replace(**{section: replace(getattr(config, section), **change)})
    with pytest.raises(ExportError, match=message):
        export_graphs(ArtemisModel(config), tmp_path)
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize(
    ("content", "message"),
    [
        ("[1, 2]", "JSON object"),
        ('{"ade": "x"}', "'ade'"),
        ('{"ade": NaN}', "'ade'"),
        ("{", "--scores"),
    ],
)
def test_scores_file_errors_name_the_problem(tmp_path: Path, content: str, message: str) -> None:
    path = tmp_path / "scores.json"
    path.write_text(content)
    with pytest.raises(ValueError, match=message):
        read_scores(path)
