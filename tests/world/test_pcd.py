"""PCD round trip with nuPlan's header, and clear errors for broken files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from artemis.world.navsim.pcd import HEADER_KEYS, PCDError, read_pcd, write_pcd


def _points(n: int = 50) -> np.ndarray:
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(6, n)).astype(np.float32)
    pts[4] = rng.integers(0, 32, n)  # ring
    pts[5] = rng.integers(0, 5, n)  # lidar_info
    return pts


def test_round_trip_and_nuplan_header(tmp_path: Path) -> None:
    pts = _points()
    path = tmp_path / "MergedPointCloud" / "t.pcd"
    write_pcd(path, pts)
    back = read_pcd(path)
    assert back.dtype == np.float32 and back.shape == (6, 50)
    np.testing.assert_array_equal(back, pts)
    raw = path.read_bytes()
    header = raw[: raw.index(b"DATA binary\n") + len(b"DATA binary\n")].decode().splitlines()
    keys = [line.split()[0].lower() for line in header if not line.startswith("#")]
    assert keys == list(HEADER_KEYS)
    assert "FIELDS x y z intensity ring lidar_info" in header
    assert "VIEWPOINT 0 0 0 1 0 0 0" in header
    assert len(raw) - len("\n".join(header)) - 1 == 50 * 6 * 4


def test_empty_cloud(tmp_path: Path) -> None:
    write_pcd(tmp_path / "e.pcd", np.zeros((6, 0), np.float32))
    assert read_pcd(tmp_path / "e.pcd").shape == (6, 0)


def test_truncated_pcd_names_the_file(tmp_path: Path) -> None:
    path = tmp_path / "cut.pcd"
    write_pcd(path, _points())
    path.write_bytes(path.read_bytes()[:-7])
    with pytest.raises(PCDError, match=r"cut\.pcd.*truncated"):
        read_pcd(path)
    path.write_bytes(b"VERSION 0.7\nFIELDS x y z")
    with pytest.raises(PCDError, match=r"cut\.pcd.*header"):
        read_pcd(path)


def test_missing_and_malformed(tmp_path: Path) -> None:
    with pytest.raises(PCDError, match=r"nope\.pcd.*not found"):
        read_pcd(tmp_path / "nope.pcd")
    path = tmp_path / "ascii.pcd"
    write_pcd(path, _points(3))
    path.write_bytes(path.read_bytes().replace(b"DATA binary", b"DATA ascii"))
    with pytest.raises(PCDError, match="binary"):
        read_pcd(path)
    with pytest.raises(ValueError, match=r"\[6, N\]"):
        write_pcd(tmp_path / "bad.pcd", np.zeros((3, 4)))


def test_reads_other_field_types_and_extra_fields(tmp_path: Path) -> None:
    """nuPlan's parser accepts any I/U/F sizes; extra fields are ignored."""
    n = 4
    header = (
        "VERSION 0.7\nFIELDS x y z intensity ring lidar_info extra\nSIZE 4 4 4 1 2 1 8\n"
        "TYPE F F F U U U F\nCOUNT 1 1 1 1 1 1 1\nWIDTH 4\nHEIGHT 1\n"
        "VIEWPOINT 0 0 0 1 0 0 0\nPOINTS 4\nDATA binary\n"
    )
    dtype = np.dtype(
        [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("intensity", "u1"), ("ring", "<u2"),
         ("lidar_info", "u1"), ("extra", "<f8")]
    )  # fmt: skip
    rec = np.zeros(n, dtype)
    rec["x"] = np.arange(n)
    rec["ring"] = 300
    rec["lidar_info"] = 3
    path = tmp_path / "typed.pcd"
    path.write_bytes(header.encode() + rec.tobytes())
    out = read_pcd(path)
    np.testing.assert_array_equal(out[0], np.arange(n))
    assert (out[4] == 300).all() and (out[5] == 3).all()
