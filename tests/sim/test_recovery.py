"""Recovery data (sim/recovery.py) on a real generated split: perturbed starts, the PDM-Closed
teacher driving back in the live world, the check on its rollout, and the NAVSIM split it
writes, read back by the scene loader and the feature cache."""

from __future__ import annotations

import json
import math
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from artemis.model.config import demo_config
from artemis.model.data.cache import CacheBuildConfig, build_cache
from artemis.sim.recovery import (
    Perturbation,
    PerturbationConfig,
    RecoveryConfig,
    generate_recovery,
    read_records,
    recovery_tasks,
)
from artemis.world.navsim.logs import list_logs, load_log
from artemis.world.navsim.scene import SceneFilter, SceneLoader
from artemis.world.scoring.states import HEADING, STATE_SIZE, VX, X, Y, to_local

sys.path.insert(0, str(Path(__file__).resolve().parent))

from closed_loop_split import FRONT, SPLIT, generate

OUT = "rec"


def test_a_perturbation_moves_the_ego_and_its_history_rigidly() -> None:
    state = np.zeros(STATE_SIZE)
    state[[X, Y, HEADING, VX]] = 10.0, 5.0, math.pi / 2, 8.0
    p = Perturbation(lateral_m=1.0, heading_deg=10.0, speed_factor=0.5)
    moved = p.apply(state)
    np.testing.assert_allclose(moved[[X, Y]], [9.0, 5.0], atol=1e-12)  # left of north is west
    assert moved[HEADING] == pytest.approx(math.pi / 2 + math.radians(10.0))
    assert moved[VX] == pytest.approx(4.0)
    behind = np.array([10.0, 0.0, math.pi / 2])  # 5 m behind the ego
    past = p.move_pose(behind, state)
    local = to_local(moved[[X, Y, HEADING]], past[None])[0]
    np.testing.assert_allclose(local, [-5.0, 0.0, 0.0], atol=1e-12)  # still 5 m behind


def test_draws_stay_in_their_ranges() -> None:
    config = PerturbationConfig()
    rng = np.random.default_rng(0)
    draws = [config.draw(rng) for _ in range(300)]
    lateral = np.array([abs(d.lateral_m) for d in draws])
    assert lateral.min() >= 0.25 and lateral.max() <= 2.0
    heading = np.array([abs(d.heading_deg) for d in draws])
    assert set(heading[heading > 0]) and heading[heading > 0].min() >= 5.0
    assert heading.max() <= 30.0 and 0.3 < (heading > 0).mean() < 0.7
    speed = np.array([d.speed_factor for d in draws])
    assert speed.min() >= 0.7 and speed.max() <= 1.3


@pytest.fixture(scope="module")
def root(tmp_path_factory) -> Path:
    return generate(tmp_path_factory.mktemp("recovery"))


@pytest.fixture(scope="module")
def config(root: Path) -> RecoveryConfig:
    return RecoveryConfig(
        data_root=str(root),
        source_split=SPLIT,
        out_split=OUT,
        seed=3,
        stride=8,
        cameras=FRONT,
        perturbation=PerturbationConfig(lateral_m=(0.3, 0.8), p_heading=0.0, p_speed=0.0),
    )


@pytest.fixture(scope="module")
def summary(config: RecoveryConfig) -> dict:
    return generate_recovery(config, workers=1, engine="local", limit=4)


def test_the_teacher_labels_are_checked_and_counted(summary: dict, config: RecoveryConfig) -> None:
    assert summary["samples"] == 4 and not summary["errors"]
    assert summary["kept"] + sum(summary["dropped"].values()) == 4
    assert summary["kept"] >= 1
    records = read_records(config)
    assert len(records) == 4
    for r in records:
        assert r["teacher"] == "pdm-closed-rejoin" and r["source_split"] == SPLIT
        assert 0.3 <= abs(r["perturbation"]["lateral_m"]) <= 0.8
        assert r["start_offset_m"] == pytest.approx(r["perturbation"]["lateral_m"], abs=0.05)
        written = Path(config.data_root) / "navsim_logs" / OUT / f"{r['log_name']}.pkl"
        assert written.exists() == r["kept"]
        if r["kept"]:
            assert abs(r["plan_end_offset_m"]) < 0.1  # the teacher plans back to the centre


def test_the_split_is_an_ordinary_navsim_split(summary: dict, config: RecoveryConfig) -> None:
    root = Path(config.data_root)
    logs = list_logs(root, OUT)
    assert len(logs) == summary["kept"]
    frames = load_log(logs[0])
    assert len(frames) == 4 + config.future_frames
    assert [f["frame_idx"] for f in frames] == list(range(len(frames)))
    assert frames[3]["sample_next"] == frames[4]["token"]
    current = frames[3]
    for cam in FRONT:
        assert (root / "sensor_blobs" / OUT / current["cams"][cam]["data_path"]).exists()
    assert (root / "sensor_blobs" / OUT / current["lidar_path"]).exists()
    loader = SceneLoader(root, OUT, SceneFilter(num_history_frames=4, num_future_frames=10))
    assert len(loader.tokens) == len(logs)  # one training window per sample: its current frame
    assert current["token"] in loader.tokens
    record = next(r for r in read_records(config) if r["log_name"] == logs[0].stem)
    # the ego of the current frame is where the perturbation put it, relative to the log's
    source = load_log(root / "navsim_logs" / SPLIT / f"{record['source_log']}.pkl")
    logged = source[record["start_frame"]]["ego2global_translation"][:2]
    moved = current["ego2global_translation"][:2]
    assert np.hypot(*(moved - logged)) == pytest.approx(
        abs(record["perturbation"]["lateral_m"]), abs=1e-6
    )
    cache = root / "cache"
    build = CacheBuildConfig(workers=1, progress=False)
    result = build_cache(root, OUT, demo_config().features, cache, build)
    assert result.ok and result.written == len(logs)


def test_a_rerun_resumes_and_a_changed_config_is_refused(
    summary: dict, config: RecoveryConfig
) -> None:
    again = generate_recovery(config, workers=1, engine="local", limit=4)
    assert again["samples"] == summary["samples"] and again["kept"] == summary["kept"]
    with pytest.raises(ValueError, match="another config"):
        generate_recovery(replace(config, seed=4), workers=1, engine="local", limit=1)
    with pytest.raises(ValueError, match="overwrite"):
        generate_recovery(replace(config, out_split=SPLIT), workers=1, engine="local")
    assert json.loads((Path(config.data_root) / "recovery" / OUT / "summary.json").read_text())


def test_tasks_are_training_starts_with_room_for_the_label(config: RecoveryConfig) -> None:
    tasks = recovery_tasks(config)
    assert tasks and all(t.scenario.split == SPLIT for t in tasks)
    assert len({t.log_name for t in tasks}) == len(tasks)
