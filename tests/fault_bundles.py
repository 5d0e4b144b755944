"""Broken bundles for fault tests: a graph that onnxruntime fails on, and tampered copies.

``fragile_bundle`` replaces the refinement graph by a real ONNX graph with the same signature
that only runs when the number of stacked runs is a multiple of 7 (a Reshape to [-1, 7·8·3]),
so the service using it must fix its threads and expert parallelism (their tuning plans 1 run):
the warm-up (routed + 5 proposals + 1 sample = 7 runs) and such requests succeed, a plain
request (1 run) makes onnxruntime raise mid-request.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import onnx
from onnx import helper

from artemis.core.manifest import sha256_file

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


def fragile_bundle(source: Path, target: Path) -> Path:
    """A copy of ``source`` whose refinement graph fails for some run counts (checksums fixed)."""
    shutil.copytree(source, target)
    manifest = json.loads((target / "manifest.json").read_text())
    spec = manifest["graphs"]["refinement"]
    fragile_refinement(source / spec["file"], target / spec["file"])
    spec["sha256"] = sha256_file(target / spec["file"])
    (target / "manifest.json").write_text(json.dumps(manifest))
    return target
