"""Synthetic world: round trip through the reader, the gpkg checklist, determinism, commands."""

from __future__ import annotations

import hashlib
import json
import pickle
from dataclasses import replace
from pathlib import Path

import numpy as np
import pyogrio
import pytest
from PIL import Image
from small_world import tiny_config

from artemis.world.navsim.logs import load_log
from artemis.world.navsim.scene import SceneFilter, SceneLoader
from artemis.world.synthetic.commands import (
    LEFT,
    RIGHT,
    STRAIGHT,
    UNKNOWN,
    noisy_commands,
    route_command,
)
from artemis.world.synthetic.config import LOCATIONS, CommandConfig, WorldConfig
from artemis.world.synthetic.generate import generate_split, register_split

REFERENCE_KEYS = {
    "token", "frame_idx", "timestamp", "log_name", "log_token", "scene_name", "scene_token",
    "vehicle_name", "map_location", "roadblock_ids", "can_bus", "lidar_path",
    "lidar2ego_translation", "lidar2ego_rotation", "ego2global_translation", "ego2global_rotation",
    "ego_dynamic_state", "traffic_lights", "driving_command", "cams", "sample_prev",
    "sample_next", "ego2global", "lidar2ego", "lidar2global", "anns",
}  # fmt: skip
NAVTRAIN = SceneFilter(num_history_frames=4, num_future_frames=10, frame_interval=1)


def generate(root: Path, split: str, scenes: int, seed: int) -> list[dict]:
    return list(generate_split(root, split, scenes, seed, tiny_config()))


@pytest.fixture(scope="module")
def world(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[dict], list[dict]]:
    root = tmp_path_factory.mktemp("synthetic")
    train = generate(root, "train", 2, 11)
    test = generate(root, "test", 1, 12)
    return root, train, test


def test_round_trip_through_the_reader(world: tuple[Path, list[dict], list[dict]]) -> None:
    root, train, _ = world
    fixture = pickle.loads(
        next(
            (Path(__file__).parents[1] / "fixtures/navsim-micro/navsim_logs/mini").glob("*.pkl")
        ).read_bytes()
    )[0]
    for summary in train:
        path = root / "navsim_logs" / "train" / f"{summary['log_name']}.pkl"
        raw = pickle.loads(path.read_bytes())
        frames = load_log(path)
        assert len(frames) == summary["frames"] == len(raw)
        for frame in raw:
            assert set(frame) >= REFERENCE_KEYS, REFERENCE_KEYS - set(frame)
            for key in set(fixture) & set(frame):
                assert (
                    type(frame[key]) is type(fixture[key])
                    or frame[key] is None
                    or fixture[key] is None
                ), key
            assert set(frame["cams"]) == set(fixture["cams"])
            assert frame["roadblock_ids"] and all(
                isinstance(r, str) for r in frame["roadblock_ids"]
            )
            assert frame["ego2global"].shape == frame["lidar2global"].shape == (4, 4)
            assert frame["can_bus"].shape == (18,) and frame["driving_command"].sum() == 1
            anns = frame["anns"]
            assert (
                anns["gt_boxes"].shape
                == (len(anns["gt_names"]), 7)
                == (len(anns["track_tokens"]), 7)
            )
            assert anns["gt_velocity_3d"].shape == (len(anns["gt_names"]), 3)
            assert all(
                isinstance(c, int) and isinstance(r, bool) for c, r in frame["traffic_lights"]
            )
    loader = SceneLoader(root, "train", NAVTRAIN)
    assert len(loader.tokens) == sum(s["frames"] - 13 for s in train)
    scene = loader.get_scene(loader.tokens[0])
    assert scene.camera_image(3, "CAM_F0").shape == (72, 128, 3)
    points = scene.lidar_points(3)
    assert points.shape[0] == 6 and points.shape[1] > 100 and points.dtype == np.float32
    assert (
        np.abs(points[2]).max() < 40 and (points[2] <= 0.2).mean() > 0.3
    )  # ground returns dominate
    assert scene.ego_future_trajectory(8).shape == (8, 3)
    lidar_file = root / "sensor_blobs" / "train" / raw[0]["lidar_path"]
    assert lidar_file.read_bytes().startswith(b"# .PCD")


def test_maps_follow_the_devkit_checklist(world: tuple[Path, list[dict], list[dict]]) -> None:
    root = world[0]
    doc = json.loads((root / "maps" / "nuplan-maps-v1.0.json").read_text())
    assert {k: v["version"] for k, v in doc.items()} == {
        k: v["version"] for k, v in LOCATIONS.items()
    }
    routes, lights = set(), set()
    for pkl in (root / "navsim_logs").rglob("*.pkl"):
        for frame in pickle.loads(pkl.read_bytes()):
            routes |= {(frame["map_location"], r) for r in frame["roadblock_ids"]}
            lights |= {(frame["map_location"], c) for c, _ in frame["traffic_lights"]}
    for loc, info in LOCATIONS.items():
        path = root / "maps" / loc / info["version"] / "map.gpkg"
        meta = pyogrio.raw.read(path, layer="meta")[3]
        assert dict(zip(meta[0], meta[1]))["projectedCoordSystem"] == f"EPSG:{info['epsg']}"
        fids: dict[str, np.ndarray] = {}
        layers = {}
        for name, gtype in pyogrio.list_layers(path):
            if name == "meta":
                continue
            meta_info, fid, geoms, values = pyogrio.raw.read(path, layer=name, return_fids=True)
            assert meta_info["crs"] == f"EPSG:{info['epsg']}", name
            if gtype == "Polygon" and len(geoms):
                import shapely

                kinds = set(shapely.get_type_id(shapely.from_wkb(geoms)).tolist())
                assert kinds == {3}, (name, kinds)  # 3 = Polygon, never MultiPolygon
            fids[name] = fid
            layers[name] = dict(zip(meta_info["fields"], values))
        every = np.concatenate(list(fids.values()))
        assert len(every) == len(set(every.tolist())), f"{loc}: feature ids repeat across layers"
        lanes, conns = layers["lanes_polygons"], layers["lane_connectors"]
        assert (lanes["lane_fid"] == fids["lanes_polygons"]).all()
        base = layers["baseline_paths"]
        assert sorted(base["lane_fid"][~np.isnan(base["lane_fid"])].astype(int)) == sorted(
            fids["lanes_polygons"]
        )
        assert sorted(
            base["lane_connector_fid"][~np.isnan(base["lane_connector_fid"])].astype(int)
        ) == sorted(fids["lane_connectors"])
        assert sorted(
            layers["gen_lane_connectors_scaled_width_polygons"]["lane_connector_fid"]
        ) == sorted(fids["lane_connectors"])
        assert all(isinstance(v, str) for v in conns["traffic_light_stop_line_fids"])
        stops = set(fids["stop_polygons"].tolist())
        assert all(
            int(s) in stops
            for v in conns["traffic_light_stop_line_fids"]
            for s in v.split(",")
            if s
        )
        blocks = set(fids["lane_groups_polygons"].tolist()) | set(
            fids["lane_group_connectors"].tolist()
        )
        assert {int(r) for lc, r in routes if lc == loc} <= blocks
        assert {c for lc, c in lights if lc == loc} <= set(fids["lane_connectors"].tolist())
    assert routes


def test_same_seed_gives_identical_bytes(tmp_path: Path) -> None:
    digests = []
    for run in ("a", "b"):
        generate(tmp_path / run, "mini", 1, 5)
        files = sorted(p for p in (tmp_path / run).rglob("*") if p.is_file())
        digests.append(
            {
                str(p.relative_to(tmp_path / run)): hashlib.sha256(p.read_bytes()).hexdigest()
                for p in files
            }
        )
    assert digests[0] == digests[1]
    assert any(k.endswith(".jpg") for k in digests[0]) and any(
        k.endswith(".gpkg") for k in digests[0]
    )


def test_generation_workers_start_fresh(tmp_path: Path, monkeypatch) -> None:
    """Workers are spawned, not forked: a parent's state does not reach them (a fork of a
    process with other threads, Ray's after a Ray run, can deadlock on a lock held at fork time:
    it hung a CI run). A patched simulator in this process would break forked workers."""
    from artemis.world.synthetic import generate as generation

    def broken(*args, **kwargs):
        raise AssertionError("a generation worker inherited this process's state")

    monkeypatch.setattr(generation, "simulate_log", broken)
    summaries = list(generate_split(tmp_path, "fresh", 2, 7, tiny_config(), 2, sensors=False))
    assert len(summaries) == 2
    with pytest.raises(AssertionError, match="inherited"):
        list(generate_split(tmp_path, "here", 1, 8, tiny_config(), 1, sensors=False))


def test_splits_have_disjoint_seeds_tokens_and_layouts(
    world: tuple[Path, list[dict], list[dict]],
) -> None:
    root, train, test = world
    tokens_train = {t for s in train for t in s["tokens"]}
    tokens_test = {t for s in test for t in s["tokens"]}
    assert tokens_train and tokens_test and not tokens_train & tokens_test
    assert all(len(t) == 16 and int(t, 16) >= 0 for t in tokens_train | tokens_test)
    poses = {}
    for split in ("train", "test"):
        frame = pickle.loads(next((root / "navsim_logs" / split).glob("*.pkl")).read_bytes())[0]
        poses[split] = frame["ego2global_translation"][:2]
    assert np.linalg.norm(poses["train"] - poses["test"]) > 500.0  # different tiles of the map
    with pytest.raises(ValueError, match="seed 11 is already used by split 'train'"):
        register_split(root, "val", 11, 1, tiny_config())


def test_written_commands_and_disagreement_share(
    world: tuple[Path, list[dict], list[dict]],
) -> None:
    root, train, _ = world
    share = WorldConfig().command.disagreement_share
    for s in train:
        frames = pickle.loads(
            (root / "navsim_logs" / "train" / f"{s['log_name']}.pkl").read_bytes()
        )
        assert [int(np.argmax(f["driving_command"])) for f in frames] == s["commands"]
        wrong = sum(a != b for a, b in zip(s["commands"], s["true_commands"]))
        assert (
            wrong == sum(s["disagree"])
            and abs(wrong / len(frames) - share) <= 1 / len(frames) + 1e-9
        )
    rng = np.random.default_rng(0)
    cfg = CommandConfig(disagreement_share=0.08)
    total = wrong = 0
    for _ in range(1500):
        true = [int(v) for v in rng.integers(0, 3, size=30)]
        noisy, _ = noisy_commands(true, cfg, rng)
        wrong += sum(a != b for a, b in zip(true, noisy))
        total += len(true)
    assert 0.07 < wrong / total < 0.09
    with pytest.raises(ValueError, match="disagreement_share"):
        noisy_commands([1, 1], CommandConfig(disagreement_share=1.5), rng)


def test_command_rule_on_hand_made_routes() -> None:
    cfg = CommandConfig()
    x = np.linspace(0, 60, 61)
    straight = np.c_[x, np.zeros_like(x)]
    assert route_command(straight, (0.0, 0.0, 0.0), cfg) == STRAIGHT
    # 20 m along y = 0.11·x ends 2.19 m to the left; along y = 0.09·x only 1.79 m.
    assert route_command(np.c_[x, 0.11 * x], (0.0, 0.0, 0.0), cfg) == LEFT
    assert route_command(np.c_[x, -0.11 * x], (0.0, 0.0, 0.0), cfg) == RIGHT
    assert route_command(np.c_[x, 0.09 * x], (0.0, 0.0, 0.0), cfg) == STRAIGHT
    turn = np.r_[
        np.c_[np.arange(0.0, 10.0), np.zeros(10)], np.c_[np.full(30, 10.0), np.arange(0.0, 30.0)]
    ]
    assert route_command(turn, (0.0, 0.0, 0.0), cfg) == LEFT
    assert route_command(turn * [1, -1], (0.0, 0.0, 0.0), cfg) == RIGHT
    assert route_command(turn, (12.0, 0.0, 0.0), cfg) == LEFT  # pose off the route projects onto it
    # The same left bend seen from a pose rotated by 90°: the route runs north, target to the west.
    north = np.c_[-0.15 * x, x]
    assert route_command(north, (0.0, 0.0, np.pi / 2), cfg) == LEFT
    assert route_command(None, (0.0, 0.0, 0.0), cfg) == UNKNOWN


def test_world_show_writes_a_png(
    world: tuple[Path, list[dict], list[dict]], tmp_path: Path
) -> None:
    from artemis.world.cli import main

    root = world[0]
    token = SceneLoader(root, "train", NAVTRAIN).tokens[0]
    out = tmp_path / "show.png"
    assert main(["show", token, "--data", str(root), "--split", "train", "--out", str(out)]) == 0
    with Image.open(out) as img:
        assert img.size[0] > 600 and img.size[1] > 300
    assert (
        main(
            ["show", "ffffffffffffffff", "--data", str(root), "--split", "train", "--out", str(out)]
        )
        == 2
    )


def _listed_files(root: Path, split: str) -> tuple[list[Path], list[str]]:
    """Every sensor file the split's logs list, and the cameras listed without a file."""
    blobs = root / "sensor_blobs" / split
    files, unlisted = [], []
    for pkl in sorted((root / "navsim_logs" / split).glob("*.pkl")):
        for frame in pickle.loads(pkl.read_bytes()):
            files.append(blobs / frame["lidar_path"])
            for name, cam in frame["cams"].items():
                if cam["data_path"] is None:
                    unlisted.append(name)
                else:
                    files.append(blobs / cam["data_path"])
    return files, unlisted


def test_every_listed_sensor_file_opens(world: tuple[Path, list[dict], list[dict]]) -> None:
    from artemis.world.navsim.pcd import read_pcd

    root = world[0]
    for split in ("train", "test"):
        files, unlisted = _listed_files(root, split)
        assert not unlisted, "by default every camera the logs list gets its file"
        cameras = [f for f in files if f.suffix == ".jpg"]
        assert len(cameras) == 8 * sum(1 for f in files if f.suffix == ".pcd")
        for path in cameras:
            with Image.open(path) as image:
                assert image.format == "JPEG" and image.size == (128, 72), path
                image.load()
        for path in files:
            if path.suffix == ".pcd":
                assert read_pcd(path).shape[0] == 6, path


def test_a_camera_subset_lists_no_file_it_did_not_write(tmp_path: Path) -> None:
    front = ("CAM_F0", "CAM_L0", "CAM_R0")
    cfg = tiny_config().with_cameras(tuple(n.lower() for n in front))
    list(generate_split(tmp_path, "front", 1, 21, cfg))
    files, unlisted = _listed_files(tmp_path, "front")
    assert set(unlisted) == {"CAM_L1", "CAM_L2", "CAM_R1", "CAM_R2", "CAM_B0"}
    assert all(path.is_file() for path in files)
    (log,) = (tmp_path / "sensor_blobs" / "front").iterdir()
    assert sorted(p.name for p in log.iterdir()) == sorted((*front, "MergedPointCloud"))
    scene = SceneLoader(tmp_path, "front", NAVTRAIN).get_scene(
        SceneLoader(tmp_path, "front", NAVTRAIN).tokens[0]
    )
    from artemis.world.navsim.scene import SensorError

    with pytest.raises(SensorError, match="has no CAM_B0 data_path"):
        scene.camera_path(3, "CAM_B0")
    with pytest.raises(ValueError, match="expected some of"):
        tiny_config().with_cameras(("CAM_X9",))


def test_native_size_is_navsim_camera_geometry(tmp_path: Path) -> None:
    """1920×1080: NAVSIM's intrinsics, and Transfuser's crop to 4096×1024 fits exactly."""
    from artemis.core.config import CameraConfig
    from artemis.core.features import stitch_cameras
    from artemis.world.synthetic.render import camera_rig

    cfg = replace(tiny_config(), frames_per_log=(14, 14)).with_image_size(1920, 1080)
    rig = camera_rig(cfg.sensors)
    assert set(rig) == set(cfg.sensors.rendered_cameras) and len(rig) == 8
    for camera in rig.values():
        np.testing.assert_allclose(camera.intrinsic, [[1545, 0, 960], [0, 1545, 560], [0, 0, 1]])
    list(generate_split(tmp_path, "native", 1, 22, cfg))
    loader = SceneLoader(tmp_path, "native", NAVTRAIN)
    scene = loader.get_scene(loader.tokens[0])
    images = {n: scene.camera_image(3, n) for n in ("CAM_L0", "CAM_F0", "CAM_R0")}
    assert all(image.shape == (1080, 1920, 3) for image in images.values())
    camera = CameraConfig()  # the paper's 1024×256 input
    assert stitch_cameras(images, camera).shape == (3, camera.height, camera.width)
    # l0[28:-28, 416:-416] | f0[28:-28] | r0[28:-28, 416:-416] is 4096×1024: a 4× reduction.
    assert 4 * camera.width == (1920 - 2 * 416) * 2 + 1920 and 4 * camera.height == 1080 - 56
