"""Score one planned trajectory against its metric cache; PDMS v1.1 and EPDMS v2 aggregation."""

from __future__ import annotations

import itertools
import math
from typing import Any

import numpy as np

from artemis.world.scoring.comfort import two_frame_extended_comfort
from artemis.world.scoring.config import ScoringConfig
from artemis.world.scoring.metric_cache import FILTERED, MetricCache, human_metrics
from artemis.world.scoring.metrics import MULTIPLICATIVE, PDMScorer
from artemis.world.scoring.simulation import simulate
from artemis.world.scoring.trajectory import (
    check_poses,
    pdm_reference_states,
    reference_states,
)

EPDMS_COLUMNS = (*FILTERED, "two_frame_extended_comfort")
# PDMS v1.1 sub-metrics (no human filter in v1.1): column -> scorer output.
PDMS_SOURCES = {
    "pdms_no_at_fault_collisions": "no_at_fault_collisions",
    "pdms_drivable_area_compliance": "drivable_area_compliance",
    "pdms_ego_progress": "ego_progress_v1",
    "pdms_time_to_collision_within_bound": "time_to_collision_within_bound_v1",
    "pdms_comfort": "comfort",
}
PDMS_COLUMNS = tuple(PDMS_SOURCES)


def score_trajectory(cache: MetricCache, local_poses: Any, config: ScoringConfig) -> dict[str, Any]:
    """EPDMS sub-metrics (human filter applied) and PDMS v1.1 ones of one [8, 3] trajectory."""
    local_poses = check_poses(local_poses, config, f"token {cache.token}")
    sim_cfg = config.simulation
    pdm_ref = pdm_reference_states(cache.pdm_poses, config, cache.start_time_s)
    agent_ref = reference_states(cache.initial_state, local_poses, config, cache.start_time_s)
    states = simulate(np.stack([pdm_ref, agent_ref]), cache.initial_state, sim_cfg, config.vehicle)
    return score_states(cache, states, config)


def score_states(cache: MetricCache, states: np.ndarray, config: ScoringConfig) -> dict[str, Any]:
    """:func:`score_trajectory` from simulated proposals [2, T, 11] (PDM-Closed's, then the
    plan's), e.g. another simulator's, to tell a scoring difference from a simulation one."""
    if cache.context.pdms_observation is None:
        raise ValueError(
            f"token {cache.token}: metric cache has no PDMS v1.1 observation (built by an older "
            "scorer); rebuild it"
        )
    raw = PDMScorer(config).score(states, cache.context)
    result: dict[str, Any] = {k: float(raw[k][1]) for k in FILTERED}
    if config.metrics.human_penalty_filter:
        for key, value in human_metrics(cache, config).items():
            if value == 0.0:
                result[key] = 1.0
    for column, source in PDMS_SOURCES.items():
        result[column] = float(raw[source][1])
    result["simulated_states"] = states[1]
    return result


def pdms(row: dict[str, float], config: ScoringConfig) -> float:
    """PDMS v1.1: NC·DAC·(5·TTC + 5·EP + 2·C)/12 from the ``pdms_*`` columns."""
    w = config.metrics.pdms_weights
    return (
        row["pdms_no_at_fault_collisions"]
        * row["pdms_drivable_area_compliance"]
        * (
            w[0] * row["pdms_ego_progress"]
            + w[1] * row["pdms_time_to_collision_within_bound"]
            + w[2] * row["pdms_comfort"]
        )
        / sum(w)
    )


def epdms(row: dict[str, float], config: ScoringConfig) -> float:
    """EPDMS v2: NC·DAC·DDC·TLC·(5·TTC + 5·EP + 2·LK + 2·HC + 2·EC)/16; EC dropped when NaN (/14)."""
    w = config.metrics.epdms_weights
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


def extended_comfort(rows: list[dict[str, Any]], config: ScoringConfig) -> dict[str, float]:
    """EC per token: against the previous scene of the same log starting <= 0.55 s earlier."""
    out: dict[str, float] = {}
    by_log: dict[str, list[dict[str, Any]]] = {}
    for row in rows:
        by_log.setdefault(row["log_name"], []).append(row)
    dt = config.simulation.interval_length
    for group in by_log.values():
        group = sorted(group, key=lambda r: r["start_time_s"])
        for prev, cur in itertools.pairwise(group):
            gap = cur["start_time_s"] - prev["start_time_s"]
            if abs(gap) <= config.metrics.ec_max_gap_s and gap > 0:
                out[cur["token"]] = two_frame_extended_comfort(
                    cur["simulated_states"],
                    prev["simulated_states"],
                    round(gap / dt),
                    dt,
                    config.comfort,
                    config.vehicle,
                )
    return out


def finalize_rows(rows: list[dict[str, Any]], config: ScoringConfig) -> None:
    """Add EC (NaN without a predecessor), ``score`` (EPDMS) and ``pdms`` to every row in place.

    Rows need ``token``, ``log_name``, ``start_time_s`` and ``simulated_states``.
    """
    ec = extended_comfort(rows, config)
    for row in rows:
        row["two_frame_extended_comfort"] = ec.get(row["token"], math.nan)
        row["score"] = epdms(row, config)
        row["pdms"] = pdms(row, config)
