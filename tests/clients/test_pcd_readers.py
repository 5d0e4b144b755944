"""The SDK's and the world's PCD readers agree on the same files.

The SDK installs without the planner package, so it keeps its own reader
(``artemis_client/pcd.py``) beside the world's stricter one (``world/navsim/pcd.py``). Both
parse the same header, token for token, to the same data offset, and read the same values
from the shipped example scene, from what the world writes and from what the generator wrote;
both refuse the same broken files.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from artemis.world.navsim import pcd as world_pcd
from artemis.world.synthetic.config import WorldConfig
from artemis.world.synthetic.generate import generate_split
from artemis_client import pcd as sdk_pcd

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "scene" / "lidar.pcd"


def _points(n: int) -> np.ndarray:
    rng = np.random.default_rng(n)
    points = rng.normal(scale=20.0, size=(6, n)).astype(np.float32)
    points[4:] = rng.integers(0, 32, (2, n))
    return points


def _commented(path: Path) -> Path:
    """A world-written file with a comment, a blank line and lower-case keys in its header."""
    raw = path.read_bytes()
    end = raw.index(b"DATA binary\n") + len(b"DATA binary\n")
    lines = raw[:end].decode("ascii").splitlines()
    lowered = [" ".join([key.lower(), *values]) for key, *values in map(str.split, lines[1:])]
    header = [lines[0], "", "# written by hand", *lowered]
    out = path.with_name("commented.pcd")
    out.write_bytes(("\n".join(header) + "\n").encode("ascii") + raw[end:])
    return out


@pytest.fixture(scope="module")
def pcd_files(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    root = tmp_path_factory.mktemp("pcd")
    files = [EXAMPLE]
    for n in (0, 1, 257):
        world_pcd.write_pcd(root / f"written-{n}.pcd", _points(n))
        files.append(root / f"written-{n}.pcd")
    files.append(_commented(root / "written-257.pcd"))
    config = WorldConfig(frames_per_log=(15, 15)).with_cameras(("CAM_F0",))
    config = replace(config, sensors=replace(config.sensors, image_width=64, image_height=36))
    list(generate_split(root / "world", "pcd", 1, 3, config))
    generated = sorted((root / "world" / "sensor_blobs").rglob("*.pcd"))
    assert len(generated) == 15
    return files + generated[:3]


def test_both_parse_the_same_header_to_the_same_offset(pcd_files: list[Path]) -> None:
    for path in pcd_files:
        raw = path.read_bytes()
        world_header, world_offset = world_pcd.parse_header(raw, path)
        sdk_header, sdk_offset = sdk_pcd.parse_header(raw, path)
        assert {k.upper(): v for k, v in world_header.items()} == sdk_header, path
        assert world_offset == sdk_offset, path
        assert raw[world_offset - len(b"binary\n") : world_offset].lower() == b"binary\n"


def test_both_read_the_same_values(pcd_files: list[Path]) -> None:
    for path in pcd_files:
        world = world_pcd.read_pcd(path)
        sdk = sdk_pcd.read_pcd(path)
        assert world.dtype == sdk.dtype == np.float32, path
        assert sdk.shape == world.T.shape, path
        np.testing.assert_array_equal(sdk, world.T, err_msg=str(path))
        assert world.T.tobytes() == sdk.tobytes(), path
    np.testing.assert_array_equal(world_pcd.read_pcd(pcd_files[3]), _points(257))


@pytest.mark.parametrize(
    "breakage",
    ["no DATA line", "ascii data", "truncated data", "COUNT 2", "TYPE X"],
)
def test_both_refuse_the_same_broken_files(tmp_path: Path, breakage: str) -> None:
    path = tmp_path / "broken.pcd"
    world_pcd.write_pcd(path, _points(8))
    raw = path.read_bytes()
    raw = {
        "no DATA line": raw[: raw.index(b"DATA")],
        "ascii data": raw.replace(b"DATA binary", b"DATA ascii"),
        "truncated data": raw[:-4],
        "COUNT 2": raw.replace(b"COUNT 1 1", b"COUNT 2 1"),
        "TYPE X": raw.replace(b"TYPE F", b"TYPE X"),
    }[breakage]
    path.write_bytes(raw)
    for reader in (world_pcd.read_pcd, sdk_pcd.read_pcd):
        with pytest.raises(ValueError, match=str(path)):
            reader(path)
