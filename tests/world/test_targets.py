"""Training targets on navsim-micro scenes: trajectory, agents and the BEV semantic map."""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest

from artemis.core.config import FeatureConfig, TargetConfig, TrajectoryConfig
from artemis.world.navsim.scene import Scene, SceneFilter, SceneLoader
from artemis.world.targets import agent_targets, bev_semantic_target, trajectory_target

FOLLOW = "2021.01.01.00.00.00_veh-00_00000_00020"


@pytest.fixture(scope="module")
def scene(navsim_micro: Path) -> Scene:
    loader = SceneLoader(navsim_micro, "mini", SceneFilter(frame_interval=1))
    return loader.scenes_in_log(FOLLOW)[0]


def _with_boxes(scene: Scene, boxes: list[list[float]], names: list[str]) -> Scene:
    frames = copy.deepcopy(scene.frames)
    n = len(boxes)
    frames[scene.current_index]["anns"] = {
        "gt_boxes": np.asarray(boxes, dtype=np.float64).reshape(n, 7),
        "gt_names": names,
        "gt_velocity_3d": np.zeros((n, 3)),
        "instance_tokens": [f"i{k}" for k in range(n)],
        "track_tokens": [f"t{k}" for k in range(n)],
    }
    return Scene(frames, scene.num_history_frames, scene.sensor_root, scene.maps_root)


def test_trajectory_target(scene: Scene) -> None:
    traj = trajectory_target(scene, FeatureConfig())
    assert traj.shape == (8, 3) and traj.dtype == np.float32
    np.testing.assert_allclose(traj[:, 0], 5.0 * np.arange(1, 9), atol=1e-5)
    every_second = trajectory_target(scene, TrajectoryConfig(num_poses=4, interval_s=1.0))
    np.testing.assert_allclose(every_second[:, 0], [10, 20, 30, 40], atol=1e-5)
    with pytest.raises(ValueError, match="not a multiple"):
        trajectory_target(scene, TrajectoryConfig(interval_s=0.3))


def test_agent_targets_nearest_vehicles_in_square(scene: Scene) -> None:
    boxes = [
        [20.0, 0.0, 0.8, 4.5, 1.9, 1.6, 7.0],  # yaw to be wrapped
        [5.0, 3.0, 0.8, 4.0, 2.0, 1.6, 0.0],
        [31.9, -31.9, 0.8, 4.0, 2.0, 1.6, 0.0],  # inside the square, outside the circle
        [3.0, 0.0, 0.9, 0.5, 0.5, 1.8, 0.0],  # pedestrian: not an agent target
        [40.0, 0.0, 0.8, 4.0, 2.0, 1.6, 0.0],  # outside ±32
    ]
    names = ["vehicle", "vehicle", "vehicle", "pedestrian", "vehicle"]
    states, labels = agent_targets(_with_boxes(scene, boxes, names), FeatureConfig())
    assert states.shape == (30, 5) and labels.shape == (30,) and labels.dtype == bool
    assert labels.tolist()[:4] == [True, True, True, False] and labels.sum() == 3
    np.testing.assert_allclose(states[0], [5, 3, 0, 4, 2])
    np.testing.assert_allclose(states[1], [20, 0, 7.0 - 2 * np.pi, 4.5, 1.9], atol=1e-6)
    np.testing.assert_allclose(states[2, :2], [31.9, -31.9], atol=1e-5)
    assert not states[3:].any()
    two, two_labels = agent_targets(_with_boxes(scene, boxes, names), TargetConfig(num_agents=2))
    assert two.shape == (2, 5) and two_labels.all() and two[1, 0] == 20.0
    empty, none = agent_targets(_with_boxes(scene, [], []), FeatureConfig())
    assert not none.any() and not empty.any()


def test_bev_box_at_known_pose_paints_expected_cells(scene: Scene) -> None:
    boxes = [
        [10.0, -5.0, 0.8, 4.0, 2.0, 1.6, 0.0],  # vehicle: x 8..12 m, y -6..-4 m
        [20.0, 10.0, 0.8, 4.0, 2.0, 1.6, np.pi / 2],  # rotated vehicle: x 19..21, y 8..12
        [10.0, -5.0, 0.9, 1.0, 1.0, 1.8, 0.0],  # pedestrian on top of the first vehicle
        [4.0, -20.0, 0.5, 1.0, 1.0, 1.0, 0.0],  # traffic cone
    ]
    names = ["vehicle", "vehicle", "pedestrian", "traffic_cone"]
    bev = bev_semantic_target(_with_boxes(scene, boxes, names), FeatureConfig())
    assert bev.shape == (128, 256) and bev.dtype == np.int64
    # rows x/0.25, columns y/0.25 + 128, truncated; the boundary is painted
    veh = bev[32:49, 104:113]
    assert set(np.unique(veh)) == {5, 6}
    # the pedestrian (x 9.5..10.5 m, y -5.5..-4.5 m) overwrites the vehicle: rows 38..42, cols 106..110
    assert (bev[38:43, 106:111] == 6).all() and bev[37, 108] == 5 and bev[40, 111] == 5
    assert bev[31, 108] != 5 and bev[49, 108] != 5 and bev[40, 103] != 5 and bev[40, 113] != 5
    assert (bev[76:85, 160:177] == 5).all() and bev[75, 168] != 5 and bev[85, 168] != 5
    assert (bev[14:19, 46:51] == 4).all() and bev[13, 48] != 4


def test_bev_map_classes_on_the_fixture_road(scene: Scene) -> None:
    bev = bev_semantic_target(scene, FeatureConfig())
    # road: lanes cover local y -2..6 m → columns 120..152; the lead car at x 25 m, y 0
    assert (bev[:, 121:152] > 0).all() and (bev[:, :119] == 0).all() and (bev[:, 153:] == 0).all()
    assert set(np.unique(bev)) == {0, 1, 3, 5}
    # centerlines at y = 0 and y = 4 m: columns 128 and 144 (2 px wide)
    assert (bev[:80, 128] == 3).all() and (bev[:80, 144] == 3).all() and (bev[:80, 136] == 1).all()
    np.testing.assert_array_equal(np.nonzero(bev[:, 126] == 5)[0], np.arange(91, 110))
    demo = bev_semantic_target(scene, TargetConfig(bev_pixel_size=1.0, bev_height=32, bev_width=64))
    assert demo.shape == (32, 64)
    assert (
        (demo[22:28, 31:33] == 5).all()
        and demo[21, 31] != 5
        and demo[28, 31] != 5
        and demo[25, 33] != 5
    )
    assert (demo[:, 30:39] > 0).all() and (demo[:, :29] == 0).all() and (demo[:, 40:] == 0).all()
