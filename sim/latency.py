"""When a plan takes effect: asked for at simulated time t from what the sensors saw at t, it is
in force from t + L; until then the ego keeps tracking the previous plan."""

from __future__ import annotations

import math
from dataclasses import dataclass

MEASURED = "measured"


@dataclass(frozen=True)
class Latency:
    """``fixed_s`` seconds, or (``measured``) the wall time the planner call took."""

    fixed_s: float = 0.0
    measured: bool = False

    @classmethod
    def parse(cls, text: str | float) -> Latency:
        """``"measured"``, or milliseconds (``0``, ``200``, ``"150.5"``)."""
        if isinstance(text, str) and text.strip().lower() == MEASURED:
            return cls(measured=True)
        try:
            ms = float(text)
        except (TypeError, ValueError):
            raise ValueError(
                f"latency {text!r}: give milliseconds (0, 200, ...) or {MEASURED!r}"
            ) from None
        if not math.isfinite(ms) or ms < 0:
            raise ValueError(f"latency {text!r}: milliseconds must be finite and >= 0")
        return cls(fixed_s=ms / 1000.0)

    def seconds(self, wall_s: float) -> float:
        """The latency of one call that took ``wall_s`` seconds of wall time."""
        return max(float(wall_s), 0.0) if self.measured else self.fixed_s

    @property
    def label(self) -> str:
        return MEASURED if self.measured else f"{self.fixed_s * 1000:g}ms"
