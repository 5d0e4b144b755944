"""The options of one plan call, declared once for the runtime, the service and export parity.

A plan takes the feature arrays (camera, LiDAR, status) and :class:`PlanOptions`: whether to
add one proposal per private expert and how many stochastic samples to draw, with which seed.
The samples' noise comes from :func:`sample_noise`, so that the onnxruntime pipeline and the
PyTorch reference draw the very same numbers for a seed.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

POSE_DIM = 3  # x, y, heading


@dataclass(frozen=True)
class PlanOptions:
    """``proposals``: one trajectory per private expert; ``samples``: trajectories drawn from
    the Gaussian head; ``seed``: the samples' noise seed (None: fresh entropy)."""

    proposals: bool = False
    samples: int = 0
    seed: int | None = None

    def __post_init__(self) -> None:
        if self.samples < 0:
            raise ValueError(f"samples must be >= 0, got {self.samples}")

    def as_kwargs(self) -> dict[str, Any]:
        """The options as the keyword arguments of a plan call."""
        return asdict(self)

    def noise(self, num_steps: int, batch: int) -> np.ndarray:
        """The samples' noise [num_steps, samples, batch, 3] (float32) for this seed."""
        return sample_noise(np.random.default_rng(self.seed), self.samples, num_steps, batch)


def sample_noise(rng: np.random.Generator, samples: int, num_steps: int, batch: int) -> np.ndarray:
    """Standard normal noise [num_steps, samples, batch, 3] (float32) for the sampled runs."""
    return rng.standard_normal((num_steps, samples, batch, POSE_DIM)).astype(np.float32)
