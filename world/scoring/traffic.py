"""The two observations of other traffic: 10 Hz log replay (scoring) and PDM-Closed's forecast.

Both follow the devkit's MetricCacheProcessor / PDMObservation (navsim v2): GT boxes
interpolated from 2 Hz to 10 Hz (linear x, y, unwrapped heading, vx, vy; one-sample tracks
held), tracks overlapping the ego at t0 removed, red on-route lane connectors as obstacles
(each 2 Hz status held for the 5 steps that follow it).
"""

from __future__ import annotations

import numpy as np
import shapely
from scipy.interpolate import interp1d

from artemis.world.navsim.scene import Scene
from artemis.world.scoring.config import ScoringConfig
from artemis.world.scoring.observation import (
    RED_LIGHT,
    Observation,
    OccupancyFrame,
    TrackedObject,
)
from artemis.world.scoring.scene_view import Box, frame_boxes
from artemis.world.scoring.states import HEADING, X, Y, box_polygon, normalize_angle


def red_lights(scene: Scene, i: int) -> tuple[list[str], list[shapely.Polygon]]:
    """Tokens ``red_light_<connector id>`` and polygons of the red on-route connectors at ``i``."""
    polygons = scene.map_api.red_light_polygons(scene.traffic_lights(i), scene.route_roadblock_ids)
    return [f"{RED_LIGHT}_{cid}" for cid in polygons], list(polygons.values())


def ego_footprint(state: np.ndarray, config: ScoringConfig) -> shapely.Polygon:
    """Ego box of a rear-axle state."""
    v, h = config.vehicle, state[HEADING]
    return box_polygon(
        state[X] + v.rear_axle_to_center * np.cos(h),
        state[Y] + v.rear_axle_to_center * np.sin(h),
        h,
        v.length,
        v.width,
    )


def _objects(first: dict[str, Box]) -> dict[str, TrackedObject]:
    return {t: TrackedObject(t, b.kind, b.heading, (b.vx, b.vy)) for t, b in first.items()}


def replay_observation(
    scene: Scene, initial_state: np.ndarray, config: ScoringConfig, horizon_s: float | None = None
) -> Observation:
    """Log replay at 10 Hz from the current frame over ``horizon_s`` (the simulation's if None)."""
    dt = config.simulation.interval_length
    n = config.simulation.num_poses if horizon_s is None else round(horizon_s / dt)
    per_frame = round(config.trajectory_interval / dt)
    frames_2hz = list(range(scene.current_index, len(scene.frames)))[: n // per_frame + 1]
    tracks: dict[str, list] = {}
    first: dict[str, Box] = {}
    for k, i in enumerate(frames_2hz):
        for box in frame_boxes(scene, i):
            tracks.setdefault(box.token, []).append(
                [k * config.trajectory_interval, box.x, box.y, box.heading, box.vx, box.vy]
            )
            first.setdefault(box.token, box)
    interps = {}
    for token, rows in tracks.items():
        arr = np.asarray(rows, dtype=np.float64)
        arr[:, 3] = np.unwrap(arr[:, 3])
        fn = interp1d(arr[:, 0], arr[:, 1:], axis=0) if len(arr) > 1 else None
        interps[token] = (arr[0, 0], arr[-1, 0], fn)
    steps: list[list[tuple[str, shapely.Polygon]]] = []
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
        steps.append(items)
    ego = ego_footprint(initial_state, config)
    overlapping = {tok for tok, poly in steps[0] if poly.intersects(ego)}
    lights = [red_lights(scene, i) for i in frames_2hz]
    frames = []
    for step, items in enumerate(steps):
        kept = [(t, p) for t, p in items if t not in overlapping]
        lt, lp = lights[min(step // per_frame, len(lights) - 1)]
        frames.append(OccupancyFrame([t for t, _ in kept] + lt, [p for _, p in kept] + lp))
    return Observation(frames, _objects(first), resolution=1)


def forecast_observation(
    scene: Scene, initial_state: np.ndarray, config: ScoringConfig
) -> Observation:
    """PDM-Closed's own view: current boxes forecast at constant velocity (every 2nd step)."""
    c = config.pdm_closed
    dt = config.simulation.interval_length
    steps = max(config.simulation.num_poses + round(1.0 / dt), c.trajectory_poses)
    center = initial_state[[X, Y]] + config.vehicle.rear_axle_to_center * np.array(
        [np.cos(initial_state[HEADING]), np.sin(initial_state[HEADING])]
    )
    boxes = [
        b
        for b in frame_boxes(scene, scene.current_index)
        if np.hypot(b.x - center[0], b.y - center[1]) <= c.map_radius
    ]
    lt, lp = red_lights(scene, scene.current_index)
    frames = []
    for sample in range(0, steps + c.observation_sample_res, c.observation_sample_res):
        t = sample * dt
        polys = [
            box_polygon(b.x + t * b.vx, b.y + t * b.vy, b.heading, b.length, b.width) for b in boxes
        ]
        frames.append(OccupancyFrame([b.token for b in boxes] + lt, polys + lp))
    ego = ego_footprint(initial_state, config)
    collided = []
    for token in frames[0].intersects(ego):
        if RED_LIGHT in token and not ego.within(frames[0][token]):
            continue
        collided.append(token)
    return Observation(
        frames,
        _objects({b.token: b for b in boxes}),
        resolution=c.observation_sample_res,
        collided=tuple(collided),
    )
