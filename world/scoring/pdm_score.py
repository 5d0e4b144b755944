"""Score one planned trajectory against its metric cache; PDMS v1.1 and EPDMS v2 aggregation."""

from __future__ import annotations

import dataclasses
import itertools
import math
from typing import Any

import numpy as np

from artemis.world.scoring.comfort import two_frame_extended_comfort
from artemis.world.scoring.config import ScoringConfig
from artemis.world.scoring.geometry import HEADING, X, Y, to_global
from artemis.world.scoring.metric_cache import MetricCache
from artemis.world.scoring.metrics import MULTIPLICATIVE, PDMScorer
from artemis.world.scoring.simulation import interpolate_poses, poses_to_states, simulate

FILTERED = (
    *MULTIPLICATIVE,
    "ego_progress",
    "time_to_collision_within_bound",
    "lane_keeping",
    "history_comfort",
    "comfort",
)
EPDMS_COLUMNS = (
    *MULTIPLICATIVE,
    "ego_progress",
    "time_to_collision_within_bound",
    "lane_keeping",
    "history_comfort",
    "two_frame_extended_comfort",
)


def reference_states(cache: MetricCache, local_poses: np.ndarray, cfg: ScoringConfig) -> np.ndarray:
    """Planner poses (local, 0.5 s apart) -> [41, 11] reference states at 10 Hz from t0."""
    n = len(local_poses)
    times = np.arange(n + 1) * cfg.trajectory_interval
    poses = np.concatenate(
        [
            cache.initial_state[[X, Y, HEADING]][None],
            to_global(cache.initial_state[[X, Y, HEADING]], local_poses),
        ]
    )
    query = np.arange(cfg.simulation.num_poses + 1) * cfg.simulation.interval_length
    return poses_to_states(interpolate_poses(times, poses, query))


def score_trajectory(
    cache: MetricCache, local_poses: np.ndarray, cfg: ScoringConfig
) -> dict[str, Any]:
    """Sub-metrics of one trajectory [8, 3] (ego frame), with the human filter applied."""
    local_poses = np.asarray(local_poses, dtype=np.float64)
    sim_cfg = cfg.simulation
    pdm_ref = poses_to_states(cache.pdm_poses[: sim_cfg.num_poses + 1])
    agent_ref = reference_states(cache, local_poses, cfg)
    states = simulate(np.stack([pdm_ref, agent_ref]), cache.initial_state, sim_cfg, cfg.vehicle)
    scorer = PDMScorer(cfg)
    raw = scorer.score(states, cache.context)
    result = {k: float(raw[k][1]) for k in FILTERED}
    if cfg.metrics.human_penalty_filter:
        human_ref = reference_states(cache, cache.human_future, cfg)
        human_states = simulate(human_ref[None], cache.initial_state, sim_cfg, cfg.vehicle)
        human_ctx = dataclasses.replace(cache.context, history_states=None)
        human = scorer.score(human_states, human_ctx)
        for key in FILTERED:
            if float(human[key][0]) == 0.0:
                result[key] = 1.0
    result["simulated_states"] = states[1]
    return result


def pdms(row: dict[str, float], cfg: ScoringConfig) -> float:
    """PDMS v1.1: NC·DAC·(5·TTC + 5·EP + 2·C)/12."""
    w = cfg.metrics.pdms_weights
    return (
        row["no_at_fault_collisions"]
        * row["drivable_area_compliance"]
        * (
            w[0] * row["ego_progress"]
            + w[1] * row["time_to_collision_within_bound"]
            + w[2] * row["comfort"]
        )
        / sum(w)
    )


def epdms(row: dict[str, float], cfg: ScoringConfig) -> float:
    """EPDMS v2: NC·DAC·DDC·TLC·(5·TTC + 5·EP + 2·LK + 2·HC + 2·EC)/16; EC dropped when NaN (/14)."""
    w = cfg.metrics.epdms_weights
    terms = [
        row["ego_progress"],
        row["time_to_collision_within_bound"],
        row["lane_keeping"],
        row["history_comfort"],
        row.get("two_frame_extended_comfort", math.nan),
    ]
    num = den = 0.0
    for weight, value in zip(w, terms):
        if not math.isnan(value):
            num += weight * value
            den += weight
    multi = float(np.prod([row[k] for k in MULTIPLICATIVE]))
    return multi * num / den


def extended_comfort(rows: list[dict[str, Any]], cfg: ScoringConfig) -> dict[str, float]:
    """EC per token: against the previous scene of the same log starting <= 0.55 s earlier."""
    out: dict[str, float] = {}
    by_log: dict[str, list[dict[str, Any]]] = {}
    for row in rows:
        by_log.setdefault(row["log_name"], []).append(row)
    dt = cfg.simulation.interval_length
    for group in by_log.values():
        group = sorted(group, key=lambda r: r["start_time_s"])
        for prev, cur in itertools.pairwise(group):
            gap = cur["start_time_s"] - prev["start_time_s"]
            if abs(gap) <= cfg.metrics.ec_max_gap_s and gap > 0:
                out[cur["token"]] = two_frame_extended_comfort(
                    cur["simulated_states"],
                    prev["simulated_states"],
                    round(gap / dt),
                    dt,
                    cfg.comfort,
                    cfg.vehicle,
                )
    return out
