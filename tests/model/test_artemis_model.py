"""The assembled model: forward contract, proposals, ablation switches, training, counts, demo."""

from __future__ import annotations

import re
from dataclasses import replace

import pytest
import torch

from artemis.model.artemis_model import ArtemisModel, parameter_counts
from artemis.model.config import ArtemisConfig, demo_config, paper_config
from artemis.model.forward_cli import main as forward_main
from artemis.model.losses import ArtemisLoss
from artemis.model.moe import forced_route_mask

torch.set_num_threads(1)

DEMO = demo_config()


def _batch(model: ArtemisModel, batch: int, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    camera = torch.rand(batch, *model.perception.camera_shape, generator=g)
    lidar = torch.rand(batch, *model.perception.lidar_shape, generator=g)
    status = torch.zeros(batch, 8)
    status[torch.arange(batch), torch.arange(batch) % 4] = 1.0
    status[:, 4:] = torch.randn(batch, 4, generator=g)
    return camera, lidar, status


def _model(config: ArtemisConfig = DEMO) -> ArtemisModel:
    torch.manual_seed(0)
    return ArtemisModel(config)


def _check_predictions(out: dict[str, torch.Tensor], config: ArtemisConfig, batch: int) -> None:
    steps, target = config.planner.num_steps, config.features.target
    experts = config.planner.num_private_experts if config.planner.use_moe else 1
    top_k = config.planner.top_k if config.planner.use_moe else 1
    expected = {
        "trajectory": (batch, steps, 3),
        "initial_trajectory": (batch, steps, 3),
        "mu": (batch, steps, 3),
        "sigma": (batch, steps, 3),
        "router_weights": (batch, steps, experts),
        "topk_indices": (batch, steps, top_k),
        "ego_query": (batch, config.planner.d_model),
        "bev_semantic": (batch, target.bev_num_classes, target.bev_height, target.bev_width),
        "agent_states": (batch, config.perception.num_agents, 5),
        "agent_logits": (batch, config.perception.num_agents),
    }
    for key, shape in expected.items():
        assert tuple(out[key].shape) == shape, key
        if key == "topk_indices":
            assert out[key].dtype == torch.int64
        else:
            assert out[key].dtype == torch.float32, key
            assert torch.isfinite(out[key]).all(), key


def test_demo_forward_shapes_and_dtypes() -> None:
    model = _model()
    out = model(*_batch(model, 3))
    _check_predictions(out, DEMO, 3)
    torch.testing.assert_close(out["router_weights"].sum(-1), torch.ones(3, 8))


def test_paper_config_runs_forward_at_full_resolution_for_batch_1_and_2() -> None:
    config = paper_config()
    model = _model(config).eval()
    assert model.perception.camera_shape == (3, 256, 1024)
    assert model.perception.lidar_shape == (1, 256, 256)
    for batch in (1, 2):
        with torch.no_grad():
            _check_predictions(model(*_batch(model, batch)), config, batch)


def test_proposals_come_from_one_batched_decoder_run() -> None:
    model = _model().eval()
    camera, lidar, status = _batch(model, 2)
    with torch.no_grad():
        proposals = model.propose(camera, lidar, status)
        routed = model(camera, lidar, status)
        forced = [
            model(camera, lidar, status, route_mask=forced_route_mask(2, 5, e))["trajectory"]
            for e in range(5)
        ]
    assert proposals["proposals"].shape == (2, 5, 8, 3)
    torch.testing.assert_close(proposals["trajectory"], routed["trajectory"], atol=1e-4, rtol=0)
    assert torch.equal(proposals["topk_indices"], routed["topk_indices"])
    for e in range(5):
        torch.testing.assert_close(proposals["proposals"][:, e], forced[e], atol=1e-4, rtol=0)
    assert not torch.allclose(forced[0], forced[1])


def test_forced_route_mask_input_routes_every_step_to_that_expert() -> None:
    model = _model().eval()
    with torch.no_grad():
        out = model(*_batch(model, 2), route_mask=forced_route_mask(2, 5, 3))
    assert torch.all(out["topk_indices"][..., 0] == 3)


def test_caller_route_masks_are_validated_at_the_entry_points() -> None:
    model = _model().eval()
    batch = _batch(model, 2)
    empty_row = torch.tensor([[1.0, 0, 0, 0, 0], [0, 0, 0, 0, 0]])
    with torch.no_grad():
        for entry in (model, model.propose):
            with pytest.raises(ValueError, match=r"rows \[1\] allow no expert"):
                entry(*batch, route_mask=empty_row)
            with pytest.raises(ValueError, match="non-finite"):
                entry(*batch, route_mask=torch.full((2, 5), float("nan")))
            with pytest.raises(ValueError, match="shape"):
                entry(*batch, route_mask=torch.ones(2, 4))


def _ablations() -> dict[str, ArtemisConfig]:
    p, r = DEMO.planner, DEMO.refinement
    return {
        "one-shot": DEMO.replace(planner=replace(p, autoregressive=False)),
        "no-moe": DEMO.replace(planner=replace(p, use_moe=False)),
        "no-refinement": DEMO.replace(refinement=replace(r, enabled=False)),
        "command-routing": DEMO.replace(planner=replace(p, routing="command")),
        "forced-expert": DEMO.replace(planner=replace(p, routing="forced", forced_expert=2)),
        "experts-3": DEMO.replace(planner=replace(p, num_private_experts=3)),
        "experts-10": DEMO.replace(planner=replace(p, num_private_experts=10)),
        **{
            f"refinement-layers-{n}": DEMO.replace(refinement=replace(r, cross_attention_layers=n))
            for n in (1, 2, 3)
        },
    }


@pytest.mark.parametrize("name", list(_ablations()))
def test_every_ablation_switch_instantiates_and_runs(name: str) -> None:
    config = _ablations()[name]
    model = _model(config).eval()
    camera, lidar, status = _batch(model, 4)
    with torch.no_grad():
        out = model(camera, lidar, status)
    _check_predictions(out, config, 4)
    if name == "no-refinement":
        assert model.refinement is None
        torch.testing.assert_close(out["trajectory"], out["initial_trajectory"])
    if name == "command-routing":  # commands left, straight, right, unknown -> experts 0..3
        assert out["topk_indices"][:, :, 0].tolist() == [[c] * 8 for c in range(4)]
    if name == "forced-expert":
        assert torch.all(out["topk_indices"][..., 0] == 2)
    if name.startswith("refinement-layers"):
        assert len(model.refinement.cross) == int(name[-1])


def test_mismatched_widths_are_rejected_clearly() -> None:
    config = DEMO.replace(planner=replace(DEMO.planner, d_model=32))
    with pytest.raises(ValueError, match=r"perception.d_model=64 must equal planner.d_model=32"):
        ArtemisModel(config)
    with pytest.raises(ValueError, match="forced_expert"):
        ArtemisModel(DEMO.replace(planner=replace(DEMO.planner, routing="forced", forced_expert=9)))


def test_end_to_end_loss_falls_over_a_few_adamw_steps() -> None:
    model = _model()
    camera, lidar, status = _batch(model, 2)
    g = torch.Generator().manual_seed(5)
    target = DEMO.features.target
    targets = {
        "trajectory": torch.cumsum(torch.rand(2, 8, 3, generator=g), dim=1),
        "agent_states": torch.randn(2, 4, 5, generator=g),
        "agent_labels": torch.tensor([[1, 1, 0, 0], [1, 0, 0, 0]], dtype=torch.bool),
        "bev_semantic_map": torch.randint(0, 7, (2, target.bev_height, target.bev_width)),
    }
    loss_fn = ArtemisLoss(DEMO.loss, stage="end_to_end")
    optimizer = torch.optim.AdamW(model.parameters(), lr=1e-3, weight_decay=1e-4)

    def evaluate() -> float:
        model.eval()
        with torch.no_grad():
            value = loss_fn(model(camera, lidar, status), targets)[0].item()
        model.train()
        return value

    before = evaluate()
    for _ in range(6):
        loss, _ = loss_fn(model(camera, lidar, status), targets)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    assert evaluate() < 0.8 * before


def test_parameter_counts_match_the_authors_for_the_paper_config() -> None:
    paper = parameter_counts(paper_config())
    assert 100e6 < paper.total < 120e6  # authors: about 110M
    assert 80e6 < paper.active < 90e6  # authors: about 85M active (top-2 of 5 + shared)
    assert paper.active == paper.total - 3 * paper.per_expert
    assert paper.total == paper.perception + paper.planner + paper.refinement
    model = _model()
    demo = parameter_counts(model)
    assert demo.total == sum(p.numel() for p in model.parameters())
    dense = parameter_counts(DEMO.replace(planner=replace(DEMO.planner, use_moe=False)))
    assert dense.active == dense.total


def test_forward_command_prints_plan_and_routing(capsys: pytest.CaptureFixture[str]) -> None:
    assert forward_main(["--config", "demo", "--seed", "3", "--sample"]) == 0
    text = capsys.readouterr().out
    assert "plan (ego frame)" in text and "routing per step" in text
    assert len(re.findall(r"^\s+step \d+: top-k \[\d+, \d+\]", text, flags=re.M)) == 8
    assert len(re.findall(r"^\s+expert \d+: \(", text, flags=re.M)) == 5
    assert forward_main(["--config", "no/such/config.json"]) == 2


@pytest.mark.parametrize("kind", ["artemis", "transfuser"])
def test_without_ego_acceleration_no_output_depends_on_it(kind: str) -> None:
    """``planner.ego_acceleration=False`` masks the acceleration inside the network: the plan
    and the exported perception graph's ego query are the same whatever it is; with the
    default they are not."""
    from artemis.export.onnx_export import PerceptionGraph, TransfuserPerceptionGraph

    graph = PerceptionGraph if kind == "artemis" else TransfuserPerceptionGraph
    for masked in (True, False):
        config = DEMO.replace(planner=replace(DEMO.planner, kind=kind, ego_acceleration=not masked))
        model = _model(config).eval()
        camera, lidar, status = _batch(model, 2)
        moving = status.clone()
        moving[:, 6:] = torch.tensor([1.5, -2.0])
        with torch.no_grad():
            a, b = model(camera, lidar, status), model(camera, lidar, moving)
            ego_a, ego_b = (
                graph(model)(camera, lidar, status)[1],
                graph(model)(camera, lidar, moving)[1],
            )
        assert torch.equal(a["trajectory"], b["trajectory"]) is masked
        assert torch.equal(ego_a, ego_b) is masked
