"""The world generator's output, byte for byte, for a fixed seed.

A small split (two logs of ``tests/small_world.py``'s world) is generated and every written
file (the log pickles, the map gpkgs, the camera JPEGs, the LiDAR PCDs, the scenario and map
JSON sidecars) is hashed with SHA-256, keyed by its path under the data root. The digests below
were computed from the generator before its long functions were split into steps; a refactor
must leave them unchanged. Every file is hashed as written: the gpkgs are byte-deterministic
(``map_writer`` pins GDAL's ``last_change`` timestamp), so no file needs its decoded content
hashed instead. The bytes also depend on the encoders (Pillow's libjpeg, GDAL, numpy's pickle),
so a digest may move when the lock file moves those; recompute it then from unchanged code.

The log pickles are hashed by their content with every float rounded to 1e-6 (arrays and
scalars alike), not by their bytes: their poses come from numpy's trigonometry, whose SIMD
kernels round the last bit differently from one CPU to another (an AVX-512 machine gave other
pickle bytes than the AVX2 one the digests were first computed on, from the same code and
lock, while every JPEG, PCD and map it rendered from those poses was byte-identical). A real
change to the generator moves far more than 1e-6.

The scenario sidecars' digest moved once on purpose: they gained each closed-loop start's own
manoeuvre (``start_manoeuvres``); every other file kind stayed identical.
"""

from __future__ import annotations

import hashlib
import json
import pickle
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np
from small_world import tiny_config

from artemis.world.synthetic.generate import generate_split

# File kind (suffix) → SHA-256 over the sorted (relative path, file SHA-256) pairs of that kind.
DIGESTS = {
    ".gpkg": "76e1ac0088adbe126b2e2545b762d6046e90c00a1b4603327d3efa606fbe6449",
    ".jpg": "ac7d608ba13b3d865798bb84dec163aeb6327e427990ebdfd6f8b61504f24afe",
    ".json": "cc2925efbfcfb658aadfca4e1e75efcaef323bb87bb2229541af28011bf5b5f8",
    ".pcd": "befb9c2af66d7f48940054f8d35ff8512c5b1a3bb1eea77b986daa9e2c770ccc",
    ".pkl": "529fd3d4da5fcc1e72cb5fac441b7f0b912d08c2b385b62c5c9d8e11eda61a1f",
}


FLOAT_DECIMALS = 6


def _canonical(value: Any) -> Any:
    """A pickle's content as JSON-ready data, floats rounded to :data:`FLOAT_DECIMALS`."""
    if isinstance(value, dict):
        return {str(k): _canonical(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_canonical(v) for v in value]
    if isinstance(value, np.ndarray):
        if value.dtype.kind == "f":
            return (np.round(value, FLOAT_DECIMALS) + 0.0).tolist()
        return value.tolist()
    if isinstance(value, float | np.floating):
        return round(float(value), FLOAT_DECIMALS) + 0.0
    if isinstance(value, np.integer | np.bool_):
        return value.item()
    return value


def file_digest(path: Path) -> str:
    if path.suffix == ".pkl":
        with open(path, "rb") as fh:
            content = _canonical(pickle.load(fh))
        return hashlib.sha256(json.dumps(content, sort_keys=True).encode()).hexdigest()
    return hashlib.sha256(path.read_bytes()).hexdigest()


def digests_by_kind(root: Path) -> dict[str, str]:
    """Each file kind's digest over its files' paths and SHA-256s, in path order."""
    hashes: dict[str, hashlib._Hash] = defaultdict(hashlib.sha256)
    for path in sorted(p for p in root.rglob("*") if p.is_file()):
        name = path.relative_to(root).as_posix()
        hashes[path.suffix].update(f"{name}\0{file_digest(path)}\n".encode())
    return {kind: h.hexdigest() for kind, h in sorted(hashes.items())}


def test_fixed_seed_output_is_byte_identical(tmp_path: Path) -> None:
    list(generate_split(tmp_path, "mini", 2, 5, tiny_config()))
    got = digests_by_kind(tmp_path)
    changed = sorted(k for k in DIGESTS.keys() | got.keys() if DIGESTS.get(k) != got.get(k))
    assert not changed, f"the generator's output changed for the file kinds {changed}: {got}"
