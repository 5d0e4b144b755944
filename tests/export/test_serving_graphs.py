"""The serving graphs' wrappers trace without graph breaks and keep their dynamic axes."""

from __future__ import annotations

from dataclasses import replace

import torch

from artemis.export.onnx_export import (
    BevKeyValuesGraph,
    ExpertGraph,
    StepEncoderGraph,
    StepHeadGraph,
    expert_modules,
)
from artemis.model.artemis_model import ArtemisModel
from artemis.model.config import demo_config

torch.set_num_threads(1)


def _small_model() -> ArtemisModel:
    config = demo_config()
    planner = replace(config.planner, expert_layers=1, d_model=32, d_ffn=64)
    config = replace(config, planner=planner)
    config = replace(config, perception=replace(config.perception, d_model=32))
    torch.manual_seed(0)
    return ArtemisModel(config).eval()


def test_decoder_graphs_export_strict_with_dynamic_rows() -> None:
    """strict mode runs Dynamo: any graph break fails. The step and the number of filled
    slots / context rows are real inputs: other values give the eager result."""
    model = _small_model()
    planner = model.planner
    batch, d = 2, planner.config.d_model
    bev = torch.randn(batch, 9, d)
    ego = torch.randn(batch, d)
    queries = planner.initial_queries(batch).detach().clone()
    batch_dim = torch.export.Dim("batch", min=1, max=64)
    filled = torch.export.Dim("filled", min=1, max=8)
    rows = torch.export.Dim("rows", min=1, max=10)
    with torch.no_grad():
        encoder = StepEncoderGraph(model)
        exported = torch.export.export(
            encoder,
            (queries[:, :2].contiguous(), ego, torch.tensor(1)),
            dynamic_shapes=({0: batch_dim, 1: filled}, {0: batch_dim}, None),
            strict=True,
        ).module()
        for t in (0, 4, 7):
            args = (queries[:, : t + 1].contiguous(), ego, torch.tensor(t))
            for got, want in zip(exported(*args), encoder(*args)):
                torch.testing.assert_close(got, want)
        keys, values = BevKeyValuesGraph(model)(bev)
        context, _ = encoder(queries[:, :3], ego, torch.tensor(2))
        expert = ExpertGraph(next(iter(expert_modules(model).values())))
        exported = torch.export.export(
            expert,
            (context, keys[:, 0], values[:, 0]),
            dynamic_shapes=({0: batch_dim, 1: rows}, {0: batch_dim}, {0: batch_dim}),
            strict=True,
        ).module()
        for t in (0, 7):
            context, _ = encoder(queries[:, : t + 1], ego, torch.tensor(t))
            torch.testing.assert_close(
                exported(context, keys[:, 0], values[:, 0]),
                expert(context, keys[:, 0], values[:, 0]),
            )
        head = StepHeadGraph(model)
        exported = torch.export.export(head, (ego, torch.randn(batch, 3)), strict=True).module()
        noise = torch.randn(batch, 3)
        for got, want in zip(exported(ego, noise), head(ego, noise)):
            torch.testing.assert_close(got, want)


def test_bev_key_values_cover_every_expert_layer() -> None:
    model = _small_model()
    planner = model.planner
    bev = torch.randn(2, 9, planner.config.d_model)
    keys, values = BevKeyValuesGraph(model)(bev)
    experts = planner.config.num_private_experts + planner.config.num_shared_experts
    shape = (2, experts, planner.config.expert_layers, 9, planner.config.d_model)
    assert keys.shape == values.shape == shape
    for index, expert in enumerate(expert_modules(model).values()):
        want_keys, want_values = expert.bev_key_values(bev)
        torch.testing.assert_close(keys[:, index], want_keys)
        torch.testing.assert_close(values[:, index], want_values)
