"""Per-token metric cache: 10 Hz observation, PDM-Closed trajectory, centerline, drivable map.

Built from a NAVSIM :class:`Scene` (history frames, the current one, then the future), as the
devkit's MetricCacheProcessor (navsim v2) does: see :mod:`artemis.world.scoring.traffic` for
the observations. Route-roadblock correction is not applied: the route is taken as logged.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from artemis.world.navsim.scene import Scene
from artemis.world.scoring.centerline import centerline_lanes, starting_lane
from artemis.world.scoring.config import ScoringConfig
from artemis.world.scoring.map_view import DrivableMap, map_view
from artemis.world.scoring.metrics import MULTIPLICATIVE, PDMScorer, ScoreContext
from artemis.world.scoring.observation import Path
from artemis.world.scoring.pdm_closed import pdm_closed_trajectory
from artemis.world.scoring.scene_view import ego_state, frame_time_s
from artemis.world.scoring.simulation import simulate
from artemis.world.scoring.states import (
    HEADING,
    STATE_SIZE,
    X,
    Y,
    center_states,
    principal_value,
)
from artemis.world.scoring.traffic import forecast_observation, replay_observation
from artemis.world.scoring.trajectory import reference_states

# Sub-metrics the human filter lifts (set to 1 for the agent where the human scores 0).
FILTERED = (
    *MULTIPLICATIVE,
    "ego_progress",
    "time_to_collision_within_bound",
    "lane_keeping",
    "history_comfort",
)


@dataclass
class MetricCache:
    """Everything scoring one token needs, independent of the planner."""

    token: str
    log_name: str
    start_time_s: float
    initial_state: np.ndarray  # [11] global, rear axle
    pdm_poses: np.ndarray  # [51, 3] PDM-Closed at 10 Hz from t0 (global)
    human_future: np.ndarray  # [8, 3] local to t0
    context: ScoreContext
    human_metrics: dict[str, float] | None = None  # filled on first scoring (planner-free)


def history_states(scene: Scene, config: ScoringConfig) -> np.ndarray:
    """Human past at 10 Hz from -1.5 s up to (excluding) t0, last sample dropped (as HC uses it)."""
    current = scene.current_index
    t0 = frame_time_s(scene, current)
    times = np.array([frame_time_s(scene, i) - t0 for i in range(current + 1)])
    states = np.stack([ego_state(scene, i) for i in range(current + 1)])
    dt = config.simulation.interval_length
    start = max(-config.history_horizon_s, times[0])
    query = (np.arange(round(start * 1e6), 0, round(dt * 1e6)) * 1e-6)[:-1]
    query = np.clip(query, times[0], times[-1])
    out = np.zeros((len(query), STATE_SIZE))
    for col in range(STATE_SIZE):
        values = np.unwrap(states[:, col]) if col == HEADING else states[:, col]
        out[:, col] = np.interp(query, times, values)
    out[:, HEADING] = principal_value(out[:, HEADING])
    return out


def pdm_closed_plan(
    scene: Scene, initial: np.ndarray, config: ScoringConfig
) -> tuple[np.ndarray, Path, dict, DrivableMap]:
    """PDM-Closed from ``initial`` [11] on the scene's map, route and current agents: its
    [trajectory_poses + 1, 3] global poses at 10 Hz, and the centerline, route lanes and
    drivable map it planned on. Needs only the current frame (the closed loop asks it live)."""
    view = map_view(scene.map_api)
    block_ids = [str(b) for b in scene.route_roadblock_ids]
    route = view.route_lanes(block_ids)
    # the devkit's PDMDrivableMap.from_simulation boxes the map around the ego's centre, not
    # its rear axle: far-reaching plans meet the polygons at the box's edge
    centre = center_states(initial, config.vehicle)[[X, Y]]
    dmap = DrivableMap.around(view, centre, config.pdm_closed.map_radius)
    start = starting_lane(initial, route, dmap, config)
    lanes = centerline_lanes(start, route, block_ids, config.pdm_closed.search_depth)
    centerline = Path(np.concatenate([lane.baseline for lane in lanes], axis=0))
    planner_ctx = ScoreContext(
        forecast_observation(scene, initial, config), centerline, list(route), dmap
    )
    pdm = pdm_closed_trajectory(initial, centerline, start.speed_limit, planner_ctx, config)
    return pdm, centerline, route, dmap


def build_metric_cache(scene: Scene, config: ScoringConfig, with_human: bool = True) -> MetricCache:
    """Metric cache of one scene; it needs ``trajectory_poses`` future frames and enough for
    the PDMS v1.1 observation (``pdms_observation_horizon_s``).

    ``with_human`` also scores the GT trajectory once, for the human filter.
    """
    needed = max(
        config.trajectory_poses,
        math.ceil(config.pdms_observation_horizon_s / config.trajectory_interval),
    )
    if scene.num_future_frames < needed:
        raise ValueError(
            f"scene {scene.token}: scoring needs {needed} future frames (trajectory "
            f"{config.trajectory_poses}, PDMS observation {config.pdms_observation_horizon_s} s), "
            f"the window has {scene.num_future_frames}"
        )
    current = scene.current_index
    initial = ego_state(scene, current)
    pdm, centerline, route, dmap = pdm_closed_plan(scene, initial, config)
    ctx = ScoreContext(
        replay_observation(scene, initial, config),
        centerline,
        list(route),
        dmap,
        history_states=history_states(scene, config),
        pdms_observation=replay_observation(
            scene, initial, config, config.pdms_observation_horizon_s
        ),
    )
    cache = MetricCache(
        token=scene.token,
        log_name=scene.log_name,
        start_time_s=frame_time_s(scene, current),
        initial_state=initial,
        pdm_poses=pdm,
        human_future=scene.ego_future_trajectory(config.trajectory_poses),
        context=ctx,
    )
    if with_human:
        human_metrics(cache, config)
    return cache


def human_metrics(cache: MetricCache, config: ScoringConfig) -> dict[str, float]:
    """The human (GT) trajectory's filtered sub-metrics, computed once per cache.

    Scored alone, without history or the v1.1 observation (only v2 sub-metrics are filtered), as
    the devkit does (its HC is 1 and its EP never 0).
    """
    if cache.human_metrics is None:
        ref = reference_states(cache.initial_state, cache.human_future, config, cache.start_time_s)
        states = simulate(ref[None], cache.initial_state, config.simulation, config.vehicle)
        ctx = dataclasses.replace(cache.context.without_history(), pdms_observation=None)
        scores = PDMScorer(config).score(states, ctx)
        cache.human_metrics = {k: float(scores[k][0]) for k in FILTERED}
    return cache.human_metrics
