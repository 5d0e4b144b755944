"""``read_pcd``: binary pcd headers it cannot read are refused with an error naming the file;
the SDK's one camera tuple, and that it names the planner's cameras."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from artemis.core.config import CAMERA_NAMES
from artemis_client import builders, cli, plot
from artemis_client.builders import read_pcd

POINTS = np.array([[1.0, 2.0, 3.0, 0.5], [4.0, 5.0, 6.0, 0.25]], dtype="<f4")


def write_pcd(path: Path, header: dict[str, str], payload: bytes) -> Path:
    lines = ["# .PCD v0.7", "VERSION 0.7", *(f"{k} {v}" for k, v in header.items()), "DATA binary"]
    path.write_bytes(("\n".join(lines) + "\n").encode("ascii") + payload)
    return path


def header(**changes: str) -> dict[str, str]:
    base = {
        "FIELDS": "x y z intensity",
        "SIZE": "4 4 4 4",
        "TYPE": "F F F F",
        "COUNT": "1 1 1 1",
        "WIDTH": str(len(POINTS)),
        "HEIGHT": "1",
        "POINTS": str(len(POINTS)),
    }
    return {**base, **changes}


def test_reads_float_fields(tmp_path: Path) -> None:
    path = write_pcd(tmp_path / "ok.pcd", header(), POINTS.tobytes())
    np.testing.assert_array_equal(read_pcd(path), POINTS)


def test_count_header_defaults_to_one(tmp_path: Path) -> None:
    fields = header()
    del fields["COUNT"]
    path = write_pcd(tmp_path / "no_count.pcd", fields, POINTS.tobytes())
    np.testing.assert_array_equal(read_pcd(path), POINTS)


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"COUNT": "1 1 1 3"}, r"field 'intensity' has COUNT 3; only 1 is supported"),
        ({"TYPE": "F F F F", "SIZE": "4 4 4 2"}, r"field 'intensity' has TYPE F SIZE 2"),
        ({"TYPE": "F F F X"}, r"field 'intensity' has TYPE X SIZE 4"),
        ({"SIZE": "4 4 4"}, r"4 FIELDS but 3 SIZE"),
    ],
)
def test_unreadable_header_names_the_file(tmp_path: Path, changes: dict, message: str) -> None:
    path = write_pcd(tmp_path / "bad.pcd", header(**changes), POINTS.tobytes() * 3)
    with pytest.raises(ValueError, match=message) as error:
        read_pcd(path)
    assert str(path) in str(error.value)


def test_missing_header_field_is_named(tmp_path: Path) -> None:
    fields = header()
    del fields["TYPE"]
    path = write_pcd(tmp_path / "no_type.pcd", fields, POINTS.tobytes())
    with pytest.raises(ValueError, match=r"lacks \['TYPE'\]"):
        read_pcd(path)


def test_one_camera_tuple_names_the_planners_cameras(tmp_path: Path) -> None:
    assert builders.CAMERAS == CAMERA_NAMES  # the SDK cannot import core: the same names
    assert plot.CAMERAS is builders.CAMERAS
    flags = [f"--{name.replace('_', '-')}" for name in builders.CAMERAS]
    assert flags == ["--cam-l0", "--cam-f0", "--cam-r0"]
    argv = [
        "plan",
        *(arg for flag in flags for arg in (flag, str(tmp_path / flag))),
        "--lidar",
        "x",
    ]
    args = cli._parser().parse_args(argv)
    assert [getattr(args, name) for name in builders.CAMERAS] == [str(tmp_path / f) for f in flags]
    with pytest.raises(SystemExit, match="--cam-f0 --lidar"):
        cli._builder(cli._parser().parse_args(["plan", "--cam-l0", "l.jpg", "--cam-r0", "r.jpg"]))
