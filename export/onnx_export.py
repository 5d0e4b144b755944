"""Torch → ONNX: the three graphs of a bundle through the dynamo exporter.

Each graph is a thin wrapper over the model's own modules, so the exported computation is the
trained one (no re-implementation):

* ``perception.onnx``: (camera, lidar, status) → bev_tokens, ego_query (Q_s), plan_queries (the
  initial query buffer, learned queries + positional embedding), bev_semantic, agent_states,
  agent_logits, agent_queries. The buffer is a perception output because it is the only
  batch-sized constant the loop needs; the runtime then needs no weights outside the graphs.
* ``decoder_step.onnx``: one autoregressive MoE step, dense dispatch (every private expert in
  the graph, weighted by its gate), plus ``query`` (Q_{t+1}), whose value at the last step is
  the ego planning query the refinement attends to.
* ``refinement.onnx``: (trajectory, bev_semantic, agent_queries, ego_query) → refined
  trajectory.

Every graph has a symbolic ``batch`` dimension and passes ``onnx.checker`` with
``full_check=True``.
"""

from __future__ import annotations

import contextlib
import copy
import io
import logging
import warnings
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import onnx
import torch
from torch import Tensor, nn

from artemis.core.config import STATUS_DIM
from artemis.core.manifest import GRAPH_IO
from artemis.model.planner import DecoderStep

DEFAULT_OPSET = 18
MIN_OPSET = 18
EXAMPLE_BATCH = 2  # > 1 so torch.export does not specialise the batch dimension to 1
MAX_BATCH = 4096
POSE_DIM = 3


class ExportError(RuntimeError):
    """The model cannot be exported as a bundle (unsupported config, failed check)."""


class PerceptionGraph(nn.Module):
    def __init__(self, model: nn.Module) -> None:
        super().__init__()
        self.perception = model.perception
        self.planner = model.planner

    def forward(self, camera: Tensor, lidar: Tensor, status: Tensor) -> tuple[Tensor, ...]:
        out = self.perception(camera, lidar)
        ego_query = self.planner.encode_ego(status)
        plan_queries = self.planner.initial_queries(camera.shape[0])
        return (
            out.bev_tokens,
            ego_query,
            plan_queries,
            out.bev_semantic,
            out.agent_states,
            out.agent_logits,
            out.agent_queries,
        )


class RefinementGraph(nn.Module):
    def __init__(self, model: nn.Module) -> None:
        super().__init__()
        self.refinement = model.refinement

    def forward(
        self, trajectory: Tensor, bev_semantic: Tensor, agent_queries: Tensor, ego_query: Tensor
    ) -> Tensor:
        return self.refinement(trajectory, bev_semantic, agent_queries, ego_query)


@dataclass(frozen=True)
class ExampleInputs:
    """Example tensors for each graph (shapes from the model's config)."""

    perception: tuple[Tensor, ...]
    decoder_step: tuple[Tensor, ...]
    refinement: tuple[Tensor, ...]


def export_model(model: nn.Module) -> nn.Module:
    """A deep copy in eval mode with the dense MoE dispatch (static shapes, all experts)."""
    check_exportable(model)
    model = copy.deepcopy(model).eval()
    model.planner.set_dispatch("dense")
    return model


def check_exportable(model: nn.Module) -> None:
    for part in ("perception", "planner", "refinement"):
        if not hasattr(model, part):
            raise ExportError(f"model has no {part!r} module; cannot build the bundle graphs")
    if model.refinement is None:
        raise ExportError(
            "refinement.enabled=False: the bundle needs a refinement graph; export a model "
            "with refinement"
        )
    config = model.planner.config
    if not config.use_moe:
        raise ExportError(
            "planner.use_moe=False (single dense expert ablation) has no expert layout to serve"
        )
    if not config.autoregressive:
        raise ExportError(
            "planner.autoregressive=False (one-shot ablation) has no decoder step to export"
        )


def example_inputs(model: nn.Module, batch: int = EXAMPLE_BATCH) -> ExampleInputs:
    """Random inputs of the right shapes; perception's outputs feed the later graphs."""
    generator = torch.Generator().manual_seed(0)
    camera = torch.rand(batch, *model.perception.camera_shape, generator=generator)
    lidar = torch.rand(batch, *model.perception.lidar_shape, generator=generator)
    status = torch.zeros(batch, STATUS_DIM)
    status[:, 1] = 1.0
    with torch.no_grad():
        perceived = PerceptionGraph(model)(camera, lidar, status)
    bev_tokens, ego_query, plan_queries, bev_semantic, _, _, agent_queries = perceived
    planner = model.planner
    route_mask = torch.ones(batch, planner.num_experts)
    step = torch.tensor(0, dtype=torch.int64)
    noise = torch.zeros(batch, POSE_DIM)
    trajectory = torch.randn(batch, planner.config.num_steps, POSE_DIM, generator=generator)
    return ExampleInputs(
        perception=(camera, lidar, status),
        decoder_step=(bev_tokens, ego_query, plan_queries, step, route_mask, noise),
        refinement=(trajectory, bev_semantic, agent_queries, ego_query),
    )


@contextlib.contextmanager
def _quiet_exporter() -> Iterator[None]:
    """The exporter prints progress and warnings (torchvision absent, etc.) on every call."""
    loggers = [logging.getLogger(n) for n in ("torch.onnx", "torch.export", "torch._dynamo")]
    levels = [lg.level for lg in loggers]
    for lg in loggers:
        lg.setLevel(logging.ERROR)
    try:
        with (
            warnings.catch_warnings(),
            contextlib.redirect_stdout(io.StringIO()),
        ):
            warnings.simplefilter("ignore")
            yield
    finally:
        for lg, level in zip(loggers, levels):
            lg.setLevel(level)


def export_graph(
    module: nn.Module,
    args: tuple[Tensor, ...],
    graph: str,
    path: Path,
    opset: int = DEFAULT_OPSET,
) -> onnx.ModelProto:
    """Export ``module`` as ``path`` with the I/O names of :data:`GRAPH_IO` and check it."""
    if opset < MIN_OPSET:
        raise ExportError(f"opset {opset} is below the supported minimum {MIN_OPSET}")
    input_names, output_names = GRAPH_IO[graph]
    batch = torch.export.Dim("batch", min=1, max=MAX_BATCH)
    dynamic = {
        name: ({0: batch} if arg.ndim > 0 else None)
        for name, arg in zip(input_names, args, strict=True)
    }
    try:
        with _quiet_exporter(), torch.no_grad():
            program = torch.onnx.export(
                module,
                args,
                dynamo=True,
                input_names=list(input_names),
                output_names=list(output_names),
                dynamic_shapes=dynamic,
                opset_version=opset,
                optimize=True,
                verbose=False,
            )
    except Exception as exc:
        raise ExportError(f"torch.onnx.export failed for the {graph} graph: {exc}") from exc
    program.save(str(path))
    try:
        onnx.checker.check_model(str(path), full_check=True)
    except onnx.checker.ValidationError as exc:
        raise ExportError(f"{path.name} fails onnx.checker (full check): {exc}") from exc
    return onnx.load(str(path), load_external_data=False)


def export_graphs(model: nn.Module, out_dir: Path, opset: int = DEFAULT_OPSET) -> dict[str, Path]:
    """Write perception.onnx, decoder_step.onnx and refinement.onnx into ``out_dir``."""
    model = export_model(model)
    examples = example_inputs(model)
    wrappers = {
        "perception": PerceptionGraph(model),
        "decoder_step": DecoderStep(model.planner),
        "refinement": RefinementGraph(model),
    }
    out_dir.mkdir(parents=True, exist_ok=True)
    paths: dict[str, Path] = {}
    for graph, wrapper in wrappers.items():
        path = out_dir / f"{graph}.onnx"
        export_graph(wrapper.eval(), getattr(examples, graph), graph, path, opset)
        paths[graph] = path
    return paths
