"""nuPlan ``map.gpkg`` writer (pyogrio) with the layers, columns and CRS nuplan-devkit's map API reads.

Every location gets a gpkg (the devkit opens all four) with every vector layer the devkit
reads, stored directly in the location's UTM EPSG (``to_crs`` is then a no-op), a ``meta``
table with ``projectedCoordSystem``, explicit feature ids unique across layers, ``lane_fid ==
fid``, one baseline per lane and connector, one polygon per connector, integer references
without NULLs and ``""`` for empty ``traffic_light_stop_line_fids``. Bytes are deterministic:
GDAL's ``last_change`` timestamp is pinned with ``OGR_CURRENT_DATE``.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np
import pyogrio
import shapely
from pyogrio.raw import write

from artemis.world.synthetic.config import LOCATIONS, MAPS_JSON
from artemis.world.synthetic.roads import Lane, Network

FIXED_DATE = "2021-01-01T00:00:00.000Z"
TURN_TYPES = {"straight": 0, "left": 1, "right": 2}


Layer = tuple[str, list, dict[str, list]]
NAN = float("nan")
# Layer name → (geometry type, columns besides the feature id), in the order they are written.
SCHEMA: dict[str, tuple[str, tuple[str, ...]]] = {
    "lanes_polygons": (
        "Polygon",
        (
            "lane_fid",
            "lane_group_fid",
            "lane_index",
            "lane_type_fid",
            "width",
            "speed_limit_mps",
            "left_boundary_fid",
            "right_boundary_fid",
        ),
    ),
    "baseline_paths": ("LineString", ("lane_fid", "path_type_fid", "lane_connector_fid")),
    "lane_connectors": (
        "LineString",
        (
            "exit_lane_fid",
            "entry_lane_fid",
            "exit_lane_group_fid",
            "entry_lane_group_fid",
            "lane_group_connector_fid",
            "speed_limit_mps",
            "traffic_light_stop_line_fids",
            "turn_type_fid",
            "intersection_fid",
        ),
    ),
    "gen_lane_connectors_scaled_width_polygons": (
        "Polygon",
        ("lane_connector_fid", "left_boundary_fid", "right_boundary_fid"),
    ),
    "boundaries": ("LineString", ("boundary_type_fid",)),
    "lane_groups_polygons": ("Polygon", ("from_edge_fid", "to_edge_fid")),
    "lane_group_connectors": (
        "Polygon",
        ("from_lane_group_fid", "to_lane_group_fid", "intersection_fid"),
    ),
    "intersections": ("Polygon", ("intersection_type_fid", "is_signaled")),
    "stop_polygons": ("Polygon", ("stop_polygon_type_fid", "lane_fid", "lane_connector_fid")),
    "crosswalks": ("Polygon", ()),
    "walkways": ("Polygon", ()),
    "carpark_areas": ("Polygon", ()),
    "generic_drivable_areas": ("Polygon", ()),
    "road_segments": ("Polygon", ()),
}


class _Layers:
    """The layers being filled: a row appends a geometry, its feature id and every column."""

    def __init__(self) -> None:
        self.tables: dict[str, Layer] = {
            name: (gtype, [], {"__fid__": [], **{c: [] for c in cols}})
            for name, (gtype, cols) in SCHEMA.items()
        }

    def add(self, name: str, geometry: Any, fid: int, **values: Any) -> None:
        _, geometries, columns = self.tables[name]
        if values.keys() != set(SCHEMA[name][1]):
            raise ValueError(f"{name}: a row needs {SCHEMA[name][1]}, got {tuple(values)}")
        geometries.append(geometry)
        columns["__fid__"].append(fid)
        for column, value in values.items():
            columns[column].append(value)


def network_layers(nets: list[Network]) -> dict[str, Layer]:
    """Layer name → (geometry type, geometries, columns incl. "__fid__")."""
    layers = _Layers()
    for net in nets:
        _add_lanes(layers, net)
        _add_boundaries(layers, net)
        _add_lane_groups(layers, net)
        _add_intersections(layers, net)
        _add_stop_lines(layers, net)
        _add_areas(layers, net)
    return layers.tables


def _add_lanes(layers: _Layers, net: Network) -> None:
    """Every lane and connector: its baseline path and its polygon; connectors also get their
    lane_connectors row."""
    for lane in sorted(net.lanes.values(), key=lambda la: la.id):
        is_lane = lane.kind == "lane"
        layers.add(
            "baseline_paths",
            shapely.LineString(lane.centerline),
            lane.baseline_id,
            lane_fid=float(lane.id) if is_lane else NAN,
            path_type_fid=0,
            lane_connector_fid=NAN if is_lane else float(lane.id),
        )
        if is_lane:
            layers.add(
                "lanes_polygons",
                lane.polygon,
                lane.id,
                lane_fid=lane.id,
                lane_group_fid=lane.group,
                lane_index=lane.index,
                lane_type_fid=0,
                width=float(lane.width),
                speed_limit_mps=float(lane.speed_limit),
                left_boundary_fid=lane.left_boundary,
                right_boundary_fid=lane.right_boundary,
            )
        else:
            _add_connector(layers, net, lane)


def _add_connector(layers: _Layers, net: Network, lane: Lane) -> None:
    pred, succ = net.lanes[lane.predecessors[0]], net.lanes[lane.successors[0]]
    layers.add(
        "lane_connectors",
        shapely.LineString(lane.centerline),
        lane.id,
        exit_lane_fid=pred.id,
        entry_lane_fid=succ.id,
        exit_lane_group_fid=pred.group,
        entry_lane_group_fid=succ.group,
        lane_group_connector_fid=lane.group,
        speed_limit_mps=float(lane.speed_limit),
        traffic_light_stop_line_fids=",".join(str(s) for s in lane.stop_lines),
        turn_type_fid=TURN_TYPES[lane.turn],
        intersection_fid=net.nodes[lane.node].intersection,
    )
    layers.add(
        "gen_lane_connectors_scaled_width_polygons",
        lane.polygon,
        lane.polygon_id,
        lane_connector_fid=lane.id,
        left_boundary_fid=lane.left_boundary,
        right_boundary_fid=lane.right_boundary,
    )


def _add_boundaries(layers: _Layers, net: Network) -> None:
    for bid, (line, kind) in sorted(net.boundaries.items()):
        layers.add("boundaries", shapely.LineString(line), bid, boundary_type_fid=kind)


def _add_lane_groups(layers: _Layers, net: Network) -> None:
    """Roadblocks (lane_groups_polygons) and the roadblock connectors between them."""
    for group in sorted(net.groups.values(), key=lambda gr: gr.id):
        if group.kind == "roadblock":
            layers.add(
                "lane_groups_polygons", group.polygon, group.id, from_edge_fid=NAN, to_edge_fid=NAN
            )
        else:
            layers.add(
                "lane_group_connectors",
                group.polygon,
                group.id,
                from_lane_group_fid=group.from_group,
                to_lane_group_fid=group.to_group,
                intersection_fid=net.nodes[group.start_node].intersection,
            )


def _add_intersections(layers: _Layers, net: Network) -> None:
    for node in sorted(net.nodes.values(), key=lambda n: n.id):
        if node.intersection is not None:
            layers.add(
                "intersections",
                net.intersections[node.intersection],
                node.intersection,
                intersection_type_fid=1 if node.signalized else 0,
                is_signaled=int(node.signalized),
            )


def _add_stop_lines(layers: _Layers, net: Network) -> None:
    for sl in sorted(net.stop_lines.values(), key=lambda x: x.id):
        succ = sorted(net.lanes[sl.lane].successors)
        layers.add(
            "stop_polygons",
            sl.polygon,
            sl.id,
            stop_polygon_type_fid=sl.kind,
            lane_fid=sl.lane,
            lane_connector_fid=succ[0] if succ else sl.lane,
        )


def _add_areas(layers: _Layers, net: Network) -> None:
    """The polygon-only layers: crosswalks, walkways, car parks and road segments."""
    for name, items in (
        ("crosswalks", net.crosswalks),
        ("walkways", net.walkways),
        ("carpark_areas", net.carparks),
        ("road_segments", net.road_segments),
    ):
        for fid, poly in sorted(items.items()):
            layers.add(name, poly, fid)


def write_gpkg(path: Path, nets: list[Network], epsg: int, version: str) -> None:
    """Write one location's map.gpkg atomically (temp file, then rename)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name("map.partial.gpkg")
    if tmp.exists():
        tmp.unlink()
    pyogrio.set_gdal_config_options({"OGR_CURRENT_DATE": FIXED_DATE})
    for name, (gtype, geoms, cols) in network_layers(nets).items():
        fids = cols.pop("__fid__")
        wkb = (
            np.array(shapely.to_wkb(np.array(geoms, dtype=object)), dtype=object)
            if geoms
            else np.array([], dtype=object)
        )
        fields = ["fid", *cols]
        values = [np.asarray(fids, dtype=np.int64), *(_typed(name, k, v) for k, v in cols.items())]
        write(
            str(tmp),
            wkb,
            values,
            fields=fields,
            layer=name,
            driver="GPKG",
            geometry_type=gtype,
            crs=f"EPSG:{epsg}",
            append=tmp.exists(),
        )
    meta = [
        np.array(["projectedCoordSystem", "geographicCoordSystem", "version"], dtype=object),
        np.array([f"EPSG:{epsg}", "EPSG:4326", version], dtype=object),
    ]
    write(str(tmp), None, meta, fields=["key", "value"], layer="meta", driver="GPKG", append=True)
    os.replace(tmp, path)


FLOAT_COLUMNS = {"width", "speed_limit_mps", "from_edge_fid", "to_edge_fid"}
TEXT_COLUMNS = {"traffic_light_stop_line_fids"}


def _typed(layer: str, name: str, values: list) -> np.ndarray:
    if name in TEXT_COLUMNS:
        return np.array(values, dtype=object)
    if name in FLOAT_COLUMNS or (
        layer == "baseline_paths" and name in ("lane_fid", "lane_connector_fid")
    ):
        return np.array(values, dtype=np.float64)
    return np.array(values, dtype=np.int64)


def write_maps(maps_root: Path, nets_by_location: dict[str, list[Network]]) -> None:
    """All four locations' gpkgs plus ``nuplan-maps-v1.0.json`` (raster layers: none)."""
    unknown = set(nets_by_location) - set(LOCATIONS)
    if unknown:
        raise ValueError(f"unknown map location(s) {sorted(unknown)}; expected {sorted(LOCATIONS)}")
    maps_root.mkdir(parents=True, exist_ok=True)
    for loc, info in LOCATIONS.items():
        write_gpkg(
            maps_root / loc / info["version"] / "map.gpkg",
            nets_by_location.get(loc, []),
            info["epsg"],
            info["version"],
        )
    doc = {loc: {"version": info["version"], "layers": {}} for loc, info in LOCATIONS.items()}
    (maps_root / MAPS_JSON).write_text(json.dumps(doc, indent=2, sort_keys=True) + "\n")
