"""Rollout histories for the CLS tests, built from generated logs until the simulator exists.

A log's 2 Hz keyframes become a 10 Hz clock: the expert is a cubic spline through the ego's
poses, the agents are interpolated linearly per track (present where both bracketing keyframes
hold them), the lights held from the last keyframe. The ego is then the expert or a perturbed
drive along the expert's path (its arc length ``s(t)`` and a lateral offset chosen on the
map), each named in :data:`VARIANTS`:

``expert``      the log's driver;
``offroad``     drifts off the side of the road (drivable area);
``oncoming``    drifts into the opposite lane (driving direction);
``speeding``    the path at ``SPEEDING_MARGIN`` over the map's highest limit (speed limit);
``stopping``    brakes to a stop within 2 s (progress);
``reverse``     backs along the path at ``REVERSE_SPEED`` (driving direction, progress);
``lead``        the expert with a slow car placed ahead on its path (at-fault collision, TTC);
``cone``        the expert with a traffic cone on its path (object collision: 0.5);
``jerky``       the path with a 1 Hz surge in speed (comfort).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import shapely
from scipy.interpolate import CubicSpline

from artemis.sim.history import AgentFrame, RolloutHistory, ScenarioRef
from artemis.sim.metrics_map import RouteMap
from artemis.world.navsim.logs import list_logs, load_log
from artemis.world.navsim.maps import load_map
from artemis.world.navsim.scene import Scene
from artemis.world.scoring.config import VehicleConfig
from artemis.world.scoring.states import (
    AX,
    AY,
    HEADING,
    STATE_SIZE,
    STEER,
    STEER_RATE,
    VX,
    VY,
    YAW_ACCEL,
    YAW_RATE,
    X,
    Y,
)

DT = 0.1
MAX_DURATION_S = 15.0
RAMP_START_S, RAMP_S = 1.0, 2.5  # the lateral drift of offroad/oncoming
SPEEDING_MARGIN = 1.5  # m/s above the map's highest speed limit: a score of about 1 - 1.5 / 2.23
LEAD_GAP_M = 25.0  # where the lead car or the cone starts along the path
REVERSE_SPEED = 4.0  # m/s: 4.4 m against the lane in 1.1 s of samples -> compliance 0.5
VARIANTS = (
    "expert",
    "offroad",
    "oncoming",
    "speeding",
    "stopping",
    "reverse",
    "lead",
    "cone",
    "jerky",
)


@dataclass
class LogReplay:
    """One log's keyframes in the global frame."""

    data_root: Path
    split: str
    log_name: str
    map_location: str
    key_times: np.ndarray  # [K] s from the first frame
    key_poses: np.ndarray  # [K, 3] rear axle
    key_agents: list[tuple[list[str], list[str], np.ndarray, np.ndarray]]
    key_lights: list[list[tuple[str, bool]]]
    route: list[str]

    @property
    def duration(self) -> float:
        return float(self.key_times[-1])


def generated_logs(data_root: Path, split: str) -> list[str]:
    return [p.stem for p in list_logs(data_root, split)]


def read_log(data_root: Path, split: str, log_name: str) -> LogReplay:
    frames = load_log(Path(data_root) / "navsim_logs" / split / f"{log_name}.pkl")
    scene = Scene(frames, 1, Path(data_root) / "sensor_blobs" / split, Path(data_root) / "maps")
    stamps = np.array([f["timestamp"] for f in frames], dtype=np.int64)
    agents = []
    for i in range(len(frames)):
        a = scene.agents_global(i)
        agents.append((list(a.track_tokens), list(a.names), a.boxes, a.velocities[:, :2]))
    return LogReplay(
        data_root=Path(data_root),
        split=split,
        log_name=log_name,
        map_location=scene.map_location,
        key_times=(stamps - stamps[0]) * 1e-6,
        key_poses=scene.ego_poses(),
        key_agents=agents,
        key_lights=[scene.traffic_lights(i) for i in range(len(frames))],
        route=list(dict.fromkeys(frames[0]["roadblock_ids"])),
    )


def states_from_poses(xy: np.ndarray, heading: np.ndarray, dt: float = DT) -> np.ndarray:
    """[T, 2] rear-axle positions and [T] headings -> [T, 11] states by finite differences
    (ego-frame velocity and acceleration, yaw rate and acceleration, bicycle steering)."""
    heading = np.unwrap(heading)
    velocity = np.gradient(xy, dt, axis=0)
    accel = np.gradient(velocity, dt, axis=0)
    cos, sin = np.cos(heading), np.sin(heading)
    states = np.zeros((len(xy), STATE_SIZE))
    states[:, X], states[:, Y], states[:, HEADING] = xy[:, 0], xy[:, 1], heading
    states[:, VX] = cos * velocity[:, 0] + sin * velocity[:, 1]
    states[:, VY] = -sin * velocity[:, 0] + cos * velocity[:, 1]
    states[:, AX] = cos * accel[:, 0] + sin * accel[:, 1]
    states[:, AY] = -sin * accel[:, 0] + cos * accel[:, 1]
    states[:, YAW_RATE] = np.gradient(heading, dt)
    states[:, YAW_ACCEL] = np.gradient(states[:, YAW_RATE], dt)
    speed = np.abs(states[:, VX])
    wheel_base = VehicleConfig().wheel_base
    curvature = np.where(speed > 0.5, states[:, YAW_RATE] / np.maximum(speed, 0.5), 0.0)
    states[:, STEER] = np.arctan(wheel_base * curvature)
    states[:, STEER_RATE] = np.gradient(states[:, STEER], dt)
    return states


class ExpertPath:
    """The expert's spline through the keyframes, and its path by arc length."""

    def __init__(self, log: LogReplay):
        heading = np.unwrap(log.key_poses[:, 2])
        self._x = CubicSpline(log.key_times, log.key_poses[:, 0])
        self._y = CubicSpline(log.key_times, log.key_poses[:, 1])
        self._h = CubicSpline(log.key_times, heading)
        fine = np.arange(0.0, log.duration + 1e-9, 0.01)
        self.fine_xy = np.column_stack([self._x(fine), self._y(fine)])
        self.fine_heading = self._h(fine)
        steps = np.linalg.norm(np.diff(self.fine_xy, axis=0), axis=1)
        self.arc = np.concatenate([[0.0], np.cumsum(steps)])
        self.fine_times = fine

    def at_time(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return np.column_stack([self._x(t), self._y(t)]), self._h(t)

    def arc_at_time(self, t: float) -> float:
        return float(np.interp(t, self.fine_times, self.arc))

    def at_arc(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        s = np.clip(s, 0.0, self.arc[-1])
        xy = np.column_stack(
            [np.interp(s, self.arc, self.fine_xy[:, 0]), np.interp(s, self.arc, self.fine_xy[:, 1])]
        )
        return xy, np.interp(s, self.arc, self.fine_heading)


def agents_at(log: LogReplay, times: np.ndarray) -> list[AgentFrame]:
    """Linear interpolation of each track between the keyframes bracketing each time."""
    out = []
    for t in times:
        k = int(
            np.clip(np.searchsorted(log.key_times, t, side="right") - 1, 0, len(log.key_times) - 1)
        )
        tokens0, names0, boxes0, vel0 = log.key_agents[k]
        if k + 1 >= len(log.key_times) or np.isclose(t, log.key_times[k]):
            out.append(AgentFrame(tokens0, names0, boxes0, vel0))
            continue
        tokens1, _, boxes1, vel1 = log.key_agents[k + 1]
        w = (t - log.key_times[k]) / (log.key_times[k + 1] - log.key_times[k])
        index1 = {tok: j for j, tok in enumerate(tokens1)}
        keep = [i for i, tok in enumerate(tokens0) if tok in index1]
        boxes, vels = [], []
        for i in keep:
            j = index1[tokens0[i]]
            box = (1 - w) * boxes0[i] + w * boxes1[j]
            dh = np.arctan2(
                np.sin(boxes1[j, 6] - boxes0[i, 6]), np.cos(boxes1[j, 6] - boxes0[i, 6])
            )
            box[6] = boxes0[i, 6] + w * dh
            boxes.append(box)
            vels.append((1 - w) * vel0[i] + w * vel1[j])
        out.append(
            AgentFrame(
                [tokens0[i] for i in keep],
                [names0[i] for i in keep],
                np.array(boxes).reshape(-1, 7),
                np.array(vels).reshape(-1, 2),
            )
        )
    return out


def lights_at(log: LogReplay, times: np.ndarray) -> list[list[tuple[str, bool]]]:
    index = np.clip(np.searchsorted(log.key_times, times + 1e-9, side="right") - 1, 0, None)
    return [list(log.key_lights[int(k)]) for k in index]


def _ramp(times: np.ndarray, start: float, length: float) -> np.ndarray:
    """0 before ``start``, a cosine rise to 1 over ``length`` seconds."""
    u = np.clip((times - start) / length, 0.0, 1.0)
    return 0.5 - 0.5 * np.cos(np.pi * u)


def _offset(xy: np.ndarray, heading: np.ndarray, lateral: np.ndarray) -> np.ndarray:
    normal = np.column_stack([-np.sin(heading), np.cos(heading)])
    return xy + normal * lateral[:, None]


def _lane_direction_at(rmap: RouteMap, xy: np.ndarray, heading: float) -> float | None:
    """cos of the angle between ``heading`` and the lane containing ``xy`` (None: no lane)."""
    lanes = rmap.lanes_at(xy)
    if not lanes:
        return None
    line = lanes[0].baseline
    s = line.project(shapely.Point(*xy))
    a, b = line.interpolate(max(s - 0.5, 0.0)), line.interpolate(min(s + 0.5, line.length))
    direction = np.arctan2(b.y - a.y, b.x - a.x)
    return float(np.cos(direction - heading))


def _pick_offset(
    rmap: RouteMap, xy: np.ndarray, heading: np.ndarray, start: int, wanted: str
) -> float:
    """The smallest lateral offset that, from step ``start`` on, puts the ego's centre in oncoming
    lanes wherever it is in a lane (``wanted="oncoming"``) or mostly at least 3 m off the
    drivable area (``"offroad"``)."""
    probe = np.linspace(start, len(xy) - 1, 10).astype(int)
    shift = VehicleConfig().rear_axle_to_center
    forward = np.column_stack([np.cos(heading[probe]), np.sin(heading[probe])])
    for magnitude in np.arange(2.0, 25.0, 0.5):
        for sign in (1.0, -1.0):
            lateral = np.full(len(probe), sign * magnitude)
            centers = _offset(xy[probe], heading[probe], lateral) + shift * forward
            if wanted == "oncoming":
                cosines = [_lane_direction_at(rmap, c, h) for c, h in zip(centers, heading[probe])]
                in_lane = [c for c in cosines if c is not None]
                if len(in_lane) >= 3 and all(c < -0.8 for c in in_lane):
                    return sign * magnitude
            else:
                distances = [rmap.distance_to_drivable_area(c) for c in centers]
                if sum(d is not None and d > 3.0 for d in distances) >= len(probe) // 2:
                    return sign * magnitude
    raise ValueError(f"no lateral offset makes the path {wanted}")


def with_object(
    frames: list[AgentFrame], token: str, category: str, boxes: np.ndarray, velocity: np.ndarray
) -> list[AgentFrame]:
    """``frames`` with one more object per step (``boxes`` [T, 7], ``velocity`` [T, 2])."""
    return [
        AgentFrame(
            [*f.tokens, token],
            [*f.categories, category],
            np.vstack([f.boxes, boxes[t]]),
            np.vstack([f.velocities, velocity[t]]),
        )
        for t, f in enumerate(frames)
    ]


def object_on_path(
    path: ExpertPath, arc: np.ndarray, size: tuple[float, float, float]
) -> tuple[np.ndarray, np.ndarray]:
    """Boxes [T, 7] and velocities [T, 2] of an object whose centre is at arc length ``arc``."""
    xy, heading = path.at_arc(arc)
    boxes = np.column_stack([xy, np.full(len(arc), 0.8), np.tile(size, (len(arc), 1)), heading])
    speed = np.gradient(arc, DT) if len(arc) > 1 else np.zeros(len(arc))
    return boxes, np.column_stack([np.cos(heading) * speed, np.sin(heading) * speed])


def rollout(
    log: LogReplay,
    times: np.ndarray,
    ego_xy: np.ndarray,
    ego_heading: np.ndarray,
    agents: list[AgentFrame] | None = None,
    lights: list[list[tuple[str, bool]]] | None = None,
    name: str = "custom",
) -> RolloutHistory:
    """A rollout of ``log`` on the clock ``times``: the ego's poses given, the expert, agents and
    lights from the log unless given."""
    expert_xy, expert_h = ExpertPath(log).at_time(times)
    return RolloutHistory(
        scenario=ScenarioRef(
            data_root=str(log.data_root),
            split=log.split,
            log_name=log.log_name,
            start_frame=0,
            map_location=log.map_location,
        ),
        traffic="non_reactive",
        planner=f"test:{name}",
        times=times,
        ego=states_from_poses(ego_xy, ego_heading),
        expert=states_from_poses(expert_xy, expert_h),
        agents=agents_at(log, times) if agents is None else agents,
        lights=lights_at(log, times) if lights is None else lights,
        route_roadblock_ids=log.route,
        meta={"variant": name},
    )


def clock(end: float) -> np.ndarray:
    return np.round(np.arange(0.0, end + 1e-9, DT), 10)


def build_history(log: LogReplay, variant: str) -> RolloutHistory:
    """One test rollout of ``log`` (see the module docstring for the variants)."""
    if variant not in VARIANTS:
        raise ValueError(f"unknown variant {variant!r}; known: {VARIANTS}")
    path = ExpertPath(log)
    end = min(MAX_DURATION_S, log.duration)
    mean_speed = path.arc[-1] / log.duration
    rmap = RouteMap(load_map(log.data_root / "maps", log.map_location))
    speeding = max(e.speed_limit_mps or 0.0 for e in rmap.edges.values()) + SPEEDING_MARGIN
    if variant == "speeding":
        end = min(end, path.arc[-1] / speeding - 0.2)
    times = clock(end)
    ego_xy, ego_h = path.at_time(times)
    agents = agents_at(log, times)
    if variant in ("offroad", "oncoming"):
        ramp = _ramp(times, RAMP_START_S, RAMP_S)
        settled = int(np.searchsorted(times, RAMP_START_S + RAMP_S))
        lateral = _pick_offset(rmap, ego_xy, ego_h, settled, variant)
        ego_xy = _offset(ego_xy, ego_h, lateral * ramp)
    elif variant == "speeding":
        ego_xy, ego_h = path.at_arc(speeding * times)
    elif variant == "stopping":
        v0 = max(float(np.linalg.norm(np.gradient(ego_xy, DT, axis=0)[0])), 1.0)
        braking = np.minimum(times, 2.0)
        ego_xy, ego_h = path.at_arc(v0 * (braking - braking**2 / 4.0))
    elif variant == "reverse":
        ego_xy, ego_h = path.at_arc(path.arc_at_time(end) - REVERSE_SPEED * times)
    elif variant == "jerky":
        ego_xy, ego_h = path.at_arc(mean_speed * (times + 0.12 * np.sin(2 * np.pi * times)))
    elif variant == "lead":
        arc = LEAD_GAP_M + 0.25 * mean_speed * times
        boxes, velocity = object_on_path(path, arc, (4.6, 1.9, 1.6))
        agents = with_object(agents, "lead_vehicle", "vehicle", boxes, velocity)
    elif variant == "cone":
        boxes, _ = object_on_path(path, np.full(len(times), LEAD_GAP_M), (0.5, 0.5, 0.8))
        agents = with_object(agents, "cone", "traffic_cone", boxes, np.zeros((len(times), 2)))
    return rollout(log, times, ego_xy, ego_h, agents=agents, name=variant)
