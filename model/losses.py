"""Training losses of ARTEMIS (paper §III-D), built outside the model.

Perception stage: ``λ_sem·CE(BEV) + λ_class·BCE(agents) + λ_box·L1(boxes)`` with Hungarian
matching as NAVSIM's Transfuser. End-to-end stage adds ``λ_traj·L1(trajectory) + λ_NLL·NLL``.
Weights come from :class:`~artemis.model.config.LossConfig` (paper: 10/10/5 and
15/0.2/1/1/0.5).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Literal

import numpy as np
import torch
import torch.nn.functional as F
from scipy.optimize import linear_sum_assignment
from torch import Tensor, nn

from artemis.model.config import LossConfig, LossWeights

Stage = Literal["perception", "end_to_end"]
STAGES: tuple[str, ...] = ("perception", "end_to_end")
HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)


def wrap_angle(angle: Tensor) -> Tensor:
    """Wrap radians to [-π, π) (differentiable almost everywhere)."""
    return torch.remainder(angle + math.pi, 2.0 * math.pi) - math.pi


@torch.no_grad()
def hungarian_cost(
    pred_states: Tensor,
    pred_logits: Tensor,
    gt_states: Tensor,
    gt_valid: Tensor,
    class_cost: float,
    box_cost: float,
) -> Tensor:
    """Matching cost [B, num_pred, num_gt] = class_cost·BCE(logit_i, valid_j) + box_cost·L1_xy.

    As navsim's Transfuser: the L1 term is zero for padding (invalid) ground-truth slots, so
    those are matched on the classification cost only (a low logit is cheap there).
    """
    logits = pred_logits[:, :, None].float()  # [B, P, 1]
    labels = gt_valid[:, None, :].float()  # [B, 1, G]
    bce = F.binary_cross_entropy_with_logits(
        logits.expand(-1, -1, labels.shape[-1]),
        labels.expand(-1, logits.shape[1], -1),
        reduction="none",
    )
    l1 = (pred_states[:, :, None, :2] - gt_states[:, None, :, :2]).abs().sum(-1) * labels
    return class_cost * bce + box_cost * l1


def hungarian_match(cost: Tensor) -> list[tuple[np.ndarray, np.ndarray]]:
    """Per sample, the (prediction indices, ground-truth indices) of the min-cost assignment."""
    matrices = cost.detach().cpu().double().numpy()
    return [linear_sum_assignment(matrix) for matrix in matrices]


def agent_losses(
    pred_states: Tensor,
    pred_logits: Tensor,
    gt_states: Tensor,
    gt_valid: Tensor,
    class_cost: float,
    box_cost: float,
) -> tuple[Tensor, Tensor]:
    """Hungarian-matched (class, box) detection losses, as navsim's ``_agent_loss``.

    class: BCE of every prediction's logit against its matched label (unmatched predictions,
    possible only with more queries than ground-truth slots, get label 0), averaged.
    box: L1 summed over the 5 box fields of predictions matched to *valid* ground truth,
    summed over the batch and divided by the number of valid boxes (at least 1).
    """
    batch, num_pred = pred_logits.shape
    matches = hungarian_match(
        hungarian_cost(pred_states, pred_logits, gt_states, gt_valid, class_cost, box_cost)
    )
    device = pred_logits.device
    batch_idx = torch.cat(
        [torch.full((len(p),), b, dtype=torch.long) for b, (p, _) in enumerate(matches)]
    ).to(device)
    pred_idx = torch.from_numpy(np.concatenate([p for p, _ in matches])).long().to(device)
    gt_idx = torch.from_numpy(np.concatenate([g for _, g in matches])).long().to(device)

    matched_valid = gt_valid[batch_idx, gt_idx].to(pred_states.dtype)
    labels = torch.zeros(batch, num_pred, dtype=pred_logits.dtype, device=device)
    labels = labels.index_put((batch_idx, pred_idx), matched_valid.to(pred_logits.dtype))
    class_loss = F.binary_cross_entropy_with_logits(pred_logits, labels)

    box_l1 = (pred_states[batch_idx, pred_idx] - gt_states[batch_idx, gt_idx]).abs().sum(-1)
    num_gt = gt_valid.sum().clamp(min=1).to(pred_states.dtype)
    box_loss = (box_l1 * matched_valid).sum() / num_gt
    return class_loss, box_loss


def bev_semantic_loss(logits: Tensor, target: Tensor) -> Tensor:
    """Pixel-wise cross-entropy of BEV logits [B, C, H, W] against class ids [B, H, W]."""
    return F.cross_entropy(logits, target.long())


def trajectory_l1(
    prediction: Tensor, target: Tensor, weights: tuple[float, float, float] = (1.0, 1.0, 1.0)
) -> Tensor:
    """Mean L1 over poses and (x, y, heading), as Transfuser (heading not wrapped); ``weights``
    scale the three coordinates (normalised to mean 1, so (1, 1, 1) is the plain mean)."""
    scale = prediction.new_tensor(weights)
    return ((prediction - target).abs() * (scale / scale.mean())).mean()


def gaussian_nll(mu: Tensor, sigma: Tensor, target: Tensor, heading_index: int = 2) -> Tensor:
    """Mean negative log-likelihood of ``target`` under independent N(mu, sigma²) per field.

    The heading residual is wrapped to [-π, π) so a prediction near +π is close to a target
    near -π. The constant ½·log 2π is included, so this is the true NLL (it can be negative
    when sigma is small and the mean is right).
    """
    residual = target - mu
    heading = wrap_angle(residual[..., heading_index : heading_index + 1])
    residual = torch.cat(
        (residual[..., :heading_index], heading, residual[..., heading_index + 1 :]), dim=-1
    )
    nll = torch.log(sigma) + 0.5 * (residual / sigma) ** 2 + HALF_LOG_2PI
    return nll.mean()


def _check(tensors: Mapping[str, Tensor], kind: str, key: str, shape: tuple[int | None, ...]):
    """The tensor ``tensors[key]``, checked for presence and shape (None = any size)."""
    if key not in tensors:
        raise KeyError(f"{kind} lack {key!r} (have {sorted(tensors)})")
    value = tensors[key]
    if not isinstance(value, Tensor):
        raise TypeError(f"{kind}[{key!r}] must be a Tensor, got {type(value).__name__}")
    if value.dim() != len(shape) or any(
        s is not None and s != v for s, v in zip(shape, value.shape)
    ):
        wanted = "[" + ", ".join("*" if s is None else str(s) for s in shape) + "]"
        raise ValueError(f"{kind}[{key!r}] must have shape {wanted}, got {list(value.shape)}")
    return value


def _prediction(predictions: Mapping[str, Tensor], key: str, shape: tuple[int | None, ...]):
    """A checked prediction in float32, so bf16/fp16 autocast outputs are scored in full
    precision (the loss runs inside the training loop's autocast region)."""
    return _check(predictions, "predictions", key, shape).float()


class ArtemisLoss(nn.Module):
    """Weighted sum of the ARTEMIS losses for one training stage.

    ``stage="perception"`` uses ``LossConfig.perception``, ``"end_to_end"`` uses
    ``LossConfig.end_to_end``. Only terms with a non-zero weight are computed, so the
    perception stage needs no trajectory keys. Predictions: ``trajectory`` (final, refined),
    ``mu``, ``sigma`` [B, T, 3], ``bev_semantic`` [B, C, H, W], ``agent_states`` [B, A, 5],
    ``agent_logits`` [B, A]. Targets: ``trajectory`` [B, T, 3], ``agent_states`` [B, G, 5],
    ``agent_labels`` [B, G] bool, ``bev_semantic_map`` [B, H, W] int.

    Where the paper is silent: ``L_traj`` is L1 on the final trajectory, plus
    ``LossConfig.initial_trajectory_l1`` × L1 on the autoregressive means ``mu`` (default 0:
    the paper names one planning L1 and the NLL already supervises ``mu``). Returns
    ``(total, components)`` where components holds each unweighted term and the total as
    Python floats for logging. Predictions are cast to float32 before scoring.
    """

    def __init__(self, config: LossConfig, stage: Stage = "end_to_end") -> None:
        super().__init__()
        if stage not in STAGES:
            raise ValueError(f"loss stage must be one of {STAGES}, got {stage!r}")
        self.config = config
        self.stage = stage
        self.weights: LossWeights = getattr(config, stage)

    def forward(
        self, predictions: Mapping[str, Tensor], targets: Mapping[str, Tensor]
    ) -> tuple[Tensor, dict[str, float]]:
        w = self.weights
        terms: dict[str, tuple[float, Tensor]] = {}
        if w.trajectory or w.nll:
            gt_traj = _check(targets, "targets", "trajectory", (None, None, 3))
            shape = tuple(gt_traj.shape)
        if w.trajectory:
            final = _prediction(predictions, "trajectory", shape)
            pose_weights = self.config.pose_l1_weights
            l1 = trajectory_l1(final, gt_traj, pose_weights)
            if self.config.initial_trajectory_l1:
                mu = _prediction(predictions, "mu", shape)
                initial = trajectory_l1(mu, gt_traj, pose_weights)
                l1 = l1 + self.config.initial_trajectory_l1 * initial
            terms["trajectory"] = (w.trajectory, l1)
        if w.nll:
            mu = _prediction(predictions, "mu", shape)
            sigma = _prediction(predictions, "sigma", shape)
            if bool((sigma <= 0).any()):
                raise ValueError("predictions['sigma'] must be strictly positive")
            terms["nll"] = (w.nll, gaussian_nll(mu, sigma, gt_traj))
        if w.bev_semantic:
            logits = _prediction(predictions, "bev_semantic", (None, None, None, None))
            b, _, h, wd = logits.shape
            gt_map = _check(targets, "targets", "bev_semantic_map", (b, h, wd))
            terms["bev_semantic"] = (w.bev_semantic, bev_semantic_loss(logits, gt_map))
        if w.agent_class or w.agent_box:
            logits = _prediction(predictions, "agent_logits", (None, None))
            b, a = logits.shape
            states = _prediction(predictions, "agent_states", (b, a, 5))
            gt_states = _check(targets, "targets", "agent_states", (b, None, 5))
            gt_valid = _check(targets, "targets", "agent_labels", (b, gt_states.shape[1]))
            class_loss, box_loss = agent_losses(
                states,
                logits,
                gt_states,
                gt_valid.bool(),
                self.config.hungarian_class_cost,
                self.config.hungarian_box_cost,
            )
            terms["agent_class"] = (w.agent_class, class_loss)
            terms["agent_box"] = (w.agent_box, box_loss)
        if not terms:
            raise ValueError(f"every loss weight of stage {self.stage!r} is zero")
        total = sum(weight * value for weight, value in terms.values())
        components = {name: float(value.detach()) for name, (_, value) in terms.items()}
        components["total"] = float(total.detach())
        return total, components
