"""The Transfuser-style baseline: a configuration of the ARTEMIS model that trains and evaluates
through the same code (shapes, loss, training CLI, checkpoint, evaluation)."""

from __future__ import annotations

import numpy as np
import torch

from artemis.model import train as train_cli
from artemis.model.artemis_model import ArtemisModel, parameter_counts
from artemis.model.checkpoint import load_model
from artemis.model.config import ArtemisConfig, demo_config, resolve_config, transfuser_variant
from artemis.model.data.random_cache import random_entry, write_random_cache
from artemis.model.losses import ArtemisLoss
from artemis.model.transfuser_planner import TransfuserPlanner

CONFIG = resolve_config("demo-transfuser")


def _batch(config: ArtemisConfig, size: int = 3, seed: int = 0) -> dict[str, torch.Tensor]:
    rng = np.random.default_rng(seed)
    entries = [random_entry(config.features, rng, i % 4) for i in range(size)]
    return {k: torch.as_tensor(np.stack([e[k] for e in entries])) for k in entries[0]}


def test_the_preset_is_the_demo_model_with_the_baseline_planner() -> None:
    assert transfuser_variant(demo_config()) == CONFIG
    assert CONFIG.planner.kind == "transfuser" and not CONFIG.refinement.enabled
    assert CONFIG.loss.end_to_end.nll == 0 and CONFIG.loss.initial_trajectory_l1 == 0
    assert CONFIG.perception == demo_config().perception
    assert CONFIG.features == demo_config().features
    assert ArtemisConfig.from_dict(CONFIG.to_dict()) == CONFIG


def test_forward_plans_all_poses_from_one_query() -> None:
    torch.manual_seed(0)
    model = ArtemisModel(CONFIG).eval()
    assert isinstance(model.planner, TransfuserPlanner) and model.refinement is None
    b = _batch(CONFIG)
    out = model(b["camera"], b["lidar"], b["status"])
    steps = CONFIG.planner.num_steps
    assert out["trajectory"].shape == (3, steps, 3)
    assert torch.equal(out["trajectory"], out["initial_trajectory"])
    assert torch.equal(out["trajectory"], out["mu"])
    assert out["router_weights"].shape == (3, steps, 1) and bool((out["router_weights"] == 1).all())
    assert out["topk_indices"].shape == (3, steps, 1) and not out["topk_indices"].any()
    assert bool((out["trajectory"][..., 2].abs() <= torch.pi).all())
    proposals = model.propose(b["camera"], b["lidar"], b["status"])["proposals"]
    torch.testing.assert_close(proposals[:, 0], out["trajectory"], atol=1e-5, rtol=1e-5)
    counts = parameter_counts(CONFIG)
    assert counts.total == counts.active and counts.refinement == 0
    assert counts.perception == parameter_counts(demo_config()).perception


def test_the_l1_loss_trains_the_plan() -> None:
    torch.manual_seed(0)
    model = ArtemisModel(CONFIG)
    loss = ArtemisLoss(CONFIG.loss, stage="end_to_end")
    b = _batch(CONFIG, size=4)
    targets = {k: b[k] for k in ("trajectory", "agent_states", "agent_labels", "bev_semantic_map")}
    optimizer = torch.optim.AdamW(model.parameters(), lr=1e-3)
    first = None
    for _ in range(15):
        optimizer.zero_grad()
        total, terms = loss(model(b["camera"], b["lidar"], b["status"]), targets)
        assert "nll" not in terms
        total.backward()
        optimizer.step()
        first = terms["trajectory"] if first is None else first
    assert terms["trajectory"] < 0.5 * first
    grads = [p.grad for p in model.planner.parameters()]
    assert all(g is not None and torch.isfinite(g).all() for g in grads)


def test_it_trains_and_reloads_through_the_cli(tmp_path) -> None:
    cache = tmp_path / "cache"
    write_random_cache(cache, "train", CONFIG.features, 4, seed=0)
    run = tmp_path / "run"
    args = ["--data", str(tmp_path), "--cache", str(cache), "--split", "train"]
    args += ["--config", "demo-transfuser", "--out", str(run), "--no-progress", "--no-val-pdms"]
    args += ["--steps-perception", "1", "--steps-e2e", "1", "--batch-size", "2"]
    assert train_cli.main(args) == 0
    model, config = load_model(run / "checkpoints" / "end_to_end.pt")
    assert config == CONFIG and isinstance(model.planner, TransfuserPlanner)


def test_the_bundle_exporter_picks_the_transfuser_layout() -> None:
    from artemis.export.onnx_export import bundle_layout, check_exportable, graph_wrappers

    model = ArtemisModel(CONFIG)
    check_exportable(model)
    assert bundle_layout(model.planner.config) == "transfuser"
    assert list(graph_wrappers(model)) == ["perception", "trajectory"]
