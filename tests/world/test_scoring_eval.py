"""Evaluation core on navsim-micro: trajectories files, their errors, the on-disk metric cache."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from artemis.world.navsim.scene import SceneLoader
from artemis.world.scoring.cache_store import (
    CacheError,
    build_caches,
    cache_path,
    load_cache,
    read_index,
)
from artemis.world.scoring.config import ScoringConfig
from artemis.world.scoring.evaluate import CSV_COLUMNS, NAVTEST_FILTER, evaluate
from artemis.world.scoring.pdm_score import EPDMS_COLUMNS, PDMS_COLUMNS
from artemis.world.scoring.planners import (
    TrajectoriesPlanner,
    TrajectoryError,
    builtin_planner,
    constant_turn_rate_poses,
    constant_velocity_poses,
    navsim_constant_velocity_poses,
    write_trajectories,
)

CFG = ScoringConfig()
SCORED = (*EPDMS_COLUMNS, "score", *PDMS_COLUMNS, "pdms")


@pytest.fixture(scope="module")
def cache_dir(navsim_micro, tmp_path_factory):
    root = tmp_path_factory.mktemp("metric_cache")
    build_caches(navsim_micro, "mini", root, CFG, NAVTEST_FILTER, workers=2, progress=False)
    return root


@pytest.fixture(scope="module")
def loader(navsim_micro):
    return SceneLoader(navsim_micro, "mini", NAVTEST_FILTER)


def _run(navsim_micro, planner, cache_dir, out=None):
    result = evaluate(navsim_micro, "mini", planner, out, CFG, cache_dir=cache_dir, progress=False)
    return {r["token"]: r for r in result.rows}, result


def test_cache_is_complete_indexed_and_resumable(navsim_micro, cache_dir, loader):
    index = read_index(cache_dir)
    assert sorted(index) == sorted(loader.tokens) and len(index) == 14
    token = loader.tokens[3]
    path = cache_path(cache_dir, index[token], token)
    assert load_cache(path).token == token
    stamp = path.stat().st_mtime_ns
    path_other = cache_path(cache_dir, index[loader.tokens[0]], loader.tokens[0])
    path_other.unlink()
    build_caches(navsim_micro, "mini", cache_dir, CFG, NAVTEST_FILTER, progress=False)
    assert path_other.is_file() and path.stat().st_mtime_ns == stamp  # only the missing one
    other = ScoringConfig(trajectory_interval=0.25)
    with pytest.raises(CacheError, match="another scoring config"):
        build_caches(navsim_micro, "mini", cache_dir, other, NAVTEST_FILTER, progress=False)


def test_trajectory_files_score_like_builtin_planners(navsim_micro, cache_dir, loader, tmp_path):
    scenes = [loader.get_scene(t) for t in loader.tokens]
    files = {
        "human": {s.token: s.ego_future_trajectory(8) for s in scenes},
        "constant-velocity": {
            s.token: navsim_constant_velocity_poses(s.ego_status()[0], CFG) for s in scenes
        },
    }
    for name, poses in files.items():
        path = tmp_path / f"{name}.json"
        write_trajectories(path, poses)
        builtin, _ = _run(navsim_micro, builtin_planner(name, CFG), cache_dir)
        from_file, result = _run(
            navsim_micro, TrajectoriesPlanner.from_file(path, CFG), cache_dir, tmp_path / name
        )
        for token, row in builtin.items():
            for key in SCORED:
                a, b = row[key], from_file[token][key]
                assert (math.isnan(a) and math.isnan(b)) or a == b, (name, token, key)
        assert result.summary["valid"] == 14
    header = (tmp_path / "human" / "results.csv").read_text().splitlines()[0].split(",")
    assert header == ["", *CSV_COLUMNS]
    summary = json.loads((tmp_path / "human" / "summary.json").read_text())
    assert summary["means"]["score"] == pytest.approx(0.8979, abs=1e-4)  # official average


def test_trajectory_file_errors_name_the_problem(navsim_micro, cache_dir, loader, tmp_path):
    good = [[float(i), 0.0, 0.0] for i in range(1, 9)]
    tokens = loader.tokens
    with pytest.raises(TrajectoryError, match=r"token 'a'.*expected 8 poses, got 7"):
        TrajectoriesPlanner({"a": good[:7]}, CFG)
    with pytest.raises(TrajectoryError, match=r"token 'b'.*non-finite values in pose\(s\) \[2\]"):
        TrajectoriesPlanner({"b": [*good[:2], [math.nan, 0, 0], *good[3:]]}, CFG)
    with pytest.raises(TrajectoryError, match=r"token 'c'.*shape \(8, 2\)"):
        TrajectoriesPlanner({"c": [p[:2] for p in good]}, CFG)
    partial = TrajectoriesPlanner({t: good for t in tokens[1:]}, CFG, source="f.json")
    with pytest.raises(TrajectoryError, match=rf"f.json: no trajectory for 1 token.*{tokens[0]}"):
        _run(navsim_micro, partial, cache_dir)
    (tmp_path / "list.json").write_text("[1, 2]")
    with pytest.raises(TrajectoryError, match="expected an object"):
        TrajectoriesPlanner.from_file(tmp_path / "list.json", CFG)
    extra = TrajectoriesPlanner({**{t: good for t in tokens}, "feedbeef": good}, CFG)
    with pytest.warns(UserWarning, match=r"1 token\(s\) are not in the evaluated split.*feedbeef"):
        _, result = _run(navsim_micro, extra, cache_dir)
    assert result.summary["tokens_not_in_split"] == ["feedbeef"]


def test_constant_turn_rate_keeps_speed_and_yaw_rate_on_an_arc() -> None:
    speed, radius = 10.0, 50.0
    poses = constant_turn_rate_poses(speed, speed / radius, CFG)
    t = np.arange(1, 9) * CFG.trajectory_interval
    assert np.allclose(np.hypot(poses[:, 0], poses[:, 1] - radius), radius)
    assert np.allclose(poses[:, 2], speed * t / radius)
    assert poses[-1, 1] > 0  # a positive yaw rate turns left (+y)
    assert np.allclose(
        constant_turn_rate_poses(speed, 0.0, CFG), constant_velocity_poses(speed, CFG)
    )
    right = constant_turn_rate_poses(speed, -speed / radius, CFG)
    assert np.allclose(right[:, 1], -poses[:, 1]) and np.allclose(right[:, 0], poses[:, 0])


def test_constant_turn_rate_scores_the_split(navsim_micro, cache_dir, loader):
    """Yaw rate from the ego status (a_y / |v|), every token scored."""
    planner = builtin_planner("constant-turn-rate", CFG)
    for token in loader.tokens:
        velocity, acceleration, _ = (scene := loader.get_scene(token)).ego_status()
        speed = float(np.hypot(*velocity))
        yaw_rate = acceleration[1] / speed if speed >= 1.0 else 0.0
        expected = constant_turn_rate_poses(speed, yaw_rate, CFG)
        assert np.allclose(planner.plan(scene, None), expected)
    _, result = _run(navsim_micro, planner, cache_dir)
    assert result.summary["valid"] == len(loader.tokens)


def test_caches_built_on_ray_equal_the_process_pool_ones(navsim_micro, cache_dir, tmp_path):
    """The metric caches go through the one runner (core/parallel.run_tasks): a local Ray
    builds the same bytes as the process pool of the fixture."""
    pytest.importorskip("ray", reason="Ray is the sim extra; pip install 'artemis-planner[sim]'")
    tokens = sorted(read_index(cache_dir))[:3]
    logs = build_caches(
        navsim_micro, "mini", tmp_path, CFG, NAVTEST_FILTER, tokens, 2, False, engine="ray"
    )
    assert sorted(logs) == tokens
    for token in tokens:
        ours = cache_path(tmp_path, logs[token], token).read_bytes()
        assert ours == cache_path(cache_dir, logs[token], token).read_bytes()
