"""Binary ``.pcd`` files (nuPlan's MergedPointCloud layout) read without the planner package.

The world has its own, stricter reader (``artemis.world.navsim.pcd``); the SDK installs alone,
so it keeps this one, and ``tests/clients/test_pcd_readers.py`` holds both to the same files.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np

_PCD_TYPES = {
    ("F", 4): "<f4",
    ("F", 8): "<f8",
    ("U", 1): "u1",
    ("U", 2): "<u2",
    ("U", 4): "<u4",
    ("I", 1): "i1",
    ("I", 2): "<i2",
    ("I", 4): "<i4",
}


def parse_header(data: bytes, path: str | Path) -> tuple[dict[str, list[str]], int]:
    """The header (upper-case keys → value tokens, ``#`` and blank lines skipped) up to and
    including its ``DATA`` line, and the offset of the first data byte."""
    header: dict[str, list[str]] = {}
    offset = 0
    while True:
        end = data.find(b"\n", offset)
        if end < 0:
            raise ValueError(f"{path}: truncated pcd header")
        line = data[offset:end].decode("ascii", "replace").strip()
        offset = end + 1
        if not line or line.startswith("#"):
            continue
        key, *values = line.split()
        header[key.upper()] = values
        if key.upper() == "DATA":
            return header, offset


def _pcd_dtype(path: str | Path, header: Mapping[str, list[str]]) -> np.dtype:
    """The record dtype of a pcd header: one scalar per field (``COUNT`` 1, the PCD default)."""
    missing = [k for k in ("FIELDS", "SIZE", "TYPE", "POINTS") if k not in header]
    if missing:
        raise ValueError(f"{path}: pcd header lacks {missing}")
    names, sizes, types = header["FIELDS"], header["SIZE"], header["TYPE"]
    counts = header.get("COUNT", ["1"] * len(names))
    if not len(names) == len(sizes) == len(types) == len(counts):
        raise ValueError(
            f"{path}: pcd header has {len(names)} FIELDS but {len(sizes)} SIZE, "
            f"{len(types)} TYPE and {len(counts)} COUNT entries"
        )
    fields = []
    for name, size, kind, count in zip(names, sizes, types, counts, strict=True):
        if count != "1":
            raise ValueError(f"{path}: pcd field {name!r} has COUNT {count}; only 1 is supported")
        code = _PCD_TYPES.get((kind.upper(), int(size) if size.isdigit() else -1))
        if code is None:
            raise ValueError(
                f"{path}: pcd field {name!r} has TYPE {kind} SIZE {size}, which is not one of "
                f"{sorted(f'{t}{n}' for t, n in _PCD_TYPES)}"
            )
        fields.append((name, code))
    return np.dtype(fields)


def read_pcd(path: str | Path) -> np.ndarray:
    """Points [N, C] float32 from a binary ``.pcd``, one column per field in header order."""
    data = Path(path).read_bytes()
    header, offset = parse_header(data, path)
    if header.get("DATA") != ["binary"]:
        raise ValueError(f"{path}: only binary pcd is supported, got DATA {header.get('DATA')}")
    dtype = _pcd_dtype(path, header)
    names = list(dtype.names or ())
    count = int(header["POINTS"][0])
    if len(data) - offset < count * dtype.itemsize:
        raise ValueError(f"{path}: truncated pcd: {count} points announced")
    records = np.frombuffer(data, dtype=dtype, count=count, offset=offset)
    return np.stack([records[n].astype(np.float32) for n in names], axis=1)
