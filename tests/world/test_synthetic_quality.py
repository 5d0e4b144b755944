"""The synthetic world as a benchmark: the logged expert is compliant by the scorer and moves.

A few small logs of the junction layouts (where expert bugs show: turns, stop lines, signals,
yielding) are generated without sensor files and every token's human trajectory is scored
alone, unfiltered, as the human filter does.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from artemis.world.navsim.scene import SceneLoader
from artemis.world.scoring.config import ScoringConfig
from artemis.world.scoring.evaluate import NAVTEST_FILTER
from artemis.world.scoring.metric_cache import build_metric_cache
from artemis.world.synthetic.config import WorldConfig
from artemis.world.synthetic.generate import generate_split

LOGS = 4
JUNCTIONS = ("t_junction", "cross", "roundabout", "merge")


@pytest.fixture(scope="module")
def human_rows(tmp_path_factory: pytest.TempPathFactory) -> list[dict]:
    root: Path = tmp_path_factory.mktemp("quality")
    base = WorldConfig(frames_per_log=(19, 21))
    cfg = replace(base, road=replace(base.road, layouts=JUNCTIONS))
    list(generate_split(root, "quality", LOGS, 31, cfg, sensors=False))
    scoring = ScoringConfig()
    loader = SceneLoader(root, "quality", NAVTEST_FILTER)
    rows = []
    for token in loader.tokens:
        scene = loader.get_scene(token)
        cache = build_metric_cache(scene, scoring)
        speed = float(np.hypot(*scene.ego_status()[0][:2]))
        rows.append({"token": token, "log": scene.log_name, "speed": speed, **cache.human_metrics})
    return rows


def test_split_without_sensors_has_logs_and_maps_only(tmp_path: Path) -> None:
    list(generate_split(tmp_path, "bare", 1, 5, WorldConfig(), sensors=False))
    assert list((tmp_path / "navsim_logs" / "bare").glob("*.pkl"))
    assert list((tmp_path / "maps").rglob("map.gpkg"))
    assert not list((tmp_path / "sensor_blobs").rglob("*.jpg"))


def test_every_log_is_scored(human_rows: list[dict]) -> None:
    assert len({r["log"] for r in human_rows}) == LOGS


@pytest.mark.parametrize(
    "metric",
    [
        "no_at_fault_collisions",
        "drivable_area_compliance",
        "driving_direction_compliance",
        "traffic_light_compliance",
    ],
)
def test_human_is_compliant(human_rows: list[dict], metric: str) -> None:
    bad = [(r["log"][-11:], r["token"]) for r in human_rows if r[metric] < 1.0]
    assert not bad, f"human {metric} < 1 on {len(bad)}/{len(human_rows)} tokens: {bad}"


def test_human_keeps_its_lane(human_rows: list[dict]) -> None:
    share = np.mean([r["lane_keeping"] for r in human_rows])
    assert share >= 0.95, f"human lane keeping {share:.3f}"


def test_ego_moves_on_most_tokens(human_rows: list[dict]) -> None:
    moving = np.mean([r["speed"] > 1.0 for r in human_rows])
    assert moving >= 0.75, f"ego moves (> 1 m/s) on only {moving:.0%} of tokens"
