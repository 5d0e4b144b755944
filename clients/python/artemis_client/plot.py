"""The picture of a plan, as the paper's qualitative figures show it: the front cameras, the BEV
with the LiDAR points, the planned trajectory and every expert's proposal in its own colour, and
the routing weights per step."""

from __future__ import annotations

import base64
import io
from pathlib import Path

import numpy as np

from artemis_client.models import PlanRequest, PlanResponse, poses_to_array


def _decode_points(request: PlanRequest) -> np.ndarray:
    raw = np.frombuffer(base64.b64decode(request.lidar.points), dtype="<f4")
    return raw.reshape(-1, request.lidar.num_fields)


def plot_plan(request: PlanRequest, response: PlanResponse, out: str | Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from PIL import Image

    cameras = [c for c in ("cam_l0", "cam_f0", "cam_r0") if c in request.cameras]
    fig = plt.figure(figsize=(15, 9), constrained_layout=True)
    grid = fig.add_gridspec(2, max(len(cameras), 1) * 2, height_ratios=[1, 2.2])
    for i, name in enumerate(cameras):
        ax = fig.add_subplot(grid[0, 2 * i : 2 * i + 2])
        ax.imshow(Image.open(io.BytesIO(base64.b64decode(request.cameras[name]))).convert("RGB"))
        ax.set_title(name.upper())
        ax.axis("off")

    span = 2 * max(len(cameras), 1)
    bev = fig.add_subplot(grid[1, : span // 2 + 1])
    points = _decode_points(request)
    near = (np.abs(points[:, 0]) < 40) & (np.abs(points[:, 1]) < 40) & (points[:, 2] > 0.2)
    bev.scatter(-points[near, 1], points[near, 0], s=0.3, c="0.6", label="LiDAR (z > 0.2 m)")
    colours = plt.cm.tab10(np.linspace(0, 1, 10))
    for proposal in response.proposals or []:
        xy = poses_to_array(proposal.trajectory)
        bev.plot(
            -xy[:, 1],
            xy[:, 0],
            "o--",
            ms=3,
            lw=1.2,
            color=colours[proposal.index % 10],
            label=f"expert {proposal.expert}",
        )
    plan = response.trajectory_array()
    bev.plot(-plan[:, 1], plan[:, 0], "o-", ms=5, lw=2.5, color="crimson", label="plan")
    bev.plot([0], [0], marker=(3, 0, 0), ms=14, color="black")
    bev.set_xlabel("−y (m, right →)")
    bev.set_ylabel("x (m, forward)")
    bev.set_aspect("equal")
    reach = max(20.0, float(np.abs(plan[:, :2]).max()) + 5.0)
    bev.set_xlim(-reach, reach)
    bev.set_ylim(-reach / 3, reach * 1.3)
    bev.legend(loc="lower right", fontsize=8)
    bev.set_title(f"BEV — command: {response.driving_command}")

    routing = fig.add_subplot(grid[1, span // 2 + 1 :])
    weights = response.router_weights()
    image = routing.imshow(weights.T, aspect="auto", cmap="viridis", vmin=0, vmax=1)
    for step in response.routing:
        for k in step.top_k:
            routing.text(step.step, k, "●", ha="center", va="center", color="white", fontsize=9)
    labels = [f"E{i}" for i in range(weights.shape[1])]
    for proposal in response.proposals or []:
        labels[proposal.index] = proposal.expert
    routing.set_yticks(range(weights.shape[1]), labels=labels)
    routing.set_xticks(range(weights.shape[0]), labels=[f"{s.t:.1f}s" for s in response.routing])
    routing.set_xlabel("planning step")
    routing.set_title("router weights (● = top-k)")
    fig.colorbar(image, ax=routing, shrink=0.8)
    fig.suptitle(f"{response.model.name} {response.model.version} — request {response.request_id}")
    out = Path(out)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
