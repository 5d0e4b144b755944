"""The NAVSIM reader on the navsim-micro fixture: logs, maps and scene cutting."""

from __future__ import annotations

import csv
import pickle
import shutil
from pathlib import Path

import pytest
from artemis.world.navsim.logs import LogError, list_logs, load_log
from artemis.world.navsim.maps import MapError, NuPlanMap, load_map
from shapely.geometry import Point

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
