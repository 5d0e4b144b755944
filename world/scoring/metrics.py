"""The PDM scorer: every sub-metric for a batch of simulated trajectories.

Index conventions follow the devkit: ``states`` is [P, 41, 11] (10 Hz, 4 s), the observation
has a frame per step, the centerline is PDM-Closed's path. Values are per proposal. PDMS v1.1's
TTC (``time_to_collision_within_bound_v1``) is scored against the context's 5 s
``pdms_observation`` when it has one.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
import shapely

from artemis.world.scoring.comfort import is_comfortable
from artemis.world.scoring.config import ScoringConfig
from artemis.world.scoring.map_view import (
    LAYER_CARPARK,
    LAYER_INTERSECTION,
    LAYER_LANE,
    LAYER_ROADBLOCK,
    DrivableMap,
)
from artemis.world.scoring.observation import RED_LIGHT, Observation, Path
from artemis.world.scoring.states import (
    CENTER,
    FRONT_LEFT,
    HEADING,
    VX,
    VY,
    X,
    Y,
    coords_to_polygons,
    ego_coords,
    relative_angle,
)

MULTIPLICATIVE = (
    "no_at_fault_collisions",
    "drivable_area_compliance",
    "driving_direction_compliance",
    "traffic_light_compliance",
)
WEIGHTED = ("ego_progress", "time_to_collision_within_bound", "lane_keeping", "history_comfort")


@dataclass
class ScoreContext:
    """Everything besides the states that the metrics read (one token's metric cache)."""

    observation: Observation
    centerline: Path
    route_lane_ids: list[str]
    drivable_map: DrivableMap
    history_states: np.ndarray | None = None  # [H, 11] human past for history comfort
    pdms_observation: Observation | None = None  # v1.1's longer log replay, for its TTC

    def without_history(self) -> ScoreContext:
        return dataclasses.replace(self, history_states=None)


class PDMScorer:
    """Computes NC, DAC, DDC, TLC, EP, TTC, LK, HC (and comfort C) for a batch."""

    def __init__(self, config: ScoringConfig):
        self.config = config

    def score(self, states: np.ndarray, ctx: ScoreContext) -> dict[str, np.ndarray]:
        """Return every sub-metric [P], the raw progress and the PDM score (EC excluded)."""
        self._states, self._ctx = states, ctx
        self._n = states.shape[0]
        self._coords = ego_coords(states, self.config.vehicle)
        self._polygons = coords_to_polygons(self._coords)
        self._areas()
        out: dict[str, np.ndarray] = {}
        out["no_at_fault_collisions"] = self._collisions()
        out["drivable_area_compliance"] = np.where(self._non_drivable.any(-1), 0.0, 1.0)
        out["traffic_light_compliance"] = self._traffic_lights()
        out["driving_direction_compliance"] = self._driving_direction()
        out["progress_raw"] = self._progress()
        v2_last = states.shape[1] - 1 - int(self._ttc_offsets().max())
        out["time_to_collision_within_bound"] = self._ttc(ctx.observation, v2_last)
        if ctx.pdms_observation is not None:
            out["time_to_collision_within_bound_v1"] = self._ttc(
                ctx.pdms_observation, states.shape[1] - 1
            )
        out["lane_keeping"] = self._lane_keeping()
        out["history_comfort"] = self._history_comfort()
        dt = self.config.simulation.interval_length
        out["comfort"] = is_comfortable(states, dt, self.config.pdms_comfort, self.config.vehicle)
        multi = np.prod([out[k] for k in MULTIPLICATIVE], axis=0)
        out["ego_progress"] = normalized_progress(out["progress_raw"], multi, self.config)
        v1_multi = out["no_at_fault_collisions"] * out["drivable_area_compliance"]
        out["ego_progress_v1"] = normalized_progress_v1(out["progress_raw"], v1_multi, self.config)
        w = self.config.metrics.epdms_weights
        weighted = (
            w[0] * out["ego_progress"]
            + w[1] * out["time_to_collision_within_bound"]
            + w[2] * out["lane_keeping"]
            + w[3] * out["history_comfort"]
        )
        out["pdm_score"] = multi * weighted / sum(w[:4])
        return out

    def _areas(self) -> None:
        dmap = self._ctx.drivable_map
        inside = dmap.points_in_polygons(self._coords).transpose(1, 2, 0, 3)  # P, T, poly, 5
        corners, center = inside[..., :CENTER], inside[..., CENTER]
        area_idx = dmap.indices((LAYER_ROADBLOCK, LAYER_INTERSECTION, LAYER_CARPARK))
        lane_idx = dmap.indices((LAYER_LANE,))
        route = set(self._ctx.route_lane_ids)
        route_idx = [i for i in lane_idx if dmap.tokens[i] in route]
        lane_counts = corners[:, :, lane_idx].sum(-1)
        multi = ((lane_counts > 0).sum(-1) > 1) & np.all(lane_counts != 4, axis=-1)
        self._multi_lane = multi
        self._non_drivable = (corners[:, :, area_idx].sum(-2) > 0).sum(-1) < 4
        self._oncoming = center[..., route_idx].sum(-1) == 0

    def _collision_type_at_fault(self, p: int, t: int, token: str) -> bool | None:
        """True at fault, False not at fault (token ignored afterwards)."""
        obs = self._ctx.observation
        state = self._states[p, t]
        obj = obs.objects[token]
        poly = obs[t][token]
        if np.hypot(state[VX], state[VY]) <= self.config.metrics.collision_stopped_speed:
            return False
        stopped = (not obj.is_agent) or obj.speed <= self.config.metrics.collision_stopped_speed
        if stopped:
            return True
        centroid = np.array(poly.centroid.coords[0])
        if relative_angle(state[[X, Y, HEADING]], centroid) > np.deg2rad(
            self.config.metrics.behind_angle_deg
        ):
            return False
        ring = self._polygons[p, t].exterior.coords
        if shapely.LineString([ring[0], ring[3]]).intersects(poly):
            return True
        return bool(self._multi_lane[p, t] or self._non_drivable[p, t])

    def _collisions(self) -> np.ndarray:
        obs = self._ctx.observation
        scores = np.ones(self._n)
        ignored = [set(obs.collided) for _ in range(self._n)]
        for t in range(self._states.shape[1]):
            frame = obs[t]
            for p, g in zip(*frame.query(self._polygons[:, t])):
                token = frame.tokens[g]
                if RED_LIGHT in token or token in ignored[p]:
                    continue
                if self._collision_type_at_fault(p, t, token):
                    value = (
                        0.0
                        if obs.objects[token].is_agent
                        else self.config.metrics.static_collision_score
                    )
                    scores[p] = min(scores[p], value)
                else:
                    ignored[p].add(token)
        return scores

    def _traffic_lights(self) -> np.ndarray:
        obs = self._ctx.observation
        scores = np.ones(self._n)
        for t in range(self._states.shape[1]):
            frame = obs[t]
            for p, g in zip(*frame.query(self._polygons[:, t])):
                if frame.tokens[g].startswith(RED_LIGHT):
                    scores[p] = 0.0
        return scores

    def _driving_direction(self) -> np.ndarray:
        m = self.config.metrics
        centers = self._coords[:, :, CENTER]
        step = np.zeros(centers.shape[:2])
        step[:, 1:] = np.linalg.norm(np.diff(centers, axis=1), axis=-1)
        mask = self._oncoming.copy()
        if m.ddc_exclude_intersections:
            dmap = self._ctx.drivable_map
            for p in range(self._n):
                for t in range(centers.shape[1]):
                    if mask[p, t] and dmap.in_layer(centers[p, t], LAYER_INTERSECTION):
                        mask[p, t] = False
        step[~mask] = 0.0
        horizon = int(m.driving_direction_horizon_s / self.config.simulation.interval_length)
        windows = np.stack(
            [step[:, max(0, t - horizon) : t + 1].sum(-1) for t in range(step.shape[1])], axis=-1
        ).max(-1)
        return np.where(
            windows < m.driving_direction_compliance,
            1.0,
            np.where(windows < m.driving_direction_violation, 0.5, 0.0),
        )

    def _progress(self) -> np.ndarray:
        centers = self._coords[:, :, CENTER]
        start = self._ctx.centerline.project(centers[:, 0])
        end = self._ctx.centerline.project(centers[:, -1])
        return np.clip(end - start, 0.0, None)

    def _ttc_offsets(self) -> np.ndarray:
        m = self.config.metrics
        return np.arange(0, int(m.ttc_horizon_s * 10), m.ttc_step)

    def _ttc(self, obs: Observation, last: int) -> np.ndarray:
        """TTC over steps 0..``last``, each projected box tested against ``obs`` ahead in time.

        v2 stops at the last step whose projections stay inside the 4 s simulation (31); v1.1
        checks every step (40) against its 5 s observation.
        """
        m = self.config.metrics
        dt = self.config.simulation.interval_length
        offsets = self._ttc_offsets()
        needed = last + int(offsets.max()) + 1
        if len(obs) < needed:
            raise ValueError(
                f"TTC up to step {last} needs an observation of {needed} steps, it has {len(obs)}"
            )
        coords = self._coords.copy()
        coords[:, :, CENTER] = coords[:, :, FRONT_LEFT]
        speeds = np.hypot(self._states[..., VX], self._states[..., VY])
        heading = self._states[..., HEADING]
        dxy = np.stack([np.cos(heading) * speeds, np.sin(heading) * speeds], axis=-1)
        shifted = (
            coords[:, :, None] + dxy[:, :, None, None] * (offsets * dt)[None, None, :, None, None]
        )
        polys = shapely.polygons(shifted)
        scores = np.ones(self._n)
        ignored = [set(obs.collided) for _ in range(self._n)]
        dmap = self._ctx.drivable_map
        for t in range(last + 1):
            for k, off in enumerate(offsets):
                frame = obs[t + int(off)]
                for p, g in zip(*frame.query(polys[:, t, k])):
                    token = frame.tokens[g]
                    if (
                        RED_LIGHT in token
                        or token in ignored[p]
                        or speeds[p, t] < m.ttc_stopped_speed
                    ):
                        continue
                    ego = self._states[p, t, [X, Y, HEADING]]
                    centroid = np.array(frame[token].centroid.coords[0])
                    angle = relative_angle(ego, centroid)
                    ahead = angle < np.deg2rad(m.ahead_angle_deg)
                    behind = angle > np.deg2rad(m.behind_angle_deg)
                    risky = (
                        self._multi_lane[p, t]
                        or self._non_drivable[p, t]
                        or dmap.in_layer(ego[:2], LAYER_INTERSECTION)
                    )
                    if ahead or (risky and not behind):
                        scores[p] = 0.0
                    else:
                        ignored[p].add(token)
        return scores

    def _lane_keeping(self) -> np.ndarray:
        m = self.config.metrics
        needed = int(np.ceil(m.lane_keeping_window_s / self.config.simulation.interval_length))
        line = self._ctx.centerline.linestring
        dmap = self._ctx.drivable_map
        scores = np.ones(self._n)
        for p in range(self._n):
            count = 0
            for t in range(self._states.shape[1]):
                center = self._coords[p, t, CENTER]
                if dmap.in_layer(center, LAYER_INTERSECTION):
                    continue
                count = (
                    count + 1
                    if shapely.Point(center).distance(line) > m.lane_keeping_deviation
                    else 0
                )
                if count >= needed:
                    scores[p] = 0.0
                    break
        return scores

    def _history_comfort(self) -> np.ndarray:
        history = self._ctx.history_states
        if history is None:
            return np.ones(self._n)
        padded = np.concatenate([np.repeat(history[None], self._n, axis=0), self._states], axis=1)
        dt = self.config.simulation.interval_length
        return is_comfortable(padded, dt, self.config.comfort, self.config.vehicle)


def normalized_progress(
    raw: np.ndarray, multiplicative: np.ndarray, config: ScoringConfig
) -> np.ndarray:
    """EP (v2 HEAD): raw / max(raw * multiplicative), clipped to [0, 1]; 1 when that max <= 5 m."""
    best = float(np.max(raw * multiplicative))
    if best > config.metrics.progress_distance_threshold:
        return np.clip(raw / best, 0.0, 1.0)
    return np.ones_like(raw)


def normalized_progress_v1(
    raw: np.ndarray, multiplicative: np.ndarray, config: ScoringConfig
) -> np.ndarray:
    """EP (v1.1): raw·m / max(raw·m) when that max > 5 m, else 1; 0 wherever m (NC·DAC) is 0."""
    weighted = raw * multiplicative
    best = float(np.max(weighted))
    if best > config.metrics.progress_distance_threshold:
        return weighted / best
    return np.where(multiplicative == 0.0, 0.0, 1.0)
