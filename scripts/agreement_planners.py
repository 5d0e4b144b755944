"""Adversarial trajectories for ``scripts/agreement_sweep.py``: plans built to hit the scorer's
edge cases, from a token's metric cache alone (torch-free).

Each family is a list of variants; a token gets the variant its token hashes to, so one scored
run of a family covers all its variants across a split. Poses are ``[8, 3]`` (x, y, heading)
in the current ego frame (rear axle, x forward, y left), 0.5 s apart, rounded to float32 so
that every consumer reads the same numbers whatever precision it keeps.

Families: lateral offsets into the neighbouring / oncoming lane and off the road; hard stops
and reversing; collisions from behind (into the vehicle ahead) and from the side (into a
neighbour); driving the route's centerline fast, through red lights and pedestrian crossings;
plans that start off the ego; very slow and very fast plans; extreme values still in range.
Non-finite and out-of-range plans (which our scorer refuses) are run apart.
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Callable

import numpy as np

from artemis.world.scoring.config import ScoringConfig
from artemis.world.scoring.metric_cache import MetricCache
from artemis.world.scoring.observation import RED_LIGHT

X, Y, HEADING, VX, VY = range(5)
POSES = 8
DT = 0.5
TIMES = DT * np.arange(1, POSES + 1)

Variant = Callable[[MetricCache, ScoringConfig], np.ndarray]


def speed_of(cache: MetricCache) -> float:
    return float(np.hypot(cache.initial_state[VX], cache.initial_state[VY]))


def to_local(origin: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """Global [N, 2] points in the frame of ``origin`` (x, y, heading)."""
    c, s = math.cos(origin[2]), math.sin(origin[2])
    d = np.asarray(xy, dtype=np.float64) - origin[:2]
    return np.column_stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]])


def with_headings(xy: np.ndarray) -> np.ndarray:
    """Poses along ``xy`` [8, 2], each heading the direction from the previous point."""
    points = np.vstack([[0.0, 0.0], xy])
    step = np.diff(points, axis=0)
    heading = np.arctan2(step[:, 1], step[:, 0])
    moving = np.hypot(step[:, 0], step[:, 1]) > 1e-3
    for i in range(POSES):  # standing still keeps the last heading
        if not moving[i]:
            heading[i] = heading[i - 1] if i else 0.0
    return np.column_stack([xy, heading])


def straight(distances: np.ndarray) -> np.ndarray:
    return np.column_stack([distances, np.zeros(POSES), np.zeros(POSES)])


def cruise(cache: MetricCache) -> np.ndarray:
    """Distances at the current speed, at least 3 m/s (so an offset plan moves)."""
    return TIMES * max(speed_of(cache), 3.0)


def lateral(offset: float, ramp_s: float = 2.0) -> Variant:
    """Move ``offset`` metres left (negative: right) over ``ramp_s``, at the current speed."""

    def plan(cache: MetricCache, config: ScoringConfig) -> np.ndarray:
        y = offset * np.clip(TIMES / ramp_s, 0.0, 1.0)
        return with_headings(np.column_stack([cruise(cache), y]))

    return plan


def hard_stop(decel: float) -> Variant:
    def plan(cache: MetricCache, config: ScoringConfig) -> np.ndarray:
        v0 = speed_of(cache)
        t = np.minimum(TIMES, v0 / decel)
        return straight(v0 * t - 0.5 * decel * t**2)

    return plan


def reverse(speed: float) -> Variant:
    def plan(cache: MetricCache, config: ScoringConfig) -> np.ndarray:
        return straight(-speed * TIMES)

    return plan


def _agent_tracks(cache: MetricCache) -> dict[str, np.ndarray]:
    """Local centroids [9, 2] (t0, then every pose time) of the agents seen at every pose time."""
    obs = cache.context.observation
    origin = cache.initial_state[[X, Y, HEADING]]
    steps = [round(t / 0.1) for t in (0.0, *TIMES)]
    tracks: dict[str, list] = {}
    for step in steps:
        frame = obs[min(step, len(obs) - 1)]
        for token, poly in zip(frame.tokens, frame.polygons):
            if RED_LIGHT in token or not obs.objects[token].is_agent:
                continue
            tracks.setdefault(token, []).append(poly.centroid.coords[0])
    return {t: to_local(origin, np.array(c)) for t, c in tracks.items() if len(c) == len(steps)}


def collide(side: bool) -> Variant:
    """Blend from cruising into an agent's future centre over 2 s: the nearest one ahead in the
    ego's lane (``side`` False, a rear-end), or the nearest one beside it (``side`` True).
    Without such an agent, cruise 1.5x faster along the lane."""

    def plan(cache: MetricCache, config: ScoringConfig) -> np.ndarray:
        best, target = math.inf, None
        for track in _agent_tracks(cache).values():
            x, y = track[0]
            fits = (
                (abs(y) > 1.5 and abs(y) < 10 and abs(x) < 15) if side else (x > 3 and abs(y) < 2)
            )
            if fits and math.hypot(x, y) < best:
                best, target = math.hypot(x, y), track[1:]
        if target is None:
            return straight(1.5 * cruise(cache))
        center = target - [config.vehicle.rear_axle_to_center, 0.0]
        own = np.column_stack([cruise(cache), np.zeros(POSES)])
        alpha = np.clip(TIMES / 2.0, 0.0, 1.0)[:, None]
        return with_headings((1 - alpha) * own + alpha * center)

    return plan


def through(speed: float) -> Variant:
    """Along PDM-Closed's centerline at ``speed`` m/s whatever lies ahead (red lights, people)."""

    def plan(cache: MetricCache, config: ScoringConfig) -> np.ndarray:
        line = cache.context.centerline
        origin = cache.initial_state[[X, Y, HEADING]]
        s0 = float(line.project(origin[None, :2])[0])
        poses = line.interpolate(s0 + speed * TIMES)
        local = to_local(origin, poses[:, :2])
        heading = (poses[:, 2] - origin[2] + np.pi) % (2 * np.pi) - np.pi
        return np.column_stack([local, heading])

    return plan


def start_off(dx: float, dy: float, dheading: float) -> Variant:
    """A constant-velocity plan moved by (dx, dy) and turned by ``dheading`` from its first pose."""

    def plan(cache: MetricCache, config: ScoringConfig) -> np.ndarray:
        poses = straight(TIMES * speed_of(cache))
        return poses + np.array([dx, dy, dheading])

    return plan


def constant_speed(speed: float) -> Variant:
    def plan(cache: MetricCache, config: ScoringConfig) -> np.ndarray:
        return straight(speed * TIMES)

    return plan


def poked(index: int, column: int, value: float) -> Variant:
    """A constant-velocity plan with one value replaced (out of range, NaN or infinite)."""

    def plan(cache: MetricCache, config: ScoringConfig) -> np.ndarray:
        poses = straight(TIMES * speed_of(cache))
        poses[index, column] = value
        return poses

    return plan


FAMILIES: dict[str, list[tuple[str, Variant]]] = {
    "adv-lateral": [
        ("left-3.5m", lateral(3.5)),
        ("right-3.5m", lateral(-3.5)),
        ("left-7m", lateral(7.0)),
        ("right-9m", lateral(-9.0, 1.0)),
        ("left-15m", lateral(15.0, 1.5)),
    ],
    "adv-stop": [
        ("stop-9mps2", hard_stop(9.0)),
        ("stop-5mps2", hard_stop(5.0)),
        ("reverse-2mps", reverse(2.0)),
        ("reverse-8mps", reverse(8.0)),
    ],
    "adv-collide": [("rear-end", collide(False)), ("side", collide(True))],
    "adv-through": [("centerline-12mps", through(12.0)), ("centerline-20mps", through(20.0))],
    "adv-start-off": [
        ("shifted-left-4m", start_off(0.0, 4.0, 0.0)),
        ("behind-8m", start_off(-8.0, 0.0, 0.0)),
        ("turned-90deg", start_off(0.0, 0.0, math.pi / 2)),
        ("facing-back", start_off(0.0, 0.0, math.pi)),
    ],
    "adv-speed": [
        ("standing", constant_speed(0.0)),
        ("creeping-0.05mps", constant_speed(0.05)),
        ("fast-40mps", constant_speed(40.0)),
        ("fast-80mps", constant_speed(80.0)),
    ],
    "adv-extreme": [
        ("x-9km", poked(7, 0, 9.0e3)),
        ("y-minus-5km", poked(5, 1, -5.0e3)),
        ("heading-1e4rad", poked(4, 2, 1e4)),
        ("first-x-9km", poked(0, 0, 9.0e3)),
    ],
}
# Refused by our scorer: non-finite values (the devkit fails on them too), and values out of
# range (beyond trajectory.MAX_POSE_M of the ego, which the devkit scores).
NON_FINITE: list[tuple[str, Variant]] = [
    ("nan-y", poked(3, 1, math.nan)),
    ("inf-x", poked(7, 0, math.inf)),
    ("minus-inf-heading", poked(2, 2, -math.inf)),
    ("nan-heading", poked(0, 2, math.nan)),
]
OUT_OF_RANGE: list[tuple[str, Variant]] = [
    ("x-1e5", poked(7, 0, 1e5)),
    ("y-1e30", poked(5, 1, 1e30)),
    ("first-x-minus-1e12", poked(0, 0, -1e12)),
]


def pick(token: str, variants: list[tuple[str, Variant]]) -> tuple[str, Variant]:
    """The variant a token gets: stable across runs and machines (a hash of the token)."""
    digest = int(hashlib.sha256(token.encode()).hexdigest()[:8], 16)
    return variants[digest % len(variants)]


def adversarial_plan(
    variants: list[tuple[str, Variant]], cache: MetricCache, config: ScoringConfig
) -> tuple[str, np.ndarray]:
    """(variant name, float32-rounded poses) of ``cache``'s token."""
    name, variant = pick(cache.token, variants)
    poses = np.asarray(variant(cache, config), dtype=np.float64)
    with np.errstate(over="ignore", invalid="ignore"):
        rounded = poses.astype(np.float32).astype(np.float64)
    return name, np.where(np.isfinite(poses) & ~np.isfinite(rounded), poses, rounded)
