"""The map queries nuPlan's closed-loop metrics make, answered from our ``map.gpkg``.

The map is read by :mod:`artemis.world.navsim.maps` (``NuPlanMap``); this module answers the
queries of nuplan-devkit v1.2's ``NuPlanMap`` (``common/maps/nuplan_map/nuplan_map.py``) the way
it answers them, which the metrics depend on:

* a point is in a polygon when the polygon *contains* it (GEOS ``contains``: a point on an edge
  is in neither of two adjacent polygons), and a point is in a layer when one of the layer's
  polygons contains it (``is_in_type``), never their union;
* lanes come from ``lanes_polygons``, lane connectors from the polygons of
  ``gen_lane_connectors_scaled_width_polygons`` in that layer's row order;
* nuPlan's drivable area is ``road_segments`` + ``intersections`` + ``generic_drivable_areas`` +
  ``carpark_areas`` (``_initialize_drivable_area``): not the union of lane groups that
  ``NuPlanMap.drivable_area`` and the PDM scorer use;
* a lane's incoming/outgoing edges are the connectors entering/leaving it in the row order of
  ``lane_connectors``, a connector's its exit/entry lane.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import shapely
from shapely import STRtree
from shapely.geometry import LineString, Polygon
from shapely.geometry.base import BaseGeometry

from artemis.world.navsim.maps import MapError, NuPlanMap

LANE_LAYER = "lanes_polygons"
LANE_CONNECTOR_POLYGONS = "gen_lane_connectors_scaled_width_polygons"
ROADBLOCK_LAYER = "lane_groups_polygons"
ROADBLOCK_CONNECTOR_LAYER = "lane_group_connectors"
INTERSECTION_LAYER = "intersections"
DRIVABLE_AREA_LAYERS = ("road_segments", "intersections", "generic_drivable_areas", "carpark_areas")


def _fid(value: object) -> str:
    """A feature-id column as the devkit's str (an int-valued float loses its '.0')."""
    return str(int(value)) if isinstance(value, float) else str(value)


@dataclass(frozen=True, eq=False)
class Edge:
    """A lane or lane connector (nuPlan's ``GraphEdgeMapObject``)."""

    id: str
    polygon: Polygon
    baseline: LineString
    roadblock_id: str
    speed_limit_mps: float | None
    is_connector: bool
    incoming_ids: tuple[str, ...]
    outgoing_ids: tuple[str, ...]

    def contains(self, xy: np.ndarray) -> bool:
        return bool(shapely.contains_xy(self.polygon, xy[0], xy[1]))


class _PolygonLayer:
    """Polygons in row order with an STRtree; containment keeps the row order."""

    def __init__(self, geometries: list[BaseGeometry]):
        self.geometries = geometries
        self._tree = STRtree(geometries) if geometries else None

    def containing(self, xy: np.ndarray) -> list[int]:
        if self._tree is None:
            return []
        point = shapely.Point(xy[0], xy[1])
        hits = np.sort(self._tree.query(point))
        return [int(i) for i in hits if shapely.contains_xy(self.geometries[i], xy[0], xy[1])]

    def nearest_distance(self, xy: np.ndarray) -> float | None:
        if self._tree is None:
            return None
        _, distance = self._tree.query_nearest(shapely.Point(xy[0], xy[1]), return_distance=True)
        return float(distance[0])


class RouteMap:
    """Lanes, connectors, roadblocks, intersections and nuPlan's drivable area of one map."""

    def __init__(self, nuplan_map: NuPlanMap):
        self.map = nuplan_map
        self.edges: dict[str, Edge] = {}
        for lane in nuplan_map.lanes() + nuplan_map.lane_connectors():
            self.edges[lane.id] = Edge(
                lane.id,
                lane.polygon,
                lane.baseline,
                lane.roadblock_id,
                lane.speed_limit_mps,
                lane.is_connector,
                lane.predecessor_ids,
                lane.successor_ids,
            )
        lanes = self._layer(LANE_LAYER)
        self._lane_ids = [obj.id for obj in lanes]
        self._lanes = _PolygonLayer([obj.geometry for obj in lanes])
        connectors = self._layer(LANE_CONNECTOR_POLYGONS)
        self._connector_ids = [_fid(obj.properties.get("lane_connector_fid")) for obj in connectors]
        self._connectors = _PolygonLayer([obj.geometry for obj in connectors])
        self._intersections = _PolygonLayer([o.geometry for o in self._layer(INTERSECTION_LAYER)])
        drivable = [o.geometry for name in DRIVABLE_AREA_LAYERS for o in self._layer(name)]
        self._drivable = _PolygonLayer(drivable)
        self._blocks = {
            False: {o.id: o.geometry for o in self._layer(ROADBLOCK_LAYER)},
            True: {o.id: o.geometry for o in self._layer(ROADBLOCK_CONNECTOR_LAYER)},
        }

    def _layer(self, name: str) -> list:
        return self.map.layer(name) if self.map.has_layer(name) else []

    def edge(self, edge_id: str) -> Edge:
        if edge_id not in self.edges:
            raise MapError(f"{self.map.path}: no lane or lane connector {edge_id!r}")
        return self.edges[edge_id]

    def lanes_at(self, xy: np.ndarray) -> list[Edge]:
        """The lane containing ``xy`` (``get_one_map_object(LANE)``, which refuses two)."""
        hits = [self.edge(self._lane_ids[i]) for i in self._lanes.containing(xy)]
        if len(hits) > 1:
            raise MapError(
                f"{self.map.path}: {len(hits)} lanes contain ({xy[0]:.3f}, {xy[1]:.3f}); "
                "nuPlan's get_one_map_object expects one"
            )
        return hits

    def connectors_at(self, xy: np.ndarray) -> list[Edge]:
        return [self.edge(self._connector_ids[i]) for i in self._connectors.containing(xy)]

    def route_objects_at(self, xy: np.ndarray) -> list[Edge]:
        """The lane at ``xy``, else every connector there (``get_current_route_objects``)."""
        return self.lanes_at(xy) or self.connectors_at(xy)

    def outgoing(self, edge: Edge) -> list[Edge]:
        return [self.edges[i] for i in edge.outgoing_ids if i in self.edges]

    def incoming(self, edge: Edge) -> list[Edge]:
        return [self.edges[i] for i in edge.incoming_ids if i in self.edges]

    def in_intersection(self, xy: np.ndarray) -> bool:
        return bool(self._intersections.containing(xy))

    def in_drivable_area(self, xy: np.ndarray) -> bool:
        return bool(self._drivable.containing(xy))

    def distance_to_drivable_area(self, xy: np.ndarray) -> float | None:
        """Distance to the nearest drivable-area polygon (None on a map without any)."""
        return self._drivable.nearest_distance(xy)

    def block_contains(self, block_id: str, is_connector: bool, xy: np.ndarray) -> bool:
        """Whether the roadblock (connector) ``block_id`` contains ``xy``."""
        blocks = self._blocks[is_connector]
        if block_id not in blocks:
            layer = ROADBLOCK_CONNECTOR_LAYER if is_connector else ROADBLOCK_LAYER
            raise MapError(f"{self.map.path}: no roadblock {block_id!r} in {layer}")
        return bool(shapely.contains_xy(blocks[block_id], xy[0], xy[1]))


@lru_cache(maxsize=8)
def route_map(nuplan_map: NuPlanMap) -> RouteMap:
    """The (per-process cached) metric queries of a loaded map."""
    return RouteMap(nuplan_map)
