"""Procedural road networks in nuPlan's map model: lanes, lane connectors, roadblocks, ...

A network is built from *roads* (a reference polyline between two nodes with lanes on each
side) joined at *nodes*. A road's forward lane group drives along the reference line with its
lanes on the right (lane_index 0 next to the centre line, as nuPlan's leftmost-is-0), the
backward group drives the reversed line. At every node with more than one road end, lane
connectors (cubic Hermite baselines) join the incoming to the outgoing lanes: the through pair
maps lane i to lane i (merging the surplus lanes into the last one), left turns leave from the
leftmost lane, right turns from the rightmost. Every such node is an intersection polygon (the
convex hull of its connectors), so every connector has an ``intersection_fid``.

Layouts: straight and curved roads, a merge (an on-ramp joining a multi-lane road whose lane
count may drop after the junction), T- and 4-way junctions (optionally signalised, two phases)
and roundabouts (a one-way counter-clockwise ring). Everything is a pure function of the
random generator it is given.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np
import shapely
from shapely.geometry import LineString, Polygon

from artemis.world.synthetic import polylines as geo
from artemis.world.synthetic.config import RoadConfig

# boundary_type_fid (py123d: 0 dashed white, 2 solid white, 3 unknown); 1 = our yellow centre line,
# 3 = connector edges (painted nowhere).
DASHED, CENTRE, SOLID, UNKNOWN = 0, 1, 2, 3
# stop_polygon_type_fid values (nuPlan StopLineType).
STOP_TRAFFIC_LIGHT, STOP_YIELD = 2, 4


@dataclass
class Lane:
    """A lane or a lane connector (``kind``), with its baseline in the driving direction."""

    id: int
    kind: str
    group: int
    index: int
    centerline: np.ndarray
    left: np.ndarray
    right: np.ndarray
    width: float
    speed_limit: float
    left_boundary: int
    right_boundary: int
    baseline_id: int
    polygon: Polygon
    predecessors: list[int] = field(default_factory=list)
    successors: list[int] = field(default_factory=list)
    node: int | None = None
    turn: str = "straight"
    stop_lines: list[int] = field(default_factory=list)
    phase: int | None = None
    polygon_id: int | None = None

    @property
    def length(self) -> float:
        return float(geo.arc_length(self.centerline)[-1])


@dataclass
class Group:
    """A roadblock (lane group) or a roadblock connector (``kind`` = "connector")."""

    id: int
    kind: str
    lanes: list[int]
    polygon: Polygon
    start_node: int
    end_node: int
    from_group: int | None = None
    to_group: int | None = None
    road: int | None = None
    reference: np.ndarray | None = None


@dataclass
class Node:
    """A junction of road ends; ``phases`` maps an incoming group to its signal phase."""

    id: int
    center: np.ndarray
    kind: str
    signalized: bool = False
    intersection: int | None = None
    phases: dict[int, int] = field(default_factory=dict)


@dataclass
class Road:
    id: int
    reference: np.ndarray
    forward: int | None
    backward: int | None
    n_forward: int
    n_backward: int
    width: float
    start_node: int
    end_node: int
    walkways: bool


@dataclass
class StopLine:
    id: int
    polygon: Polygon
    kind: int
    lane: int


@dataclass
class Network:
    """A whole tile: every object the map writer, the simulator and the renderer need."""

    layout: str
    origin: np.ndarray
    lanes: dict[int, Lane] = field(default_factory=dict)
    groups: dict[int, Group] = field(default_factory=dict)
    nodes: dict[int, Node] = field(default_factory=dict)
    roads: dict[int, Road] = field(default_factory=dict)
    boundaries: dict[int, tuple[np.ndarray, int]] = field(default_factory=dict)
    intersections: dict[int, Polygon] = field(default_factory=dict)
    stop_lines: dict[int, StopLine] = field(default_factory=dict)
    crosswalks: dict[int, Polygon] = field(default_factory=dict)
    walkways: dict[int, Polygon] = field(default_factory=dict)
    road_segments: dict[int, Polygon] = field(default_factory=dict)
    carparks: dict[int, Polygon] = field(default_factory=dict)
    kerbs: list[np.ndarray] = field(default_factory=list)
    markings: list[Polygon] = field(default_factory=list)
    crosswalk_paths: list[np.ndarray] = field(default_factory=list)
    walk_paths: list[np.ndarray] = field(default_factory=list)

    def successors(self, group_id: int) -> list[int]:
        """Groups reachable from ``group_id`` in one step (roadblock ↔ connector)."""
        g = self.groups[group_id]
        if g.kind == "connector":
            return [g.to_group] if g.to_group is not None else []
        return sorted(
            c.id for c in self.groups.values() if c.kind == "connector" and c.from_group == group_id
        )

    def drivable(self) -> shapely.Geometry:
        polys = [g.polygon for g in self.groups.values()] + list(self.intersections.values())
        polys += list(self.carparks.values()) + [lane.polygon for lane in self.lanes.values()]
        return shapely.union_all(polys)


class Ids:
    """Feature ids unique across every layer of one gpkg: ``base + counter``."""

    def __init__(self, base: int) -> None:
        self._next = base

    def __call__(self) -> int:
        self._next += 1
        return self._next


class NetworkBuilder:
    """Adds roads and nodes, then joins them with connectors and derived layers."""

    def __init__(
        self,
        layout: str,
        origin: np.ndarray,
        ids: Ids,
        config: RoadConfig,
        rng: np.random.Generator,
    ) -> None:
        self.net = Network(layout=layout, origin=np.asarray(origin, float))
        self.ids, self.config, self.rng = ids, config, rng

    def node(self, center: np.ndarray, kind: str, signalized: bool = False) -> int:
        nid = self.ids()
        self.net.nodes[nid] = Node(nid, np.asarray(center, float), kind, signalized)
        return nid

    def road(
        self,
        reference: np.ndarray,
        n_forward: int,
        n_backward: int,
        width: float,
        speed: float,
        start_node: int,
        end_node: int,
        walkways: bool = True,
    ) -> Road:
        """A road along ``reference`` (start_node → end_node) with lanes on both sides."""
        ref = geo.resample(np.asarray(reference, float), self.config.sample_step)
        rid = self.ids()
        two_way = bool(n_forward and n_backward)
        fwd = (
            self._group(ref, n_forward, width, speed, start_node, end_node, rid, two_way)
            if n_forward
            else None
        )
        bwd = (
            self._group(
                ref[::-1].copy(), n_backward, width, speed, end_node, start_node, rid, two_way
            )
            if n_backward
            else None
        )
        road = Road(
            rid, ref, fwd, bwd, n_forward, n_backward, width, start_node, end_node, walkways
        )
        self.net.roads[rid] = road
        left_edge, right_edge = (
            geo.offset(ref, n_backward * width),
            geo.offset(ref, -n_forward * width),
        )
        self.net.road_segments[self.ids()] = _polygon(geo.strip_polygon(left_edge, right_edge))
        if walkways:
            ww = float(self.rng.uniform(*self.config.walkway_width))
            for edge, sign in ((left_edge, 1.0), (right_edge, -1.0)):
                outer = geo.offset(edge, sign * ww)
                ring = (
                    geo.strip_polygon(outer, edge) if sign > 0 else geo.strip_polygon(edge, outer)
                )
                self.net.walkways[self.ids()] = _polygon(ring)
                self.net.kerbs.append(edge)
                self.net.walk_paths.append(geo.offset(edge, sign * ww / 2))
        return road

    def _group(
        self,
        ref: np.ndarray,
        n: int,
        width: float,
        speed: float,
        start: int,
        end: int,
        road: int,
        two_way: bool,
    ) -> int:
        gid = self.ids()
        edges = [geo.offset(ref, -k * width) for k in range(n + 1)]
        bids = []
        for k, line in enumerate(edges):
            bid = self.ids()
            kind = (CENTRE if k == 0 and two_way else SOLID) if k in (0, n) else DASHED
            self.net.boundaries[bid] = (line, kind)
            bids.append(bid)
        lane_ids = []
        for k in range(n):
            lid = self.ids()
            center = geo.offset(ref, -(k + 0.5) * width)
            poly = _polygon(geo.strip_polygon(edges[k], edges[k + 1]))
            lane = Lane(
                lid,
                "lane",
                gid,
                k,
                center,
                edges[k],
                edges[k + 1],
                width,
                speed,
                bids[k],
                bids[k + 1],
                self.ids(),
                poly,
            )
            self.net.lanes[lid] = lane
            lane_ids.append(lid)
        poly = _polygon(geo.strip_polygon(edges[0], edges[-1]))
        self.net.groups[gid] = Group(
            gid, "roadblock", lane_ids, poly, start, end, road=road, reference=ref
        )
        return gid

    def connect(self) -> Network:
        """Create the connectors, connector groups and intersections at every node."""
        for node in sorted(self.net.nodes.values(), key=lambda n: n.id):
            incoming = [g for g in self._roadblocks() if g.end_node == node.id]
            outgoing = [g for g in self._roadblocks() if g.start_node == node.id]
            if not incoming or not outgoing:
                continue
            polys: list[Polygon] = []
            ends: list[LineString] = []
            for gi in incoming:
                for go in outgoing:
                    if (
                        gi.road == go.road
                        or abs(_turn_angle(self.net, gi, go)) > self.config.max_turn
                    ):
                        continue
                    polys += self._connector_group(node, gi, go, incoming, outgoing)
                    ends += [self._end_edge(gi, -1), self._end_edge(go, 0)]
            if polys:
                iid = self.ids()
                node.intersection = iid
                hull = shapely.union_all(polys + ends).convex_hull
                self.net.intersections[iid] = _single(hull)
        return self.net

    def _end_edge(self, group: Group, end: int) -> LineString:
        """The edge across a roadblock's end (``end`` = -1) or start (0).

        The intersection polygon takes it in, so that it closes on the roadblock polygons: the
        connectors' flat caps alone are square to the first chord of a curved baseline, not to
        the lane end, which leaves slivers of non-drivable area a few centimetres wide where a
        box corner crossing the seam is off the drivable area.
        """
        left = self.net.lanes[group.lanes[0]].left[end]
        right = self.net.lanes[group.lanes[-1]].right[end]
        return LineString([left, right])

    def _roadblocks(self) -> list[Group]:
        return [g for g in self.net.groups.values() if g.kind == "roadblock"]

    def _connector_group(
        self, node: Node, gi: Group, go: Group, incoming: list[Group], outgoing: list[Group]
    ) -> list[Polygon]:
        angle = _turn_angle(self.net, gi, go)
        best_out = min(
            outgoing, key=lambda g: abs(_turn_angle(self.net, gi, g)) if g.road != gi.road else 9.0
        )
        best_in = min(
            incoming, key=lambda g: abs(_turn_angle(self.net, g, go)) if g.road != go.road else 9.0
        )
        through = abs(angle) < np.radians(35) and best_out.id == go.id and best_in.id == gi.id
        n_in, n_out = len(gi.lanes), len(go.lanes)
        if through:
            pairs = [(i, min(i, n_out - 1)) for i in range(n_in)]
            pairs += [(n_in - 1, j) for j in range(n_in, n_out)]
            turn = "straight"
        elif angle >= 0:
            pairs, turn = [(0, 0)], "left"
        else:
            pairs, turn = [(n_in - 1, n_out - 1)], "right"
        cid = self.ids()
        lane_ids, polys = [], []
        for i, j in pairs:
            a, b = self.net.lanes[gi.lanes[i]], self.net.lanes[go.lanes[j]]
            ha, hb = geo.headings(a.centerline)[-1], geo.headings(b.centerline)[0]
            base = geo.hermite(
                a.centerline[-1], ha, b.centerline[0], hb, self.config.connector_points
            )
            width = 0.5 * (a.width + b.width)
            poly = _single(LineString(base).buffer(width / 2, cap_style="flat"))
            left, right = geo.offset(base, width / 2), geo.offset(base, -width / 2)
            lb, rb = self.ids(), self.ids()
            self.net.boundaries[lb] = (left, UNKNOWN)
            self.net.boundaries[rb] = (right, UNKNOWN)
            lid = self.ids()
            speed = (
                min(a.speed_limit, b.speed_limit) if turn == "straight" else min(a.speed_limit, 8.0)
            )
            lane = Lane(
                lid,
                "connector",
                cid,
                0,
                base,
                left,
                right,
                width,
                speed,
                lb,
                rb,
                self.ids(),
                poly,
                [a.id],
                [b.id],
                node.id,
                turn,
            )
            lane.polygon_id = self.ids()
            self.net.lanes[lid] = lane
            a.successors.append(lid)
            b.predecessors.append(lid)
            lane_ids.append(lid)
            polys.append(poly)
        group_poly = _single(shapely.union_all([p.buffer(0.05) for p in polys]))
        self.net.groups[cid] = Group(
            cid, "connector", lane_ids, group_poly, node.id, node.id, gi.id, go.id
        )
        return polys


def _turn_angle(net: Network, gi: Group, go: Group) -> float:
    hi = geo.headings(net.groups[gi.id].reference)[-1]
    ho = geo.headings(net.groups[go.id].reference)[0]
    return float(geo.wrap(ho - hi))


def _polygon(ring: np.ndarray) -> Polygon:
    return _single(Polygon(ring))


def _single(geom: shapely.Geometry) -> Polygon:
    """A valid single Polygon (nuPlan readers use ``.exterior``): repair, else the hull."""
    if not geom.is_valid:
        geom = shapely.make_valid(geom)
    if isinstance(geom, Polygon):
        return geom
    polys = [g for g in getattr(geom, "geoms", []) if isinstance(g, Polygon)]
    if len(polys) == 1:
        return polys[0]
    return geom.convex_hull


# --------------------------------------------------------------------------- layouts


def _arm_radii(angles: list[float], half_widths: list[float], margin: float) -> list[float]:
    """Distance from the node centre where each arm starts, so arms do not overlap."""
    radii = []
    for k, (ak, wk) in enumerate(zip(angles, half_widths)):
        r = wk + margin
        for j, (aj, wj) in enumerate(zip(angles, half_widths)):
            if j != k:
                gap = abs(float(geo.wrap(ak - aj)))
                r = max(r, (wk + wj + margin) / (2 * np.sin(gap / 2)))
        radii.append(r)
    return radii


def _lanes(config: RoadConfig, rng: np.random.Generator, lo: int | None = None) -> int:
    return int(rng.integers(lo or config.lanes_per_direction[0], config.lanes_per_direction[1] + 1))


def _arm_reference(
    start: np.ndarray, angle: float, length: float, config: RoadConfig, rng: np.random.Generator
) -> np.ndarray:
    k = float(rng.uniform(-1, 1)) * config.max_curvature * 0.6
    return geo.clothoid_road(start, angle, length, [0.0, 0.0, k, k], config.sample_step)


def _junction(
    b: NetworkBuilder,
    angles: list[float],
    lanes: list[tuple[int, int]],
    signalized: bool,
    width: float,
    speed: float,
) -> NetworkBuilder:
    """Arms radiating from one node; ``lanes[k]`` = (outbound, inbound) lane counts."""
    config, rng = b.config, b.rng
    center = b.net.origin
    hw = [max(o, i) * width for o, i in lanes]
    radii = _arm_radii(angles, hw, config.junction_margin)
    nid = b.node(center, "junction", signalized)
    arms = []
    for angle, (n_out, n_in), r in zip(angles, lanes, radii):
        start = center + r * np.array([np.cos(angle), np.sin(angle)])
        ref = _arm_reference(start, angle, float(rng.uniform(*config.arm_length)), config, rng)
        terminal = b.node(ref[-1], "terminal")
        arms.append(b.road(ref, n_out, n_in, width, speed, nid, terminal))
    b.connect()
    node = b.net.nodes[nid]
    for k, road in enumerate(arms):
        _crossing(b, road, signalized, phase=k % 2)
    if signalized:
        for k, road in enumerate(arms):
            if road.backward is not None:
                node.phases[road.backward] = k % 2
        for lane in b.net.lanes.values():
            if lane.kind == "connector" and lane.node == nid:
                lane.phase = node.phases.get(b.net.groups[lane.group].from_group)
    return b


def _crossing(b: NetworkBuilder, road: Road, signalized: bool, phase: int) -> None:
    """Crosswalk near the arm start, stop lines before it on the inbound lanes."""
    config = b.config
    ref = road.reference
    s = geo.arc_length(ref)
    s0, s1 = 1.0, 1.0 + config.crosswalk_width
    if s[-1] < s1 + 10:
        return
    left, right = road.n_backward * road.width, -road.n_forward * road.width
    seg = geo.interpolate(ref, s, np.linspace(s0, s1, 4))
    cw = _polygon(geo.strip_polygon(geo.offset(seg, left), geo.offset(seg, right)))
    b.net.crosswalks[b.ids()] = cw
    mid = geo.interpolate(ref, s, np.array([(s0 + s1) / 2 - 0.01, (s0 + s1) / 2 + 0.01]))
    walk_left = geo.offset(mid, left + 1.0)[0]
    walk_right = geo.offset(mid, right - 1.0)[0]
    b.net.crosswalk_paths.append(np.stack([walk_left, walk_right]))
    n_stripes = int((left - right) / 1.0)
    for k in range(n_stripes):
        o0 = right + (k + 0.25) * (left - right) / n_stripes
        o1 = right + (k + 0.75) * (left - right) / n_stripes
        b.net.markings.append(_polygon(geo.strip_polygon(geo.offset(seg, o1), geo.offset(seg, o0))))
    if road.backward is None:
        return
    group = b.net.groups[road.backward]
    for lid in group.lanes:
        lane = b.net.lanes[lid]
        ls = geo.arc_length(lane.centerline)
        at = ls[-1] - s1 - 0.5
        pts = geo.interpolate(lane.centerline, ls, np.array([at - config.stop_line_depth, at]))
        poly = _polygon(
            geo.strip_polygon(geo.offset(pts, lane.width / 2), geo.offset(pts, -lane.width / 2))
        )
        sid = b.ids()
        b.net.stop_lines[sid] = StopLine(
            sid, poly, STOP_TRAFFIC_LIGHT if signalized else STOP_YIELD, lid
        )
        b.net.markings.append(poly)
        for cid in lane.successors:
            b.net.lanes[cid].stop_lines.append(sid)


def layout_straight(b: NetworkBuilder, curved: bool) -> NetworkBuilder:
    config, rng = b.config, b.rng
    length = 2 * float(rng.uniform(*config.arm_length))
    heading = float(rng.uniform(-np.pi, np.pi))
    k = config.max_curvature if curved else 0.0
    knots = [float(v) for v in rng.uniform(-k, k, size=4)] if curved else [0.0, 0.0]
    start = b.net.origin - 0.5 * length * np.array([np.cos(heading), np.sin(heading)])
    ref = geo.clothoid_road(start, heading, length, knots, config.sample_step)
    ref = ref - (ref[len(ref) // 2] - b.net.origin)
    a, c = b.node(ref[0], "terminal"), b.node(ref[-1], "terminal")
    width = float(rng.uniform(*config.lane_width))
    b.road(
        ref,
        _lanes(config, rng),
        _lanes(config, rng),
        width,
        float(rng.choice(config.speed_limits)),
        a,
        c,
    )
    return b


def layout_merge(b: NetworkBuilder) -> NetworkBuilder:
    """A main road through a node with an on-ramp from the right; lanes may drop after it."""
    config, rng = b.config, b.rng
    width = float(rng.uniform(*config.lane_width))
    speed = float(rng.choice(config.speed_limits))
    heading = float(rng.uniform(-np.pi, np.pi))
    n_main = _lanes(config, rng, lo=2)
    n_after = n_main - int(rng.integers(0, 2))
    ramp = heading + np.pi + np.radians(float(rng.uniform(35, 45)))
    angles = [heading + np.pi, heading, ramp]
    lanes = [(n_main, n_main), (n_after, n_main), (0, 1)]
    center = b.net.origin
    hw = [max(o, i) * width for o, i in lanes]
    radii = _arm_radii(angles, hw, config.junction_margin)
    nid = b.node(center, "junction")
    arms = []
    for angle, (n_out, n_in), r in zip(angles, lanes, radii):
        start = center + r * np.array([np.cos(angle), np.sin(angle)])
        length = float(rng.uniform(*config.arm_length))
        ref = geo.clothoid_road(start, angle, length, [0.0, 0.0], config.sample_step)
        terminal = b.node(ref[-1], "terminal")
        arms.append(b.road(ref, n_out, n_in, width, speed, nid, terminal))
    b.connect()
    return b


def layout_roundabout(b: NetworkBuilder) -> NetworkBuilder:
    config, rng = b.config, b.rng
    width = float(rng.uniform(*config.lane_width))
    speed = float(rng.choice(config.speed_limits))
    n_arms = int(rng.integers(3, 5))
    base = float(rng.uniform(-np.pi, np.pi))
    angles = [base + k * 2 * np.pi / n_arms + float(rng.uniform(-0.2, 0.2)) for k in range(n_arms)]
    radius = float(rng.uniform(*config.roundabout_radius))
    spacing = min(float(geo.wrap(angles[(k + 1) % n_arms] - angles[k])) % (2 * np.pi)
                  for k in range(n_arms))  # fmt: skip
    gap = min(np.radians(config.roundabout_gap_deg), 0.5 * spacing - np.radians(5.0))
    center = b.net.origin
    ring_nodes = [
        b.node(center + radius * np.array([np.cos(a), np.sin(a)]), "junction") for a in angles
    ]
    ring_width = width * config.roundabout_lane_factor
    for k in range(n_arms):
        a0, a1 = angles[k] + gap, angles[(k + 1) % n_arms] - gap
        a1 = a1 + 2 * np.pi if a1 < a0 else a1
        ref = geo.arc(center, radius, a0, a1, config.sample_step)
        b.road(
            ref,
            1,
            0,
            ring_width,
            min(speed, 9.0),
            ring_nodes[k],
            ring_nodes[(k + 1) % n_arms],
            walkways=False,
        )
    for k, angle in enumerate(angles):
        start = center + (radius + ring_width + config.junction_margin + 6.0) * np.array(
            [np.cos(angle), np.sin(angle)]
        )
        length = float(rng.uniform(*config.arm_length))
        ref = _arm_reference(start, angle, length, config, rng)
        terminal = b.node(ref[-1], "terminal")
        b.road(ref, 1, 1, width, speed, ring_nodes[k], terminal)
    b.connect()
    for road in list(b.net.roads.values()):
        if road.walkways:
            _crossing(b, road, False, 0)
    return b


def build_network(
    layout: str, origin: np.ndarray, base_id: int, config: RoadConfig, rng: np.random.Generator
) -> Network:
    """One tile's network of the given layout, centred at ``origin`` (global metres)."""
    b = NetworkBuilder(layout, origin, Ids(base_id), config, rng)
    width = float(rng.uniform(*config.lane_width))
    speed = float(rng.choice(config.speed_limits))
    signal = bool(rng.random() < config.signalized_share)
    jitter = [float(v) for v in rng.uniform(-0.15, 0.15, size=4)]
    base = float(rng.uniform(-np.pi, np.pi))
    if layout in ("straight", "curve"):
        layout_straight(b, curved=layout == "curve")
    elif layout == "merge":
        layout_merge(b)
    elif layout == "t_junction":
        angles = [base + k * np.pi / 2 + jitter[k] for k in range(3)]
        main = _lanes(config, rng)
        lanes = [(main, main), (_lanes(config, rng), _lanes(config, rng)), (main, main)]
        _junction(b, angles, lanes, signal, width, speed)
    elif layout == "cross":
        angles = [base + k * np.pi / 2 + jitter[k] for k in range(4)]
        lanes = [(_lanes(config, rng), _lanes(config, rng)) for _ in range(4)]
        _junction(b, angles, lanes, signal, width, speed)
    elif layout == "roundabout":
        layout_roundabout(b)
    else:
        raise ValueError(f"unknown layout {layout!r}; expected one of {sorted(config.layouts)}")
    carpark_polygons(b.net, rng, config.carpark_share, b.ids)
    return b.net


def carpark_polygons(net: Network, rng: np.random.Generator, share: float, ids: Ids) -> None:
    """Add car parks behind the walkway of some roads (kept clear of every other map area)."""
    if rng.random() >= share or not net.walk_paths:
        return
    blocked = shapely.union_all(
        list(net.road_segments.values())
        + list(net.walkways.values())
        + list(net.intersections.values())
    ).buffer(1.0)
    for _ in range(4):
        k = int(rng.integers(len(net.walk_paths)))
        path, kerb = net.walk_paths[k], net.kerbs[k]
        s_tab = geo.arc_length(path)
        if s_tab[-1] < 80:
            continue
        s0 = float(rng.uniform(30, s_tab[-1] - 50))
        seg = geo.interpolate(path, s_tab, np.linspace(s0, s0 + float(rng.uniform(30, 45)), 8))
        d, r = kerb[1] - kerb[0], path[0] - kerb[0]
        side = 1.0 if d[0] * r[1] - d[1] * r[0] > 0 else -1.0
        inner = geo.offset(seg, side * 3.0)
        outer = geo.offset(seg, side * (3.0 + float(rng.uniform(12, 20))))
        poly = Polygon(
            geo.strip_polygon(inner, outer) if side > 0 else geo.strip_polygon(outer, inner)
        )
        if poly.is_valid and not poly.intersects(blocked):
            net.carparks[ids()] = poly
            return


def route_groups(net: Network, start: int, goal: int) -> list[int]:
    """Shortest roadblock/connector sequence from group ``start`` to ``goal`` (BFS)."""
    prev: dict[int, int | None] = {start: None}
    queue = deque([start])
    while queue:
        g = queue.popleft()
        if g == goal:
            break
        for nxt in net.successors(g):
            if nxt not in prev:
                prev[nxt] = g
                queue.append(nxt)
    if goal not in prev:
        raise ValueError(f"no route from group {start} to {goal} in the {net.layout} network")
    path, cur = [], goal
    while cur is not None:
        path.append(cur)
        cur = prev[cur]
    return path[::-1]
