"""The closed-loop scenario catalogue (world/scenarios.py): starts inside the logs, the same
catalogue for the same split and seed, and a stratified draw in a fixed mix."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import pytest

from artemis.world.layouts import LAYOUTS
from artemis.world.navsim.scene import SceneLoader
from artemis.world.scenarios import (
    HISTORY_FRAMES,
    SCORED_FUTURE_FRAMES,
    ClosedLoopScenario,
    ScenarioLabel,
    closed_loop_scenarios,
    list_closed_loop,
    stratified_draw,
)
from artemis.world.scoring.evaluate import NAVTEST_FILTER
from artemis.world.synthetic.config import WorldConfig
from artemis.world.synthetic.generate import generate_split


def _generate(root: Path) -> None:
    list(generate_split(root, "cl", 4, 11, WorldConfig(), sensors=False))


def test_starts_keep_history_and_future_inside_the_log() -> None:
    labels = {"log": ScenarioLabel("log", LAYOUTS[0], "left", {"red_light": [14, 15]})}
    tokens = {"log": [f"t{k}" for k in range(30)]}
    found = closed_loop_scenarios(labels, tokens, stride=5, horizon_frames=6)
    assert [s.start_frame for s in found] == [3, 8, 13, 18]
    assert all(s.start_frame >= HISTORY_FRAMES for s in found)
    assert all(s.start_frame + SCORED_FUTURE_FRAMES < 30 for s in found)
    assert found[0].token == "t3" and found[0].scenario_id == "log@003"
    assert [s.events for s in found] == [(), ("red_light",), ("red_light",), ()]
    with pytest.raises(ValueError, match="stride"):
        closed_loop_scenarios(labels, tokens, stride=0)


def test_the_same_split_and_seed_give_the_same_catalogue(tmp_path: Path) -> None:
    _generate(tmp_path / "a")
    _generate(tmp_path / "b")
    first = list_closed_loop(tmp_path / "a", "cl")
    assert first and first == list_closed_loop(tmp_path / "b", "cl")
    assert {s.log_name for s in first} == {
        p.stem for p in (tmp_path / "a/navsim_logs/cl").iterdir()
    }
    # every start is a scored navtest scene, so open loop can score the same frame
    scored = set(SceneLoader(tmp_path / "a", "cl", NAVTEST_FILTER).tokens)
    assert {s.token for s in first} <= scored


def _catalogue() -> list[ClosedLoopScenario]:
    out = []
    for layout in LAYOUTS[:3]:
        for manoeuvre, n in (("left", 20), ("straight", 4)):
            out += [
                ClosedLoopScenario(f"{layout}-{manoeuvre}-{i}", 3, "t", layout, manoeuvre, ())
                for i in range(n)
            ]
    return out


def test_the_draw_splits_layouts_equally_then_manoeuvres() -> None:
    drawn = stratified_draw(_catalogue(), 12, seed=3)
    assert len(drawn) == 12 and len({s.scenario_id for s in drawn}) == 12
    assert Counter(s.stratum for s in drawn) == {
        (layout, manoeuvre): 2 for layout in LAYOUTS[:3] for manoeuvre in ("left", "straight")
    }
    assert drawn == stratified_draw(_catalogue(), 12, seed=3)
    assert drawn != stratified_draw(_catalogue(), 12, seed=4)


def test_a_short_stratum_gives_what_it_has_and_the_rest_goes_elsewhere() -> None:
    drawn = stratified_draw(_catalogue(), 48, seed=0)
    counts = Counter(s.stratum for s in drawn)
    assert all(counts[(layout, "straight")] == 4 for layout in LAYOUTS[:3])
    assert sum(counts.values()) == 48
    assert len(stratified_draw(_catalogue(), 10_000)) == len(_catalogue())


def test_layout_weights_fix_the_mix() -> None:
    weights = {LAYOUTS[0]: 2.0, LAYOUTS[1]: 1.0, LAYOUTS[2]: 1.0}
    counts = Counter(s.layout for s in stratified_draw(_catalogue(), 16, layout_weights=weights))
    assert counts == {LAYOUTS[0]: 8, LAYOUTS[1]: 4, LAYOUTS[2]: 4}
    with pytest.raises(ValueError, match="unknown layouts"):
        stratified_draw(_catalogue(), 4, layout_weights={"moon": 1.0})
