"""Other road users: IDM lane-following vehicles, parked cars, pedestrians, static objects.

Every vehicle (the ego included, see ``ego.py``) is a :class:`Follower` on a polyline path
made of lane and connector centrelines. Longitudinal control is IDM against the most
restrictive of: objects whose centre projects onto the path ahead within half the widths plus
a margin (vehicles, pedestrians), red/amber stop lines, yield points and the path end.
Yielding at a junction: a vehicle stops at the stop line (or the connector entry) while a
vehicle on a conflicting connector (same junction, overlapping polygons, other predecessor)
has not cleared the overlap, and for vehicles due there within ``conflict_horizon_s`` by the
priority rule of ``simulate._due_first``.
Traffic lights: two phases per signalised junction cycling green → amber → all-red.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import shapely
from shapely.geometry import Polygon

from artemis.world.synthetic import polylines as geo
from artemis.world.synthetic.config import TrafficConfig
from artemis.world.synthetic.roads import Lane, Network

WINDOW_STRIDE = 3  # project onto every 3rd path vertex (3 m): error < 1 cm at R > 90 m
VEHICLE_SIZES = (
    (4.5, 1.9, 1.55),
    (4.9, 2.0, 1.8),
    (5.4, 2.1, 2.0),
    (4.1, 1.8, 1.5),
    (8.0, 2.5, 3.0),
)


@dataclass
class Follower:
    """A vehicle moving along a path; ``lane_at`` gives the lane id at each path vertex."""

    index: int
    path: np.ndarray
    lane_at: np.ndarray
    length: float
    width: float
    height: float
    desired_factor: float
    s: float = 0.0
    v: float = 0.0
    a: float = 0.0
    name: str = "vehicle"
    alive: bool = True
    rear_offset: float = 0.0
    s_table: np.ndarray = field(init=False)
    speed_cap: np.ndarray = field(init=False)
    heading_at: np.ndarray = field(init=False)
    kappa_at: np.ndarray = field(init=False)
    color: tuple[int, int, int] = (180, 180, 180)

    def __post_init__(self) -> None:
        self.s_table = geo.arc_length(self.path)
        self.heading_at = np.unwrap(geo.headings(self.path))
        self.kappa_at = geo.curvature(self.path)

    def rear_pose(self) -> tuple[float, float, float]:
        """Pose of the pivot point ``rear_offset`` behind the box centre, on the path."""
        s = self.s - self.rear_offset
        x, y = geo.interpolate(self.path, self.s_table, s)
        h = float(np.interp(s, self.s_table, self.heading_at))
        return float(x), float(y), float(geo.wrap(h))

    def pose(self) -> tuple[float, float, float]:
        """Box centre and heading; ``s`` is the centre's arc length along the path.

        With ``rear_offset`` = 0 the centre runs on the path (traffic); otherwise the rear axle
        does and the centre lies ``rear_offset`` ahead along the heading, as a kinematic
        bicycle moves (so the scorer's LQR/bicycle tracker can follow the logged poses).
        """
        x, y, h = self.rear_pose()
        d = self.rear_offset
        return x + d * float(np.cos(h)), y + d * float(np.sin(h)), h

    def kappa(self) -> float:
        return float(np.interp(self.s - self.rear_offset, self.s_table, self.kappa_at))

    def lane_index(self, s: float) -> int:
        return int(self.lane_at[min(np.searchsorted(self.s_table, s), len(self.lane_at) - 1)])

    def connector_entries(
        self, net: Network, setbacks: dict[int, float]
    ) -> list[tuple[float, int, float]]:
        """(arc length, connector id, stop arc length) where each connector on the path starts.

        The stop arc length is where the connector's stop line begins on the approach
        (``setbacks``, see :func:`stop_setbacks`), the entry itself without a stop line.
        """
        out = []
        prev = None
        for i, lid in enumerate(self.lane_at):
            lid = int(lid)
            if lid != prev and net.lanes[lid].kind == "connector":
                s_entry = float(self.s_table[i])
                out.append((s_entry, lid, s_entry - setbacks.get(lid, 0.0)))
            prev = lid
        return out


def stop_setbacks(net: Network) -> dict[int, float]:
    """Per connector with a stop line: distance from the stop line's near edge to its entry."""
    out: dict[int, float] = {}
    for lane in net.lanes.values():
        if lane.kind != "connector" or not lane.stop_lines:
            continue
        pred = net.lanes[lane.predecessors[0]]
        s_tab = geo.arc_length(pred.centerline)
        pts = np.concatenate(
            [np.asarray(net.stop_lines[sid].polygon.exterior.coords) for sid in lane.stop_lines]
        )
        s, _ = geo.project(pred.centerline, s_tab, pts)
        out[lane.id] = max(float(s_tab[-1] - s.min()), 0.0)
    return out


@dataclass
class Pedestrian:
    path: np.ndarray
    speed: float
    start_s: float
    crossing: bool
    start_time: float
    s: float = 0.0
    v: float = 0.0
    s_table: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        self.s_table = geo.arc_length(self.path)
        self.s = self.start_s

    def pose(self) -> tuple[float, float, float]:
        x, y = geo.interpolate(self.path, self.s_table, self.s)
        i = min(int(np.searchsorted(self.s_table, self.s)), len(self.path) - 1)
        d = self.path[max(i, 1)] - self.path[max(i, 1) - 1]
        return float(x), float(y), float(np.arctan2(d[1], d[0]))


@dataclass
class StaticObject:
    name: str
    x: float
    y: float
    yaw: float
    length: float
    width: float
    height: float
    color: tuple[int, int, int]


def lane_path(
    net: Network, lane_ids: list[int], rng: np.random.Generator, max_length: float
) -> list[int]:
    """Extend a lane sequence by random successors until ``max_length`` or a dead end."""
    lanes = list(lane_ids)
    total = sum(net.lanes[lid].length for lid in lanes)
    while total < max_length and net.lanes[lanes[-1]].successors:
        succ = sorted(net.lanes[lanes[-1]].successors)
        lanes.append(int(succ[int(rng.integers(len(succ)))]))
        total += net.lanes[lanes[-1]].length
    return lanes


def polyline_of(net: Network, lane_ids: list[int]) -> tuple[np.ndarray, np.ndarray]:
    """Concatenated centrelines and the lane id of every vertex."""
    pts, ids = [], []
    for k, lid in enumerate(lane_ids):
        c = net.lanes[lid].centerline
        c = c if k == 0 else c[1:]
        pts.append(c)
        ids.append(np.full(len(c), lid))
    return np.concatenate(pts), np.concatenate(ids)


def conflict_sets(net: Network) -> dict[int, dict[int, float]]:
    """Per connector: the conflicting connectors (same junction, overlapping polygons, other
    predecessor), each with the arc length along *it* past which its traffic is clear of the
    overlap. A vehicle waits while a vehicle on a conflicting connector has its rear short of
    that arc length (the conflict zone), not while the whole connector is occupied.
    """
    conns = [lane for lane in net.lanes.values() if lane.kind == "connector"]
    out: dict[int, dict[int, float]] = {c.id: {} for c in conns}
    for i, a in enumerate(conns):
        for b in conns[i + 1 :]:
            if a.node != b.node or a.predecessors == b.predecessors:
                continue
            overlap = a.polygon.intersection(b.polygon)
            if overlap.area > 0.5:
                out[a.id][b.id] = _exit_arc(b, overlap)
                out[b.id][a.id] = _exit_arc(a, overlap)
    return out


def _exit_arc(lane: Lane, overlap: Polygon) -> float:
    """Largest arc length along ``lane``'s centreline of the ``overlap`` polygon's vertices."""
    pts = np.asarray(shapely.get_coordinates(overlap.convex_hull))
    s, _ = geo.project(lane.centerline, geo.arc_length(lane.centerline), pts)
    return float(s.max())


class Signals:
    """Two-phase fixed-time plans, one per signalised node, with a random offset."""

    def __init__(self, net: Network, config: TrafficConfig, rng: np.random.Generator) -> None:
        self.plans: dict[int, tuple[float, float]] = {}
        self.config = config
        for node in sorted(net.nodes.values(), key=lambda n: n.id):
            if node.signalized:
                green = float(rng.uniform(*config.green_s))
                cycle = 2 * (green + config.amber_s + config.all_red_s)
                self.plans[node.id] = (green, float(rng.uniform(0, cycle)))
        self.connectors = sorted(
            lane.id
            for lane in net.lanes.values()
            if lane.kind == "connector" and lane.phase is not None
        )
        self.net = net

    def align(self, connector: int, green_start: float) -> None:
        """Shift the plan of ``connector``'s node so that its phase turns green at ``green_start``."""
        lane = self.net.lanes[connector]
        if lane.phase is None or lane.node not in self.plans:
            return
        green, _ = self.plans[lane.node]
        half = green + self.config.amber_s + self.config.all_red_s
        self.plans[lane.node] = (green, float((lane.phase * half - green_start) % (2 * half)))

    def ensure_green(self, connector: int, seconds: float) -> None:
        """Lengthen the green of ``connector``'s node (both phases) to at least ``seconds``."""
        lane = self.net.lanes[connector]
        if lane.node in self.plans:
            green, off = self.plans[lane.node]
            self.plans[lane.node] = (max(green, seconds), off)

    def green_s(self, connector: int) -> float:
        lane = self.net.lanes[connector]
        return self.plans[lane.node][0] if lane.node in self.plans else np.inf

    def time_to_red(self, connector: int, t: float) -> float:
        """Seconds from ``t`` until ``connector``'s light next turns red (inf when unsignalised)."""
        lane = self.net.lanes[connector]
        if lane.phase is None or lane.node not in self.plans:
            return np.inf
        green, off = self.plans[lane.node]
        half = green + self.config.amber_s + self.config.all_red_s
        u = ((t + off) - lane.phase * half) % (2 * half)
        return float((green + self.config.amber_s - u) % (2 * half))

    def state(self, connector: int, t: float) -> str:
        """'green', 'amber' or 'red' for a connector ('green' when unsignalised)."""
        lane = self.net.lanes[connector]
        if lane.phase is None or lane.node not in self.plans:
            return "green"
        green, off = self.plans[lane.node]
        half = green + self.config.amber_s + self.config.all_red_s
        u = (t + off) % (2 * half) - lane.phase * half
        if 0 <= u < green:
            return "green"
        if green <= u < green + self.config.amber_s:
            return "amber"
        return "red"

    def lights(self, t: float) -> list[tuple[int, bool]]:
        """The pickle's ``traffic_lights``: (lane_connector_id, is_red); amber is not red."""
        return [(cid, self.state(cid, t) == "red") for cid in self.connectors]


def spawn_traffic(
    net: Network,
    config: TrafficConfig,
    rng: np.random.Generator,
    first_index: int,
    avoid: np.ndarray,
    route: np.ndarray,
    path_length: float,
) -> list[Follower]:
    """Vehicles on every lane at a random density, at least 12 m apart, near the ego route."""
    vehicles: list[Follower] = []
    for lane in sorted(net.lanes.values(), key=lambda la: la.id):
        if lane.kind != "lane":
            continue
        density = float(rng.uniform(*config.vehicles_per_100m_lane)) / 100.0
        n = int(rng.poisson(density * lane.length))
        spots = np.sort(rng.uniform(8.0, max(lane.length - 8.0, 8.5), size=n))
        last = -np.inf
        for s in spots:
            if s - last < 12.0:
                continue
            p = geo.interpolate(lane.centerline, geo.arc_length(lane.centerline), s)
            if len(avoid) and np.min(np.linalg.norm(avoid - p, axis=1)) < 15.0:
                continue
            if np.min(np.linalg.norm(route[::5] - p, axis=1)) > config.spawn_radius_m:
                continue
            last = s
            lanes = lane_path(net, [lane.id], rng, path_length + s)
            path, ids = polyline_of(net, lanes)
            size = VEHICLE_SIZES[
                int(rng.choice(len(VEHICLE_SIZES), p=[0.4, 0.25, 0.15, 0.15, 0.05]))
            ]
            f = Follower(
                first_index + len(vehicles),
                path,
                ids,
                *size,
                float(rng.uniform(*config.desired_speed_factor)),
            )
            f.s = float(s)
            f.v = float(lane.speed_limit * rng.uniform(0.5, 0.9))
            f.color = _color(rng)
            vehicles.append(f)
    return vehicles


def _color(rng: np.random.Generator) -> tuple[int, int, int]:
    palette = (
        (200, 200, 205),
        (30, 30, 35),
        (150, 20, 25),
        (20, 50, 130),
        (230, 230, 230),
        (90, 95, 100),
        (170, 140, 40),
        (40, 100, 60),
    )
    c = np.array(palette[int(rng.integers(len(palette)))], float) * rng.uniform(0.85, 1.1)
    return tuple(int(v) for v in np.clip(c, 0, 255))


def spawn_pedestrians(
    net: Network, config: TrafficConfig, rng: np.random.Generator
) -> list[Pedestrian]:
    peds: list[Pedestrian] = []
    n = int(rng.integers(config.pedestrians[0], config.pedestrians[1] + 1))
    for _ in range(n):
        if net.crosswalk_paths and rng.random() < config.crossing_share:
            path = net.crosswalk_paths[int(rng.integers(len(net.crosswalk_paths)))]
            path = path if rng.random() < 0.5 else path[::-1].copy()
            peds.append(
                Pedestrian(
                    path,
                    float(rng.uniform(*config.pedestrian_speed)),
                    0.0,
                    True,
                    float(rng.uniform(0, 12)),
                )
            )
        elif net.walk_paths:
            path = net.walk_paths[int(rng.integers(len(net.walk_paths)))]
            path = path if rng.random() < 0.5 else path[::-1].copy()
            s0 = float(rng.uniform(0, geo.arc_length(path)[-1]))
            peds.append(
                Pedestrian(path, float(rng.uniform(*config.pedestrian_speed)), s0, False, 0.0)
            )
    return peds


def spawn_static(
    net: Network, config: TrafficConfig, rng: np.random.Generator
) -> list[StaticObject]:
    """Parked cars in car parks; cones, barriers and signs on the outer half of walkways."""
    out: list[StaticObject] = []
    for poly in net.carparks.values():
        minx, miny, maxx, maxy = poly.bounds
        n = int(rng.integers(config.parked_cars[0], config.parked_cars[1] + 1))
        ring = np.asarray(poly.exterior.coords)
        yaw = float(np.arctan2(*(ring[1] - ring[0])[::-1])) + np.pi / 2
        for _ in range(n * 3):
            if sum(o.name == "vehicle" for o in out) >= n:
                break
            x, y = rng.uniform(minx, maxx), rng.uniform(miny, maxy)
            box = _footprint(x, y, yaw, 4.7, 2.0)
            if poly.contains(box) and not any(
                _footprint(o.x, o.y, o.yaw, o.length, o.width).intersects(box) for o in out
            ):
                out.append(
                    StaticObject("vehicle", float(x), float(y), yaw, 4.7, 2.0, 1.6, _color(rng))
                )
    kinds = (
        ("traffic_cone", 0.4, 0.4, 0.8, (240, 110, 20)),
        ("barrier", 1.8, 0.5, 1.0, (235, 235, 230)),
        ("czone_sign", 0.6, 0.3, 1.6, (250, 150, 30)),
        ("generic_object", 0.8, 0.8, 0.9, (110, 90, 70)),
    )
    n = int(rng.integers(config.static_objects[0], config.static_objects[1] + 1))
    for _ in range(n):
        if not net.walk_paths:
            break
        k = int(rng.integers(len(net.walk_paths)))
        path, kerb = net.walk_paths[k], net.kerbs[k]
        s_tab = geo.arc_length(path)
        s = float(rng.uniform(0.2, 0.8) * s_tab[-1])
        p_walk = geo.interpolate(path, s_tab, s)
        p_kerb = geo.interpolate(kerb, geo.arc_length(kerb), s)
        p = p_kerb + 1.5 * (p_walk - p_kerb)
        h = float(np.interp(s, s_tab, np.unwrap(geo.headings(path))))
        name, length, width, height, color = kinds[int(rng.integers(len(kinds)))]
        out.append(StaticObject(name, float(p[0]), float(p[1]), h, length, width, height, color))
    return out


def _footprint(x: float, y: float, yaw: float, length: float, width: float) -> Polygon:
    c, s = np.cos(yaw), np.sin(yaw)
    corners = np.array([[1, 1], [1, -1], [-1, -1], [-1, 1]]) * [length / 2, width / 2]
    return Polygon(corners @ np.array([[c, s], [-s, c]]) + [x, y])


def crossing_point(f: Follower, walk: np.ndarray) -> tuple[float, float] | None:
    """Where a pedestrian's crossing ``walk`` meets ``f``'s path: (arc length along the path,
    distance along the walk from its start), or None when they do not meet."""
    hit = shapely.LineString(f.path).intersection(shapely.LineString(walk))
    if hit.is_empty:
        return None
    pts = np.asarray(shapely.get_coordinates(hit))
    s, _ = geo.project(f.path, f.s_table, pts)
    k = int(np.argmin(s))
    return float(s[k]), float(np.linalg.norm(pts[k] - walk[0]))


def crosswalk_gaps(
    f: Follower,
    peds: list[Pedestrian],
    crossings: dict[tuple[int, int], tuple[float, float] | None],
    setback: float,
    junctions: list[tuple[float, float, float]],
) -> list[tuple[float, float]]:
    """Stops ``setback`` m before the crossing point for each pedestrian on a crosswalk ahead.

    A pedestrian who has stepped onto the crosswalk and not yet passed ``f``'s path (its
    width plus 1 m) has right of way: ``f`` stops short of the crosswalk, instead of braking
    only once the pedestrian walks into its lane, too late at urban speeds. Where that stop
    would be inside a junction (a connector, or less than a car length past its exit) and
    ``f`` has not yet entered it, ``f`` waits at the stop line instead of blocking the box,
    where the light could turn red on it. ``junctions``: (entry, exit, stop line) arc lengths
    of ``f``'s connectors. ``crossings`` caches :func:`crossing_point` by (vehicle index,
    pedestrian index).
    """
    out = []
    front = f.s + f.length / 2
    for k, p in enumerate(peds):
        if not p.crossing or p.s <= 0.0 or p.s >= p.s_table[-1]:
            continue
        key = (f.index, k)
        if key not in crossings:
            crossings[key] = crossing_point(f, p.path)
        hit = crossings[key]
        if hit is None or hit[0] < front or p.s > hit[1] + f.width / 2 + 1.0:
            continue
        stop = hit[0] - setback
        for entry, exit_, line in junctions:
            if front < entry and entry - setback <= stop <= exit_ + f.length:
                stop = (line if line >= front - 0.2 else entry) - 0.5
                break
        out.append((max(stop - front, 0.1), 0.0))
    return out


def idm(v: float, v0: float, gap: float, dv: float, config: TrafficConfig) -> float:
    """Intelligent Driver Model acceleration; ``gap`` = inf for a free road."""
    free = 1.0 - (v / max(v0, 0.1)) ** config.idm_delta
    if not np.isfinite(gap):
        return config.idm_accel * free
    s_star = config.idm_min_gap + max(
        0.0,
        v * config.idm_time_headway + v * dv / (2 * np.sqrt(config.idm_accel * config.idm_decel)),
    )
    return config.idm_accel * (free - (s_star / max(gap, 0.1)) ** 2)


def obstacles_on_path(
    f: Follower, others: np.ndarray, lookahead: float, margin: float
) -> list[tuple[float, float]]:
    """(gap, speed along my path) of objects ahead on my path. ``others``: [M, 6] x y h v l w."""
    if not len(others):
        return []
    lo = int(np.searchsorted(f.s_table, f.s))
    hi = int(np.searchsorted(f.s_table, f.s + lookahead)) + 1
    window = f.path[max(lo - 1, 0) : hi + 1 : WINDOW_STRIDE]
    s_win = f.s_table[max(lo - 1, 0) : hi + 1 : WINDOW_STRIDE]
    if len(window) < 2:
        return []
    near = np.linalg.norm(others[:, :2] - window[len(window) // 2], axis=1) < lookahead
    cand = others[near]
    if not len(cand):
        return []
    s, lat = geo.project(window, s_win, cand[:, :2])
    my_h = np.interp(s, f.s_table, f.heading_at)
    dh = cand[:, 2] - my_h
    half_along = 0.5 * (np.abs(np.cos(dh)) * cand[:, 4] + np.abs(np.sin(dh)) * cand[:, 5])
    half_across = 0.5 * (np.abs(np.sin(dh)) * cand[:, 4] + np.abs(np.cos(dh)) * cand[:, 5])
    ok = (s > f.s) & (np.abs(lat) < f.width / 2 + half_across + margin) & (s < s_win[-1] - 1e-6)
    gaps = s[ok] - f.s - f.length / 2 - half_along[ok]
    speeds = np.maximum(cand[ok, 3] * np.cos(dh[ok]), 0.0)
    return list(zip(gaps.tolist(), speeds.tolist()))
