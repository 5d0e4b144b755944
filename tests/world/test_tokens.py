"""``artemis world tokens``: every scene token of a split with its log, frame, command and
layout; a wrong token elsewhere is one plain line."""

from __future__ import annotations

import json
import pickle
from pathlib import Path

import numpy as np
import pytest

from artemis.core.config import DRIVING_COMMANDS
from artemis.world.cli import main as world_main
from artemis.world.navsim.scene import SceneFilter, SceneLoader, UnknownTokenError
from artemis.world.synthetic.config import WorldConfig
from artemis.world.synthetic.generate import generate_split
from artemis.world.tokens import NO_LAYOUT, list_tokens

SPLIT = "listing"
SHOW = SceneFilter(num_history_frames=4, num_future_frames=10, frame_interval=1)


@pytest.fixture(scope="module")
def world(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[dict]]:
    root = tmp_path_factory.mktemp("tokens")
    config = WorldConfig(frames_per_log=(16, 18))
    summaries = list(generate_split(root, SPLIT, 3, 31, config, sensors=False))
    return root, summaries


def frames_of(root: Path, log: str) -> list[dict]:
    with open(root / "navsim_logs" / SPLIT / f"{log}.pkl", "rb") as handle:
        return pickle.load(handle)


def test_rows_name_the_log_frame_command_and_layout(world: tuple[Path, list[dict]]) -> None:
    root, summaries = world
    rows = list_tokens(root, SPLIT, SHOW)
    assert [r.token for r in rows] == SceneLoader(root, SPLIT, SHOW).tokens
    layouts = {s["log_name"]: s["layout"] for s in summaries}
    assert {r.log: r.layout for r in rows} == layouts
    for row in rows:
        frame = frames_of(root, row.log)[row.frame]
        assert frame["token"] == row.token
        assert row.command == DRIVING_COMMANDS[int(np.argmax(frame["driving_command"]))]
        assert row.speed_mps == pytest.approx(np.hypot(*frame["ego_dynamic_state"][:2]), abs=0.01)
        assert 3 <= row.frame <= len(frames_of(root, row.log)) - 11, "a full 4 + 10 window"


def test_all_frames_lists_every_frame(world: tuple[Path, list[dict]]) -> None:
    root, summaries = world
    rows = list_tokens(root, SPLIT, None)
    assert len(rows) == sum(len(s["tokens"]) for s in summaries)
    assert [r.token for r in rows if r.log == summaries[0]["log_name"]] == summaries[0]["tokens"]


def test_data_of_another_source_has_no_layout(world: tuple[Path, list[dict]]) -> None:
    root, _ = world
    (root / "maps" / "synthetic_world.json").rename(root / "maps" / "registry.bak")
    try:
        assert {r.layout for r in list_tokens(root, SPLIT, SHOW)} == {NO_LAYOUT}
    finally:
        (root / "maps" / "registry.bak").rename(root / "maps" / "synthetic_world.json")


def test_cli_table_json_and_command_filter(world: tuple[Path, list[dict]], capsys) -> None:
    root, _ = world
    assert world_main(["tokens", "--data", str(root), "--split", SPLIT]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].split() == ["token", "log", "frame", "command", "layout", "speed_mps"]
    rows = list_tokens(root, SPLIT, SHOW)
    assert len(lines) == 1 + len(rows)
    assert lines[1].split()[:5] == [
        rows[0].token,
        rows[0].log,
        str(rows[0].frame),
        rows[0].command,
        rows[0].layout,
    ]
    command = rows[0].command
    assert world_main(["tokens", "--data", str(root), "--split", SPLIT, "--json"]) == 0
    listed = json.loads(capsys.readouterr().out)
    assert [r["token"] for r in listed] == [r.token for r in rows]
    args = ["tokens", "--data", str(root), "--split", SPLIT, "--command", command, "--json"]
    assert world_main(args) == 0
    picked = json.loads(capsys.readouterr().out)
    assert picked and {r["command"] for r in picked} == {command}


def test_wrong_token_and_split_are_plain_messages(world: tuple[Path, list[dict]], capsys) -> None:
    root, _ = world
    with pytest.raises(KeyError) as excinfo:
        SceneLoader(root, SPLIT, SHOW).get_scene("feedfacefeedface")
    assert isinstance(excinfo.value, UnknownTokenError)
    assert str(excinfo.value).startswith("token feedfacefeedface is not a scene")
    code = world_main(
        ["show", "feedfacefeedface", "--data", str(root), "--split", SPLIT, "--out", "x.png"]
    )
    assert code == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("artemis world show: token feedfacefeedface is not a scene"), err
    assert f"artemis world tokens --data {root} --split {SPLIT}" in err
    assert world_main(["tokens", "--data", str(root), "--split", "nope"]) == 2
    assert "log folder of split 'nope' not found" in capsys.readouterr().err
