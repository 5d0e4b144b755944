"""Binary PCD files as nuPlan writes and parses them (``pointclouds/pointcloud.py``).

The header must hold exactly VERSION, FIELDS, SIZE, TYPE, COUNT, WIDTH, HEIGHT, VIEWPOINT,
POINTS and DATA (``#`` lines skipped), every COUNT is 1, DATA is ``binary`` and the rows are
packed little-endian records. The merged LiDAR has the fields
``x y z intensity ring lidar_info``; it is returned as float32 ``[6, N]`` like nuPlan's
``LidarPointCloud.load_pcd``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

LIDAR_FIELDS: tuple[str, ...] = ("x", "y", "z", "intensity", "ring", "lidar_info")
HEADER_KEYS: tuple[str, ...] = (
    "version",
    "fields",
    "size",
    "type",
    "count",
    "width",
    "height",
    "viewpoint",
    "points",
    "data",
)
PCD_VERSION = "0.7"
_TYPE_LETTERS = {"F": "f", "I": "i", "U": "u"}


class PCDError(ValueError):
    """A PCD file is missing, truncated or malformed; the message names the file."""


def parse_header(raw: bytes, path: Path) -> tuple[dict[str, list[str]], int]:
    """Return the header (lower-case keys → value tokens) and the offset of the binary data."""
    header: dict[str, list[str]] = {}
    offset = 0
    while True:
        end = raw.find(b"\n", offset)
        if end < 0:
            raise PCDError(f"{path}: truncated PCD header (no 'DATA' line)")
        line = raw[offset:end].decode("ascii", errors="replace").strip()
        offset = end + 1
        if not line or line.startswith("#"):
            continue
        key, *values = line.split()
        key = key.lower()
        if key in header:
            raise PCDError(f"{path}: duplicate PCD header key {key.upper()}")
        header[key] = values
        if key == "data":
            break
    keys = set(header)
    if keys != set(HEADER_KEYS):
        missing = sorted(set(HEADER_KEYS) - keys)
        extra = sorted(keys - set(HEADER_KEYS))
        raise PCDError(
            f"{path}: PCD header keys differ from nuPlan's (missing {missing}, extra {extra})"
        )
    return header, offset


def _record_dtype(header: dict[str, list[str]], path: Path) -> np.dtype:
    fields, sizes, types, counts = (header[k] for k in ("fields", "size", "type", "count"))
    if not (len(fields) == len(sizes) == len(types) == len(counts)):
        raise PCDError(f"{path}: FIELDS, SIZE, TYPE and COUNT have different lengths")
    if any(c != "1" for c in counts):
        raise PCDError(f"{path}: every COUNT must be 1, got {counts}")
    parts = []
    for name, size, letter in zip(fields, sizes, types):
        if letter not in _TYPE_LETTERS or size not in ("1", "2", "4", "8"):
            raise PCDError(f"{path}: unsupported field {name!r} TYPE {letter} SIZE {size}")
        if letter == "F" and size not in ("4", "8"):
            raise PCDError(f"{path}: float field {name!r} must have SIZE 4 or 8, got {size}")
        parts.append((name, f"<{_TYPE_LETTERS[letter]}{size}"))
    return np.dtype(parts)


def read_pcd(path: str | Path) -> np.ndarray:
    """Read a binary nuPlan PCD; return float32 ``[6, N]`` (x y z intensity ring lidar_info)."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise PCDError(f"{path}: PCD file not found") from None
    except OSError as exc:
        raise PCDError(f"{path}: cannot read PCD file ({exc})") from exc
    header, offset = parse_header(raw, path)
    if header["data"] != ["binary"]:
        raise PCDError(f"{path}: DATA must be 'binary', got {' '.join(header['data'])!r}")
    try:
        viewpoint = [int(v) for v in header["viewpoint"]]
        width, height, points = (int(header[k][0]) for k in ("width", "height", "points"))
    except (ValueError, IndexError):
        raise PCDError(f"{path}: WIDTH/HEIGHT/POINTS/VIEWPOINT must be integers") from None
    if len(viewpoint) != 7:
        raise PCDError(f"{path}: VIEWPOINT must have 7 integers, got {viewpoint}")
    if points != width * height:
        raise PCDError(f"{path}: POINTS {points} != WIDTH×HEIGHT {width}×{height}")
    dtype = _record_dtype(header, path)
    missing = [f for f in LIDAR_FIELDS if f not in dtype.names]
    if missing:
        raise PCDError(f"{path}: PCD lacks the LiDAR field(s) {missing}")
    needed = dtype.itemsize * points
    available = len(raw) - offset
    if available < needed:
        raise PCDError(
            f"{path}: truncated PCD: {points} points need {needed} data bytes, file has {available}"
        )
    records = np.frombuffer(raw, dtype=dtype, count=points, offset=offset)
    out = np.empty((len(LIDAR_FIELDS), points), dtype=np.float32)
    for row, name in enumerate(LIDAR_FIELDS):
        out[row] = records[name]
    return out


def write_pcd(path: str | Path, points: np.ndarray) -> None:
    """Write float32 ``[6, N]`` points (x y z intensity ring lidar_info) as a binary nuPlan PCD."""
    arr = np.asarray(points)
    if arr.ndim != 2 or arr.shape[0] != len(LIDAR_FIELDS):
        raise ValueError(
            f"points must have shape [6, N] ({' '.join(LIDAR_FIELDS)}), got {arr.shape}"
        )
    if not np.issubdtype(arr.dtype, np.number):
        raise ValueError(f"points must be numeric, got dtype {arr.dtype}")
    n = arr.shape[1]
    fields = " ".join(LIDAR_FIELDS)
    k = len(LIDAR_FIELDS)
    header = (
        f"# .PCD v{PCD_VERSION} - Point Cloud Data file format\n"
        f"VERSION {PCD_VERSION}\n"
        f"FIELDS {fields}\n"
        f"SIZE {' '.join(['4'] * k)}\n"
        f"TYPE {' '.join(['F'] * k)}\n"
        f"COUNT {' '.join(['1'] * k)}\n"
        f"WIDTH {n}\n"
        "HEIGHT 1\n"
        "VIEWPOINT 0 0 0 1 0 0 0\n"
        f"POINTS {n}\n"
        "DATA binary\n"
    )
    body = np.ascontiguousarray(arr.T, dtype="<f4").tobytes()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(header.encode("ascii") + body)
