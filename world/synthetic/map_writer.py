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

import numpy as np
import pyogrio
import shapely
from pyogrio.raw import write

from artemis.world.synthetic.config import LOCATIONS, MAPS_JSON
from artemis.world.synthetic.roads import Network

FIXED_DATE = "2021-01-01T00:00:00.000Z"
TURN_TYPES = {"straight": 0, "left": 1, "right": 2}


def network_layers(nets: list[Network]) -> dict[str, tuple[str, list, dict[str, list]]]:
    """Layer name → (geometry type, geometries, columns incl. "__fid__")."""
    L: dict[str, tuple[str, list, dict[str, list]]] = {}

    def add(name: str, gtype: str, cols: tuple[str, ...]) -> tuple[list, dict[str, list]]:
        if name not in L:
            L[name] = (gtype, [], {"__fid__": [], **{c: [] for c in cols}})
        return L[name][1], L[name][2]

    schema = {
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
    for name, (gtype, cols) in schema.items():
        add(name, gtype, cols)
    for net in nets:
        for lane in sorted(net.lanes.values(), key=lambda la: la.id):
            g, c = L["baseline_paths"][1], L["baseline_paths"][2]
            g.append(shapely.LineString(lane.centerline))
            c["__fid__"].append(lane.baseline_id)
            c["path_type_fid"].append(0)
            if lane.kind == "lane":
                c["lane_fid"].append(float(lane.id))
                c["lane_connector_fid"].append(float("nan"))
                g, c = L["lanes_polygons"][1], L["lanes_polygons"][2]
                g.append(lane.polygon)
                for k, v in (
                    ("__fid__", lane.id),
                    ("lane_fid", lane.id),
                    ("lane_group_fid", lane.group),
                    ("lane_index", lane.index),
                    ("lane_type_fid", 0),
                    ("width", float(lane.width)),
                    ("speed_limit_mps", float(lane.speed_limit)),
                    ("left_boundary_fid", lane.left_boundary),
                    ("right_boundary_fid", lane.right_boundary),
                ):
                    c[k].append(v)
                continue
            c["lane_fid"].append(float("nan"))
            c["lane_connector_fid"].append(float(lane.id))
            pred, succ = net.lanes[lane.predecessors[0]], net.lanes[lane.successors[0]]
            node = net.nodes[lane.node]
            g, c = L["lane_connectors"][1], L["lane_connectors"][2]
            g.append(shapely.LineString(lane.centerline))
            row = {
                "__fid__": lane.id,
                "exit_lane_fid": pred.id,
                "entry_lane_fid": succ.id,
                "exit_lane_group_fid": pred.group,
                "entry_lane_group_fid": succ.group,
                "lane_group_connector_fid": lane.group,
                "speed_limit_mps": float(lane.speed_limit),
                "traffic_light_stop_line_fids": ",".join(str(s) for s in lane.stop_lines),
                "turn_type_fid": TURN_TYPES[lane.turn],
                "intersection_fid": node.intersection,
            }
            for k, v in row.items():
                c[k].append(v)
            g, c = (
                L["gen_lane_connectors_scaled_width_polygons"][1],
                L["gen_lane_connectors_scaled_width_polygons"][2],
            )
            g.append(lane.polygon)
            for k, v in (
                ("__fid__", lane.polygon_id),
                ("lane_connector_fid", lane.id),
                ("left_boundary_fid", lane.left_boundary),
                ("right_boundary_fid", lane.right_boundary),
            ):
                c[k].append(v)
        for bid, (line, kind) in sorted(net.boundaries.items()):
            g, c = L["boundaries"][1], L["boundaries"][2]
            g.append(shapely.LineString(line))
            c["__fid__"].append(bid)
            c["boundary_type_fid"].append(kind)
        for group in sorted(net.groups.values(), key=lambda gr: gr.id):
            if group.kind == "roadblock":
                g, c = L["lane_groups_polygons"][1], L["lane_groups_polygons"][2]
                g.append(group.polygon)
                c["__fid__"].append(group.id)
                c["from_edge_fid"].append(float("nan"))
                c["to_edge_fid"].append(float("nan"))
            else:
                g, c = L["lane_group_connectors"][1], L["lane_group_connectors"][2]
                g.append(group.polygon)
                for k, v in (
                    ("__fid__", group.id),
                    ("from_lane_group_fid", group.from_group),
                    ("to_lane_group_fid", group.to_group),
                    ("intersection_fid", net.nodes[group.start_node].intersection),
                ):
                    c[k].append(v)
        for node in sorted(net.nodes.values(), key=lambda n: n.id):
            if node.intersection is not None:
                g, c = L["intersections"][1], L["intersections"][2]
                g.append(net.intersections[node.intersection])
                for k, v in (
                    ("__fid__", node.intersection),
                    ("intersection_type_fid", 1 if node.signalized else 0),
                    ("is_signaled", int(node.signalized)),
                ):
                    c[k].append(v)
        for sl in sorted(net.stop_lines.values(), key=lambda x: x.id):
            g, c = L["stop_polygons"][1], L["stop_polygons"][2]
            g.append(sl.polygon)
            succ = sorted(net.lanes[sl.lane].successors)
            for k, v in (
                ("__fid__", sl.id),
                ("stop_polygon_type_fid", sl.kind),
                ("lane_fid", sl.lane),
                ("lane_connector_fid", succ[0] if succ else sl.lane),
            ):
                c[k].append(v)
        for name, items in (
            ("crosswalks", net.crosswalks),
            ("walkways", net.walkways),
            ("carpark_areas", net.carparks),
            ("road_segments", net.road_segments),
        ):
            g, c = L[name][1], L[name][2]
            for fid, poly in sorted(items.items()):
                g.append(poly)
                c["__fid__"].append(fid)
    return L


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
