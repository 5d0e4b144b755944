"""Torch → ONNX: the graphs of a bundle (manifest format 3) through the dynamo exporter.

Each graph is a thin wrapper over the model's own modules and methods, so the exported
computation is the trained one (no re-implementation):

* ``perception.onnx``: (camera, lidar, status) → bev_tokens, ego_query (Q_s), plan_queries (the
  initial query buffer, learned queries + positional embedding), bev_semantic, agent_states,
  agent_logits, agent_queries, semantic_features (the refinement's F_sem: it depends on the
  scene alone, so it is computed once per plan, not once per refined trajectory). The buffer
  is a perception output because it is the only batch-sized constant the loop needs; the
  runtime then needs no weights outside the graphs.
* ``bev_kv.onnx``: bev_tokens → the cross-attention keys and values of every layer of every
  expert, [B, experts, layers, N, D] each (private experts, then shared; heads not split):
  once per plan instead of at every step and for every row.
* ``step_encoder.onnx``: (filled_queries [B, t+1, D], ego_query, step) → C_t without padded
  slots [B, t+3, D] and the router logits [B, E] (:meth:`AutoregressivePlanner.step_context`).
* ``expert_<i>.onnx`` / ``shared_<j>.onnx``: one expert, (context, its BEV keys, values) → its
  output at C_t's last row [b, D] (:meth:`Expert.forward_last_row`). The runtime routes, groups
  the rows of a step by expert (batch reallocation) and runs each needed expert once.
* ``step_head.onnx``: Q_{t+1} and noise → μ, σ, waypoint and the query stored in slot t+1.
* ``refinement.onnx``: (trajectory, semantic_features, agent_queries, ego_query) → refined
  trajectory (:meth:`TrajectoryRefinement.refine`).

The Transfuser-style baseline (``planner.kind="transfuser"``) exports the ``transfuser``
layout: ``perception.onnx`` without ``plan_queries`` and ``semantic_features`` (its ego query
is the status token), and ``trajectory.onnx``: (bev_tokens, ego_query) → all poses at once
(:meth:`TransfuserPlanner.poses`).

Every graph has a symbolic ``batch`` dimension (and the decoder graphs a symbolic number of
context rows) and passes ``onnx.checker`` with ``full_check=True``.

**Opsets.** A graph whose group runs on onnxruntime's CPU provider (by the bundle's execution
plan) is exported at ``attention_opset`` (23): the exporter turns every
``scaled_dot_product_attention`` into ONNX's fused ``Attention`` operator, one kernel in place
of the Reshape/Transpose/MatMul/Softmax chain (an int8 expert graph of the paper config drops
from 481 to 265 nodes after onnxruntime's optimisation). OpenVINO's ONNX frontend has no
``Attention``, so a group planned on OpenVINO keeps ``opset`` (18). Those graphs then get
:func:`~artemis.export.attention_heads.fold_attention_heads`: each ``Attention`` takes its
operands with the heads merged and splits them itself, without the exporter's Reshape and
Transpose around it (the BEV keys and values are exported merged for this).
"""

from __future__ import annotations

import contextlib
import copy
import io
import logging
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import onnx
import torch
from torch import Tensor, nn
from torch.nn import functional as F

from artemis.core.config import STATUS_DIM
from artemis.core.manifest import ExecutionPlan, Layout, graph_group, graph_io
from artemis.export.attention_heads import fold_attention_heads
from artemis.model.attention import key_value_projection, unpack_attention
from artemis.model.config import PlannerConfig
from artemis.model.planner import CONTEXT_PREFIX

DEFAULT_OPSET = 18
MIN_OPSET = 18
# ONNX's fused Attention operator (opset 23): onnxruntime >= 1.23 runs it on the CPU provider.
ATTENTION_OPSET = 23
EXAMPLE_BATCH = 2  # > 1 so torch.export does not specialise the batch dimension to 1
MAX_BATCH = 4096
POSE_DIM = 3
EXAMPLE_STEP = 1


class ExportError(RuntimeError):
    """The model cannot be exported as a bundle (unsupported config, failed check)."""


class PerceptionGraph(nn.Module):
    def __init__(self, model: nn.Module) -> None:
        super().__init__()
        self.perception = model.perception
        self.planner = model.planner
        self.refinement = model.refinement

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
            self.refinement.semantic_features(out.bev_semantic),
        )


class TransfuserPerceptionGraph(nn.Module):
    """Perception of the Transfuser-style layout: the ego query is the status token."""

    def __init__(self, model: nn.Module) -> None:
        super().__init__()
        self.perception = model.perception
        self.planner = model.planner

    def forward(self, camera: Tensor, lidar: Tensor, status: Tensor) -> tuple[Tensor, ...]:
        out = self.perception(camera, lidar)
        return (
            out.bev_tokens,
            self.planner.encode_ego(status),
            out.bev_semantic,
            out.agent_states,
            out.agent_logits,
            out.agent_queries,
        )


class TrajectoryGraph(nn.Module):
    """The Transfuser-style planner: one decoded query → all poses."""

    def __init__(self, model: nn.Module) -> None:
        super().__init__()
        self.planner = model.planner

    def forward(self, bev_tokens: Tensor, ego_query: Tensor) -> Tensor:
        return self.planner.poses(bev_tokens, ego_query)[0]


class RefinementGraph(nn.Module):
    def __init__(self, model: nn.Module) -> None:
        super().__init__()
        self.refinement = model.refinement

    def forward(
        self,
        trajectory: Tensor,
        semantic_features: Tensor,
        agent_queries: Tensor,
        ego_query: Tensor,
    ) -> Tensor:
        return self.refinement.refine(trajectory, semantic_features, agent_queries, ego_query)


class BevKeyValuesGraph(nn.Module):
    """Every expert layer's cross-attention keys and values of F_bev in one matrix product.

    The key/value projections of all X experts × L layers are stacked into one [X·L·2D, D]
    weight, so the graph is one GEMM (64 × 256 × 24,576 for the paper config) and a transpose
    instead of X·L small products and a stack; the values are those of
    :meth:`Expert.bev_key_values`, each layer's own projection.
    """

    def __init__(self, model: nn.Module) -> None:
        super().__init__()
        moe = model.planner.moe
        attentions = [layer.cross_attn for e in (*moe.private, *moe.shared) for layer in e.layers]
        self.shape = (
            len(moe.private) + len(moe.shared),
            len(moe.private[0].layers) if moe.private else len(moe.shared[0].layers),
            2,
            attentions[0].embed_dim,
        )
        projections = [key_value_projection(attn) for attn in attentions]
        with torch.no_grad():
            self.register_buffer("weight", torch.cat([w for w, _ in projections]).clone())
            self.register_buffer("bias", torch.cat([b for _, b in projections]).clone())

    def forward(self, bev_tokens: Tensor) -> tuple[Tensor, Tensor]:
        kv = F.linear(bev_tokens, self.weight, self.bias).unflatten(-1, self.shape)
        kv = kv.permute(4, 0, 2, 3, 1, 5)  # [2, B, X, L, N, D]
        return kv[0], kv[1]


class StepEncoderGraph(nn.Module):
    def __init__(self, model: nn.Module) -> None:
        super().__init__()
        self.planner = model.planner

    def forward(self, filled: Tensor, ego_query: Tensor, step: Tensor) -> tuple[Tensor, Tensor]:
        return self.planner.step_context(filled, ego_query, step)


class ExpertGraph(nn.Module):
    def __init__(self, expert: nn.Module) -> None:
        super().__init__()
        self.expert = expert

    def forward(self, context: Tensor, bev_keys: Tensor, bev_values: Tensor) -> Tensor:
        return self.expert.forward_last_row(context, bev_keys, bev_values)


class StepHeadGraph(nn.Module):
    def __init__(self, model: nn.Module) -> None:
        super().__init__()
        self.planner = model.planner

    def forward(self, query: Tensor, noise: Tensor) -> tuple[Tensor, ...]:
        return self.planner.step_head(query, noise)


def expert_modules(model: nn.Module) -> dict[str, nn.Module]:
    """Expert name → module, private experts then shared (the manifest's order)."""
    moe = model.planner.moe
    names = expert_names(model.planner.config.num_private_experts, len(moe.shared))
    return dict(zip(names, [*moe.private, *moe.shared], strict=True))


def expert_names(num_private: int, num_shared: int) -> tuple[str, ...]:
    return tuple(f"expert_{i}" for i in range(num_private)) + tuple(
        f"shared_{i}" for i in range(num_shared)
    )


def bundle_layout(planner: PlannerConfig) -> Layout:
    """The bundle layout a planner exports to: ``transfuser`` for the Transfuser-style
    baseline, else ``sparse-moe``."""
    return "transfuser" if planner.kind == "transfuser" else "sparse-moe"


def export_model(model: nn.Module) -> nn.Module:
    """A deep copy in eval mode whose ARTEMIS planner attention holds separate query and
    key/value projections (:func:`artemis.model.attention.unpack_attention`): no weight is
    sliced at run time, and an expert graph carries no BEV key/value weights. (The
    Transfuser-style planner keeps torch's decoder layers as they are.)"""
    check_exportable(model)
    model = copy.deepcopy(model).eval()
    if bundle_layout(model.planner.config) == "sparse-moe":
        unpack_attention(model.planner)
    return model


def check_exportable(model: nn.Module) -> None:
    for part in ("perception", "planner", "refinement"):
        if not hasattr(model, part):
            raise ExportError(f"model has no {part!r} module; cannot build the bundle graphs")
    if model.planner.config.kind == "transfuser":
        return
    if model.planner.config.kind != "artemis":
        raise ExportError(f"planner.kind={model.planner.config.kind!r} has no bundle layout")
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


def example_inputs(model: nn.Module, batch: int = EXAMPLE_BATCH) -> dict[str, tuple[Tensor, ...]]:
    """Example tensors per graph (shapes from the model's config); perception's outputs feed
    the later graphs, as in the runtime.

    The decoder examples are at step 1 (2 filled slots) so that no dimension is 1, which
    torch.export would specialise.
    """
    generator = torch.Generator().manual_seed(0)
    camera = torch.rand(batch, *model.perception.camera_shape, generator=generator)
    lidar = torch.rand(batch, *model.perception.lidar_shape, generator=generator)
    status = torch.zeros(batch, STATUS_DIM)
    status[:, 1] = 1.0
    if bundle_layout(model.planner.config) == "transfuser":
        with torch.no_grad():
            bev_tokens, ego_query, *_ = TransfuserPerceptionGraph(model)(camera, lidar, status)
        return {"perception": (camera, lidar, status), "trajectory": (bev_tokens, ego_query)}
    with torch.no_grad():
        perceived = PerceptionGraph(model)(camera, lidar, status)
        bev_tokens, ego_query, plan_queries, _, _, _, agent_queries, semantic = perceived
        bev_keys, bev_values = BevKeyValuesGraph(model)(bev_tokens)
        step = torch.tensor(EXAMPLE_STEP, dtype=torch.int64)
        filled = plan_queries[:, : EXAMPLE_STEP + 1]
        context, _ = StepEncoderGraph(model)(filled, ego_query, step)
    noise = torch.zeros(batch, POSE_DIM)
    trajectory = torch.randn(batch, model.planner.config.num_steps, POSE_DIM, generator=generator)
    graphs: dict[str, tuple[Tensor, ...]] = {
        "perception": (camera, lidar, status),
        "bev_kv": (bev_tokens,),
        "step_encoder": (filled, ego_query, step),
        "step_head": (context[:, -1], noise),
        "refinement": (trajectory, semantic, agent_queries, ego_query),
    }
    for index, name in enumerate(expert_modules(model)):
        graphs[name] = (context, bev_keys[:, index], bev_values[:, index])
    return graphs


@contextlib.contextmanager
def _quiet_exporter() -> Iterator[None]:
    """The exporter prints progress and warnings (torchvision absent, etc.) on every call."""
    names = ("torch.onnx", "torch.export", "torch._dynamo", "onnxscript")
    loggers = [logging.getLogger(n) for n in names]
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


def _dynamic_shapes(
    graph: str, input_names: tuple[str, ...], args: tuple[Tensor, ...], num_steps: int
) -> tuple[dict[int, Any] | None, ...]:
    """Per input (in order): ``batch`` on axis 0 of every non-scalar input, and the row axis
    of the decoder graphs' queries / context (1..T filled slots, 3..T+2 context rows)."""
    batch = torch.export.Dim("batch", min=1, max=MAX_BATCH)
    filled = torch.export.Dim("filled", min=1, max=num_steps)
    rows = torch.export.Dim("rows", min=1, max=num_steps + CONTEXT_PREFIX)
    axes = {"filled_queries": filled, "context": rows} if graph_group(graph) == "decoder" else {}
    dynamic: list[dict[int, Any] | None] = []
    for name, arg in zip(input_names, args, strict=True):
        if arg.ndim == 0:
            dynamic.append(None)
        elif name in axes:
            dynamic.append({0: batch, 1: axes[name]})
        else:
            dynamic.append({0: batch})
    return tuple(dynamic)


def export_graph(
    module: nn.Module,
    args: tuple[Tensor, ...],
    graph: str,
    path: Path,
    opset: int = DEFAULT_OPSET,
    num_steps: int = 8,
    layout: Layout = "sparse-moe",
) -> onnx.ModelProto:
    """Export ``module`` as ``path`` with the I/O names of :func:`graph_io` and check it."""
    if opset < MIN_OPSET:
        raise ExportError(f"opset {opset} is below the supported minimum {MIN_OPSET}")
    input_names, output_names = graph_io(graph, layout)
    dynamic = _dynamic_shapes(graph, input_names, args, num_steps)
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
    if opset >= ATTENTION_OPSET:
        model = onnx.load(str(path))
        if fold_attention_heads(model):
            onnx.save(model, str(path))
    try:
        onnx.checker.check_model(str(path), full_check=True)
    except onnx.checker.ValidationError as exc:
        raise ExportError(f"{path.name} fails onnx.checker (full check): {exc}") from exc
    return onnx.load(str(path), load_external_data=False)


def graph_wrappers(model: nn.Module) -> dict[str, nn.Module]:
    """Graph name → the module it is exported from (see the module docstring)."""
    if bundle_layout(model.planner.config) == "transfuser":
        return {
            "perception": TransfuserPerceptionGraph(model),
            "trajectory": TrajectoryGraph(model),
        }
    wrappers: dict[str, nn.Module] = {
        "perception": PerceptionGraph(model),
        "bev_kv": BevKeyValuesGraph(model),
        "step_encoder": StepEncoderGraph(model),
        "step_head": StepHeadGraph(model),
        "refinement": RefinementGraph(model),
    }
    for name, expert in expert_modules(model).items():
        wrappers[name] = ExpertGraph(expert)
    return wrappers


def graph_opset(
    graph: str,
    execution: ExecutionPlan,
    opset: int = DEFAULT_OPSET,
    attention_opset: int = ATTENTION_OPSET,
) -> int:
    """The opset ``graph`` is exported at: ``opset`` where its group is planned on OpenVINO
    (no fused ``Attention`` there), the higher of the two elsewhere (see the module docstring)."""
    if execution.for_graph(graph).provider == "openvino":
        return opset
    return max(opset, attention_opset)


def export_graphs(
    model: nn.Module,
    out_dir: Path,
    opset: int = DEFAULT_OPSET,
    *,
    attention_opset: int = ATTENTION_OPSET,
    execution: ExecutionPlan | None = None,
) -> dict[str, Path]:
    """Write every graph of the bundle as ``<name>.onnx`` into ``out_dir``, each at its
    :func:`graph_opset` for the ``execution`` plan (default: every group on the CPU provider)."""
    model = export_model(model)
    examples = example_inputs(model)
    out_dir.mkdir(parents=True, exist_ok=True)
    steps = model.planner.config.num_steps
    execution = execution or ExecutionPlan()
    layout = bundle_layout(model.planner.config)
    paths: dict[str, Path] = {}
    for graph, wrapper in graph_wrappers(model).items():
        path = out_dir / f"{graph}.onnx"
        at_opset = graph_opset(graph, execution, opset, attention_opset)
        export_graph(wrapper.eval(), examples[graph], graph, path, at_opset, steps, layout)
        paths[graph] = path
    return paths
