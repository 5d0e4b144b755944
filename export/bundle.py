"""Write a bundle's ``manifest.json`` from its ONNX graphs (schema in :mod:`artemis.core.manifest`)."""

from __future__ import annotations

import datetime as dt
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import onnx

from artemis.core.manifest import (
    LAYOUT_GRAPHS,
    MANIFEST_FILE,
    TRANSFUSER_EXPERT,
    BundleError,
    ExecutionPlan,
    ExpertLayout,
    Graphs,
    GraphSpec,
    Manifest,
    PrecisionSpec,
    Provenance,
    TensorSpec,
    TrajectorySampling,
    sha256_file,
)
from artemis.core.provenance import git_commit
from artemis.export.onnx_export import bundle_layout, expert_names
from artemis.model.config import ArtemisConfig


def _tensor_spec(value: onnx.ValueInfoProto) -> TensorSpec:
    tensor = value.type.tensor_type
    shape = tuple(
        dim.dim_value if dim.HasField("dim_value") else (dim.dim_param or "?")
        for dim in tensor.shape.dim
    )
    dtype = onnx.helper.tensor_dtype_to_np_dtype(tensor.elem_type).name
    return TensorSpec(name=value.name, shape=shape, dtype=dtype)


def graph_spec(path: Path) -> GraphSpec:
    """File name, sha256 and I/O signature of one ONNX graph (weights are not loaded)."""
    model = onnx.load(str(path), load_external_data=False)
    return GraphSpec(
        file=path.name,
        sha256=sha256_file(path),
        inputs=tuple(_tensor_spec(v) for v in model.graph.input),
        outputs=tuple(_tensor_spec(v) for v in model.graph.output),
    )


def expert_layout(config: ArtemisConfig, command_to_expert: Mapping[str, int]) -> ExpertLayout:
    """The routed experts; the Transfuser-style baseline's one planning head is its single,
    always chosen expert (as :class:`TransfuserPlanner` reports it: top-1, index 0)."""
    planner = config.planner
    if bundle_layout(config.planner) == "transfuser":
        return ExpertLayout(
            names=(TRANSFUSER_EXPERT,),
            shared_names=(),
            num_private=1,
            num_shared=0,
            top_k=1,
            command_to_expert=dict.fromkeys(command_to_expert, 0),
        )
    names = expert_names(planner.num_private_experts, planner.num_shared_experts)
    return ExpertLayout(
        names=names[: planner.num_private_experts],
        shared_names=names[planner.num_private_experts :],
        num_private=planner.num_private_experts,
        num_shared=planner.num_shared_experts,
        top_k=planner.top_k,
        command_to_expert=dict(command_to_expert),
    )


def write_manifest(
    bundle_dir: Path,
    config: ArtemisConfig,
    *,
    name: str,
    version: str,
    command_to_expert: Mapping[str, int],
    precision: PrecisionSpec,
    provenance: Provenance,
    scores: dict[str, float] | None = None,
    execution: ExecutionPlan | None = None,
) -> Manifest:
    """Describe the graphs already in ``bundle_dir`` and write ``manifest.json`` beside them."""
    layout = expert_layout(config, command_to_expert)
    graph_layout = bundle_layout(config.planner)
    expert_graphs = layout.all_names if graph_layout == "sparse-moe" else ()

    def spec(graph: str) -> GraphSpec:
        path = bundle_dir / f"{graph}.onnx"
        if not path.is_file():
            raise BundleError(f"cannot write the manifest: {path} was not exported")
        return graph_spec(path)

    graphs = Graphs(
        **{graph: spec(graph) for graph in LAYOUT_GRAPHS[graph_layout]},
        experts={name: spec(name) for name in expert_graphs},
    )
    trajectory = config.features.trajectory
    manifest = Manifest(
        layout=graph_layout,
        name=name,
        version=version,
        created=dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds"),
        model_config=config.to_dict(),
        preprocessing=config.features.to_dict(),
        trajectory=TrajectorySampling(
            num_poses=trajectory.num_poses, interval_s=trajectory.interval_s
        ),
        experts=layout,
        graphs=graphs,
        precision=precision,
        execution=execution or ExecutionPlan(),
        provenance=provenance,
        scores=scores,
    )
    (bundle_dir / MANIFEST_FILE).write_text(manifest.to_json())
    return manifest


def checkpoint_provenance(
    checkpoint: Mapping[str, Any], path: Path, data: str | None = None
) -> Provenance:
    """Seed (and data, unless given) as the training run recorded them in the checkpoint."""
    seed = checkpoint.get("seed")
    data = data if data is not None else checkpoint.get("data")
    return Provenance(
        data=None if data is None else str(data),
        seed=None if seed is None else int(seed),
        commit=git_commit(),
        checkpoint=path.name,
    )
