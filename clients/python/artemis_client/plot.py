"""The picture of a plan, as the paper's qualitative figures show it: the three front cameras;
the BEV with what the model saw (its semantic map: road, walkways, centerlines, vehicles; its
detected agents), the LiDAR points, the plan and every expert's proposal in its own colour; and
the router weights per step with the top-k marked."""

from __future__ import annotations

import base64
import io
from pathlib import Path

import numpy as np

from artemis_client.builders import CAMERAS
from artemis_client.models import (
    DETECTION_SCORE,
    PerceptionOut,
    PlanRequest,
    PlanResponse,
    poses_to_array,
)

PLAN_COLOUR = "#d62728"
REFERENCE_COLOUR = "black"
# Distinct from the plan's red and from each other (tab10 without red).
EXPERT_COLOURS = (
    "#ff7f0e",
    "#2ca02c",
    "#9467bd",
    "#17becf",
    "#8c564b",
    "#e377c2",
    "#bcbd22",
    "#1f77b4",
    "#7f7f7f",
)
# Muted map colours by class name, so the trajectories stay in front: the drivable area (road
# and the lanes' centerlines on it) in greys, walkways sand, objects and people in soft tones.
CLASS_COLOURS = {
    "road": "#dedede",
    "walkway": "#efe2c2",
    "centerline": "#c4c4c4",
    "static_object": "#b08968",
    "vehicle": "#9ecae1",
    "pedestrian": "#f4a6c8",
}
AGENT_COLOUR = "#08519c"
CENTRELINE_COLOUR = "#8c8c8c"
LIDAR_MIN_Z = 0.2
EGO_BOX = (-1.0, 3.7, 1.9)  # rear, front (m from the rear axle) and width of the ego car
FIG_SIZE = (15.0, 10.5)
MARGIN, GAP = 0.025, 0.012


def _decode_points(request: PlanRequest) -> np.ndarray:
    raw = np.frombuffer(base64.b64decode(request.lidar.points), dtype="<f4")
    return raw.reshape(-1, request.lidar.num_fields)


def _bev(xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Ego-frame (x forward, y left) → plot (−y to the right, x up)."""
    return -xy[..., 1], xy[..., 0]


def _box(x: float, y: float, heading: float, length: float, width: float) -> np.ndarray:
    """The 4 corners [4, 2] of a box in the ego frame."""
    c, s = np.cos(heading), np.sin(heading)
    half = np.array([[1, 1], [1, -1], [-1, -1], [-1, 1]]) * [length / 2, width / 2]
    return half @ np.array([[c, s], [-s, c]]) + [x, y]


def _expert_colour(index: int) -> str:
    return EXPERT_COLOURS[index % len(EXPERT_COLOURS)]


def _draw_cameras(fig, request: PlanRequest, top: float) -> float:
    """Three camera panels of equal size and equal gaps below ``top``; returns their bottom."""
    from PIL import Image

    names = [c for c in CAMERAS if c in request.cameras]
    images = [
        Image.open(io.BytesIO(base64.b64decode(request.cameras[n]))).convert("RGB") for n in names
    ]
    if not images:
        return top
    width = (1.0 - 2 * MARGIN - (len(images) - 1) * GAP) / len(images)
    aspect = images[0].height / images[0].width
    height = width * aspect * FIG_SIZE[0] / FIG_SIZE[1]
    for i, (name, image) in enumerate(zip(names, images, strict=True)):
        ax = fig.add_axes((MARGIN + i * (width + GAP), top - height, width, height))
        ax.imshow(image, aspect="auto")
        ax.set_axis_off()
        ax.text(
            0.01,
            0.97,
            name.upper(),
            transform=ax.transAxes,
            va="top",
            fontsize=10,
            color="white",
            bbox={"facecolor": "black", "alpha": 0.55, "pad": 2, "linewidth": 0},
        )
    return top - height


def thin(mask: np.ndarray) -> np.ndarray:
    """Zhang-Suen thinning of a boolean image to one-pixel-wide lines (its skeleton)."""
    image = np.pad(mask.astype(bool), 1)
    while True:
        changed = False
        for first in (True, False):
            # The 8 neighbours clockwise from north: P2..P9 of Zhang and Suen (1984).
            n = [
                np.roll(image, shift, axis=(0, 1))[1:-1, 1:-1]
                for shift in ((1, 0), (1, -1), (0, -1), (-1, -1), (-1, 0), (-1, 1), (0, 1), (1, 1))
            ]
            count = sum(x.astype(int) for x in n)
            transitions = sum((~n[i] & n[(i + 1) % 8]).astype(int) for i in range(8))
            # First pass: not (P2 P4 P6) and not (P4 P6 P8); the second is the same turned
            # by 180 degrees: not (P6 P8 P2) and not (P8 P2 P4).
            p2, p4, p6, p8 = (n[0], n[2], n[4], n[6]) if first else (n[4], n[6], n[0], n[2])
            side = ~(p2 & p4 & p6) & ~(p4 & p6 & p8)
            core = image[1:-1, 1:-1]
            remove = core & (count >= 2) & (count <= 6) & (transitions == 1) & side
            if remove.any():
                core[remove] = False
                changed = True
        if not changed:
            return image[1:-1, 1:-1]


def _draw_perception(ax, perception: PerceptionOut) -> list:
    """The semantic map under everything and the detected agents; returns legend handles.
    The centreline class is drawn as the skeleton of its pixels on the road: a line, as the
    map has it, not the band the network paints."""
    from matplotlib.colors import ListedColormap
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch, Polygon

    sem = perception.bev_semantic
    classes = sem.class_map()
    centreline = sem.classes.index("centerline") if "centerline" in sem.classes else None
    skeleton = None
    if centreline is not None and (classes == centreline).any():
        skeleton = thin(classes == centreline)
        road = sem.classes.index("road") if "road" in sem.classes else 0
        classes = np.where(classes == centreline, road, classes)
    colours = ["#ffffff"] + [CLASS_COLOURS.get(n, "#cccccc") for n in sem.classes[1:]]
    ax.imshow(
        classes,
        cmap=ListedColormap(colours),
        vmin=-0.5,
        vmax=len(colours) - 0.5,
        extent=sem.extent(),
        interpolation="nearest",
        zorder=0,
    )
    present = set(np.unique(classes).tolist())
    handles = [
        Patch(facecolor=colours[i], edgecolor="0.6", label=name.replace("_", " "))
        for i, name in enumerate(sem.classes)
        if i > 0 and i in present
    ]
    if skeleton is not None:
        rows, cols = np.nonzero(skeleton)
        left, right, bottom, top = sem.extent()
        px = left + (cols + 0.5) * (right - left) / classes.shape[1]
        py = top - (rows + 0.5) * (top - bottom) / classes.shape[0]
        ax.scatter(px, py, s=6, marker="s", c=CENTRELINE_COLOUR, linewidths=0, zorder=1)
        handles.append(
            Line2D([], [], ls="", marker="s", ms=3, color=CENTRELINE_COLOUR, label="centreline")
        )
    detections = perception.detections(DETECTION_SCORE)
    for agent in detections:
        corners = np.column_stack(
            _bev(_box(agent.x, agent.y, agent.heading, agent.length, agent.width))
        )
        ax.add_patch(
            Polygon(
                corners,
                closed=True,
                facecolor=AGENT_COLOUR,
                alpha=0.2 + 0.6 * agent.score,
                edgecolor=AGENT_COLOUR,
                lw=1.2,
                zorder=3,
            )
        )
        ax.annotate(
            f"{agent.score:.2f}",
            xy=(corners[:, 0].max(), corners[:, 1].max()),
            fontsize=7,
            color=AGENT_COLOUR,
            zorder=3,
            annotation_clip=True,
        )
    handles.append(
        Patch(
            facecolor=AGENT_COLOUR,
            alpha=0.6,
            label=f"detected vehicles, score ≥ {DETECTION_SCORE} ({len(detections)})",
        )
    )
    return handles


def _draw_bev(
    ax, request: PlanRequest, response: PlanResponse, reference: np.ndarray | None
) -> list:
    """Map, LiDAR, agents, proposals, reference and plan; returns the map's legend handles."""
    from matplotlib.patches import Rectangle

    map_handles = []
    if response.perception is not None:
        map_handles = _draw_perception(ax, response.perception)
    points = _decode_points(request)
    near = (np.abs(points[:, 0]) < 60) & (np.abs(points[:, 1]) < 60) & (points[:, 2] > LIDAR_MIN_Z)
    px, py = _bev(points[near, :2])
    ax.scatter(px, py, s=1.5, c="0.2", linewidths=0, label="LiDAR (z > 0.2 m)", zorder=2)
    for proposal in response.proposals or []:
        xy = poses_to_array(proposal.trajectory)
        ax.plot(
            *_bev(xy[:, :2]),
            "o--",
            ms=3,
            lw=1.4,
            color=_expert_colour(proposal.index),
            label=f"{proposal.expert} proposal",
            zorder=4,
        )
    if reference is not None:
        ax.plot(
            *_bev(np.vstack([[0.0, 0.0], reference[:, :2]])),
            "s:",
            ms=3,
            lw=1.8,
            color=REFERENCE_COLOUR,
            label="human driver",
            zorder=5,
        )
    plan = response.trajectory_array()
    ax.plot(
        *_bev(np.vstack([[0.0, 0.0], plan[:, :2]])),
        "o-",
        ms=5,
        lw=2.8,
        color=PLAN_COLOUR,
        label="plan",
        zorder=6,
    )
    rear, front, width = EGO_BOX
    ax.add_patch(
        Rectangle(
            (-width / 2, rear),
            width,
            front - rear,
            facecolor="white",
            edgecolor="black",
            lw=1.5,
            zorder=5,
            label="ego car",
        )
    )
    # Forward from -0.2 to 1.05 reach; sideways as wide as the panel's shape gives (1 m = 1 m).
    reach = max(32.0, float(np.abs(plan[:, :2]).max()) + 6.0)
    width_in, height_in = ax.get_position(original=True).size * ax.figure.get_size_inches()
    half_side = 0.5 * 1.25 * reach * width_in / height_in
    ax.set_xlim(-half_side, half_side)
    ax.set_ylim(-reach * 0.2, reach * 1.05)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("← left      y (m)      right →")
    ax.set_ylabel("x (m, forward)")
    ax.set_title(f"bird's-eye view, ego frame — command: {response.driving_command}")
    ax.xaxis.set_major_formatter(_abs_formatter())
    return map_handles


def _abs_formatter():
    from matplotlib.ticker import FuncFormatter

    return FuncFormatter(lambda v, _: f"{abs(v):g}")


def _draw_routing(ax, cax, response: PlanResponse) -> None:
    from matplotlib.patches import Rectangle

    weights = response.router_weights()
    low, high = float(weights.min()), float(weights.max())
    if high - low < 1e-6:
        low, high = low - 0.05, high + 0.05
    image = ax.imshow(weights.T, aspect="auto", cmap="viridis", vmin=low, vmax=high)
    names = [f"E{i}" for i in range(weights.shape[1])]
    for proposal in response.proposals or []:
        names[proposal.index] = proposal.expert
    for step in response.routing:
        for e, w in enumerate(step.weights):
            chosen = e in step.top_k
            light = (w - low) / (high - low) < 0.55
            ax.text(
                step.step,
                e,
                f"{w:.2f}",
                ha="center",
                va="center",
                fontsize=8,
                fontweight="bold" if chosen else "normal",
                color="white" if light else "black",
            )
            if chosen:
                ax.add_patch(
                    Rectangle(
                        (step.step - 0.5, e - 0.5), 1, 1, fill=False, edgecolor="white", lw=2.2
                    )
                )
    ax.set_yticks(range(len(names)), labels=names)
    for e, label in enumerate(ax.get_yticklabels()):
        label.set_color(_expert_colour(e))
        label.set_fontweight("bold")
    ax.set_xticks(range(weights.shape[0]), labels=[f"{s.t:.1f}" for s in response.routing])
    ax.set_xlabel("planning step: time of the waypoint (s)")
    k = len(response.routing[0].top_k) if response.routing else 0
    ax.set_title(f"router weights per step (framed: the top-{k} experts)")
    bar = ax.figure.colorbar(image, cax=cax)
    bar.set_label("router weight")


def plot_plan(
    request: PlanRequest,
    response: PlanResponse,
    out: str | Path,
    reference: np.ndarray | None = None,
) -> Path:
    """Draw the plan to ``out`` (PNG); ``reference`` [T, 3] adds e.g. the human trajectory."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=FIG_SIZE)
    model = response.model
    fig.suptitle(
        f"{model.name} {model.version} — command {response.driving_command} — "
        f"request {response.request_id}",
        y=0.985,
        fontsize=12,
    )
    lower_top = _draw_cameras(fig, request, top=0.955) - 0.045
    bev = fig.add_axes((0.05, 0.06, 0.5, lower_top - 0.06))
    map_handles = _draw_bev(bev, request, response, reference)
    height = 0.5 * (lower_top - 0.06)
    routing = fig.add_axes((0.64, lower_top - height, 0.27, height))
    colour_bar = fig.add_axes((0.925, lower_top - height, 0.012, height))
    _draw_routing(routing, colour_bar, response)
    legend_top = lower_top - height - 0.075
    fig.legend(
        *bev.get_legend_handles_labels(),
        loc="upper left",
        bbox_to_anchor=(0.585, legend_top),
        fontsize=9,
        title="in the view",
        frameon=False,
    )
    if map_handles:
        fig.legend(
            handles=map_handles,
            loc="upper left",
            bbox_to_anchor=(0.78, legend_top),
            fontsize=9,
            title="what the model saw",
            frameon=False,
        )
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
