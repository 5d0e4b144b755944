"""Per-token metric cache: 10 Hz observation, PDM-Closed trajectory, centerline, drivable map.

Built from a scene window of NAVSIM frame dicts (``num_history`` past frames, then the
future). Mirrors the devkit's MetricCacheProcessor (navsim v2): GT boxes interpolated from
2 Hz to 10 Hz over 4 s (linear x, y, unwrapped heading, vx, vy; one-sample tracks held),
log-replay tracks that overlap the ego at t0 removed, red on-route lane connectors as obstacles
(each 2 Hz status held 5 steps), the human future (8 poses) and past (-1.5 s .. 0).
Route-roadblock correction is not applied: the route is taken as logged.
"""

from __future__ import annotations

import heapq
from dataclasses import dataclass

import numpy as np
from pyquaternion import Quaternion
from scipy.interpolate import interp1d

from artemis.world.scoring.config import ScoringConfig
from artemis.world.scoring.geometry import (
    AX,
    AY,
    HEADING,
    STATE_SIZE,
    VX,
    VY,
    X,
    Y,
    box_polygon,
    normalize_angle,
    principal_value,
    to_local,
)
from artemis.world.scoring.map_view import DrivableMap, LaneEdge, MapView
from artemis.world.scoring.metrics import ScoreContext
from artemis.world.scoring.observation import (
    AGENT_TYPES,
    RED_LIGHT,
    Observation,
    OccupancyFrame,
    Path,
    TrackedObject,
)
from artemis.world.scoring.pdm_closed import pdm_closed_trajectory


@dataclass
class MetricCache:
    """Everything scoring one token needs, independent of the planner."""

    token: str
    log_name: str
    start_time_s: float
    initial_state: np.ndarray  # [11] global, rear axle
    pdm_poses: np.ndarray  # [51, 3] PDM-Closed at 10 Hz from t0
    human_future: np.ndarray  # [8, 3] local to t0
    context: ScoreContext


def frame_pose(frame: dict) -> np.ndarray:
    """Global rear-axle (x, y, yaw) of a frame dict."""
    x, y = np.asarray(frame["ego2global_translation"], dtype=np.float64)[:2]
    yaw = Quaternion(*np.asarray(frame["ego2global_rotation"], dtype=np.float64)).yaw_pitch_roll[0]
    return np.array([x, y, yaw], dtype=np.float64)


def frame_state(frame: dict) -> np.ndarray:
    """Ego state of a frame: pose, pickle velocity/acceleration, zero steering and yaw rate."""
    state = np.zeros(STATE_SIZE)
    state[[X, Y, HEADING]] = frame_pose(frame)
    dyn = np.asarray(frame["ego_dynamic_state"], dtype=np.float64)
    state[[VX, VY, AX, AY]] = dyn[:4]
    return state


@dataclass
class _Box:
    token: str
    kind: str
    x: float
    y: float
    heading: float
    length: float
    width: float
    vx: float
    vy: float


def frame_boxes(frame: dict) -> list[_Box]:
    """Annotated boxes of a frame in the global frame (velocities rotated by the ego yaw)."""
    anns = frame.get("anns") or {}
    boxes = np.asarray(anns.get("gt_boxes", np.zeros((0, 7))), dtype=np.float64).reshape(-1, 7)
    if len(boxes) == 0:
        return []
    ex, ey, eh = frame_pose(frame)
    c, s = np.cos(eh), np.sin(eh)
    vel = np.asarray(anns.get("gt_velocity_3d", np.zeros((len(boxes), 3))), dtype=np.float64)
    out = []
    for i, box in enumerate(boxes):
        kind = str(anns["gt_names"][i])
        vx, vy = (
            (c * vel[i, 0] - s * vel[i, 1], s * vel[i, 0] + c * vel[i, 1])
            if kind in AGENT_TYPES
            else (0.0, 0.0)
        )
        out.append(
            _Box(
                str(anns["track_tokens"][i]),
                kind,
                ex + c * box[0] - s * box[1],
                ey + s * box[0] + c * box[1],
                float(normalize_angle(box[6] + eh)),
                box[3],
                box[4],
                vx,
                vy,
            )
        )
    return out


def _red_lights(frame: dict, route_lanes: dict[str, LaneEdge]) -> tuple[list[str], list]:
    tokens, polys = [], []
    for lane_connector_id, is_red in frame.get("traffic_lights", []):
        cid = str(lane_connector_id)
        if is_red and cid in route_lanes:
            tokens.append(f"{RED_LIGHT}_{cid}")
            polys.append(route_lanes[cid].polygon)
    return tokens, polys


def replay_observation(
    future: list[dict],
    initial_state: np.ndarray,
    route_lanes: dict[str, LaneEdge],
    cfg: ScoringConfig,
) -> Observation:
    """Log replay at 10 Hz over the simulation horizon from 2 Hz frames (frame 0 = t0)."""
    dt, n = cfg.simulation.interval_length, cfg.simulation.num_poses
    per_frame = round(cfg.trajectory_interval / dt)
    tracks: dict[str, list] = {}
    first: dict[str, _Box] = {}
    for k, frame in enumerate(future):
        for box in frame_boxes(frame):
            tracks.setdefault(box.token, []).append(
                [k * cfg.trajectory_interval, box.x, box.y, box.heading, box.vx, box.vy]
            )
            first.setdefault(box.token, box)
    interps = {}
    for token, rows in tracks.items():
        arr = np.asarray(rows, dtype=np.float64)
        arr[:, 3] = np.unwrap(arr[:, 3])
        interps[token] = (
            arr[0, 0],
            arr[-1, 0],
            interp1d(arr[:, 0], arr[:, 1:], axis=0) if len(arr) > 1 else None,
        )
    ego = box_polygon(
        initial_state[X] + cfg.vehicle.rear_axle_to_center * np.cos(initial_state[HEADING]),
        initial_state[Y] + cfg.vehicle.rear_axle_to_center * np.sin(initial_state[HEADING]),
        initial_state[HEADING],
        cfg.vehicle.length,
        cfg.vehicle.width,
    )
    frames_boxes: list[list[tuple[str, object]]] = []
    for step in range(n + 1):
        time_s = step * dt
        items = []
        for token, (t_start, t_end, fn) in interps.items():
            b = first[token]
            if fn is None:
                items.append((token, box_polygon(b.x, b.y, b.heading, b.length, b.width)))
            elif t_start <= time_s <= t_end:
                x, y, h, _, _ = fn(time_s)
                items.append(
                    (token, box_polygon(x, y, float(normalize_angle(h)), b.length, b.width))
                )
        frames_boxes.append(items)
    overlapping = {tok for tok, poly in frames_boxes[0] if poly.intersects(ego)}
    frames = []
    for step, items in enumerate(frames_boxes):
        kept = [(t, p) for t, p in items if t not in overlapping]
        light_frame = future[min(step // per_frame, len(future) - 1)]
        lt, lp = _red_lights(light_frame, route_lanes)
        frames.append(OccupancyFrame([t for t, _ in kept] + lt, [p for _, p in kept] + lp))
    objects = {t: TrackedObject(t, b.kind, b.heading, (b.vx, b.vy)) for t, b in first.items()}
    return Observation(frames, objects, resolution=1)


def forecast_observation(
    frame: dict, initial_state: np.ndarray, route_lanes: dict[str, LaneEdge], cfg: ScoringConfig
) -> Observation:
    """PDM-Closed's own view: current boxes forecast at constant velocity (every 2nd step)."""
    c = cfg.pdm_closed
    dt = cfg.simulation.interval_length
    steps = cfg.simulation.num_poses + round(1.0 / dt)
    steps = max(steps, c.trajectory_poses)
    boxes = frame_boxes(frame)
    center = initial_state[[X, Y]] + cfg.vehicle.rear_axle_to_center * np.array(
        [np.cos(initial_state[HEADING]), np.sin(initial_state[HEADING])]
    )
    boxes = [b for b in boxes if np.hypot(b.x - center[0], b.y - center[1]) <= c.map_radius]
    lt, lp = _red_lights(frame, route_lanes)
    frames = []
    for sample in range(0, steps + c.observation_sample_res, c.observation_sample_res):
        t = sample * dt
        polys = [
            box_polygon(b.x + t * b.vx, b.y + t * b.vy, b.heading, b.length, b.width) for b in boxes
        ]
        frames.append(OccupancyFrame([b.token for b in boxes] + lt, polys + lp))
    ego = box_polygon(
        center[0], center[1], initial_state[HEADING], cfg.vehicle.length, cfg.vehicle.width
    )
    collided = []
    for token in frames[0].intersects(ego):
        if RED_LIGHT in token and not ego.within(frames[0][token]):
            continue
        collided.append(token)
    objects = {b.token: TrackedObject(b.token, b.kind, b.heading, (b.vx, b.vy)) for b in boxes}
    return Observation(
        frames, objects, resolution=c.observation_sample_res, collided=tuple(collided)
    )


def _starting_lane(
    state: np.ndarray, route: dict[str, LaneEdge], dmap: DrivableMap, cfg: ScoringConfig
) -> LaneEdge:
    import shapely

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
    center = state[[X, Y]] + cfg.vehicle.rear_axle_to_center * np.array(
        [np.cos(state[HEADING]), np.sin(state[HEADING])]
    )
    footprint = box_polygon(
        center[0], center[1], state[HEADING], cfg.vehicle.length, cfg.vehicle.width
    )
    best, best_d = None, np.inf
    for lane in route.values():
        if lane.polygon.contains(shapely.Point(center)):
            return lane
        d = lane.polygon.distance(footprint)
        if d < best_d:
            best, best_d = lane, d
    if best is None:
        raise ValueError("no on-route lane to start PDM-Closed from")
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


def _history(frames: list[dict], t0_us: int, cfg: ScoringConfig) -> np.ndarray:
    times = np.array([(int(f["timestamp"]) - t0_us) * 1e-6 for f in frames])
    states = np.stack([frame_state(f) for f in frames])
    dt = cfg.simulation.interval_length
    start = max(-cfg.history_horizon_s, times[0])
    query = (np.arange(round(start * 1e6), 0, round(dt * 1e6)) * 1e-6)[:-1]
    query = np.clip(query, times[0], times[-1])
    out = np.zeros((len(query), STATE_SIZE))
    for col in range(STATE_SIZE):
        values = np.unwrap(states[:, col]) if col == HEADING else states[:, col]
        out[:, col] = np.interp(query, times, values)
    out[:, HEADING] = principal_value(out[:, HEADING])
    return out


def build_metric_cache(frames: list[dict], view: MapView, cfg: ScoringConfig) -> MetricCache:
    """Metric cache of the scene ``frames`` (history then future; token = last history frame)."""
    h = cfg.num_history_frames
    needed = h + cfg.trajectory_poses
    if len(frames) < needed:
        raise ValueError(f"a scene needs at least {needed} frames, got {len(frames)}")
    current = frames[h - 1]
    t0_us = int(current["timestamp"])
    initial = frame_state(current)
    block_ids = list(dict.fromkeys(str(b) for b in current["roadblock_ids"]))
    route: dict[str, LaneEdge] = {}
    for bid in block_ids:
        for lane_id in view.block(bid).interior:
            route[lane_id] = view.lanes[lane_id]
    dmap = DrivableMap.around(view, initial[[X, Y]], cfg.pdm_closed.map_radius)
    start = _starting_lane(initial, route, dmap, cfg)
    lanes = centerline_lanes(start, route, block_ids, cfg.pdm_closed.search_depth)
    centerline = Path(np.concatenate([lane.baseline for lane in lanes], axis=0))
    future = frames[h - 1 : h + cfg.trajectory_poses]
    replay = replay_observation(future, initial, route, cfg)
    planner_ctx = ScoreContext(
        forecast_observation(current, initial, route, cfg), centerline, list(route), dmap
    )
    pdm = pdm_closed_trajectory(initial, centerline, start.speed_limit, planner_ctx, cfg)
    human = to_local(
        initial[[X, Y, HEADING]],
        np.stack([frame_pose(f) for f in frames[h : h + cfg.trajectory_poses]]),
    )
    history = _history(frames[:h], t0_us, cfg)
    ctx = ScoreContext(replay, centerline, list(route), dmap, history_states=history)
    return MetricCache(
        token=str(current["token"]),
        log_name=str(current["log_name"]),
        start_time_s=t0_us * 1e-6,
        initial_state=initial,
        pdm_poses=pdm,
        human_future=human,
        context=ctx,
    )
