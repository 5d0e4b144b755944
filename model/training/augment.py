"""Training-time input augmentation of a batch (never applied in evaluation or serving).

**Ego-acceleration dropout.** With probability ``p`` per sample, the acceleration entries of
the ego status are zeroed. A planner given the current yaw rate (lateral acceleration over
speed) can copy it forward and drive every bend as a constant-turn-rate extrapolation, the
shortcut NAVSIM planners are known to take from their ego status; dropping part of the past
motion forces the trajectory to be read from perception as well. The paper is silent; this is
ChauffeurNet's past-motion dropout (Bansal et al., 2018) restricted to the acceleration, since
a single frame carries no speed cue and the velocity is kept.

**Ego-status dropout.** With probability ``p`` per sample, the whole ego status but the
driving command (velocity and acceleration) is zeroed: PlanTF's state dropout (Cheng et al.,
2024, which drops the ego status with 0.75 in training), the stronger cure for a planner that
steers by its own past motion in closed loop.
"""

from __future__ import annotations

import torch
from torch import Tensor

from artemis.core.config import STATUS_ACCELERATION, STATUS_VELOCITY


def _drop(
    status: Tensor, p: float, generator: torch.Generator, parts: tuple[slice, ...], what: str
) -> Tensor:
    """status [B,8] with each row's ``parts`` zeroed with probability ``p`` (a new tensor)."""
    if not 0.0 <= p <= 1.0:
        raise ValueError(f"{what} dropout must lie in [0, 1], got {p}")
    if p == 0.0:
        return status
    dropped = torch.rand(status.shape[0], generator=generator) < p
    out = status.clone()
    for part in parts:
        out[dropped, part] = 0.0
    return out


def drop_ego_acceleration(status: Tensor, p: float, generator: torch.Generator) -> Tensor:
    """status [B,8] with each row's acceleration zeroed with probability ``p`` (a new tensor)."""
    return _drop(status, p, generator, (STATUS_ACCELERATION,), "acceleration")


def drop_ego_status(status: Tensor, p: float, generator: torch.Generator) -> Tensor:
    """status [B,8] with each row's velocity and acceleration zeroed with probability ``p``."""
    return _drop(status, p, generator, (STATUS_VELOCITY, STATUS_ACCELERATION), "ego-status")


def step_generator(seed: int, step: int, rank: int) -> torch.Generator:
    """A generator that depends only on (seed, step, rank), so a resumed run draws the same."""
    return torch.Generator().manual_seed((seed * 1_000_003 + step) * 64 + rank)
