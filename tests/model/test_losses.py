"""ARTEMIS losses: Hungarian matching, each term, stage weighting, input validation."""

from __future__ import annotations

import itertools
import math
from dataclasses import replace

import pytest
import torch
import torch.nn.functional as F

from artemis.model.config import LossConfig, LossWeights
from artemis.model.losses import (
    ArtemisLoss,
    agent_losses,
    gaussian_nll,
    hungarian_cost,
    hungarian_match,
    trajectory_l1,
    wrap_angle,
)

B, T, A, C, H, W = 2, 8, 5, 7, 6, 10


def perfect_batch(seed: int = 0) -> tuple[dict, dict]:
    """Targets and predictions that match them as well as logits can."""
    gen = torch.Generator().manual_seed(seed)
    trajectory = torch.randn(B, T, 3, generator=gen)
    states = torch.randn(B, A, 5, generator=gen) * 4
    labels = torch.zeros(B, A, dtype=torch.bool)
    labels[0, :3] = True
    labels[1, :1] = True
    bev = torch.randint(0, C, (B, H, W), generator=gen)
    targets = {
        "trajectory": trajectory,
        "agent_states": states,
        "agent_labels": labels,
        "bev_semantic_map": bev,
    }
    predictions = {
        "trajectory": trajectory.clone(),
        "mu": trajectory.clone(),
        "sigma": torch.full((B, T, 3), 0.5),
        "bev_semantic": F.one_hot(bev, C).permute(0, 3, 1, 2).float() * 40.0,
        "agent_states": states.clone(),
        "agent_logits": torch.where(labels, 40.0, -40.0),
    }
    return predictions, targets


def test_hungarian_matching_on_a_hand_made_case() -> None:
    gt_states = torch.tensor([[[10.0, 0.0, 0.1, 4.0, 2.0], [0.0, 10.0, 0.2, 4.0, 2.0], [0.0] * 5]])
    gt_valid = torch.tensor([[True, True, False]])
    pred_states = torch.tensor(
        [
            [
                [0.5, 10.0, 0.2, 4.0, 2.0],  # near gt 1
                [-20.0, -20.0, 0.0, 1.0, 1.0],  # far from everything, low logit → padding slot
                [10.0, 0.5, 0.0, 5.0, 2.0],  # near gt 0
            ]
        ]
    )
    pred_logits = torch.tensor([[5.0, -5.0, 5.0]])

    cost = hungarian_cost(pred_states, pred_logits, gt_states, gt_valid, 10.0, 1.0)
    assert cost.shape == (1, 3, 3)
    bce_pos, bce_neg = math.log1p(math.exp(-5.0)), math.log1p(math.exp(5.0))
    assert cost[0, 0, 1].item() == pytest.approx(10 * bce_pos + 0.5, rel=1e-5)
    assert cost[0, 1, 2].item() == pytest.approx(10 * bce_pos, rel=1e-5)  # padding: no L1 term
    assert cost[0, 1, 0].item() == pytest.approx(10 * bce_neg + 30 + 20, rel=1e-5)

    (pred_idx, gt_idx) = hungarian_match(cost)[0]
    assert dict(zip(pred_idx.tolist(), gt_idx.tolist())) == {0: 1, 1: 2, 2: 0}

    class_loss, box_loss = agent_losses(pred_states, pred_logits, gt_states, gt_valid, 10.0, 1.0)
    assert class_loss.item() == pytest.approx(
        bce_pos, rel=1e-5
    )  # labels (1, 0, 1) all well predicted
    box_sum = (0.5 + 0 + 0 + 0 + 0) + (0 + 0.5 + 0.1 + 1.0 + 0)
    assert box_loss.item() == pytest.approx(box_sum / 2, rel=1e-5)  # divided by the 2 valid boxes


def test_hungarian_matching_is_optimal_against_brute_force() -> None:
    gen = torch.Generator().manual_seed(3)
    cost = torch.rand(6, 4, 4, generator=gen)
    for matrix, (rows, cols) in zip(cost, hungarian_match(cost)):
        best = min(
            sum(matrix[i, p].item() for i, p in enumerate(perm))
            for perm in itertools.permutations(range(4))
        )
        assert matrix[rows, cols].sum().item() == pytest.approx(best)


def test_agent_losses_with_no_ground_truth_and_more_queries_than_slots() -> None:
    pred = torch.randn(2, 6, 5)
    logits = torch.randn(2, 6)
    gt = torch.randn(2, 4, 5)
    valid = torch.zeros(2, 4, dtype=torch.bool)
    class_loss, box_loss = agent_losses(pred, logits, gt, valid, 10.0, 1.0)
    assert box_loss.item() == 0.0  # #GT clamped to 1, nothing matched is valid
    assert class_loss.item() == pytest.approx(
        F.binary_cross_entropy_with_logits(logits, torch.zeros_like(logits)).item()
    )


def test_perfect_predictions_give_zero_ish_loss_and_errors_raise_it() -> None:
    predictions, targets = perfect_batch()
    loss_fn = ArtemisLoss(LossConfig(), stage="end_to_end")
    total, parts = loss_fn(predictions, targets)
    for name in ("trajectory", "bev_semantic", "agent_class", "agent_box"):
        assert parts[name] < 1e-6, name
    expected_nll = math.log(0.5) + 0.5 * math.log(2 * math.pi)  # mean is exact: only log σ
    assert parts["nll"] == pytest.approx(expected_nll, abs=1e-6)
    assert parts["total"] == pytest.approx(total.item())

    for key, change in {
        "trajectory": lambda p: p["trajectory"].add_(0.3),
        "nll": lambda p: p["mu"].add_(0.3),
        "bev_semantic": lambda p: p["bev_semantic"].mul_(-1),
        "agent_class": lambda p: p["agent_logits"].mul_(-1),
        "agent_box": lambda p: p["agent_states"].add_(1.0),
    }.items():
        worse, _ = perfect_batch()
        change(worse)
        _, worse_parts = loss_fn(worse, targets)
        assert worse_parts[key] > parts[key] + 1e-3, key
        assert worse_parts["total"] > parts["total"], key


def test_stage_weights_combine_the_terms() -> None:
    predictions, targets = perfect_batch()
    predictions["trajectory"] = predictions["trajectory"] + 0.1
    predictions["agent_states"] = predictions["agent_states"] + 0.2
    predictions["bev_semantic"] = torch.randn(B, C, H, W)
    config = LossConfig()
    total, parts = ArtemisLoss(config, stage="end_to_end")(predictions, targets)
    w = config.end_to_end
    assert (w.trajectory, w.nll, w.bev_semantic, w.agent_class, w.agent_box) == (
        15.0,
        0.2,
        1.0,
        1.0,
        0.5,
    )
    combined = (
        w.trajectory * parts["trajectory"]
        + w.nll * parts["nll"]
        + w.bev_semantic * parts["bev_semantic"]
        + w.agent_class * parts["agent_class"]
        + w.agent_box * parts["agent_box"]
    )
    assert total.item() == pytest.approx(combined, rel=1e-5)

    perception_only = {k: predictions[k] for k in ("bev_semantic", "agent_states", "agent_logits")}
    total_p, parts_p = ArtemisLoss(config, stage="perception")(perception_only, targets)
    assert set(parts_p) == {"bev_semantic", "agent_class", "agent_box", "total"}
    assert total_p.item() == pytest.approx(
        10 * parts_p["bev_semantic"] + 10 * parts_p["agent_class"] + 5 * parts_p["agent_box"],
        rel=1e-5,
    )


def test_initial_trajectory_l1_is_configurable() -> None:
    predictions, targets = perfect_batch()
    predictions["mu"] = predictions["mu"] + 0.4
    final_only = ArtemisLoss(replace(LossConfig(), initial_trajectory_l1=0.0), "end_to_end")
    with_initial = ArtemisLoss(replace(LossConfig(), initial_trajectory_l1=0.5), "end_to_end")
    assert final_only(predictions, targets)[1]["trajectory"] == pytest.approx(0.0, abs=1e-7)
    assert with_initial(predictions, targets)[1]["trajectory"] == pytest.approx(0.2, rel=1e-5)
    default = ArtemisLoss(LossConfig(), "end_to_end")(predictions, targets)[1]["trajectory"]
    assert default == pytest.approx(0.4, rel=1e-5)


def test_pose_l1_weights_scale_the_coordinates_at_mean_one() -> None:
    predictions, targets = perfect_batch()
    predictions["trajectory"] = predictions["trajectory"] + torch.tensor([0.0, 0.3, 0.0])
    predictions["mu"] = predictions["trajectory"]
    plain = ArtemisLoss(replace(LossConfig(), initial_trajectory_l1=0.0), "end_to_end")
    lateral = ArtemisLoss(
        replace(LossConfig(), initial_trajectory_l1=0.0, pose_l1_weights=(1.0, 4.0, 1.0))
    )
    assert plain(predictions, targets)[1]["trajectory"] == pytest.approx(0.1, rel=1e-5)
    # weights (1, 4, 1) at mean 1 are (0.5, 2, 0.5): the lateral error counts 2x
    assert lateral(predictions, targets)[1]["trajectory"] == pytest.approx(0.2, rel=1e-5)
    assert trajectory_l1(predictions["trajectory"], targets["trajectory"]) == pytest.approx(
        F.l1_loss(predictions["trajectory"], targets["trajectory"]).item()
    )
    with pytest.raises(ValueError, match="3 positive weights"):
        replace(LossConfig(), pose_l1_weights=(1.0, 0.0, 1.0))


def test_gaussian_nll_wraps_heading_and_matches_torch() -> None:
    target = torch.tensor([[[0.0, 0.0, -math.pi + 0.01]]])
    mu = torch.tensor([[[0.0, 0.0, math.pi - 0.01]]])
    sigma = torch.ones(1, 1, 3)
    wrapped = gaussian_nll(mu, sigma, target)
    assert wrapped.item() == pytest.approx(0.5 * math.log(2 * math.pi) + 0.02**2 / 6, rel=1e-4)
    assert wrap_angle(torch.tensor(3 * math.pi / 2)).item() == pytest.approx(-math.pi / 2)

    gen = torch.Generator().manual_seed(1)
    mu = torch.randn(3, 8, 3, generator=gen) * 0.5
    target = torch.randn(3, 8, 3, generator=gen) * 0.5  # heading residuals stay inside ±π
    sigma = torch.rand(3, 8, 3, generator=gen) + 0.1
    reference = F.gaussian_nll_loss(mu, target, sigma**2, full=True, eps=0.0)
    assert gaussian_nll(mu, sigma, target).item() == pytest.approx(reference.item(), rel=1e-5)


def test_gradients_flow_to_every_prediction() -> None:
    predictions, targets = perfect_batch()
    gen = torch.Generator().manual_seed(2)
    leaves = {k: (v + 0.1 * torch.randn(v.shape, generator=gen)) for k, v in predictions.items()}
    leaves["sigma"] = leaves["sigma"].abs() + 0.1
    leaves = {k: v.requires_grad_() for k, v in leaves.items()}
    total, _ = ArtemisLoss(LossConfig(), "end_to_end")(leaves, targets)
    total.backward()
    for name, value in leaves.items():
        assert value.grad is not None and value.grad.abs().sum() > 0, name


def test_bad_inputs_name_what_is_wrong() -> None:
    predictions, targets = perfect_batch()
    loss_fn = ArtemisLoss(LossConfig(), "end_to_end")
    with pytest.raises(ValueError, match="stage"):
        ArtemisLoss(LossConfig(), "planning")  # type: ignore[arg-type]
    with pytest.raises(KeyError, match="'mu'"):
        loss_fn({k: v for k, v in predictions.items() if k != "mu"}, targets)
    with pytest.raises(ValueError, match=r"predictions\['trajectory'\]"):
        loss_fn({**predictions, "trajectory": predictions["trajectory"][:, :4]}, targets)
    with pytest.raises(ValueError, match="bev_semantic_map"):
        loss_fn(predictions, {**targets, "bev_semantic_map": targets["bev_semantic_map"][:, :3]})
    with pytest.raises(ValueError, match="agent_labels"):
        loss_fn(predictions, {**targets, "agent_labels": targets["agent_labels"][:, :2]})
    with pytest.raises(ValueError, match="sigma"):
        loss_fn({**predictions, "sigma": torch.zeros(B, T, 3)}, targets)
    with pytest.raises(ValueError, match="zero"):
        ArtemisLoss(replace(LossConfig(), perception=LossWeights()), "perception")(
            predictions, targets
        )


def test_half_precision_predictions_are_scored_in_float32() -> None:
    predictions, targets = perfect_batch()
    predictions["mu"] = predictions["mu"] + 0.25
    predictions["agent_states"] = predictions["agent_states"] + 0.5
    loss_fn = ArtemisLoss(LossConfig(), "end_to_end")
    reference, _ = loss_fn(predictions, targets)
    half, _ = loss_fn({k: v.bfloat16() for k, v in predictions.items()}, targets)
    assert half.dtype == torch.float32
    assert half.item() == pytest.approx(reference.item(), rel=2e-2)
