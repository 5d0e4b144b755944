"""Ego-status MLP baseline (AD-MLP-like): the 8-d ego status alone -> 8 future poses.

AD-MLP (Zhai et al. 2023) shows that ego state alone scores surprisingly well on open-loop
metrics; this is its NAVSIM form with only the current status (command one-hot, velocity,
acceleration; no history, as ARTEMIS's ego input). Trained with L1 on the GT future of the
same split. Sizes, steps and learning rate are :class:`EgoMLPConfig` fields.
"""

from __future__ import annotations

import itertools
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from artemis.core.features import ego_status
from artemis.world.navsim.scene import Scene

STATUS_DIM, POSE_DIM = 8, 3


@dataclass(frozen=True)
class EgoMLPConfig:
    """Hidden width/depth, training steps (full batch), AdamW lr and weight decay, seed."""

    hidden: int = 128
    layers: int = 2
    num_poses: int = 8
    steps: int = 300
    lr: float = 3e-3
    weight_decay: float = 1e-4
    seed: int = 0


class EgoMLP(nn.Module):
    """status [B, 8] -> poses [B, num_poses, 3]; inputs are standardised by stored statistics."""

    def __init__(self, config: EgoMLPConfig):
        super().__init__()
        self.config = config
        dims = [STATUS_DIM] + [config.hidden] * config.layers
        blocks: list[nn.Module] = []
        for a, b in itertools.pairwise(dims):
            blocks += [nn.Linear(a, b), nn.ReLU()]
        blocks.append(nn.Linear(dims[-1], config.num_poses * POSE_DIM))
        self.net = nn.Sequential(*blocks)
        self.register_buffer("mean", torch.zeros(STATUS_DIM))
        self.register_buffer("std", torch.ones(STATUS_DIM))

    def forward(self, status: torch.Tensor) -> torch.Tensor:
        if status.ndim != 2 or status.shape[1] != STATUS_DIM:
            raise ValueError(f"status must be [B, {STATUS_DIM}], got {tuple(status.shape)}")
        out = self.net((status - self.mean) / self.std)
        return out.reshape(-1, self.config.num_poses, POSE_DIM)


def scene_status(scene: Scene) -> np.ndarray:
    """The 8-d ego status of a scene's current frame (artemis.core.features)."""
    velocity, acceleration, command = scene.ego_status()
    return ego_status(velocity, acceleration, command)


def train_ego_mlp(scenes: list[Scene], config: EgoMLPConfig | None = None) -> EgoMLP:
    """Fit the MLP (full-batch AdamW, L1) to the GT futures of ``scenes``."""
    config = config or EgoMLPConfig()
    if not scenes:
        raise ValueError("train_ego_mlp needs at least one scene")
    status = torch.as_tensor(np.stack([scene_status(s) for s in scenes]), dtype=torch.float32)
    target = torch.as_tensor(
        np.stack([s.ego_future_trajectory(config.num_poses) for s in scenes]), dtype=torch.float32
    )
    torch.manual_seed(config.seed)
    model = EgoMLP(config)
    model.mean.copy_(status.mean(0))
    model.std.copy_(status.std(0, unbiased=False).clamp_min(1e-3))
    optim = torch.optim.AdamW(model.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    for _ in range(config.steps):
        optim.zero_grad()
        loss = (model(status) - target).abs().mean()
        loss.backward()
        optim.step()
    return model.eval()


@torch.no_grad()
def predict(model: EgoMLP, scenes: list[Scene]) -> dict[str, np.ndarray]:
    """``{token: [num_poses, 3]}`` for ``scenes``."""
    status = torch.as_tensor(np.stack([scene_status(s) for s in scenes]), dtype=torch.float32)
    poses = model(status).double().numpy()
    return {s.token: p for s, p in zip(scenes, poses)}


def save_ego_mlp(model: EgoMLP, path: Path) -> None:
    torch.save({"config": asdict(model.config), "model": model.state_dict()}, path)


def load_ego_mlp(path: Path) -> EgoMLP:
    payload = torch.load(path, map_location="cpu", weights_only=True)
    model = EgoMLP(EgoMLPConfig(**payload["config"]))
    model.load_state_dict(payload["model"])
    return model.eval()
