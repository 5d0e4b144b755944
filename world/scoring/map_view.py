"""The scorer's views of a nuPlan map: the route lane graph and PDM's drivable map.

The map itself is read by :mod:`artemis.world.navsim.maps` (``NuPlanMap``); this module only
adds what PDM needs on top of it: baselines as ``[N, 3]`` (x, y, heading) arrays, roadblocks
with their interior lanes, and the drivable-map polygons around the ego with point queries.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np
import shapely
from shapely import STRtree

from artemis.world.navsim.maps import MapError, NuPlanMap, load_map

__all__ = ["Block", "DrivableMap", "LaneEdge", "MapError", "MapView", "map_view", "open_map"]

ROADBLOCK_LAYERS = (("lane_groups_polygons", False), ("lane_group_connectors", True))
INTERSECTION_LAYER, CARPARK_LAYER = "intersections", "carpark_areas"


@dataclass
class LaneEdge:
    """A lane or lane connector: polygon, baseline (direction of travel), graph links."""

    id: str
    polygon: shapely.Polygon
    baseline: np.ndarray  # [N, 3] x, y, heading
    roadblock_id: str
    speed_limit: float | None
    outgoing: list[str] = field(default_factory=list)
    is_connector: bool = False


@dataclass
class Block:
    """A roadblock (lane group) or roadblock connector with its interior lane ids."""

    id: str
    polygon: shapely.Polygon
    interior: list[str] = field(default_factory=list)
    is_connector: bool = False


def heading_path(line: shapely.LineString) -> np.ndarray:
    """Baseline polyline -> [N, 3] poses; the heading of a vertex is that of its next segment."""
    xy = np.asarray(line.coords, dtype=np.float64)[:, :2]
    diffs = np.diff(xy, axis=0)
    heading = np.arctan2(diffs[:, 1], diffs[:, 0])
    heading = np.append(heading, heading[-1])
    return np.column_stack([xy, heading])


class MapView:
    """Lane graph, roadblocks, intersections and carparks of one ``NuPlanMap``."""

    def __init__(self, nuplan_map: NuPlanMap):
        self.map = nuplan_map
        self.path = nuplan_map.path
        self.lanes: dict[str, LaneEdge] = {}
        for lane in nuplan_map.lanes() + nuplan_map.lane_connectors():
            self.lanes[lane.id] = LaneEdge(
                lane.id,
                lane.polygon,
                heading_path(lane.baseline),
                lane.roadblock_id,
                lane.speed_limit_mps,
                list(lane.successor_ids),
                lane.is_connector,
            )
        self.blocks: dict[str, Block] = {}
        for layer, is_connector in ROADBLOCK_LAYERS:
            for obj in self._layer(layer):
                self.blocks[obj.id] = Block(obj.id, obj.geometry, is_connector=is_connector)
        for lane in self.lanes.values():
            if lane.roadblock_id in self.blocks:
                self.blocks[lane.roadblock_id].interior.append(lane.id)
        self.intersections = {o.id: o.geometry for o in self._layer(INTERSECTION_LAYER)}
        self.carparks = {o.id: o.geometry for o in self._layer(CARPARK_LAYER)}

    def _layer(self, name: str) -> list:
        return self.map.layer(name) if self.map.has_layer(name) else []

    def block(self, block_id: str) -> Block:
        if block_id not in self.blocks:
            raise MapError(f"{self.path}: route roadblock {block_id!r} is in no roadblock layer")
        return self.blocks[block_id]

    def route_lanes(self, block_ids: list[str]) -> dict[str, LaneEdge]:
        """Lanes and connectors of the route roadblocks, in route order."""
        return {
            lane_id: self.lanes[lane_id]
            for bid in block_ids
            for lane_id in self.block(bid).interior
        }


@lru_cache(maxsize=8)
def map_view(nuplan_map: NuPlanMap) -> MapView:
    """The (per-process cached) scorer view of a loaded map."""
    return MapView(nuplan_map)


def open_map(maps_root: str | Path, location: str) -> MapView:
    """Scorer view of ``<maps_root>/<location>/<version>/map.gpkg`` (location aliases allowed)."""
    return map_view(load_map(maps_root, location))


LAYER_ROADBLOCK, LAYER_LANE, LAYER_INTERSECTION, LAYER_CARPARK = (
    "roadblock",
    "lane",
    "intersection",
    "carpark",
)


class DrivableMap:
    """PDM drivable map: roadblocks, their lanes/connectors, intersections and carparks nearby."""

    def __init__(self, tokens: list[str], kinds: list[str], polygons: list[shapely.Polygon]):
        if not len(tokens) == len(kinds) == len(polygons):
            raise ValueError(
                f"tokens, kinds and polygons differ in length: "
                f"{len(tokens)}, {len(kinds)}, {len(polygons)}"
            )
        self.tokens = list(tokens)
        self.kinds = np.asarray(kinds)
        self.polygons = np.asarray(polygons, dtype=object)
        self._tree = STRtree(self.polygons) if len(polygons) else None

    @classmethod
    def around(cls, view: MapView, point: np.ndarray, radius: float) -> DrivableMap:
        """Drivable map within the square ``point ± radius`` (the devkit's PDMDrivableMap order)."""
        tokens, kinds, polys = [], [], []
        for layer, _ in ROADBLOCK_LAYERS:
            if not view.map.has_layer(layer):
                continue
            for obj in view.map.query(layer, point, radius):
                block = view.blocks[obj.id]
                if not block.is_connector:
                    tokens.append(block.id)
                    kinds.append(LAYER_ROADBLOCK)
                    polys.append(block.polygon)
                for lane_id in block.interior:
                    tokens.append(lane_id)
                    kinds.append(LAYER_LANE)
                    polys.append(view.lanes[lane_id].polygon)
        for kind, layer in (
            (LAYER_INTERSECTION, INTERSECTION_LAYER),
            (LAYER_CARPARK, CARPARK_LAYER),
        ):
            if view.map.has_layer(layer):
                for obj in view.map.query(layer, point, radius):
                    tokens.append(obj.id)
                    kinds.append(kind)
                    polys.append(obj.geometry)
        return cls(tokens, kinds, polys)

    def points_in_polygons(self, points: np.ndarray) -> np.ndarray:
        """[..., 2] points -> [n_polygons, ...] strict containment."""
        out = np.zeros((len(self.polygons), *points.shape[:-1]), dtype=bool)
        for i, poly in enumerate(self.polygons):
            out[i] = shapely.contains_xy(poly, points[..., 0], points[..., 1])
        return out

    def indices(self, kinds: tuple[str, ...]) -> list[int]:
        return [i for i, k in enumerate(self.kinds) if k in kinds]

    def in_layer(self, xy: np.ndarray, kind: str) -> bool:
        idx = self.indices((kind,))
        return bool(any(shapely.contains_xy(self.polygons[i], xy[0], xy[1]) for i in idx))

    def intersecting(self, geom: shapely.Geometry) -> list[str]:
        if self._tree is None:
            return []
        return [self.tokens[i] for i in self._tree.query(geom, predicate="intersects")]
