"""A plan as a few lines of text: the poses, the routing, the proposals, what the model saw."""

from __future__ import annotations

import math

import numpy as np

from artemis_client.models import DETECTION_SCORE, PlanResponse, poses_to_array


def summarize(plan: PlanResponse, reference: np.ndarray | None = None) -> str:
    """Human-readable summary; ``reference`` [T, 3] (e.g. the human trajectory) adds its error."""
    model = plan.model
    total = plan.timing_ms.get("total")
    lines = [
        f"plan of {model.name} {model.version} (bundle {model.digest[:12]}) for command "
        f"{plan.driving_command!r}, request {plan.request_id}"
        + (f", {total:.0f} ms" if total is not None else ""),
        "   t [s]    x [m]    y [m]  heading [°]   σx [m]   σy [m]",
    ]
    sigma = poses_to_array(plan.uncertainty)
    for pose, (sx, sy, _) in zip(plan.trajectory, sigma, strict=True):
        lines.append(
            f"  {pose.t:6.1f} {pose.x:8.2f} {pose.y:8.2f} {math.degrees(pose.heading):12.1f} "
            f"{sx:8.2f} {sy:8.2f}"
        )
    if reference is not None:
        error = np.linalg.norm(plan.trajectory_array()[:, :2] - reference[:, :2], axis=1)
        lines.append(
            f"against the reference: mean error {error.mean():.2f} m, final {error[-1]:.2f} m"
        )
    if plan.routing:
        k = len(plan.routing[0].experts)
        lines.append(f"routing (top-{k} per step): " + _routing_spans(plan))
    if plan.proposals:
        ends = [
            f"{p.expert} ({p.trajectory[-1].x:.1f}, {p.trajectory[-1].y:.1f})"
            for p in plan.proposals
        ]
        lines.append("expert proposals, final (x, y): " + ", ".join(ends))
    if plan.perception is not None:
        seen = plan.perception.detections(DETECTION_SCORE)
        sem = plan.perception.bev_semantic
        lines.append(
            f"perception: {len(seen)} agent{'' if len(seen) == 1 else 's'} with score ≥ "
            f"{DETECTION_SCORE} "
            f"(of {len(plan.perception.agents)} queries); BEV map {sem.height}×{sem.width} "
            f"at {sem.pixel_size_m:g} m{_class_shares(plan)}"
        )
    return "\n".join(lines)


def _routing_spans(plan: PlanResponse) -> str:
    """The selected experts as runs of steps: ``expert_0+expert_3 0.5–2.0 s, ...``."""
    spans: list[tuple[str, float, float]] = []
    for step in plan.routing:
        chosen = "+".join(sorted(step.experts))
        if spans and spans[-1][0] == chosen:
            spans[-1] = (chosen, spans[-1][1], step.t)
        else:
            spans.append((chosen, step.t, step.t))
    return ", ".join(
        f"{chosen} {start:.1f} s" if start == end else f"{chosen} {start:.1f}–{end:.1f} s"
        for chosen, start, end in spans
    )


def _class_shares(plan: PlanResponse) -> str:
    """``": road 40%, ..."`` of the BEV map (empty without pillow to decode it)."""
    sem = plan.perception.bev_semantic
    try:
        classes = sem.class_map()
    except ImportError:
        return ""
    counts = np.bincount(classes.ravel(), minlength=len(sem.classes))
    return ": " + ", ".join(
        f"{name} {100.0 * n / counts.sum():.0f}%"
        for name, n in zip(sem.classes, counts, strict=False)
        if n and name != "background"
    )
