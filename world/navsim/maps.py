"""nuPlan maps (``maps/<location>/<version>/map.gpkg``) read with pyogrio, as the devkit reads them.

Each vector layer becomes a list of :class:`MapObject` (feature id as str, shapely geometry,
the other columns as properties; NULL/NaN → None). Lanes and lane connectors are assembled as
the devkit's map objects (polygon, baseline, predecessors/successors, roadblock id), and every
layer has a lazily built STRtree for proximity queries. Layers are loaded on first use, so a
city map costs only what a caller touches. Schema: nuplan-devkit's ``nuplan_map.py``.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from functools import cache, cached_property
from pathlib import Path
from typing import Any

import numpy as np
import shapely
from pyogrio import list_layers
from pyogrio.errors import DataSourceError
from pyogrio.raw import read
from shapely.geometry import LineString, Polygon, box
from shapely.geometry.base import BaseGeometry

MAPS_VERSION_FILE = "nuplan-maps-v1.0.json"
# Pickle `map_location` short names (navsim's navsim_scenario.py) → nuPlan location folders.
LOCATION_ALIASES: dict[str, str] = {
    "las_vegas": "us-nv-las-vegas-strip",
    "boston": "us-ma-boston",
    "pittsburgh": "us-pa-pittsburgh-hazelwood",
    "singapore": "sg-one-north",
}
# Layers whose union is the drivable area (the contract's choice, see NuPlanMap.drivable_area).
DRIVABLE_LAYERS: tuple[str, ...] = (
    "lane_groups_polygons",
    "lane_group_connectors",
    "intersections",
    "generic_drivable_areas",
    "carpark_areas",
)


class MapError(ValueError):
    """A map file is missing or malformed; the message names the file."""


@dataclass(frozen=True)
class MapObject:
    """One feature of a gpkg layer."""

    id: str
    geometry: BaseGeometry
    properties: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Lane:
    """A lane or lane connector as the devkit assembles it.

    ``roadblock_id`` is the lane group (lanes) or lane-group connector (connectors), as
    ``get_roadblock_id()`` returns it; ``lane_index`` is None for connectors; ``stop_line_ids``
    are the connector's ``traffic_light_stop_line_fids``.
    """

    id: str
    polygon: Polygon
    baseline: LineString
    roadblock_id: str
    predecessor_ids: tuple[str, ...]
    successor_ids: tuple[str, ...]
    speed_limit_mps: float | None
    is_connector: bool
    lane_index: int | None = None
    stop_line_ids: tuple[str, ...] = ()


def _python_value(value: Any) -> Any:
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and math.isnan(value):
        return None
    return value


def _int_id(value: Any) -> str | None:
    """A reference column as a str id (int-valued floats lose their '.0'); None if NULL."""
    value = _python_value(value)
    if value is None or value == "":
        return None
    if isinstance(value, float):
        return str(int(value))
    return str(value)


def resolve_location(location: str) -> str:
    """A nuPlan location folder name, accepting the pickles' short names ("las_vegas")."""
    return LOCATION_ALIASES.get(location, location)


class NuPlanMap:
    """One nuPlan location's vector map."""

    def __init__(self, path: str | Path, location: str) -> None:
        self.path = Path(path)
        self.location = location
        if not self.path.is_file():
            raise MapError(f"{self.path}: map.gpkg of location {location!r} not found")
        try:
            self._layer_names = tuple(str(name) for name, _ in list_layers(self.path))
        except DataSourceError as exc:
            raise MapError(f"{self.path}: not a readable GeoPackage ({exc})") from exc
        self._layers: dict[str, list[MapObject]] = {}
        self._trees: dict[str, shapely.STRtree] = {}
        self._id_index: dict[str, dict[str, MapObject]] = {}
        self.crs = self._projected_crs()

    @property
    def layer_names(self) -> tuple[str, ...]:
        return self._layer_names

    def _read(self, name: str) -> tuple[dict, np.ndarray, np.ndarray | None, list[np.ndarray]]:
        if name not in self._layer_names:
            raise MapError(f"{self.path}: no layer {name!r}; layers are {list(self._layer_names)}")
        try:
            meta, fids, geometry, fields = read(self.path, layer=name, return_fids=True)
        except Exception as exc:  # pyogrio raises several GDAL-backed types
            raise MapError(f"{self.path}: cannot read layer {name!r} ({exc})") from exc
        return meta, fids, geometry, fields

    def _projected_crs(self) -> str:
        meta, _, _, fields = self._read("meta")
        names = list(meta["fields"])
        if "key" not in names or "value" not in names:
            raise MapError(f"{self.path}: layer 'meta' lacks the columns key/value")
        table = dict(zip(fields[names.index("key")], fields[names.index("value")]))
        if "projectedCoordSystem" not in table:
            raise MapError(f"{self.path}: 'meta' has no projectedCoordSystem row")
        return str(table["projectedCoordSystem"])

    def _to_projected(self, geoms: np.ndarray, layer_crs: str | None, name: str) -> np.ndarray:
        """Reproject to the map's UTM CRS as the devkit's ``to_crs`` does (no-op when equal)."""
        if layer_crs is None:
            raise MapError(f"{self.path}: layer {name!r} has no CRS (the devkit needs one)")
        if layer_crs == self.crs:
            return geoms
        try:
            from pyproj import Transformer
        except ImportError:
            raise MapError(
                f"{self.path}: layer {name!r} is in {layer_crs}, not {self.crs}; "
                "install pyproj to reproject it"
            ) from None
        transformer = Transformer.from_crs(layer_crs, self.crs, always_xy=True)
        return shapely.transform(geoms, lambda xy: np.column_stack(transformer.transform(*xy.T)))

    def layer(self, name: str) -> list[MapObject]:
        """Every feature of a vector layer (cached)."""
        if name not in self._layers:
            meta, fids, geometry, fields = self._read(name)
            if geometry is None:
                raise MapError(f"{self.path}: layer {name!r} has no geometry")
            geoms = self._to_projected(shapely.from_wkb(geometry), meta.get("crs"), name)
            columns = list(meta["fields"])
            self._layers[name] = [
                MapObject(
                    id=str(int(fid)),
                    geometry=geom,
                    properties={c: _python_value(fields[j][i]) for j, c in enumerate(columns)},
                )
                for i, (fid, geom) in enumerate(zip(fids, geoms))
            ]
        return self._layers[name]

    def has_layer(self, name: str) -> bool:
        return name in self._layer_names

    def _tree(self, name: str) -> shapely.STRtree:
        if name not in self._trees:
            self._trees[name] = shapely.STRtree([obj.geometry for obj in self.layer(name)])
        return self._trees[name]

    def query(self, name: str, point: Sequence[float], radius: float) -> list[MapObject]:
        """Features of ``name`` intersecting the square ``point ± radius`` (the devkit's
        ``get_proximal_map_objects`` box)."""
        if radius < 0:
            raise ValueError(f"radius must be >= 0, got {radius}")
        x, y = float(point[0]), float(point[1])
        objects = self.layer(name)
        hits = self._tree(name).query(
            box(x - radius, y - radius, x + radius, y + radius), "intersects"
        )
        return [objects[i] for i in np.sort(hits)]

    def object_by_id(self, name: str, fid: str) -> MapObject:
        """The feature with id ``fid`` in layer ``name``."""
        if name not in self._id_index:
            self._id_index[name] = {obj.id: obj for obj in self.layer(name)}
        index = self._id_index[name]
        if str(fid) not in index:
            raise KeyError(f"{self.path}: no feature {fid!r} in layer {name!r}")
        return index[str(fid)]

    # ---- lanes and connectors -------------------------------------------------------------

    def _baselines(self) -> tuple[dict[str, LineString], dict[str, LineString]]:
        lanes: dict[str, LineString] = {}
        connectors: dict[str, LineString] = {}
        if not self.has_layer("baseline_paths"):
            return lanes, connectors
        for obj in self.layer("baseline_paths"):
            lane_id = _int_id(obj.properties.get("lane_fid"))
            connector_id = _int_id(obj.properties.get("lane_connector_fid"))
            if (lane_id is None) == (connector_id is None):
                raise MapError(
                    f"{self.path}: baseline path {obj.id} must name exactly one of lane_fid and "
                    "lane_connector_fid"
                )
            target = lanes if lane_id is not None else connectors
            key = lane_id if lane_id is not None else connector_id
            if key in target:
                raise MapError(f"{self.path}: more than one baseline path for {key}")
            target[key] = obj.geometry
        return lanes, connectors

    @cached_property
    def _lane_tables(self) -> tuple[dict[str, Lane], dict[str, Lane]]:
        lane_baselines, connector_baselines = self._baselines()
        connector_objects = self.layer("lane_connectors")
        incoming: dict[str, list[str]] = {}
        outgoing: dict[str, list[str]] = {}
        for obj in connector_objects:
            exit_lane = _int_id(obj.properties.get("exit_lane_fid"))
            entry_lane = _int_id(obj.properties.get("entry_lane_fid"))
            if exit_lane is not None:
                outgoing.setdefault(exit_lane, []).append(obj.id)
            if entry_lane is not None:
                incoming.setdefault(entry_lane, []).append(obj.id)
        lanes: dict[str, Lane] = {}
        for obj in self.layer("lanes_polygons") if self.has_layer("lanes_polygons") else []:
            if obj.id not in lane_baselines:
                raise MapError(f"{self.path}: lane {obj.id} has no baseline path")
            props = obj.properties
            lanes[obj.id] = Lane(
                id=obj.id,
                polygon=obj.geometry,
                baseline=lane_baselines[obj.id],
                roadblock_id=_int_id(props.get("lane_group_fid")) or "",
                predecessor_ids=tuple(incoming.get(obj.id, ())),
                successor_ids=tuple(outgoing.get(obj.id, ())),
                speed_limit_mps=props.get("speed_limit_mps"),
                is_connector=False,
                lane_index=props.get("lane_index"),
            )
        polygons: dict[str, Polygon] = {}
        polygon_layer = "gen_lane_connectors_scaled_width_polygons"
        for obj in self.layer(polygon_layer) if self.has_layer(polygon_layer) else []:
            polygons[_int_id(obj.properties.get("lane_connector_fid")) or ""] = obj.geometry
        connectors: dict[str, Lane] = {}
        for obj in connector_objects:
            props = obj.properties
            if obj.id not in polygons or obj.id not in connector_baselines:
                raise MapError(f"{self.path}: lane connector {obj.id} lacks a polygon or baseline")
            stop_lines = str(props.get("traffic_light_stop_line_fids") or "").replace(" ", "")
            connectors[obj.id] = Lane(
                id=obj.id,
                polygon=polygons[obj.id],
                baseline=connector_baselines[obj.id],
                roadblock_id=_int_id(props.get("lane_group_connector_fid")) or "",
                predecessor_ids=tuple(i for i in [_int_id(props.get("exit_lane_fid"))] if i),
                successor_ids=tuple(i for i in [_int_id(props.get("entry_lane_fid"))] if i),
                speed_limit_mps=props.get("speed_limit_mps"),
                is_connector=True,
                stop_line_ids=tuple(s for s in stop_lines.split(",") if s),
            )
        return lanes, connectors

    def lanes(self) -> list[Lane]:
        return list(self._lane_tables[0].values())

    def lane_connectors(self) -> list[Lane]:
        return list(self._lane_tables[1].values())

    def lane_or_connector(self, lane_id: str) -> Lane:
        """A lane or lane connector by id (ids are disjoint across the two layers)."""
        lanes, connectors = self._lane_tables
        lane_id = str(lane_id)
        if lane_id in lanes:
            return lanes[lane_id]
        if lane_id in connectors:
            return connectors[lane_id]
        raise KeyError(f"{self.path}: no lane or lane connector {lane_id!r}")

    def route_lanes(self, roadblock_ids: Iterable[str]) -> list[Lane]:
        """Lanes and connectors whose roadblock (or roadblock connector) is on the route."""
        route = {str(r) for r in roadblock_ids}
        return [
            lane for lane in self.lanes() + self.lane_connectors() if lane.roadblock_id in route
        ]

    def red_light_polygons(
        self, traffic_lights: Iterable[tuple[Any, bool]], roadblock_ids: Iterable[str]
    ) -> dict[str, Polygon]:
        """Polygons of on-route lane connectors whose light is red (navsim's PDMObservation)."""
        route_connectors = {
            lane.id: lane.polygon for lane in self.route_lanes(roadblock_ids) if lane.is_connector
        }
        red = {
            str(int(cid)) if isinstance(cid, float) else str(cid)
            for cid, is_red in traffic_lights
            if is_red
        }
        return {cid: route_connectors[cid] for cid in sorted(red) if cid in route_connectors}

    @cached_property
    def _drivable_area(self) -> BaseGeometry:
        geoms = [
            obj.geometry
            for name in DRIVABLE_LAYERS
            if self.has_layer(name)
            for obj in self.layer(name)
        ]
        geoms += [lane.polygon for lane in self.lanes() + self.lane_connectors()]
        return shapely.union_all(geoms) if geoms else shapely.Polygon()

    def drivable_area(self) -> BaseGeometry:
        """Union of roadblocks, roadblock connectors, intersections, generic drivable areas,
        carparks and (as PDM's occupancy map stores the roadblocks' interior edges) the lane
        and lane-connector polygons. Cached."""
        return self._drivable_area


def _read_versions(maps_root: Path) -> dict[str, Any]:
    path = maps_root / MAPS_VERSION_FILE
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise MapError(f"{path}: map version file not found") from None
    except json.JSONDecodeError as exc:
        raise MapError(f"{path}: malformed JSON ({exc})") from exc


@cache
def _load_map_cached(maps_root: Path, location: str) -> NuPlanMap:
    versions = _read_versions(maps_root)
    if location not in versions or "version" not in versions[location]:
        raise MapError(
            f"{maps_root / MAPS_VERSION_FILE}: no version for location {location!r} "
            f"(known: {sorted(versions)})"
        )
    version = str(versions[location]["version"])
    return NuPlanMap(maps_root / location / version / "map.gpkg", location)


def load_map(maps_root: str | Path, location: str) -> NuPlanMap:
    """Open the map of ``location`` (a nuPlan name or a pickle short name); cached per process."""
    return _load_map_cached(Path(maps_root).resolve(), resolve_location(location))
