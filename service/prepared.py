"""A request decoded into model inputs, waiting for (or in) a runtime call."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from artemis.core.plan import PlanOptions


@dataclass
class Prepared:
    """A decoded request ready for the runtime."""

    request_id: str
    camera: np.ndarray
    lidar: np.ndarray
    status: np.ndarray
    command: str
    proposals: bool
    samples: int
    seed: int | None
    admitted_at: float
    ready_at: float
    timings_ms: dict[str, float] = field(default_factory=dict)
    perception: bool = False  # answer what the model saw; shares the runtime call either way

    @property
    def options(self) -> PlanOptions:
        """What the runtime call is asked besides the features."""
        return PlanOptions(proposals=self.proposals, samples=self.samples, seed=self.seed)

    @property
    def batch_key(self) -> tuple[bool, int] | None:
        """Requests with equal keys may share one runtime call; sampling ones never do."""
        return None if self.samples else (self.proposals, 0)
