"""PDM-Closed's centerline: the starting lane and a Dijkstra search over on-route lanes."""

from __future__ import annotations

import heapq

import numpy as np
import shapely

from artemis.world.scoring.config import ScoringConfig
from artemis.world.scoring.map_view import DrivableMap, LaneEdge
from artemis.world.scoring.states import HEADING, X, Y, box_polygon, normalize_angle


def starting_lane(
    state: np.ndarray, route: dict[str, LaneEdge], dmap: DrivableMap, config: ScoringConfig
) -> LaneEdge:
    """The on-route lane holding the rear axle with the closest heading, else the nearest one."""
    point = shapely.Point(state[X], state[Y])
    candidates = []
    for lane_id in dmap.intersecting(point):
        if lane_id in route:
            lane = route[lane_id]
            nearest = np.argmin(np.linalg.norm(lane.baseline[:, :2] - state[[X, Y]], axis=1))
            candidates.append(
                (abs(float(normalize_angle(lane.baseline[nearest, 2] - state[HEADING]))), lane)
            )
    if candidates:
        return min(candidates, key=lambda c: c[0])[1]
    center = state[[X, Y]] + config.vehicle.rear_axle_to_center * np.array(
        [np.cos(state[HEADING]), np.sin(state[HEADING])]
    )
    footprint = box_polygon(
        center[0], center[1], state[HEADING], config.vehicle.length, config.vehicle.width
    )
    best, best_d = None, np.inf
    for lane in route.values():
        if lane.polygon.contains(shapely.Point(center)):
            return lane
        d = lane.polygon.distance(footprint)
        if d < best_d:
            best, best_d = lane, d
    if best is None:
        raise ValueError("no on-route lane to start PDM-Closed from (empty route)")
    return best


def centerline_lanes(
    start: LaneEdge, route: dict[str, LaneEdge], block_ids: list[str], depth: int
) -> list[LaneEdge]:
    """Dijkstra over on-route lanes (cost: baseline length) towards the last roadblock of the window.

    When the target roadblock is unreachable, the path to the reachable lane deepest in the
    route window is returned (the devkit returns its best partial plan too).
    """
    start_idx = block_ids.index(start.roadblock_id) if start.roadblock_id in block_ids else 0
    window = block_ids[start_idx : start_idx + depth]
    rank = {b: i for i, b in enumerate(window)}
    target = window[-1] if window else start.roadblock_id

    def length(lane: LaneEdge) -> float:
        return float(np.linalg.norm(np.diff(lane.baseline[:, :2], axis=0), axis=1).sum())

    heap = [(length(start), 0, start.id)]
    parent: dict[str, str | None] = {start.id: None}
    dist = {start.id: length(start)}
    counter, found = 0, None
    while heap:
        d, _, lid = heapq.heappop(heap)
        if d > dist.get(lid, np.inf):
            continue
        if route[lid].roadblock_id == target:
            found = lid
            break
        for nxt in route[lid].outgoing:
            if nxt in route and route[nxt].roadblock_id in rank:
                nd = d + length(route[nxt])
                if nd < dist.get(nxt, np.inf):
                    dist[nxt], parent[nxt] = nd, lid
                    counter += 1
                    heapq.heappush(heap, (nd, counter, nxt))
    if found is None:
        found = max(dist, key=lambda k: (rank.get(route[k].roadblock_id, -1), -dist[k]))
    chain = []
    node: str | None = found
    while node is not None:
        chain.append(route[node])
        node = parent[node]
    return chain[::-1]
