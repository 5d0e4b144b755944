"""THE KEY TEST (issue 8): our EPDMS matches the official NAVSIM devkit on navsim-micro."""

from __future__ import annotations

import csv
import math

import pytest

from artemis.world.navsim.scene import SceneFilter, SceneLoader
from artemis.world.scoring.config import ScoringConfig
from artemis.world.scoring.metric_cache import build_metric_cache
from artemis.world.scoring.pdm_score import EPDMS_COLUMNS, finalize_rows, score_trajectory
from artemis.world.scoring.planners import navsim_constant_velocity_poses

TOL = 1e-6  # measured: 0 on every token and sub-metric (issue 32)


@pytest.fixture(scope="module")
def caches(navsim_micro):
    cfg = ScoringConfig()
    loader = SceneLoader(navsim_micro, "mini", SceneFilter(4, 10, frame_interval=1))
    out = [build_metric_cache(loader.get_scene(t), cfg) for t in loader.tokens]
    return cfg, out


def _score(cfg, caches, planner):
    rows = []
    for cache in caches:
        row = score_trajectory(cache, planner(cache), cfg)
        row.update(token=cache.token, log_name=cache.log_name, start_time_s=cache.start_time_s)
        rows.append(row)
    finalize_rows(rows, cfg)
    return {r["token"]: r for r in rows}


def _constant_velocity(cache):
    """navsim's agent's poses, from the (float32) ego velocity of the initial state."""
    return navsim_constant_velocity_poses(cache.initial_state[3:5], ScoringConfig())


@pytest.mark.parametrize(
    ("csv_name", "planner"),
    [
        ("human_agent.csv", lambda c: c.human_future),
        ("constant_velocity_agent.csv", _constant_velocity),
    ],
)
def test_matches_official(navsim_micro, caches, csv_name, planner):
    cfg, cache_list = caches
    ours = _score(cfg, cache_list, planner)
    with open(navsim_micro / "official" / csv_name) as handle:
        official = list(csv.DictReader(handle))
    tokens = [r["token"] for r in official if r["token"] != "average_all_frames"]
    assert sorted(tokens) == sorted(ours), "token sets differ"
    for row in official:
        if row["token"] == "average_all_frames":
            continue
        mine = ours[row["token"]]
        for key in (*EPDMS_COLUMNS, "score"):
            want = float(row[key]) if row[key] != "" else math.nan
            got = mine[key]
            if math.isnan(want):
                assert math.isnan(got), (row["token"], key)
            else:
                assert abs(got - want) <= TOL, (row["token"], key, got, want)
