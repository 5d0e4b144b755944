"""Occupancy of other objects over time (10 Hz) and the reference path type."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely
import shapely.ops
from scipy.interpolate import interp1d
from shapely import STRtree

from artemis.world.scoring.states import normalize_angle

AGENT_TYPES = frozenset({"vehicle", "pedestrian", "bicycle"})
RED_LIGHT = "red_light"


@dataclass(frozen=True)
class TrackedObject:
    """An object as first seen: type, box heading and velocity (global frame)."""

    token: str
    kind: str
    heading: float
    velocity: tuple[float, float]

    @property
    def is_agent(self) -> bool:
        return self.kind in AGENT_TYPES

    @property
    def speed(self) -> float:
        return float(np.hypot(*self.velocity))


class OccupancyFrame:
    """Tokens and polygons at one time step, STRtree-backed."""

    def __init__(self, tokens: list[str], polygons: list[shapely.Polygon]):
        self.tokens = list(tokens)
        self.polygons = np.asarray(polygons, dtype=object)
        self._index = {t: i for i, t in enumerate(self.tokens)}
        self._tree = STRtree(self.polygons) if len(self.tokens) else None

    def __getitem__(self, token: str) -> shapely.Polygon:
        return self.polygons[self._index[token]]

    def query(self, geoms: np.ndarray) -> np.ndarray:
        """[2, K] (input index, frame index) pairs whose polygons intersect."""
        if self._tree is None:
            return np.zeros((2, 0), dtype=np.int64)
        return self._tree.query(geoms, predicate="intersects")

    def intersects(self, geom: shapely.Geometry) -> list[str]:
        if self._tree is None:
            return []
        return [self.tokens[i] for i in self._tree.query(geom, predicate="intersects")]


class Observation:
    """Occupancy frames indexed by 10 Hz step (``step // resolution`` picks the frame)."""

    def __init__(
        self,
        frames: list[OccupancyFrame],
        objects: dict[str, TrackedObject],
        resolution: int = 1,
        collided: tuple[str, ...] = (),
    ):
        self.frames = frames
        self.objects = objects
        self.resolution = resolution
        self.collided = list(collided)

    def __getitem__(self, step: int) -> OccupancyFrame:
        return self.frames[step // self.resolution]

    def __len__(self) -> int:
        return len(self.frames) * self.resolution


class Path:
    """A discrete (x, y, heading) path with arc-length interpolation (the devkit's PDMPath)."""

    def __init__(self, poses: np.ndarray):
        poses = np.asarray(poses, dtype=np.float64).copy()
        if poses.ndim != 2 or poses.shape[1] != 3 or len(poses) < 2:
            raise ValueError(f"a path needs [N>=2, 3] poses, got {poses.shape}")
        poses[:, 2] = np.unwrap(poses[:, 2])
        self.poses = poses
        steps = np.linalg.norm(np.diff(poses[:, :2], axis=0), axis=1)
        self.progress = np.concatenate([[0.0], np.cumsum(steps)])
        self.linestring = shapely.LineString(poses[:, :2])
        self._interp = interp1d(self.progress, poses, axis=0)

    @property
    def length(self) -> float:
        return float(self.progress[-1])

    def project(self, xy: np.ndarray) -> np.ndarray:
        return shapely.line_locate_point(self.linestring, shapely.points(np.asarray(xy)))

    def interpolate(self, distances: np.ndarray) -> np.ndarray:
        out = self._interp(np.clip(distances, 1e-5, self.length))
        out[..., 2] = normalize_angle(out[..., 2])
        out[np.isnan(out)] = 0.0
        return out

    def substring(self, start: float, end: float) -> shapely.LineString:
        start, end = np.clip(start, 0.0, self.length), np.clip(end, 0.0, self.length)
        inside = (start <= self.progress) & (self.progress <= end)
        if inside.sum() > 1:
            return shapely.LineString(self.poses[inside, :2])
        return shapely.ops.substring(self.linestring, start, end)

    def offset(self, lateral: float) -> Path:
        """Parallel path shifted ``lateral`` metres to the left."""
        theta = self.poses[:, 2] + np.pi / 2
        shifted = self.poses.copy()
        shifted[:, 0] += np.cos(theta) * lateral
        shifted[:, 1] += np.sin(theta) * lateral
        return Path(shifted)
