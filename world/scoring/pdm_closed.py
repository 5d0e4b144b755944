"""PDM-Closed: IDM proposals along the centerline (and lateral offsets), simulated, scored.

Follows the devkit's PDMGenerator/BatchIDMPolicy, including its quirks: the leading agent is
refreshed every 2 steps only (step 1 sees the zero-initialised leader), and the leader buffer
is shared across the proposals of one path.
"""

from __future__ import annotations

import numpy as np
import shapely

from artemis.world.scoring.config import ScoringConfig
from artemis.world.scoring.metrics import PDMScorer, ScoreContext
from artemis.world.scoring.observation import RED_LIGHT, Observation, Path
from artemis.world.scoring.simulation import poses_to_states, simulate
from artemis.world.scoring.states import X, Y, box_polygon, normalize_angle

PROGRESS, VELOCITY, LENGTH_REAR = 0, 1, 2


class IDMPolicies:
    """One IDM parameter set per speed-limit fraction."""

    def __init__(self, config: ScoringConfig, speed_limit: float | None):
        c = config.pdm_closed
        limit = speed_limit if speed_limit is not None else c.fallback_target_velocity
        self.target = np.asarray(c.speed_limit_fractions, dtype=np.float64) * limit
        self.config = c

    def propagate(
        self, idm: np.ndarray, lead: np.ndarray, policy: np.ndarray, dt: float
    ) -> np.ndarray:
        c = self.config
        x, v = idm[:, PROGRESS], idm[:, VELOCITY]
        s_star = (
            c.min_gap_to_lead_agent
            + v * c.headway_time
            + v * (v - lead[:, VELOCITY]) / (2 * np.sqrt(c.accel_max * c.decel_max))
        )
        gap = np.maximum(lead[:, PROGRESS] - x - lead[:, LENGTH_REAR], c.min_gap_to_lead_agent)
        accel = c.accel_max * (
            1 - (v / self.target[policy]) ** c.acceleration_exponent - (s_star / gap) ** 2
        )
        accel = np.clip(accel, -c.decel_max, c.accel_max)
        return np.stack([x + dt * v, v + dt * accel], axis=-1)


def _lead_velocity(ego_heading: float, obj) -> float:
    if not obj.is_agent:
        return 0.0
    return obj.speed * float(np.cos(normalize_angle(obj.heading - ego_heading)))


class _PathUnroll:
    """IDM unrolling of all policies along one path (state kept so the winner can continue)."""

    def __init__(
        self,
        path: Path,
        policies: IDMPolicies,
        initial_state: np.ndarray,
        observation: Observation,
        config: ScoringConfig,
    ):
        self.path, self.policies, self.obs, self.config = path, policies, observation, config
        total = config.pdm_closed.trajectory_poses
        n = len(policies.target)
        self.idm = np.zeros((n, total + 1, 2))
        self.lead = np.zeros((n, total + 1, 3))
        self.poses = np.zeros((n, total + 1, 3))
        progress0 = float(path.project(initial_state[[X, Y]][None])[0])
        self.idm[:, 0] = (progress0, initial_state[3])
        self.poses[:, 0] = path.interpolate(np.array([progress0]))[0]
        dt = config.simulation.interval_length
        reach = progress0 + abs(float(np.max(policies.target))) * total * dt
        self.corridor = path.substring(progress0, reach).buffer(
            config.vehicle.width / 2, cap_style="square"
        )

    def run(self, rows: np.ndarray, t_from: int, t_to: int) -> None:
        """Advance the proposals ``rows`` (policy indices) over steps t_from..t_to."""
        config, obs, path = self.config, self.obs, self.path
        dt = config.simulation.interval_length
        for t in range(t_from, t_to + 1):
            if t % config.pdm_closed.leading_agent_update_rate != 0:
                self.lead[rows, t] = self.lead[rows, t - 1]
            else:
                frame = obs[t]
                progress = {}
                for token in frame.intersects(self.corridor):
                    if token not in obs.collided:
                        progress[token] = float(
                            path.project(np.array(frame[token].centroid.coords))[0]
                        )
                buffer = np.zeros(3)  # shared by the proposals of this step, as in the devkit
                for j in rows:
                    ego_progress = self.idm[j, t - 1, PROGRESS]
                    ahead = [tok for tok, pr in progress.items() if pr > ego_progress]
                    if ahead:
                        pose = self.poses[j, t - 1]
                        ego_poly = _footprint(pose, config)
                        dists = [ego_poly.distance(frame[tok]) for tok in ahead]
                        k = int(np.argmin(dists))
                        buffer[PROGRESS] = ego_progress + dists[k]
                        if RED_LIGHT not in ahead[k]:
                            buffer[VELOCITY] = _lead_velocity(pose[2], obs.objects[ahead[k]])
                    else:
                        buffer[PROGRESS] = path.length
                        buffer[LENGTH_REAR] = config.vehicle.length / 2
                    self.lead[j, t] = buffer
            self.idm[rows, t] = self.policies.propagate(
                self.idm[rows, t - 1], self.lead[rows, t], rows, dt
            )
            self.poses[rows, t] = path.interpolate(self.idm[rows, t, PROGRESS])


def _footprint(pose: np.ndarray, config: ScoringConfig) -> shapely.Polygon:
    v = config.vehicle
    c, s = np.cos(pose[2]), np.sin(pose[2])
    return box_polygon(
        pose[0] + v.rear_axle_to_center * c,
        pose[1] + v.rear_axle_to_center * s,
        pose[2],
        v.length,
        v.width,
    )


def pdm_closed_trajectory(
    initial_state: np.ndarray,
    centerline: Path,
    speed_limit: float | None,
    ctx: ScoreContext,
    config: ScoringConfig,
) -> np.ndarray:
    """Best PDM-Closed proposal as [trajectory_poses+1, 3] poses at 10 Hz from t0."""
    paths = [centerline] + [centerline.offset(o) for o in config.pdm_closed.lateral_offsets]
    policies = IDMPolicies(config, speed_limit)
    n_prop = config.simulation.num_poses
    rows = np.arange(len(policies.target))
    unrolls = [_PathUnroll(p, policies, initial_state, ctx.observation, config) for p in paths]
    for unroll in unrolls:
        unroll.run(rows, 1, n_prop)
    poses = np.concatenate([u.poses[:, : n_prop + 1] for u in unrolls], axis=0)
    simulated = simulate(poses_to_states(poses), initial_state, config.simulation, config.vehicle)
    scores = PDMScorer(config).score(simulated, ctx)["pdm_score"]
    best = int(np.argmax(scores))
    lat, lon = divmod(best, len(rows))
    unrolls[lat].run(np.array([lon]), n_prop + 1, config.pdm_closed.trajectory_poses)
    return unrolls[lat].poses[lon]
