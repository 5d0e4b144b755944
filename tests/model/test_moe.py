"""MoE block: routing, deterministic top-k, route masks, and agreement of the three dispatches."""

from __future__ import annotations

from dataclasses import replace

import pytest
import torch

from artemis.model.config import PlannerConfig
from artemis.model.moe import (
    DISPATCH_MODES,
    DenseExpertBlock,
    MoEBlock,
    build_moe,
    command_route_mask,
    default_route_mask,
    deterministic_topk,
    forced_route_mask,
    route,
    validate_route_mask,
)

torch.set_num_threads(1)

SMALL = PlannerConfig(
    d_model=32, num_heads=4, d_ffn=64, router_hidden=16, expert_layers=1, head_hidden=32
)


def _inputs(batch: int, length: int = 6, tokens: int = 5, d: int = 32, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    bev = torch.randn(batch, tokens, d, generator=g)
    context = torch.randn(batch, length, d, generator=g)
    bias = torch.zeros(batch, length)
    bias[:, -2:] = -1e9  # two padded slots
    routing_query = torch.randn(batch, 3 * d, generator=g)
    return bev, context, bias, routing_query


def test_router_weights_are_a_distribution_and_topk_matches_them() -> None:
    logits = torch.randn(64, 5, generator=torch.Generator().manual_seed(1))
    routing = route(logits, torch.ones(64, 5), top_k=2, normalize=True)
    assert torch.all(routing.weights >= 0)
    torch.testing.assert_close(routing.weights.sum(-1), torch.ones(64))
    expected = torch.argsort(routing.weights, dim=-1, descending=True)[:, :2]
    assert torch.equal(routing.topk_indices, expected)
    assert routing.topk_indices.dtype == torch.int64
    torch.testing.assert_close(routing.gates.sum(-1), torch.ones(64))
    picked = torch.gather(routing.weights, 1, routing.topk_indices)
    torch.testing.assert_close(routing.gates, picked / picked.sum(-1, keepdim=True))


def test_unnormalised_gates_are_the_softmax_weights() -> None:
    logits = torch.randn(8, 5)
    routing = route(logits, torch.ones(8, 5), top_k=2, normalize=False)
    torch.testing.assert_close(
        routing.gates, torch.gather(routing.weights, 1, routing.topk_indices)
    )


def test_topk_ties_go_to_the_lowest_index() -> None:
    scores = torch.tensor([[0.2, 0.3, 0.3, 0.1, 0.3], [0.25, 0.25, 0.25, 0.25, 0.0]])
    assert deterministic_topk(scores, 2).tolist() == [[1, 2], [0, 1]]
    assert deterministic_topk(torch.zeros(1, 5), 3).tolist() == [[0, 1, 2]]


def test_forced_mask_gives_its_expert_weight_one() -> None:
    logits = torch.randn(4, 5)
    routing = route(logits, forced_route_mask(4, 5, 3), top_k=2, normalize=True)
    assert routing.topk_indices[:, 0].tolist() == [3, 3, 3, 3]
    torch.testing.assert_close(routing.gates, torch.tensor([[1.0, 0.0]] * 4))
    torch.testing.assert_close(routing.weights, torch.softmax(logits, -1))


def test_command_mask_follows_the_configured_mapping() -> None:
    config = replace(SMALL, command_experts=(4, 0, 2, 1), routing="command")
    status = torch.zeros(4, 8)
    status[torch.arange(4), torch.tensor([0, 1, 2, 3])] = 1.0
    mask = command_route_mask(status, config, 5)
    assert mask.argmax(-1).tolist() == [4, 0, 2, 1]
    assert mask.sum(-1).tolist() == [1.0] * 4
    torch.testing.assert_close(default_route_mask(config, status, 5), mask)
    with pytest.raises(ValueError, match="command_experts"):
        command_route_mask(status, replace(config, command_experts=(0, 1, 2, 7)), 5)


def test_route_mask_validation_names_the_problem() -> None:
    with pytest.raises(ValueError, match="shape"):
        validate_route_mask(torch.ones(2, 4), 2, 5)
    with pytest.raises(ValueError, match=r"rows \[1\]"):
        validate_route_mask(torch.tensor([[1.0, 0, 0], [0, 0, 0]]), 2, 3)
    with pytest.raises(ValueError, match="forced expert 5"):
        forced_route_mask(1, 5, 5)


def test_config_errors_are_clear() -> None:
    with pytest.raises(ValueError, match="top_k"):
        MoEBlock(replace(SMALL, top_k=6))
    with pytest.raises(ValueError, match="dispatch"):
        MoEBlock(replace(SMALL, dispatch="sparse"))  # type: ignore[arg-type]
    assert isinstance(build_moe(replace(SMALL, use_moe=False)), DenseExpertBlock)


def _run(block: MoEBlock, mode: str, inputs, mask):
    block.zero_grad(set_to_none=True)
    bev, context, bias, routing_query = (
        x.clone().requires_grad_(x.is_floating_point()) for x in inputs
    )
    bias = bias.detach()
    block.dispatch = mode
    out = block(bev, context, bias, routing_query, mask)
    (out.output * torch.linspace(-1, 1, out.output.numel()).view_as(out.output)).sum().backward()
    grads = {
        name: (p.grad.clone() if p.grad is not None else torch.zeros_like(p))
        for name, p in block.named_parameters()
    }
    grads.update(bev=bev.grad, context=context.grad, routing_query=routing_query.grad)
    return out, grads


@pytest.mark.parametrize("case", ["learned", "empty-experts", "forced-mixed"])
def test_the_three_dispatches_agree_in_output_and_gradients(case: str) -> None:
    torch.manual_seed(0)
    block = MoEBlock(SMALL)
    batch = 7
    inputs = _inputs(batch)
    if case == "learned":
        mask = torch.ones(batch, 5)
    elif case == "empty-experts":  # experts 2 and 4 receive no sample
        mask = torch.tensor([[1.0, 1.0, 0.0, 1.0, 0.0]]).repeat(batch, 1)
    else:  # each sample forced to one expert: gates (1, 0), some experts unused
        mask = torch.stack([forced_route_mask(1, 5, e)[0] for e in [0, 3, 3, 1, 0, 3, 1]])
    results = {mode: _run(block, mode, inputs, mask) for mode in DISPATCH_MODES}
    reference_out, reference_grads = results["per-sample"]
    if case == "empty-experts":
        used = set(reference_out.routing.topk_indices.flatten().tolist())
        assert used <= {0, 1, 3}
        assert reference_grads["private.2.norm.weight"].abs().sum() == 0
    for mode in ("dense", "batch-reallocation"):
        out, grads = results[mode]
        assert torch.equal(out.routing.topk_indices, reference_out.routing.topk_indices)
        torch.testing.assert_close(out.output, reference_out.output, atol=1e-5, rtol=1e-5)
        for name, grad in reference_grads.items():
            torch.testing.assert_close(grads[name], grad, atol=1e-5, rtol=1e-4, msg=name)
    # the gradient reaches the router through the gates (learned routing only)
    if case == "learned":
        assert reference_grads["router.score.2.weight"].abs().sum() > 0


def test_moe_output_follows_the_paper_equation() -> None:
    torch.manual_seed(0)
    block = MoEBlock(SMALL).eval()
    bev, context, bias, routing_query = _inputs(3)
    with torch.no_grad():
        out = block(bev, context, bias, routing_query, torch.ones(3, 5))
        expected = context + block.shared[0](bev, context, bias)
        for b in range(3):
            for slot in range(2):
                e = int(out.routing.topk_indices[b, slot])
                expected[b] += (
                    out.routing.gates[b, slot]
                    * block.private[e](bev[b : b + 1], context[b : b + 1], bias[b : b + 1])[0]
                )
    torch.testing.assert_close(out.output, expected, atol=1e-5, rtol=1e-5)


def test_padded_context_slots_do_not_influence_valid_slots() -> None:
    torch.manual_seed(0)
    block = MoEBlock(SMALL).eval()
    bev, context, bias, routing_query = _inputs(2)
    changed = context.clone()
    changed[:, -2:] += 5.0
    with torch.no_grad():
        a = block(bev, context, bias, routing_query, torch.ones(2, 5)).output
        b = block(bev, changed, bias, routing_query, torch.ones(2, 5)).output
    torch.testing.assert_close(a[:, :-2], b[:, :-2])


def test_batch_reallocation_runs_each_expert_once_on_its_block_only() -> None:
    torch.manual_seed(0)
    block = MoEBlock(SMALL).eval()
    block.dispatch = "batch-reallocation"
    calls: dict[int, list[int]] = {}
    for e, expert in enumerate(block.private):
        expert.register_forward_hook(
            lambda _m, args, _out, e=e: calls.setdefault(e, []).append(args[0].shape[0])
        )
    forced = [0, 3, 3, 1, 0, 3, 1]
    mask = torch.stack([forced_route_mask(1, 5, e)[0] for e in forced])
    with torch.no_grad():
        block(*_inputs(7), mask)
    # one call per used expert on exactly its samples; zero-gate second picks are not run
    assert calls == {0: [2], 1: [2], 3: [3]}
    calls.clear()
    with torch.no_grad():
        out = block(*_inputs(7), torch.ones(7, 5))
    counts = torch.bincount(out.routing.topk_indices.flatten(), minlength=5).tolist()
    assert {e: sum(sizes) for e, sizes in calls.items()} == {
        e: c for e, c in enumerate(counts) if c
    }
    assert all(len(sizes) <= 2 for sizes in calls.values())  # at most once per top-k slot
