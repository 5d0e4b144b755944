"""``artemis_client.summary``: the few lines ``artemis-client plan`` and ``artemis demo`` print."""

from __future__ import annotations

import numpy as np

from artemis_client.models import PlanResponse
from artemis_client.summary import summarize


def plan(top: list[list[int]]) -> PlanResponse:
    names = [f"expert_{i}" for i in range(5)]
    poses = [{"t": 0.5 * (i + 1), "x": 2.0 * (i + 1), "y": 0.0, "heading": 0.0} for i in range(8)]
    return PlanResponse.model_validate(
        {
            "request_id": "r1",
            "trajectory": poses,
            "initial_trajectory": poses,
            "uncertainty": [{**p, "x": 0.5, "y": 0.25} for p in poses],
            "routing": [
                {
                    "step": s,
                    "t": 0.5 * (s + 1),
                    "weights": [0.2] * 5,
                    "top_k": k,
                    "experts": [names[i] for i in k],
                }
                for s, k in enumerate(top)
            ],
            "driving_command": "left",
            "timing_ms": {"total": 41.7},
            "model": {"name": "m", "version": "1", "digest": "ab" * 32},
        }
    )


def test_summary_lines() -> None:
    top = [[0, 3], [3, 0], [3, 0], [1, 2], [1, 2], [0, 3], [0, 3], [0, 3]]
    reference = np.array([[2.0 * (i + 1), 1.0, 0.0] for i in range(8)])
    lines = summarize(plan(top), reference).splitlines()
    assert lines[0] == f"plan of m 1 (bundle {'ab' * 6}) for command 'left', request r1, 42 ms"
    assert lines[2].split() == ["0.5", "2.00", "0.00", "0.0", "0.50", "0.25"]
    assert lines[10] == "against the reference: mean error 1.00 m, final 1.00 m"
    assert lines[11] == (
        "routing (top-2 per step): expert_0+expert_3 0.5–1.5 s, expert_1+expert_2 2.0–2.5 s, "
        "expert_0+expert_3 3.0–4.0 s"
    )
    assert len(lines) == 12, "no proposals or perception lines without them"
