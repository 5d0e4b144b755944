"""Training targets of a scene, as NAVSIM's Transfuser builds them (NAVSIM devkit ``agents/transfuser``).

- ``trajectory_target``: the next poses at the configured interval, local to the current frame.
- ``agent_targets``: the nearest vehicles inside the ±range square (x, y, heading, length, width).
- ``bev_semantic_target``: the 7-class BEV map painted from the map and the boxes.

Each function takes a :class:`FeatureConfig` or the sub-config it uses.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np
import shapely
from PIL import Image, ImageDraw
from shapely.geometry.base import BaseGeometry

from artemis.core.config import FeatureConfig, TargetConfig, TrajectoryConfig
from artemis.core.geometry import box_corners, rotation_matrix, wrap_angle
from artemis.world.navsim.scene import Scene

# Transfuser's bev_semantic_classes: label → (kind, sources); painted in label order, later
# labels overwriting earlier ones. Map sources are gpkg layers, box sources are gt_names.
BEV_CLASSES: tuple[tuple[int, str, tuple[str, ...]], ...] = (
    (1, "polygon", ("lanes_polygons", "intersections")),
    (2, "polygon", ("walkways",)),
    (3, "linestring", ("baseline_paths",)),
    (4, "box", ("czone_sign", "barrier", "traffic_cone", "generic_object")),
    (5, "box", ("vehicle",)),
    (6, "box", ("pedestrian",)),
)
CENTERLINE_WIDTH_PX = 2  # cv2.polylines(thickness=2) in Transfuser
AGENT_CLASS = "vehicle"


def _sub(config: object, kind: type) -> object:
    if isinstance(config, kind):
        return config
    if isinstance(config, FeatureConfig):
        return {TrajectoryConfig: config.trajectory, TargetConfig: config.target}[kind]
    raise TypeError(f"expected FeatureConfig or {kind.__name__}, got {type(config).__name__}")


def _frame_interval_s(scene: Scene) -> float:
    stamps = np.array([f["timestamp"] for f in scene.frames], dtype=np.float64)
    if len(stamps) < 2:
        raise ValueError(f"scene {scene.token}: one frame only, no frame interval")
    return float(np.median(np.diff(stamps))) * 1e-6


def trajectory_target(scene: Scene, config: FeatureConfig | TrajectoryConfig) -> np.ndarray:
    """Future ego poses ``[num_poses, 3]`` (x, y, heading) local to the current frame, float32.

    The interval must be a whole number of log frames (NAVSIM: 0.5 s = every 2 Hz frame).
    """
    traj: TrajectoryConfig = _sub(config, TrajectoryConfig)  # type: ignore[assignment]
    frame_dt = _frame_interval_s(scene)
    step = round(traj.interval_s / frame_dt)
    if step < 1 or abs(step * frame_dt - traj.interval_s) > 1e-3:
        raise ValueError(
            f"scene {scene.token}: trajectory interval {traj.interval_s} s is not a multiple of "
            f"the log's frame interval {frame_dt:.3f} s"
        )
    return scene.ego_future_trajectory(traj.num_poses, step=step).astype(np.float32)


def agent_targets(
    scene: Scene, config: FeatureConfig | TargetConfig
) -> tuple[np.ndarray, np.ndarray]:
    """``(states [num_agents, 5], labels [num_agents] bool)`` of the current frame.

    Vehicles whose centre lies in the closed square ``±agent_range_m``, nearest first
    (stable sort). Heading is wrapped to [-π, π) (navsim keeps the unwrapped ``gt_boxes``
    yaw; the agent head predicts tanh·π, so a wrapped target is reachable and equivalent).
    """
    tgt: TargetConfig = _sub(config, TargetConfig)  # type: ignore[assignment]
    agents = scene.agents()
    states = np.zeros((tgt.num_agents, 5), dtype=np.float32)
    labels = np.zeros(tgt.num_agents, dtype=bool)
    if len(agents) == 0:
        return states, labels
    boxes = agents.boxes
    r = tgt.agent_range_m
    keep = (
        (np.asarray(agents.names) == AGENT_CLASS)
        & (np.abs(boxes[:, 0]) <= r)
        & (np.abs(boxes[:, 1]) <= r)
    )
    chosen = boxes[keep]
    order = np.argsort(np.hypot(chosen[:, 0], chosen[:, 1]), kind="stable")[: tgt.num_agents]
    chosen = chosen[order]
    n = len(chosen)
    states[:n] = np.column_stack(
        [chosen[:, 0], chosen[:, 1], wrap_angle(chosen[:, 6]), chosen[:, 3], chosen[:, 4]]
    )
    labels[:n] = True
    return states, labels


def _to_pixels(xy: np.ndarray, tgt: TargetConfig) -> list[tuple[int, int]]:
    """Ego-frame metres → (u, v) = (x / size, y / size + width / 2), truncated as navsim's
    ``astype(np.int32)``."""
    uv = xy / tgt.bev_pixel_size + np.array([0.0, tgt.bev_width / 2.0])
    return [tuple(p) for p in uv.astype(np.int32).tolist()]


def _parts(geom: BaseGeometry) -> Iterable[BaseGeometry]:
    return getattr(geom, "geoms", [geom])


class _Canvas:
    """A PIL mask of shape ``[bev_width (v = y), bev_height (u = x)]``, like navsim's cv2 mask."""

    def __init__(self, tgt: TargetConfig) -> None:
        self.tgt = tgt
        self.image = Image.new("L", (tgt.bev_height, tgt.bev_width), 0)
        self.draw = ImageDraw.Draw(self.image)

    def polygon(self, xy: np.ndarray) -> None:
        if len(xy) >= 3:
            self.draw.polygon(_to_pixels(xy, self.tgt), fill=1)

    def line(self, xy: np.ndarray) -> None:
        if len(xy) >= 2:
            self.draw.line(_to_pixels(xy, self.tgt), fill=1, width=CENTERLINE_WIDTH_PX)

    def mask(self) -> np.ndarray:
        """Boolean ``[bev_height, bev_width]``: rows x, columns y (navsim's rot90 + flip)."""
        return np.asarray(self.image, dtype=bool).T


def _local_geometries(scene: Scene, layers: Iterable[str], radius: float) -> list[BaseGeometry]:
    """Map features of ``layers`` near the current pose, in the current ego frame."""
    pose = scene.ego_pose(scene.current_index)
    map_api = scene.map_api
    geoms = [
        obj.geometry
        for layer in layers
        if map_api.has_layer(layer)
        for obj in map_api.query(layer, pose[:2], radius)
    ]
    if not geoms:
        return []
    rot = rotation_matrix(pose[2])
    local = shapely.transform(np.asarray(geoms, dtype=object), lambda c: (c - pose[:2]) @ rot)
    return list(local)


def bev_semantic_target(scene: Scene, config: FeatureConfig | TargetConfig) -> np.ndarray:
    """The BEV semantic map ``int64 [bev_height, bev_width]`` of the current frame.

    Rows are x = 0 … height·size m ahead, columns y = -width/2·size … +width/2·size (left
    positive). Classes (:data:`BEV_CLASSES`) are painted in order: road (lane and
    intersection polygons), walkways, centerlines (lane and connector baselines, 2 px),
    static objects, vehicles, pedestrians. Polygons fill their exterior ring, as navsim's
    ``cv2.fillPoly``; rasterisation is Pillow's (boundary pixels included, as cv2 with integer
    vertices), so single edge pixels may differ from navsim's cv2 output.
    """
    tgt: TargetConfig = _sub(config, TargetConfig)  # type: ignore[assignment]
    if tgt.bev_num_classes != len(BEV_CLASSES) + 1:
        raise ValueError(
            f"bev_num_classes is {tgt.bev_num_classes}; the painted classes are {len(BEV_CLASSES) + 1}"
        )
    out = np.zeros((tgt.bev_height, tgt.bev_width), dtype=np.int64)
    agents = scene.agents()
    names = np.asarray(agents.names)
    for label, kind, sources in BEV_CLASSES:
        canvas = _Canvas(tgt)
        if kind == "box":
            chosen = agents.boxes[np.isin(names, sources)] if len(agents) else np.zeros((0, 7))
            corners = box_corners(
                chosen[:, 0], chosen[:, 1], chosen[:, 6], chosen[:, 3], chosen[:, 4]
            )
            for quad in corners:
                canvas.polygon(quad)
        else:
            for geom in _local_geometries(scene, sources, tgt.bev_map_radius):
                for part in _parts(geom):
                    if kind == "polygon":
                        canvas.polygon(np.asarray(part.exterior.coords)[:, :2])
                    else:
                        canvas.line(np.asarray(part.coords)[:, :2])
        out[canvas.mask()] = label
    return out
