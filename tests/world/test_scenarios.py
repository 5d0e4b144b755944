"""Scenario labels: the sidecar format, what the world writes, and ``artemis eval --by scenario``."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from artemis.evaluate import main as eval_main
from artemis.world.navsim.logs import load_log
from artemis.world.scenarios import (
    EVENTS,
    FUTURE_FRAMES,
    SCENARIO_DIR,
    ScenarioError,
    ScenarioLabel,
    groups,
    read_scenario,
    read_scenarios,
    write_scenario,
)
from artemis.world.synthetic.config import WorldConfig
from artemis.world.synthetic.generate import (
    WORLD_STREAM,
    generate_split,
    log_layouts,
    split_key,
    tile_network,
    tile_spec,
)
from artemis.world.synthetic.roads import STOP_YIELD
from artemis.world.synthetic.scenario_labels import label_log
from artemis.world.synthetic.simulate import simulate_log

SPLIT = "labels"
SEED = 5151
LOGS = 8


@pytest.fixture(scope="module")
def split(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("scenarios")
    list(generate_split(root, SPLIT, LOGS, SEED, WorldConfig(), sensors=False, workers=2))
    return root


def _simulated(index: int):
    cfg = WorldConfig()
    spec, net_rng = tile_spec(SPLIT, SEED, index, cfg)
    rng = np.random.default_rng(
        np.random.SeedSequence([SEED, split_key(SPLIT), index, WORLD_STREAM])
    )
    return simulate_log(tile_network(spec, net_rng, cfg), cfg, spec.n_frames, rng)


def test_label_round_trip_and_token_window(tmp_path: Path) -> None:
    label = ScenarioLabel("log-a", "cross", "left", {"red_light": [5, 6], "cut_in": [20]})
    path = write_scenario(tmp_path, "s", label)
    assert path == tmp_path / SCENARIO_DIR / "s" / "log-a.json"
    back = read_scenario(path)
    assert back.events["red_light"] == [5, 6] and set(back.events) == set(EVENTS)
    assert label.token_labels(3) == {
        "layout": "cross",
        "manoeuvre": "left",
        "events": ["red_light"],
    }
    assert label.token_labels(6)["events"] == ["red_light"]
    assert label.token_labels(20 - FUTURE_FRAMES)["events"] == ["cut_in"]
    assert label.token_labels(7)["events"] == []


def test_layouts_have_one_home_the_generator_config_still_names() -> None:
    from artemis.world import layouts
    from artemis.world.synthetic import config

    assert config.LAYOUTS is layouts.LAYOUTS == WorldConfig().road.layouts
    with pytest.raises(ScenarioError, match="layout 'ring' not in"):
        ScenarioLabel("log-a", "ring", "left")


def test_bad_sidecars_are_named(tmp_path: Path) -> None:
    with pytest.raises(ScenarioError, match="layout 'spiral'"):
        ScenarioLabel("log-b", "spiral", "left")
    with pytest.raises(ScenarioError, match="unknown events"):
        ScenarioLabel("log-b", "cross", "left", {"meteor": [1]})
    broken = tmp_path / "broken.json"
    broken.write_text("{not json")
    with pytest.raises(ScenarioError, match=r"broken\.json: not a scenario label"):
        read_scenario(broken)


def test_every_log_gets_a_sidecar_outside_the_navsim_folders(split: Path) -> None:
    labels = read_scenarios(split, SPLIT)
    logs = sorted(p.stem for p in (split / "navsim_logs" / SPLIT).iterdir())
    assert sorted(labels) == logs and len(logs) == LOGS
    assert all(p.suffix == ".pkl" for p in (split / "navsim_logs" / SPLIT).iterdir())
    layouts = log_layouts(split, SPLIT)
    assert {log: label.layout for log, label in labels.items()} == layouts
    for log, label in labels.items():
        frames = len(load_log(split / "navsim_logs" / SPLIT / f"{log}.pkl"))
        assert all(0 <= k < frames for ks in label.events.values() for k in ks)


def test_labels_agree_with_the_simulation() -> None:
    """Each label is checked against the simulation it was read from."""
    seen = set()
    for index in range(LOGS):
        sim = _simulated(index)
        label = label_log(sim, f"log{index}")
        seen.add(label.manoeuvre)
        net, plan = sim.net, sim.plan
        route_lanes = {int(x) for x in plan.lane_at}
        for k in label.events.get("red_light", []):
            red = {c for c, is_red in sim.keyframes[k].lights if is_red}
            assert red & route_lanes, (index, k)
        if label.events.get("stop_line"):
            kinds = {
                net.stop_lines[s].kind for lid in route_lanes for s in net.lanes[lid].stop_lines
            }
            assert STOP_YIELD in kinds, index
        if label.manoeuvre == "merge":
            assert net.layout == "merge"
        if label.manoeuvre in ("left", "right"):
            assert any(net.lanes[lid].kind == "connector" for lid in route_lanes), index
        if net.layout in ("straight", "curve"):
            assert label.manoeuvre in ("straight", "lane_change"), index
    assert len(seen) >= 3, seen


def test_a_closed_loop_start_is_labelled_by_the_turn_its_rollout_drives(tmp_path: Path) -> None:
    """A start's manoeuvre is the heading change of the path over the 15 s it drives (the
    junction layouts' roads are straight, so all of it is the junction's), whether the log's
    own label saw that junction or not; the sidecar keeps it and the catalogue uses it."""
    from artemis.world.scenarios import closed_loop_scenarios
    from artemis.world.synthetic import polylines as geo
    from artemis.world.synthetic.scenario_labels import start_stretches

    checked = 0
    for index in range(LOGS):
        sim = _simulated(index)
        if sim.net.layout not in ("cross", "t_junction"):
            continue
        label = label_log(sim, f"log{index}")
        assert set(label.start_manoeuvres) == set(range(len(sim.keyframes)))
        s_tab = geo.arc_length(sim.plan.path)
        headings = np.unwrap(geo.headings(sim.plan.path))
        for k, (s_lo, s_hi) in start_stretches(sim).items():
            inside = np.flatnonzero((s_tab >= s_lo) & (s_tab <= s_hi))
            turn = np.degrees(headings[inside[-1]] - headings[inside[0]])
            if abs(abs(turn) - 45.0) < 10.0:
                continue  # a start inside the junction: the turn is half done
            expected = "left" if turn > 45 else "right" if turn < -45 else "straight"
            got = label.start_manoeuvres[k]
            assert got == expected or (expected == "straight" and got == "lane_change"), (
                index, k, turn, got,
            )  # fmt: skip
            checked += 1
    assert checked > 20
    back = read_scenario(write_scenario(tmp_path, "s", label))
    assert back.start_manoeuvres == label.start_manoeuvres
    tokens = {label.log_name: [f"t{k}" for k in range(len(sim.keyframes))]}
    starts = closed_loop_scenarios({label.log_name: back}, tokens, stride=1)
    assert [s.manoeuvre for s in starts] == [back.start_manoeuvres[s.start_frame] for s in starts]


def test_a_sidecar_without_start_labels_gives_its_starts_the_logs(tmp_path: Path) -> None:
    from artemis.world.scenarios import closed_loop_scenarios

    path = write_scenario(tmp_path, "s", ScenarioLabel("log-a", "cross", "left"))
    data = json.loads(path.read_text())
    del data["start_manoeuvres"]  # as written before per-start labels
    path.write_text(json.dumps(data))
    label = read_scenario(path)
    starts = closed_loop_scenarios({"log-a": label}, {"log-a": [f"t{k}" for k in range(30)]})
    assert starts and {s.manoeuvre for s in starts} == {"left"}


def test_eval_by_scenario_breaks_every_score_down(split: Path, tmp_path: Path, capsys) -> None:
    out = tmp_path / "eval"
    args = [
        "--data",
        str(split),
        "--split",
        SPLIT,
        "--out",
        str(out),
        "--no-progress",
        "--workers",
        "2",
    ]
    assert eval_main([*args, "--planner", "constant-velocity", "--by", "scenario"]) == 0
    printed = capsys.readouterr().out
    assert "scenario" in printed and "layout=" in printed and "EPDMS" in printed
    table = json.loads((out / "by_scenario.json").read_text())["groups"]
    tokens = json.loads((out / "results.json").read_text())["tokens"]
    by_layout = [g for g in table if g["dimension"] == "layout"]
    assert sum(g["tokens"] for g in by_layout) == len(tokens)
    assert sum(g["tokens"] for g in table if g["dimension"] == "manoeuvre") == len(tokens)
    labels = read_scenarios(split, SPLIT)
    for group in by_layout:
        mine = [
            t["pdms"] for t in tokens.values() if labels[t["log_name"]].layout == group["value"]
        ]
        assert group["tokens"] == len(mine)
        assert group["means"]["pdms"] == pytest.approx(float(np.mean(mine)))
    assert {g["dimension"] for g in table} == {"layout", "manoeuvre", "event"}
    assert list(groups({"t": {"layout": "cross", "manoeuvre": "left", "events": []}})) == [
        ("layout", "cross"),
        ("manoeuvre", "left"),
        ("event", "none"),
    ]


def test_eval_by_scenario_without_labels_says_so(split: Path, tmp_path: Path, capsys) -> None:
    bare = tmp_path / "bare"
    shutil.copytree(split, bare)
    shutil.rmtree(bare / SCENARIO_DIR)
    args = ["--data", str(bare), "--split", SPLIT, "--out", str(tmp_path / "o"), "--no-progress"]
    assert eval_main([*args, "--planner", "human", "--by", "scenario"]) == 2
    assert "has no scenario labels" in capsys.readouterr().err


def test_a_scenario_mix_is_drawn_as_asked(tmp_path: Path) -> None:
    from artemis.world.synthetic.ego import route_turn

    cfg = WorldConfig().with_mix({"roundabout": 1, "cross": 1}, {"left": 1})
    list(generate_split(tmp_path, "mix", 6, 61, cfg, sensors=False, workers=2))
    labels = read_scenarios(tmp_path, "mix")
    assert {label.layout for label in labels.values()} <= {"roundabout", "cross"}
    assert log_layouts(tmp_path, "mix") == {log: label.layout for log, label in labels.items()}
    for index in range(6):
        spec, net_rng = tile_spec("mix", 61, index, cfg)
        net = tile_network(spec, net_rng, cfg)
        rng = np.random.default_rng(
            np.random.SeedSequence([61, split_key("mix"), index, WORLD_STREAM])
        )
        route = simulate_log(net, cfg, spec.n_frames, rng).plan.route
        assert route_turn(net, route[0], route[-1]) == "left", index
    with pytest.raises(ValueError, match="unknown"):
        WorldConfig().with_mix({"spiral": 1}, None)
    with pytest.raises(ValueError, match="non-negative weights"):
        WorldConfig().with_mix(None, {"left": 0})
