"""Training-time input augmentation of a batch (never applied in evaluation or serving).

**Ego-acceleration dropout.** With probability ``p`` per sample, the acceleration entries of
the ego status are zeroed. A planner given the current yaw rate (lateral acceleration over
speed) can copy it forward and drive every bend as a constant-turn-rate extrapolation, the
shortcut NAVSIM planners are known to take from their ego status; dropping part of the past
motion forces the trajectory to be read from perception as well. The paper is silent; this is
ChauffeurNet's past-motion dropout (Bansal et al., 2018) restricted to the acceleration, since
a single frame carries no speed cue and the velocity is kept.
"""

from __future__ import annotations

import torch
from torch import Tensor

from artemis.core.config import STATUS_ACCELERATION


def drop_ego_acceleration(status: Tensor, p: float, generator: torch.Generator) -> Tensor:
    """status [B,8] with each row's acceleration zeroed with probability ``p`` (a new tensor)."""
    if not 0.0 <= p <= 1.0:
        raise ValueError(f"acceleration dropout must lie in [0, 1], got {p}")
    if p == 0.0:
        return status
    dropped = torch.rand(status.shape[0], generator=generator) < p
    out = status.clone()
    out[dropped, STATUS_ACCELERATION] = 0.0
    return out


def step_generator(seed: int, step: int, rank: int) -> torch.Generator:
    """A generator that depends only on (seed, step, rank), so a resumed run draws the same."""
    return torch.Generator().manual_seed((seed * 1_000_003 + step) * 64 + rank)
