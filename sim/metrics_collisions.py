"""Ego collisions (which are at fault) and time to collision, as nuplan-devkit v1.2 counts them.

Our own code of ``evaluation_metrics/common/no_ego_at_fault_collisions.py``,
``time_to_collision_within_bound.py`` and the helpers they use (``metrics/utils/
collision_utils.py``, ``simulation/observation/idm/utils.py``, ``common/actor_state/
oriented_box.py``: ``in_collision``). The PDM scorer's collision and TTC code
(:mod:`artemis.world.scoring.metrics`) is NAVSIM's rework of these, not the same computation
(a 1 s TTC over PDM's own projection, 0.5 for static objects), so it is not reused here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np
import shapely

from artemis.sim.history import AgentFrame
from artemis.sim.metrics_config import CLSConfig
from artemis.sim.metrics_map import RouteMap
from artemis.world.scoring.states import HEADING, VX, VY, X, Y

#: nuPlan's Agent types (``common/actor_state/tracked_objects_types.py``: AGENT_TYPES); every
#: other category is a StaticObject, without velocity.
AGENT_TYPES = frozenset({"vehicle", "pedestrian", "bicycle"})
#: ``collision_utils.py``: the classes of at-fault collisions the score counts separately.
VRU_TYPES = frozenset({"pedestrian", "bicycle"})
VEHICLE_TYPES = frozenset({"vehicle"})
OBJECT_TYPES = frozenset({"traffic_cone", "barrier", "czone_sign", "generic_object"})


class CollisionType(IntEnum):
    """``collision_utils.CollisionType``."""

    STOPPED_EGO_COLLISION = 0
    STOPPED_TRACK_COLLISION = 1
    ACTIVE_FRONT_COLLISION = 2
    ACTIVE_REAR_COLLISION = 3
    ACTIVE_LATERAL_COLLISION = 4


class Box:
    """An oriented box (centre, heading, length, width), its polygon built on first use.

    The corners are nuPlan's (``OrientedBox.all_corners``: FL, RL, RR, FR, each ``centre ±
    half length along the heading ± half width across it``), as the scorer's ``box_polygon``
    builds them, in scalar arithmetic: TTC projects thousands of boxes and only those passing
    ``in_collision``'s radius check need a polygon.
    """

    __slots__ = ("_polygon", "heading", "length", "width", "x", "y")

    def __init__(self, x: float, y: float, heading: float, length: float, width: float):
        self.x, self.y, self.heading = float(x), float(y), float(heading)
        self.length, self.width = float(length), float(width)
        self._polygon: shapely.Polygon | None = None

    @classmethod
    def at(cls, x: float, y: float, heading: float, length: float, width: float) -> Box:
        return cls(x, y, heading, length, width)

    @property
    def polygon(self) -> shapely.Polygon:
        if self._polygon is None:
            cos, sin = math.cos(self.heading), math.sin(self.heading)
            cos_l, sin_l = (
                math.cos(self.heading + math.pi / 2),
                math.sin(self.heading + math.pi / 2),
            )
            hl, hw = self.length / 2, self.width / 2
            corners = [
                (self.x + lat * cos_l + lon * cos, self.y + lat * sin_l + lon * sin)
                for lon, lat in ((hl, hw), (-hl, hw), (-hl, -hw), (hl, -hw))
            ]
            self._polygon = shapely.Polygon(corners)
        return self._polygon


def in_collision(a: Box, b: Box) -> bool:
    """Circumscribed circles overlap, then the polygons intersect (``in_collision``)."""
    radius = (math.hypot(a.width, a.length) + math.hypot(b.width, b.length)) / 2.0
    if not math.hypot(a.x - b.x, a.y - b.y) < radius:
        return False
    return bool(a.polygon.intersects(b.polygon))


def relative_angle(ego_xyh: np.ndarray, agent_xy: np.ndarray) -> float:
    """``get_agent_relative_angle``: arccos of the unclipped dot product (NaN for a coincident
    point, which is then neither ahead nor behind)."""
    vec = np.asarray(agent_xy[:2], dtype=np.float64) - ego_xyh[:2]
    ego = np.array([np.cos(ego_xyh[2]), np.sin(ego_xyh[2])])
    with np.errstate(invalid="ignore", divide="ignore"):
        return float(np.arccos(np.dot(ego, vec / np.linalg.norm(vec))))


@dataclass(frozen=True)
class Track:
    """One agent or static object at one step."""

    token: str
    category: str
    box: Box
    speed: float

    @property
    def is_agent(self) -> bool:
        return self.category in AGENT_TYPES


def frame_tracks(frame: AgentFrame) -> list[Track]:
    out = []
    for token, category, b, v in zip(frame.tokens, frame.categories, frame.boxes, frame.velocities):
        speed = float(np.hypot(v[0], v[1])) if category in AGENT_TYPES else 0.0
        out.append(Track(token, category, Box.at(b[0], b[1], b[6], b[3], b[4]), speed))
    return out


@dataclass
class Collisions:
    """Every first contact (step, token, type, category) and the at-fault ones."""

    events: list[tuple[int, str, CollisionType, str]] = field(default_factory=list)
    at_fault: list[tuple[int, str, str]] = field(default_factory=list)

    def count(self, categories: frozenset[str]) -> int:
        return sum(1 for _, _, cat in self.at_fault if cat in categories)

    def score(self, cfg: CLSConfig) -> float:
        """1 without at-fault collisions, else the product over VRUs, vehicles and objects of
        max(0, 1 - n / (threshold + 1)) (``EgoAtFaultCollisionStatistics.compute_score``)."""
        if not self.at_fault:
            return 1.0
        score = 1.0
        for categories, threshold in (
            (VRU_TYPES, cfg.max_violation_threshold_vru),
            (VEHICLE_TYPES, cfg.max_violation_threshold_vehicle),
            (OBJECT_TYPES, cfg.max_violation_threshold_object),
        ):
            score *= max(0.0, 1.0 - self.count(categories) / (threshold + 1))
        return score


def _collision_type(state: np.ndarray, ego: Box, track: Track, cfg: CLSConfig) -> CollisionType:
    if np.hypot(state[VX], state[VY]) <= cfg.collision_stopped_speed:
        return CollisionType.STOPPED_EGO_COLLISION
    if not track.is_agent or track.speed <= cfg.collision_stopped_speed:
        return CollisionType.STOPPED_TRACK_COLLISION
    angle = relative_angle(state[[X, Y, HEADING]], np.array([track.box.x, track.box.y]))
    if angle > np.deg2rad(cfg.behind_angle_deg):
        return CollisionType.ACTIVE_REAR_COLLISION
    ring = ego.polygon.exterior.coords
    if shapely.LineString([ring[0], ring[3]]).intersects(track.box.polygon):
        return CollisionType.ACTIVE_FRONT_COLLISION
    return CollisionType.ACTIVE_LATERAL_COLLISION


def find_collisions(
    states: np.ndarray,
    ego_boxes: list[Box],
    tracks: list[list[Track]],
    in_common_lanes: np.ndarray,
    cfg: CLSConfig,
) -> Collisions:
    """First contacts with each track and which are at fault: front collisions and those with a
    stopped track, and lateral ones while the ego's corners are not in common or connected
    lanes (``find_new_collisions``, ``classify_at_fault_collisions``)."""
    out = Collisions()
    collided: set[str] = set()
    for t, (state, ego) in enumerate(zip(states, ego_boxes)):
        for track in tracks[t]:
            if track.token in collided or not in_collision(ego, track.box):
                continue
            collided.add(track.token)
            kind = _collision_type(state, ego, track, cfg)
            out.events.append((t, track.token, kind, track.category))
            front_or_stopped = kind in (
                CollisionType.ACTIVE_FRONT_COLLISION,
                CollisionType.STOPPED_TRACK_COLLISION,
            )
            lateral = kind == CollisionType.ACTIVE_LATERAL_COLLISION
            if front_or_stopped or (lateral and not in_common_lanes[t]):
                out.at_fault.append((t, track.token, track.category))
    return out


def _elongated(box: Box, dx: float, dy: float, cfg: CLSConfig) -> Box:
    """The box swept over the horizon at constant velocity (``_get_relevant_tracks``)."""
    horizon, step = cfg.ttc_time_horizon, cfg.ttc_time_step
    x = (horizon / step) / 2 * dx + box.x
    y = (horizon / step) / 2 * dy + box.y
    length = float(box.length + np.hypot(dx * horizon / step, dy * horizon / step))
    return Box.at(x, y, box.heading, length, box.width)


def _ttc_at(ego: Box, speed: float, tracks: list[Track], cfg: CLSConfig) -> float | None:
    """First projected contact with a relevant track (``_compute_time_to_collision_at_timestamp``
    after its at-fault and stopped checks)."""
    step = cfg.ttc_time_step
    ego_dx = np.cos(ego.heading) * speed * step
    ego_dy = np.sin(ego.heading) * speed * step
    track_dxy = [
        (np.cos(tr.box.heading) * tr.speed * step, np.sin(tr.box.heading) * tr.speed * step)
        for tr in tracks
    ]
    ego_swept = _elongated(ego, ego_dx, ego_dy, cfg)
    relevant = [
        k
        for k, (tr, (dx, dy)) in enumerate(zip(tracks, track_dxy))
        if in_collision(ego_swept, _elongated(tr.box, dx, dy, cfg))
    ]
    if not relevant:
        return None
    ex, ey = ego.x, ego.y
    poses = np.array([[tr.box.x, tr.box.y] for tr in tracks], dtype=np.float64)
    shifts = np.array(track_dxy, dtype=np.float64)
    for ttc in np.arange(step, cfg.ttc_time_horizon, step):
        ex, ey = ex + ego_dx, ey + ego_dy
        projected = Box.at(ex, ey, ego.heading, ego.length, ego.width)
        poses += shifts
        for k in relevant:
            tr = tracks[k].box
            moved = Box.at(poses[k, 0], poses[k, 1], tr.heading, tr.length, tr.width)
            if in_collision(projected, moved):
                return float(ttc)
    return None


def time_to_collision(
    states: np.ndarray,
    ego_boxes: list[Box],
    tracks: list[list[Track]],
    in_common_lanes: np.ndarray,
    collisions: Collisions,
    rmap: RouteMap,
    cfg: CLSConfig,
) -> np.ndarray:
    """[T] TTC (inf where no contact within the horizon): 0 at an at-fault collision; else
    against tracks ahead (within 30°), or not behind (150°) when the corners are not in common
    or connected lanes or the rear axle is in an intersection; tracks already collided with are
    left out from the step of the contact (``compute_time_to_collision``)."""
    out = np.full(len(states), np.inf)
    collided: set[str] = set()
    contacts: dict[int, list[str]] = {}
    for t, token, _, _ in collisions.events:
        contacts.setdefault(t, []).append(token)
    at_fault_steps = {t for t, _, _ in collisions.at_fault}
    ahead_limit, behind_limit = np.deg2rad(cfg.ahead_angle_deg), np.deg2rad(cfg.behind_angle_deg)
    for t, (state, ego) in enumerate(zip(states, ego_boxes)):
        collided |= set(contacts.get(t, ()))
        rear = state[[X, Y, HEADING]]
        wide = bool(not in_common_lanes[t] or rmap.in_intersection(rear[:2]))
        selected = []
        for track in tracks[t]:
            if track.token in collided:
                continue
            angle = relative_angle(rear, np.array([track.box.x, track.box.y]))
            if angle < ahead_limit or (wide and not angle > behind_limit):
                selected.append(track)
        if t in at_fault_steps:
            out[t] = 0.0
            continue
        speed = float(np.hypot(state[VX], state[VY]))
        if not selected or speed <= cfg.ttc_stopped_speed:
            continue
        ttc = _ttc_at(ego, speed, selected, cfg)
        if ttc is not None:
            out[t] = ttc
    return out
