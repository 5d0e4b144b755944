"""The NAVSIM reader on the navsim-micro fixture: logs, maps and scene cutting."""

from __future__ import annotations

import csv
import pickle
import shutil
from pathlib import Path

import numpy as np
import pytest
import shapely
from PIL import Image
from shapely.geometry import Point

from artemis.core.geometry import global_to_local_poses, local_to_global_poses, yaw_from_quaternion
from artemis.world.navsim.logs import LogError, list_logs, load_log
from artemis.world.navsim.maps import MapError, NuPlanMap, load_map
from artemis.world.navsim.pcd import PCDError, write_pcd
from artemis.world.navsim.scene import Scene, SceneFilter, SceneLoader, SensorError

FOLLOW = "2021.01.01.00.00.00_veh-00_00000_00020"
BRAKE = "2021.01.01.01.00.00_veh-00_00000_00020"


def test_load_log_types_and_shapes(navsim_micro: Path) -> None:
    logs = list_logs(navsim_micro, "mini")
    assert [p.stem for p in logs] == [FOLLOW, BRAKE]
    frames = load_log(logs[0])
    assert len(frames) == 20
    f = frames[3]
    assert isinstance(f["token"], str) and len(f["token"]) == 16
    assert f["ego2global_translation"].shape == (3,)
    assert f["ego2global_rotation"].shape == (4,)
    assert f["driving_command"].tolist() == [0, 1, 0, 0]
    assert f["roadblock_ids"] == ["1000"]
    assert f["anns"]["gt_boxes"].shape == (1, 7) and f["anns"]["gt_names"] == ["vehicle"]
    assert sorted(f["cams"]) == sorted(["CAM_F0", "CAM_L0", "CAM_L1", "CAM_L2", "CAM_R0",
                                        "CAM_R1", "CAM_R2", "CAM_B0"])  # fmt: skip


def test_truncated_pickle_names_the_file(navsim_micro: Path, tmp_path: Path) -> None:
    src = navsim_micro / "navsim_logs" / "mini" / f"{FOLLOW}.pkl"
    cut = tmp_path / "cut.pkl"
    cut.write_bytes(src.read_bytes()[: src.stat().st_size // 2])
    with pytest.raises(LogError, match=r"cut\.pkl.*truncated"):
        load_log(cut)
    with pytest.raises(LogError, match=r"missing\.pkl.*not found"):
        load_log(tmp_path / "missing.pkl")


def test_malformed_frame_names_file_frame_and_key(navsim_micro: Path, tmp_path: Path) -> None:
    frames = pickle.loads((navsim_micro / "navsim_logs" / "mini" / f"{FOLLOW}.pkl").read_bytes())
    del frames[5]["ego2global_rotation"]
    bad = tmp_path / "bad.pkl"
    bad.write_bytes(pickle.dumps(frames))
    with pytest.raises(
        LogError, match=r"bad\.pkl: frame 5 lacks key\(s\) \['ego2global_rotation'\]"
    ):
        load_log(bad)
    frames[5]["ego2global_rotation"] = [1.0, 0.0]
    bad.write_bytes(pickle.dumps(frames))
    with pytest.raises(LogError, match=r"frame 5: 'ego2global_rotation' has shape \(2,\)"):
        load_log(bad)


def test_map_layers_lanes_and_queries(navsim_micro: Path) -> None:
    m = load_map(navsim_micro / "maps", "las_vegas")
    assert m.location == "us-nv-las-vegas-strip" and m.crs == "EPSG:32611"
    assert load_map(navsim_micro / "maps", "us-nv-las-vegas-strip") is m
    lanes = {lane.id: lane for lane in m.lanes()}
    assert sorted(lanes) == ["2000", "2001"]
    assert lanes["2000"].roadblock_id == "1000" and lanes["2000"].lane_index == 0
    assert lanes["2001"].speed_limit_mps == 15.0
    assert lanes["2001"].baseline.coords[0] == (664000.0, 3997002.0)
    assert m.lane_connectors() == []
    hits = m.query("lanes_polygons", (664100.0, 3997001.0), 1.0)
    assert [h.id for h in hits] == ["2001"]
    assert {h.id for h in m.query("lanes_polygons", (664100.0, 3997004.0), 0.5)} == {"2000", "2001"}
    assert m.query("lanes_polygons", (664100.0, 3997050.0), 5.0) == []
    area = m.drivable_area()
    assert area.contains(Point(664300, 3997004)) and not area.contains(Point(664300, 3997010))
    assert area.area == pytest.approx(600 * 8)
    assert [lane.id for lane in m.route_lanes(["1000"])] == ["2000", "2001"]
    assert m.red_light_polygons([(2000, True)], ["1000"]) == {}
    assert m.object_by_id("boundaries", "4001").properties["boundary_type_fid"] == 1


def test_other_locations_open_and_errors(navsim_micro: Path, tmp_path: Path) -> None:
    for loc in ("boston", "pittsburgh", "singapore"):
        assert load_map(navsim_micro / "maps", loc).lane_connectors() == []
    m = load_map(navsim_micro / "maps", "us-nv-las-vegas-strip")
    with pytest.raises(MapError, match="no layer 'nope'"):
        m.layer("nope")
    with pytest.raises(MapError, match="no version for location 'atlantis'"):
        load_map(navsim_micro / "maps", "atlantis")
    with pytest.raises(MapError, match=r"map\.gpkg.*not found"):
        NuPlanMap(tmp_path / "map.gpkg", "x")
    broken = tmp_path / "map.gpkg"
    broken.write_bytes((m.path).read_bytes()[:2000])
    with pytest.raises(MapError, match=str(broken)):
        NuPlanMap(broken, "x").lanes()
    shutil.copy(m.path, tmp_path / "ok.gpkg")
    assert len(NuPlanMap(tmp_path / "ok.gpkg", "x").lanes()) == 2


def _official_tokens(navsim_micro: Path) -> list[str]:
    with (navsim_micro / "official" / "human_agent.csv").open() as fh:
        return [
            row["token"] for row in csv.DictReader(fh) if not row["token"].startswith("average")
        ]


def test_scene_cutting_matches_official_tokens(navsim_micro: Path) -> None:
    loader = SceneLoader(navsim_micro, "mini", SceneFilter(frame_interval=1))
    assert len(loader) == 14 and sorted(loader.tokens) == sorted(_official_tokens(navsim_micro))
    for log in (FOLLOW, BRAKE):
        scenes = loader.scenes_in_log(log)
        assert len(scenes) == 7
        frames = load_log(navsim_micro / "navsim_logs" / "mini" / f"{log}.pkl")
        assert [s.token for s in scenes] == [frames[k + 3]["token"] for k in range(7)]
    assert (
        len(SceneLoader(navsim_micro, "mini")) == 2
    )  # non-overlapping: one 14-frame window per log
    assert SceneLoader(navsim_micro, "mini", SceneFilter(4, 17, 1)).tokens == []  # too short
    only = SceneLoader(navsim_micro, "mini", SceneFilter(frame_interval=1, log_names=[BRAKE]))
    assert only.log_names == [BRAKE] and len(only) == 7
    picked = loader.tokens[3:5]
    assert (
        SceneLoader(navsim_micro, "mini", SceneFilter(frame_interval=1, tokens=picked)).tokens
        == picked
    )


def test_has_route_drops_windows(navsim_micro: Path, tmp_path: Path) -> None:
    frames = pickle.loads((navsim_micro / "navsim_logs" / "mini" / f"{FOLLOW}.pkl").read_bytes())
    frames[5]["roadblock_ids"] = []  # current frame of the window starting at 2
    (tmp_path / "navsim_logs" / "x").mkdir(parents=True)
    (tmp_path / "navsim_logs" / "x" / "log.pkl").write_bytes(pickle.dumps(frames))
    assert len(SceneLoader(tmp_path, "x", SceneFilter(frame_interval=1))) == 6
    assert len(SceneLoader(tmp_path, "x", SceneFilter(frame_interval=1, has_route=False))) == 7


def test_scene_ego_agents_and_map(navsim_micro: Path) -> None:
    loader = SceneLoader(navsim_micro, "mini", SceneFilter(frame_interval=1))
    scene = loader.scenes_in_log(FOLLOW)[0]
    assert scene.current_index == 3 and len(scene.frames) == 14
    assert scene.ego_pose(3).tolist() == [664065.0, 3997002.0, 0.0]
    future = scene.ego_future_trajectory(8)
    np.testing.assert_allclose(future[:, 0], 5.0 * np.arange(1, 9), atol=1e-6)
    np.testing.assert_allclose(future[:, 1:], 0.0, atol=1e-6)
    history = scene.ego_history_poses()
    np.testing.assert_allclose(history[:, 0], [-15.0, -10.0, -5.0, 0.0], atol=1e-6)
    velocity, _, command = scene.ego_status()
    assert velocity.tolist() == [10.0, 0.0] and command.tolist() == [0, 1, 0, 0]
    agents = scene.agents()
    assert agents.names == ["vehicle"] and agents.boxes[0, 0] == pytest.approx(25.0)
    glob = scene.agents_global()
    assert glob.boxes[0, :2] == pytest.approx([664090.0, 3997002.0])
    assert scene.route_roadblock_ids == ["1000"] and scene.traffic_lights() == []
    assert [lane.id for lane in scene.map_api.lanes()] == ["2000", "2001"]
    with pytest.raises(ValueError, match="need 20 future frames"):
        scene.ego_future_trajectory(10, step=2)
    brake = loader.scenes_in_log(BRAKE)[-1].ego_future_trajectory(8)
    assert np.all(np.diff(brake[:, 0]) >= -1e-9) and brake[-1, 0] - brake[-2, 0] < 0.5


def test_rotated_pose_matches_pyquaternion() -> None:
    from pyquaternion import Quaternion

    rng = np.random.default_rng(1)
    for q in rng.normal(size=(20, 4)):
        assert yaw_from_quaternion(q) == pytest.approx(Quaternion(*q).yaw_pitch_roll[0], abs=1e-12)
    pose = np.array([10.0, -3.0, 2.5])
    pts = rng.normal(size=(5, 3))
    np.testing.assert_allclose(
        local_to_global_poses(global_to_local_poses(pts, pose), pose)[:, :2], pts[:, :2]
    )


def _scene_with_sensors(navsim_micro: Path, root: Path) -> Scene:
    (root / "navsim_logs").mkdir(parents=True)
    shutil.copytree(navsim_micro / "navsim_logs" / "mini", root / "navsim_logs" / "mini")
    (root / "maps").symlink_to(navsim_micro / "maps")
    scene = SceneLoader(root, "mini", SceneFilter(frame_interval=1)).scenes_in_log(FOLLOW)[0]
    img = np.zeros((54, 96, 3), np.uint8)
    img[:, :48, 0] = 200
    for cam in ("CAM_F0", "CAM_L0"):
        path = scene.camera_path(3, cam)
        path.parent.mkdir(parents=True, exist_ok=True)
        Image.fromarray(img).save(path, quality=95)
    write_pcd(scene.lidar_path(3), np.arange(12, dtype=np.float32).reshape(6, 2))
    return scene


def test_scene_sensors_and_sensor_errors(navsim_micro: Path, tmp_path: Path) -> None:
    scene = _scene_with_sensors(navsim_micro, tmp_path)
    image = scene.camera_image(3, "cam_f0")
    assert image.shape == (54, 96, 3) and image.dtype == np.uint8 and image[0, 0, 0] > 150
    assert scene.lidar_points().shape == (6, 2)
    with pytest.raises(SensorError, match=r"CAM_R0/.*\.jpg: image not found"):
        scene.camera_image(3, "CAM_R0")
    path = scene.camera_path(3, "CAM_L0")
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    with pytest.raises(SensorError, match=rf"{path.name}: truncated"):
        scene.camera_image(3, "CAM_L0")
    with pytest.raises(ValueError, match="unknown camera"):
        scene.camera_image(3, "CAM_X9")
    with pytest.raises(PCDError, match="not found"):
        scene.lidar_points(4)


def test_layer_in_wgs84_is_reprojected_to_the_map_crs(tmp_path: Path) -> None:
    """Real nuPlan layers are stored in lon/lat; the devkit's ``to_crs`` makes them UTM."""
    from pyogrio.raw import write
    from pyproj import Transformer

    path = tmp_path / "map.gpkg"
    meta_fields = [
        np.array(["projectedCoordSystem"], dtype=object),
        np.array(["EPSG:32611"], dtype=object),
    ]
    write(path, None, meta_fields, fields=["key", "value"], layer="meta", driver="GPKG")
    to_lonlat = Transformer.from_crs("EPSG:32611", "EPSG:4326", always_xy=True)
    lon, lat = to_lonlat.transform(
        [664000.0, 664010.0, 664010.0], [3997000.0, 3997000.0, 3997010.0]
    )
    tri = shapely.Polygon(list(zip(lon, lat)))
    write(path, np.array([shapely.to_wkb(tri)], dtype=object), [], fields=[], layer="walkways",
          driver="GPKG", geometry_type="Polygon", crs="EPSG:4326", append=True)  # fmt: skip
    walk = NuPlanMap(path, "us-nv-las-vegas-strip").layer("walkways")[0].geometry
    assert walk.area == pytest.approx(50.0, rel=1e-6)
    assert walk.bounds == pytest.approx((664000.0, 3997000.0, 664010.0, 3997010.0), abs=1e-4)
