"""Schemathesis hooks: schema-valid ``/plan`` bodies get real images and a consistent cloud.

A JSON schema cannot say "these base64 strings decode to JPEG/PNG files of one size" or "the
LiDAR bytes are a multiple of num_fields×4", so every *positive* ``/plan`` case (what the
generator believes valid) gets such cameras and points before it is sent; everything else the
generator produced is kept. Negative cases are sent as generated.
Binary ``/plan`` bodies and ``/v2`` infer requests are made valid by ``fuzz_oip.py``. Loaded by schemathesis
through ``SCHEMATHESIS_HOOKS=fuzz_hooks`` (see ``fuzz.py``).

One more difference the schema cannot state: JSON Schema counts ``6.0`` as an integer, the
strict contract does not (a client must write ``6``). Positive cases write the integer fields
(``num_fields``, ``samples``, ``seed``) as integer literals.
"""

from __future__ import annotations

import base64
import io
import random
from typing import Any

import fuzz_oip
import numpy as np
import schemathesis
from PIL import Image

# Camera sizes and encodings a client may send: all must plan (odd modes included).
SIZES = ((64, 36), (160, 90), (33, 17), (640, 360))
ENCODINGS = (("JPEG", "RGB"), ("JPEG", "L"), ("JPEG", "CMYK"), ("PNG", "RGB"), ("PNG", "RGBA"))
ENCODINGS += (("PNG", "P"), ("PNG", "L"), ("PNG", "I;16"), ("PNG", "1"), ("PNG", "LA"))
MAX_POINTS = 400
CAMERAS = ["cam_l0", "cam_f0", "cam_r0"]  # the test bundle's, for bodies built whole
POINT_RANGE_M = 40.0


def _image(size: tuple[int, int], fmt: str, mode: str, shade: int) -> str:
    rgb = Image.new("RGB", size, (shade, 255 - shade, (3 * shade) % 256))
    image = rgb.convert(mode) if mode not in ("I;16",) else rgb.convert("L").convert("I;16")
    buffer = io.BytesIO()
    image.save(buffer, format=fmt)
    return base64.b64encode(buffer.getvalue()).decode("ascii")


def cameras(names: list[str], rng: random.Random) -> dict[str, str]:
    """One image per camera, all of one (random) size, each in a random format and mode."""
    size = rng.choice(SIZES)
    return {name: _image(size, *rng.choice(ENCODINGS), shade=rng.randrange(256)) for name in names}


def points(num_fields: int, rng: random.Random) -> str:
    """A finite cloud of 1..MAX_POINTS points around the ego, x y z first."""
    generator = np.random.default_rng(rng.randrange(2**32))
    cloud = generator.uniform(
        -POINT_RANGE_M, POINT_RANGE_M, (rng.randint(1, MAX_POINTS), num_fields)
    )
    cloud[:, 2] = generator.uniform(-1.0, 3.0, len(cloud))
    return base64.b64encode(cloud.astype("<f4").tobytes()).decode("ascii")


INTEGER_FIELDS = {"lidar": ("num_fields",), "options": ("samples", "seed")}


def _integer_literals(section: dict[str, Any], names: tuple[str, ...]) -> dict[str, Any]:
    section = dict(section)
    for name in names:
        value = section.get(name)
        if isinstance(value, float) and value.is_integer():
            section[name] = int(value)
    return section


def make_valid(body: dict[str, Any], seed: str) -> dict[str, Any]:
    """``body`` with usable cameras (the same names) and LiDAR bytes for its ``num_fields``."""
    rng = random.Random(seed)
    body = dict(body)
    for key, names in INTEGER_FIELDS.items():
        if isinstance(body.get(key), dict):
            body[key] = _integer_literals(body[key], names)
    if isinstance(body.get("cameras"), dict):
        body["cameras"] = cameras(list(body["cameras"]), rng)
    lidar = body.get("lidar")
    if isinstance(lidar, dict) and isinstance(lidar.get("num_fields"), int):
        body["lidar"] = {**lidar, "points": points(lidar["num_fields"], rng)}
    return body


def _set_binary(case: Any, body: bytes, headers: dict[str, str]) -> None:
    case.body = body
    case.headers = {**(case.headers or {}), **headers}


@schemathesis.hook
def map_case(context: Any, case: Any) -> Any:
    meta = case.meta
    positive = meta is not None and meta.generation.mode.is_positive
    if not positive or case.method.upper() != "POST":
        return case
    binary = case.media_type == "application/octet-stream"
    rng = random.Random(case.id)
    if case.path == "/plan" and binary:
        _set_binary(case, *fuzz_oip.binary_plan_body(cameras(CAMERAS, rng), points(6, rng), 6, rng))
    elif case.path == "/plan" and isinstance(case.body, dict):
        case.body = make_valid(case.body, case.id)
    elif case.path.endswith("/infer") and binary:
        _set_binary(case, *fuzz_oip.binary_infer_body(cameras(CAMERAS, rng), points(3, rng), rng))
    elif case.path.endswith("/infer") and isinstance(case.body, dict):
        case.body = fuzz_oip.valid_infer_json(case.body, cameras(CAMERAS, rng), points(3, rng))
    return case
