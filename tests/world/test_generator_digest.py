"""The world generator's output, byte for byte, for a fixed seed.

A small split (two logs of ``tests/small_world.py``'s world) is generated and every written
file (the log pickles, the map gpkgs, the camera JPEGs, the LiDAR PCDs, the scenario and map
JSON sidecars) is hashed with SHA-256, keyed by its path under the data root. The digests below
were computed from the generator before its long functions were split into steps; a refactor
must leave them unchanged. Every file is hashed as written: the gpkgs are byte-deterministic
(``map_writer`` pins GDAL's ``last_change`` timestamp), so no file needs its decoded content
hashed instead. The bytes also depend on the encoders (Pillow's libjpeg, GDAL, numpy's pickle),
so a digest may move when the lock file moves those; recompute it then from unchanged code.
"""

from __future__ import annotations

import hashlib
from collections import defaultdict
from pathlib import Path

from small_world import tiny_config

from artemis.world.synthetic.generate import generate_split

# File kind (suffix) → SHA-256 over the sorted (relative path, file SHA-256) pairs of that kind.
DIGESTS = {
    ".gpkg": "76e1ac0088adbe126b2e2545b762d6046e90c00a1b4603327d3efa606fbe6449",
    ".jpg": "ac7d608ba13b3d865798bb84dec163aeb6327e427990ebdfd6f8b61504f24afe",
    ".json": "86901070a2d802506fbb29ab580c7673edebac678d2c418dcf6e6455fe6c76df",
    ".pcd": "befb9c2af66d7f48940054f8d35ff8512c5b1a3bb1eea77b986daa9e2c770ccc",
    ".pkl": "7a114d2f1a899ddcbb2f3694656900e4b0baf2022c9fdc6492b6ff9a0f90a2d1",
}


def digests_by_kind(root: Path) -> dict[str, str]:
    """Each file kind's digest over its files' paths and SHA-256s, in path order."""
    hashes: dict[str, hashlib._Hash] = defaultdict(hashlib.sha256)
    for path in sorted(p for p in root.rglob("*") if p.is_file()):
        name = path.relative_to(root).as_posix()
        hashes[path.suffix].update(
            f"{name}\0{hashlib.sha256(path.read_bytes()).hexdigest()}\n".encode()
        )
    return {kind: h.hexdigest() for kind, h in sorted(hashes.items())}


def test_fixed_seed_output_is_byte_identical(tmp_path: Path) -> None:
    list(generate_split(tmp_path, "mini", 2, 5, tiny_config()))
    got = digests_by_kind(tmp_path)
    changed = sorted(k for k in DIGESTS.keys() | got.keys() if DIGESTS.get(k) != got.get(k))
    assert not changed, f"the generator's output changed for the file kinds {changed}: {got}"
