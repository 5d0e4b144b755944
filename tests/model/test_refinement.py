"""Refinement: contract shapes, cascaded layers, the kinematic optimiser's analytic gradient."""

from __future__ import annotations

from dataclasses import replace

import pytest
import torch

from artemis.model.config import demo_config
from artemis.model.refinement import KinematicOptimizer, TrajectoryRefinement

torch.set_num_threads(1)

CONFIG = demo_config()
STEPS = CONFIG.planner.num_steps
D = CONFIG.planner.d_model


def _inputs(batch: int, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    xy = torch.cumsum(torch.rand(batch, STEPS, 2, generator=g) * 2.0, dim=1)
    heading = torch.rand(batch, STEPS, 1, generator=g) * 0.4 - 0.2
    trajectory = torch.cat([xy, heading], dim=-1)
    semantic = torch.randn(batch, 7, 32, 64, generator=g)
    agents = torch.randn(batch, 30, D, generator=g)
    ego = torch.randn(batch, D, generator=g)
    return trajectory, semantic, agents, ego


def _refinement(**changes) -> TrajectoryRefinement:
    torch.manual_seed(0)
    return TrajectoryRefinement(replace(CONFIG.refinement, **changes), CONFIG.planner, 7)


@pytest.mark.parametrize("layers", [0, 1, 2, 3])
def test_contract_shapes_for_every_layer_count(layers: int) -> None:
    refinement = _refinement(cross_attention_layers=layers)
    trajectory, semantic, agents, ego = _inputs(2)
    out = refinement(trajectory, semantic, agents, ego)
    assert out.shape == (2, STEPS, 3) and out.dtype == torch.float32
    assert len(refinement.cross) == layers
    out.sum().backward()
    assert refinement.kinematic.raw_weights.grad is not None


def test_without_constraints_the_module_starts_as_the_identity() -> None:
    """Zero-initialised output heads: an untrained refinement keeps the planner's plan."""
    refinement = _refinement(kinematic_iterations=0)
    trajectory, semantic, agents, ego = _inputs(3)
    torch.testing.assert_close(refinement(trajectory, semantic, agents, ego), trajectory)


def test_refinement_learns_from_semantics_and_agents() -> None:
    refinement = _refinement()
    trajectory, semantic, agents, ego = _inputs(2)
    target = trajectory + 1.0
    optimizer = torch.optim.Adam(refinement.parameters(), lr=3e-3)
    losses = []
    for _ in range(8):
        loss = (refinement(trajectory, semantic, agents, ego) - target).abs().mean()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        losses.append(loss.item())
    assert losses[-1] < 0.8 * losses[0]


def _energy(y: torch.Tensor, target: torch.Tensor, opt: KinematicOptimizer) -> torch.Tensor:
    lam_s, lam_h, lam_k = opt.constraint_weights()
    zero = torch.zeros_like(y[:, :1])
    padded = torch.cat([zero, y], dim=1)
    delta = padded[:, 1:] - padded[:, :-1]
    second = torch.cat([zero, delta], dim=1)
    second = second[:, 1:] - second[:, :-1]
    slip = -torch.sin(y[..., 2]) * delta[..., 0] + torch.cos(y[..., 2]) * delta[..., 1]
    return (
        ((y - target) ** 2).sum()
        + lam_s * (second[..., :2] ** 2).sum()
        + lam_h * (second[..., 2] ** 2).sum()
        + lam_k * (slip**2).sum()
    )


def test_kinematic_step_is_gradient_descent_on_the_documented_energy() -> None:
    config = replace(CONFIG.refinement, kinematic_iterations=1, initial_constraint_weight=0.7)
    opt = KinematicOptimizer(STEPS, config)
    points = _inputs(2)[0] + torch.randn(2, STEPS, 3) * 0.3
    y = points.clone().requires_grad_(True)
    (grad,) = torch.autograd.grad(_energy(y, points, opt), y)
    lam_s, lam_h, lam_k = opt.constraint_weights()
    step = config.kinematic_step / (1 + 16 * lam_s + 16 * lam_h + 4 * lam_k)
    torch.testing.assert_close(opt(points), points - step * grad)


def test_kinematic_optimiser_lowers_the_constraint_energy() -> None:
    config = replace(CONFIG.refinement, kinematic_iterations=5, initial_constraint_weight=1.0)
    opt = KinematicOptimizer(STEPS, config)
    noisy = _inputs(2)[0] + torch.randn(2, STEPS, 3, generator=torch.Generator().manual_seed(4))
    with torch.no_grad():
        smoothed = opt(noisy)
        before = _energy(noisy, noisy, opt)
        after = _energy(smoothed, noisy, opt)
    assert after < before


def test_bad_config_and_inputs_are_rejected() -> None:
    with pytest.raises(ValueError, match="cross_attention_layers"):
        _refinement(cross_attention_layers=4)
    with pytest.raises(ValueError, match="initial_constraint_weight"):
        _refinement(initial_constraint_weight=0.0)
    refinement = _refinement()
    trajectory, semantic, agents, ego = _inputs(2)
    with pytest.raises(ValueError, match="trajectory"):
        refinement(trajectory[:, :5], semantic, agents, ego)
    with pytest.raises(ValueError, match="bev_semantic"):
        refinement(trajectory, semantic[:, :6], agents, ego)
