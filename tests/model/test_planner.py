"""Autoregressive planner: step contract, causality, sampling, ablations, the serving pieces."""

from __future__ import annotations

from dataclasses import replace

import pytest
import torch

from artemis.model.config import PlannerConfig, demo_config
from artemis.model.planner import AutoregressivePlanner

torch.set_num_threads(1)

DEMO = demo_config().planner
TOKENS = 9


def _planner(config: PlannerConfig = DEMO, seed: int = 0) -> AutoregressivePlanner:
    torch.manual_seed(seed)
    return AutoregressivePlanner(config).eval()


def _scene(batch: int, config: PlannerConfig = DEMO, seed: int = 1):
    g = torch.Generator().manual_seed(seed)
    bev = torch.randn(batch, TOKENS, config.d_model, generator=g)
    status = torch.zeros(batch, 8)
    status[:, 1] = 1.0
    status[:, 4:] = torch.randn(batch, 4, generator=g)
    return bev, status


def test_forward_shapes_and_dtypes() -> None:
    planner = _planner()
    bev, status = _scene(3)
    ego = planner.encode_ego(status)
    out = planner(bev, ego, torch.ones(3, 5), None)
    assert out.mu.shape == out.sigma.shape == out.waypoints.shape == (3, 8, 3)
    assert out.router_weights.shape == (3, 8, 5)
    assert out.topk_indices.shape == (3, 8, 2) and out.topk_indices.dtype == torch.int64
    assert out.ego_query.shape == (3, DEMO.d_model)
    assert torch.all(out.sigma >= DEMO.min_sigma)
    assert torch.all(out.mu[..., 2].abs() <= torch.pi)
    torch.testing.assert_close(out.waypoints, out.mu)  # no noise: the mean


def test_step_contract_updates_only_slot_t_plus_one() -> None:
    planner = _planner()
    bev, status = _scene(2)
    ego = planner.encode_ego(status)
    queries = planner.initial_queries(2)
    torch.testing.assert_close(queries[0], planner.query_embed + planner.pos_embed)
    for t in (0, 3, 7):
        out = planner.step(bev, ego, queries, torch.tensor(t), torch.ones(2, 5), torch.zeros(2, 3))
        assert out.next_queries.shape == queries.shape
        changed = (out.next_queries != queries).any(dim=-1).any(dim=0)
        expected = torch.zeros(8, dtype=torch.bool)
        if t + 1 < 8:
            expected[t + 1] = True
        assert torch.equal(changed, expected)
        assert out.mu.shape == out.sigma.shape == out.waypoint.shape == (2, 3)
        assert out.router_weights.shape == (2, 5) and out.topk_indices.shape == (2, 2)


def test_step_sees_only_queries_up_to_t() -> None:
    planner = _planner()
    bev, status = _scene(2)
    ego = planner.encode_ego(status)
    queries = planner.initial_queries(2).clone()
    k = 3
    altered = queries.clone()
    altered[:, k + 1 :] = torch.randn_like(altered[:, k + 1 :]) * 3.0
    args = (torch.ones(2, 5), torch.zeros(2, 3))
    with torch.no_grad():
        a = planner.step(bev, ego, queries, torch.tensor(k), *args)
        b = planner.step(bev, ego, altered, torch.tensor(k), *args)
        c = planner.step(bev, ego, altered, torch.tensor(k + 1), *args)
        d = planner.step(bev, ego, queries, torch.tensor(k + 1), *args)
    torch.testing.assert_close(a.mu, b.mu)
    torch.testing.assert_close(a.router_weights, b.router_weights)
    torch.testing.assert_close(a.query, b.query)
    assert not torch.allclose(c.mu, d.mu)  # slot k+1 is visible at step k+1


def test_changing_step_k_plus_one_leaves_earlier_steps_unchanged() -> None:
    planner = _planner()
    bev, status = _scene(2)
    ego = planner.encode_ego(status)
    mask = torch.ones(2, 5)
    noise = torch.zeros(2, 8, 3)
    k = 4
    other = noise.clone()
    other[:, k + 1 :] = 1.5  # sample later waypoints differently
    with torch.no_grad():
        a = planner(bev, ego, mask, noise)
        b = planner(bev, ego, mask, other)
    torch.testing.assert_close(a.waypoints[:, : k + 1], b.waypoints[:, : k + 1])
    torch.testing.assert_close(a.mu[:, : k + 2], b.mu[:, : k + 2])
    assert torch.equal(a.topk_indices[:, : k + 1], b.topk_indices[:, : k + 1])
    # with waypoint feedback the sampled waypoint k+1 conditions step k+2
    assert not torch.allclose(a.mu[:, k + 2 :], b.mu[:, k + 2 :])


def test_waypoint_feedback_none_ignores_sampled_waypoints() -> None:
    planner = _planner(replace(DEMO, waypoint_feedback="none"))
    bev, status = _scene(2)
    ego = planner.encode_ego(status)
    noise = torch.randn(2, 8, 3, generator=torch.Generator().manual_seed(3))
    with torch.no_grad():
        mean = planner(bev, ego, torch.ones(2, 5), None)
        sampled = planner(bev, ego, torch.ones(2, 5), noise)
    torch.testing.assert_close(sampled.mu, mean.mu)
    torch.testing.assert_close(sampled.waypoints, mean.mu + mean.sigma * noise)


def test_seeded_sampling_is_reproducible() -> None:
    planner = _planner()
    bev, status = _scene(1)
    ego = planner.encode_ego(status)

    def sample(seed: int) -> torch.Tensor:
        noise = torch.randn(1, 8, 3, generator=torch.Generator().manual_seed(seed))
        with torch.no_grad():
            return planner(bev, ego, torch.ones(1, 5), noise).waypoints

    torch.testing.assert_close(sample(7), sample(7))
    assert not torch.allclose(sample(7), sample(8))


@pytest.mark.parametrize(
    "change",
    [
        {"autoregressive": False},
        {"use_moe": False},
        {"num_private_experts": 3},
        {"num_private_experts": 10},
        {"encoder_layers": 2, "num_shared_experts": 0},
    ],
)
def test_planner_ablations_run(change: dict) -> None:
    config = replace(DEMO, **change)
    planner = _planner(config)
    experts = planner.num_experts
    bev, status = _scene(2, config)
    out = planner(bev, planner.encode_ego(status), torch.ones(2, experts), None)
    assert out.mu.shape == (2, 8, 3)
    assert out.router_weights.shape == (2, 8, experts)
    assert out.topk_indices.shape == (2, 8, planner.top_k)
    assert torch.isfinite(out.mu).all()
    out.mu.sum().backward()


def test_bad_inputs_are_rejected_clearly() -> None:
    planner = _planner()
    bev, status = _scene(2)
    ego = planner.encode_ego(status)
    with pytest.raises(ValueError, match="status"):
        planner.encode_ego(torch.zeros(2, 7))
    with pytest.raises(ValueError, match="bev_tokens"):
        planner(torch.zeros(2, TOKENS, 3), ego, torch.ones(2, 5), None)
    with pytest.raises(ValueError, match="noise"):
        planner(bev, ego, torch.ones(2, 5), torch.zeros(2, 8, 2))
    with pytest.raises(ValueError, match="route_mask"):
        planner(bev, ego, torch.ones(2, 4), None)
    with pytest.raises(ValueError, match="dispatch"):
        planner.set_dispatch("sparse")
    with pytest.raises(ValueError, match="waypoint_feedback"):
        AutoregressivePlanner(replace(DEMO, waypoint_feedback="gru"))  # type: ignore[arg-type]


def _serving_step(planner, bev, ego, queries, t: int, mask, noise):
    """The served step from its pieces: unpadded context, router, experts on cached BEV
    keys/values at the last row, the dense gated sum, head."""
    from artemis.model.moe import route

    step = torch.tensor(t)
    context, logits = planner.step_context(queries[:, : t + 1], ego, step)
    moe = planner.moe
    routing = route(logits, mask, moe.top_k, moe.normalize)
    out = context[:, -1].clone()
    for expert in moe.shared:
        out = out + expert.forward_last_row(context, *expert.bev_key_values(bev))
    for slot in range(routing.topk_indices.shape[1]):
        for e, expert in enumerate(moe.private):
            gate = torch.where(routing.topk_indices[:, slot] == e, routing.gates[:, slot], 0.0)
            out = out + gate[:, None] * expert.forward_last_row(
                context, *expert.bev_key_values(bev)
            )
    mu, sigma, waypoint, stored = planner.step_head(out, noise)
    return out, mu, sigma, waypoint, stored, routing


def test_serving_pieces_compute_the_step() -> None:
    """step_context (filled slots only) + experts at the last row on cached BEV keys/values
    + step_head equal :meth:`step` at every step, for learned and forced routing."""
    planner = _planner()
    bev, status = _scene(3)
    with torch.no_grad():
        ego = planner.encode_ego(status)
        for mask in (torch.ones(3, 5), torch.eye(5)[[4, 0, 2]]):
            queries = planner.initial_queries(3)
            noise = torch.randn(8, 3, 3, generator=torch.Generator().manual_seed(2))
            for t in range(8):
                want = planner.step(bev, ego, queries, torch.tensor(t), mask, noise[t])
                query, mu, sigma, waypoint, stored, routing = _serving_step(
                    planner, bev, ego, queries, t, mask, noise[t]
                )
                torch.testing.assert_close(query, want.query, atol=1e-5, rtol=1e-5)
                torch.testing.assert_close(mu, want.mu, atol=1e-5, rtol=1e-5)
                torch.testing.assert_close(sigma, want.sigma, atol=1e-5, rtol=1e-5)
                torch.testing.assert_close(waypoint, want.waypoint, atol=1e-5, rtol=1e-5)
                torch.testing.assert_close(routing.weights, want.router_weights)
                assert torch.equal(routing.topk_indices, want.topk_indices)
                if t + 1 < 8:
                    torch.testing.assert_close(
                        stored, want.next_queries[:, t + 1], atol=1e-5, rtol=1e-5
                    )
                queries = want.next_queries
