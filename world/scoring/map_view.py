"""The slice of a nuPlan map the scorer needs: lane graph, baselines and drivable polygons.

Read straight from ``map.gpkg`` with pyogrio (layers and columns as reference/nuplan-maps.md
describes). Kept here rather than in the reader so the scorer depends only on files, not on
another module's object model.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np
import pyogrio
import shapely
from shapely import STRtree

LOCATION_ALIASES = {"las_vegas": "us-nv-las-vegas-strip"}
MAPS_JSON = "nuplan-maps-v1.0.json"


class MapError(ValueError):
    """A map file is missing or does not follow the nuPlan schema."""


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


def _read(path: Path, layer: str) -> tuple[np.ndarray, dict[str, np.ndarray], list]:
    if layer not in {name for name, _ in pyogrio.list_layers(path)}:
        return np.zeros(0, dtype=np.int64), {}, []
    meta, fids, geoms, fields = pyogrio.raw.read(path, layer=layer, return_fids=True)
    columns = {name: values for name, values in zip(meta["fields"], fields)}
    shapes = [] if geoms is None else list(shapely.from_wkb(geoms))
    return fids, columns, shapes


def _heading_path(line: shapely.LineString) -> np.ndarray:
    xy = np.asarray(line.coords, dtype=np.float64)[:, :2]
    diffs = np.diff(xy, axis=0)
    heading = np.arctan2(diffs[:, 1], diffs[:, 0])
    heading = np.append(heading, heading[-1])
    return np.column_stack([xy, heading])


def _int_str(value: object) -> str:
    return str(int(value))  # type: ignore[call-overload]


class MapView:
    """Lane graph and drivable polygons of one map location."""

    def __init__(self, gpkg: Path):
        self.path = gpkg
        self.lanes: dict[str, LaneEdge] = {}
        self.blocks: dict[str, Block] = {}
        self.intersections: dict[str, shapely.Polygon] = {}
        self.carparks: dict[str, shapely.Polygon] = {}
        self._load()

    def _load(self) -> None:
        gpkg = self.path
        _, base_cols, base_geoms = _read(gpkg, "baseline_paths")
        baselines: dict[str, np.ndarray] = {}
        for i, geom in enumerate(base_geoms):
            for key in ("lane_fid", "lane_connector_fid"):
                value = base_cols.get(key)
                if value is not None and not np.isnan(float(value[i])):
                    baselines[_int_str(value[i])] = _heading_path(geom)

        fids, cols, geoms = _read(gpkg, "lanes_polygons")
        for i, fid in enumerate(fids):
            lid = str(fid)
            if lid not in baselines:
                raise MapError(f"{gpkg}: lane {lid} has no baseline path")
            limit = float(cols["speed_limit_mps"][i]) if "speed_limit_mps" in cols else np.nan
            self.lanes[lid] = LaneEdge(
                lid,
                geoms[i],
                baselines[lid],
                _int_str(cols["lane_group_fid"][i]),
                None if np.isnan(limit) else limit,
            )

        poly_fids, poly_cols, poly_geoms = _read(gpkg, "gen_lane_connectors_scaled_width_polygons")
        connector_polygons = {
            _int_str(poly_cols["lane_connector_fid"][i]): poly_geoms[i]
            for i in range(len(poly_fids))
        }
        fids, cols, _ = _read(gpkg, "lane_connectors")
        for i, fid in enumerate(fids):
            cid = str(fid)
            if cid not in baselines or cid not in connector_polygons:
                raise MapError(f"{gpkg}: lane connector {cid} lacks a baseline or a polygon")
            limit = float(cols["speed_limit_mps"][i]) if "speed_limit_mps" in cols else np.nan
            edge = LaneEdge(
                cid,
                connector_polygons[cid],
                baselines[cid],
                _int_str(cols["lane_group_connector_fid"][i]),
                None if np.isnan(limit) else limit,
                is_connector=True,
            )
            edge.outgoing.append(_int_str(cols["entry_lane_fid"][i]))
            self.lanes[cid] = edge
            exit_lane = _int_str(cols["exit_lane_fid"][i])
            if exit_lane in self.lanes:
                self.lanes[exit_lane].outgoing.append(cid)

        for layer, is_conn in (("lane_groups_polygons", False), ("lane_group_connectors", True)):
            fids, _, geoms = _read(gpkg, layer)
            for i, fid in enumerate(fids):
                self.blocks[str(fid)] = Block(str(fid), geoms[i], is_connector=is_conn)
        for lane in self.lanes.values():
            if lane.roadblock_id in self.blocks:
                self.blocks[lane.roadblock_id].interior.append(lane.id)
        for layer, target in (
            ("intersections", self.intersections),
            ("carpark_areas", self.carparks),
        ):
            fids, _, geoms = _read(gpkg, layer)
            target.update({str(fid): geoms[i] for i, fid in enumerate(fids)})

    def block(self, block_id: str) -> Block:
        if block_id not in self.blocks:
            raise MapError(f"{self.path}: route roadblock {block_id!r} is in no roadblock layer")
        return self.blocks[block_id]


@lru_cache(maxsize=8)
def open_map(maps_root: str, location: str) -> MapView:
    """Open ``<maps_root>/<location>/<version>/map.gpkg`` (version from the maps JSON)."""
    root = Path(maps_root)
    location = LOCATION_ALIASES.get(location, location)
    meta_path = root / MAPS_JSON
    if not meta_path.is_file():
        raise MapError(f"missing {meta_path}")
    meta = json.loads(meta_path.read_text())
    if location not in meta:
        raise MapError(f"{meta_path} has no entry for location {location!r}")
    gpkg = root / location / meta[location]["version"] / "map.gpkg"
    if not gpkg.is_file():
        raise MapError(f"missing map file {gpkg}")
    return MapView(gpkg)


LAYER_ROADBLOCK, LAYER_LANE, LAYER_INTERSECTION, LAYER_CARPARK = (
    "roadblock",
    "lane",
    "intersection",
    "carpark",
)


class DrivableMap:
    """PDM drivable map: roadblocks, their lanes/connectors, intersections and carparks nearby."""

    def __init__(self, tokens: list[str], kinds: list[str], polygons: list[shapely.Polygon]):
        self.tokens = tokens
        self.kinds = np.asarray(kinds)
        self.polygons = np.asarray(polygons, dtype=object)
        self._tree = STRtree(self.polygons) if len(polygons) else None

    @classmethod
    def around(cls, view: MapView, point: np.ndarray, radius: float) -> DrivableMap:
        """Drivable map within ``radius`` of ``point`` (the devkit's PDMDrivableMap order)."""
        query = shapely.Point(point).buffer(radius, quad_segs=1).envelope
        tokens, kinds, polys = [], [], []
        for block in view.blocks.values():
            if not block.polygon.intersects(query):
                continue
            if not block.is_connector:
                tokens.append(block.id)
                kinds.append(LAYER_ROADBLOCK)
                polys.append(block.polygon)
            for lane_id in block.interior:
                tokens.append(lane_id)
                kinds.append(LAYER_LANE)
                polys.append(view.lanes[lane_id].polygon)
        for layer, source in (
            (LAYER_INTERSECTION, view.intersections),
            (LAYER_CARPARK, view.carparks),
        ):
            for token, poly in source.items():
                if poly.intersects(query):
                    tokens.append(token)
                    kinds.append(layer)
                    polys.append(poly)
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
