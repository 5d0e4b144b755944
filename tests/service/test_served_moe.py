"""The served routing and batch reallocation (numpy) against the model's (torch)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from artemis.model import moe as torch_moe
from artemis.service import moe


def _masks(rows: int, experts: int, rng: np.random.Generator) -> np.ndarray:
    """Learned rows (all ones), forced rows (one-hot) and random subsets, mixed."""
    masks = np.ones((rows, experts), dtype=np.float32)
    forced = rng.random(rows) < 0.4
    masks[forced] = np.eye(experts, dtype=np.float32)[rng.integers(0, experts, forced.sum())]
    subset = ~forced & (rng.random(rows) < 0.3)
    masks[subset] = (rng.random((subset.sum(), experts)) < 0.6).astype(np.float32)
    masks[subset, rng.integers(0, experts, subset.sum())] = 1.0
    return masks


@pytest.mark.parametrize(("top_k", "normalize"), [(1, True), (2, True), (2, False), (3, True)])
def test_route_matches_the_model(top_k: int, normalize: bool) -> None:
    rng = np.random.default_rng(top_k)
    logits = rng.normal(0, 2, (200, 5)).astype(np.float32)
    logits[:20] = 0.0  # exact ties: the lowest index wins in both
    masks = _masks(200, 5, rng)
    got = moe.route(logits, masks, top_k, normalize)
    want = torch_moe.route(torch.from_numpy(logits), torch.from_numpy(masks), top_k, normalize)
    np.testing.assert_array_equal(got.topk_indices, want.topk_indices.numpy())
    np.testing.assert_allclose(got.weights, want.weights.numpy(), atol=1e-6)
    np.testing.assert_allclose(got.gates, want.gates.numpy(), atol=1e-6)
    forced = masks.sum(-1) == 1
    np.testing.assert_array_equal(got.topk_indices[forced, 0], masks[forced].argmax(-1))


def test_blocks_run_each_needed_expert_once_and_sum_like_dense() -> None:
    rng = np.random.default_rng(3)
    rows, experts, dim = 12, 5, 4
    logits = rng.normal(0, 1, (rows, experts)).astype(np.float32)
    masks = _masks(rows, experts, rng)
    masks[:, 4] = 0.0  # nobody may pick expert 4: it must not run
    masks[masks.sum(-1) == 0, 0] = 1.0
    routing = moe.route(logits, masks, 2, True)
    outputs = rng.normal(0, 1, (experts, rows, dim)).astype(np.float32)
    calls: list[tuple[int, list[int]]] = []

    def run_expert(expert: int, picked: np.ndarray) -> np.ndarray:
        calls.append((expert, picked.tolist()))
        return outputs[expert, picked]

    combined, blocks = moe.dispatch_experts(run_expert, routing)
    ran = [expert for expert, _ in calls]
    assert ran == sorted(set(ran)) and 4 not in ran  # once each, ascending, 4 never
    for _, picked in calls:
        assert picked == sorted(set(picked))
    dense = np.zeros((rows, dim), dtype=np.float32)
    for slot in range(2):
        dense += (
            routing.gates[:, slot, None] * outputs[routing.topk_indices[:, slot], np.arange(rows)]
        )
    np.testing.assert_allclose(combined, dense, atol=1e-6)
    # a forced row runs its expert alone: its second pick has gate 0 and never runs
    forced = np.flatnonzero(masks.sum(-1) == 1)
    for row in forced:
        assert sum(row in block.rows for block in blocks) == 1
    # a thread pool runs the same blocks to the same sum; extra blocks (shared experts) add
    from concurrent.futures import ThreadPoolExecutor

    shared = moe.ExpertBlock(4, np.arange(rows), np.ones(rows, dtype=np.float32))
    with ThreadPoolExecutor(3) as pool:
        pooled, _ = moe.dispatch_experts(run_expert, routing, [shared], pool)
    np.testing.assert_allclose(pooled, dense + outputs[4], atol=1e-6)


def test_blocks_mirror_the_models_batch_reallocation() -> None:
    """The same rows reach the same experts in the same order in torch and numpy."""
    rng = np.random.default_rng(5)
    logits = rng.normal(0, 1, (16, 5)).astype(np.float32)
    masks = _masks(16, 5, rng)
    routing = moe.route(logits, masks, 2, True)
    seen: list[tuple[int, list[int]]] = []

    class Probe(torch.nn.Module):
        def __init__(self, index: int) -> None:
            super().__init__()
            self.index = index

        def forward(self, bev, context, bias):
            seen.append((self.index, context[:, 0, 0].long().tolist()))
            return context

    experts = torch.nn.ModuleList(Probe(i) for i in range(5))
    context = torch.arange(16, dtype=torch.float32)[:, None, None].expand(16, 2, 3).clone()
    torch_routing = torch_moe.route(torch.from_numpy(logits), torch.from_numpy(masks), 2, True)
    torch_moe.dispatch_experts(
        "batch-reallocation", experts, context, context, torch.zeros(16, 2), torch_routing
    )
    blocks = [(b.expert, b.rows.tolist()) for b in moe.expert_blocks(routing)]
    assert blocks == seen
