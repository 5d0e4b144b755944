"""``request_from_folder`` on the shipped example scene, its refusals, and the SDK's perception
helpers (class map decoding, plot extent, detections)."""

from __future__ import annotations

import base64
import io
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from artemis_client import request_from_folder
from artemis_client.builders import read_pcd
from artemis_client.models import AgentOut, BevSemanticOut, PerceptionOut

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "scene"


def test_example_folder_builds_the_request() -> None:
    request = request_from_folder(EXAMPLE).options(perception=True).build()
    ego = json.loads((EXAMPLE / "scene.json").read_text())["ego"]
    assert request.ego.driving_command == ego["driving_command"]
    assert list(request.ego.velocity) == ego["velocity"]
    assert request.options.perception and not request.options.proposals
    assert base64.b64decode(request.cameras["cam_f0"]) == (EXAMPLE / "CAM_F0.jpg").read_bytes()
    points = np.frombuffer(base64.b64decode(request.lidar.points), dtype="<f4")
    np.testing.assert_array_equal(points.reshape(-1, 6), read_pcd(EXAMPLE / "lidar.pcd"))


def test_folder_refusals_name_the_file(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match=r"scene\.json"):
        request_from_folder(tmp_path)
    (tmp_path / "scene.json").write_text('{"ego": {"velocity": [1, 0]}}')
    with pytest.raises(ValueError, match="no valid ego state"):
        request_from_folder(tmp_path)
    shutil.copy(EXAMPLE / "scene.json", tmp_path / "scene.json")
    with pytest.raises(FileNotFoundError, match=r"CAM_L0\.jpg"):
        request_from_folder(tmp_path)


def test_perception_helpers() -> None:
    classes = np.zeros((4, 6), dtype=np.uint8)
    classes[0, 0] = 5
    image = Image.frombytes("P", (6, 4), classes.tobytes())
    image.putpalette([v for i in range(6) for v in (40 * i, 40 * i, 40 * i)])
    buffer = io.BytesIO()
    image.save(buffer, format="PNG")
    sem = BevSemanticOut(
        png=base64.b64encode(buffer.getvalue()).decode(),
        classes=["background", "road", "walkway", "centerline", "static_object", "vehicle"],
        height=4,
        width=6,
        pixel_size_m=2.0,
        x_range_m=(0.0, 8.0),
        y_range_m=(-6.0, 6.0),
    )
    np.testing.assert_array_equal(sem.class_map(), classes)
    assert sem.extent() == (-6.0, 6.0, 0.0, 8.0)
    agents = [AgentOut(x=0, y=0, heading=0, length=4, width=2, score=s) for s in (0.9, 0.4)]
    assert PerceptionOut(bev_semantic=sem, agents=agents).detections(0.5) == agents[:1]
