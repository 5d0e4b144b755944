"""Open-loop validation: trajectory L1, ADE and FDE on a held-out split.

ADE/FDE are the mean/final Euclidean (x, y) errors of the 8 poses in metres; L1 is the mean
absolute error over x, y and heading, the quantity the planning loss minimises. ``hooks`` take
the predicted trajectories by token and return more metrics: the place for closed-form scores
such as PDMS (:class:`artemis.model.training.val_pdms.PDMSHook`).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from contextlib import nullcontext

import torch
from torch import Tensor, nn

from artemis.model.data.dataset import Batch, move_batch

ValidationHook = Callable[[dict[str, Tensor]], dict[str, float]]


def trajectory_errors(pred: Tensor, target: Tensor) -> dict[str, Tensor]:
    """Per-sample L1, ADE, FDE of ``pred``/``target`` [B, T, 3]."""
    if pred.shape != target.shape or pred.ndim != 3 or pred.shape[-1] != 3:
        raise ValueError(f"trajectories must be [B, T, 3] alike: {pred.shape} vs {target.shape}")
    dist = torch.linalg.vector_norm(pred[..., :2] - target[..., :2], dim=-1)
    return {
        "l1": (pred - target).abs().mean(dim=(1, 2)),
        "ade": dist.mean(dim=1),
        "fde": dist[:, -1],
    }


@torch.no_grad()
def validate(
    model: nn.Module,
    batches: Iterable[Batch],
    device: torch.device,
    autocast: Callable[[], object] = nullcontext,
    max_batches: int = 0,
    hooks: Iterable[ValidationHook] = (),
) -> dict[str, float]:
    """Mean L1/ADE/FDE over the batches (``max_batches`` 0: all); the model is left in train mode."""
    was_training = model.training
    model.eval()
    sums = {"l1": 0.0, "ade": 0.0, "fde": 0.0}
    count = 0
    predicted: dict[str, Tensor] = {}
    try:
        for n, batch in enumerate(batches):
            if max_batches and n >= max_batches:
                break
            batch = move_batch(batch, device)
            with autocast():
                preds = model(**batch["features"])
            traj = preds["trajectory"].float()
            for key, value in trajectory_errors(traj, batch["targets"]["trajectory"]).items():
                sums[key] += float(value.sum())
            count += traj.shape[0]
            predicted.update(zip(batch["tokens"], traj.cpu()))
    finally:
        model.train(was_training)
    if count == 0:
        raise ValueError("validation split yielded no samples")
    metrics = {key: value / count for key, value in sums.items()}
    metrics["samples"] = float(count)
    for hook in hooks:
        metrics.update(hook(predicted))
    return metrics
