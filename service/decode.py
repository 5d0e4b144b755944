"""Payload decoding: JPEG/PNG cameras and little-endian float32 LiDAR, each given as base64
text (a JSON body) or as raw bytes (a binary body, :mod:`artemis.service.parsing`).

Every failure is an ``ApiError`` (422) whose message starts with the offending field, so a
client sees exactly what to fix. Decoding is bounded: image dimensions are checked from the
header before pixels are decoded (``image_header.check_image_header``: no decompression bomb
reaches Pillow), point counts before the array is built.
"""

from __future__ import annotations

import base64
import binascii
import io
import warnings
from collections.abc import Mapping, Sequence
from concurrent.futures import Executor

import numpy as np
from PIL import Image, UnidentifiedImageError

from artemis.core import features
from artemis.core.config import CameraConfig
from artemis.service.errors import ApiError, name_list
from artemis.service.image_header import IMAGE_FORMATS, check_image_header

FLOAT_BYTES = 4
# What Pillow raises for a corrupt, truncated or oversized image, at open or at decode.
DECODE_ERRORS = (
    OSError,
    ValueError,
    Image.DecompressionBombError,
    Image.DecompressionBombWarning,
)


def invalid(code: str, field: str, message: str) -> ApiError:
    return ApiError(422, code, f"{field}: {message}")


def decode_base64(text: str, field: str) -> bytes:
    """Strict standard base64 (whitespace-free); an empty string is an error."""
    if not text:
        raise invalid("invalid_base64", field, "is empty")
    try:
        return base64.b64decode(text, validate=True)
    except (binascii.Error, ValueError) as exc:
        raise invalid("invalid_base64", field, f"is not valid base64 ({exc})") from None


def payload_bytes(value: str | bytes, field: str) -> bytes:
    """Raw bytes as they are; text as strict base64."""
    return value if isinstance(value, bytes) else decode_base64(value, field)


def open_image(value: str | bytes, field: str, max_pixels: int) -> Image.Image:
    """A JPEG or PNG (base64 text or bytes) opened and checked from its header: pixels not
    decoded yet."""
    data = payload_bytes(value, field)
    check_image_header(data, field, max_pixels)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error", Image.DecompressionBombWarning)
            image = Image.open(io.BytesIO(data), formats=IMAGE_FORMATS)
    except UnidentifiedImageError:
        raise invalid("invalid_image", field, "is not a decodable JPEG/PNG") from None
    except DECODE_ERRORS as exc:
        raise invalid("invalid_image", field, f"is not a decodable JPEG/PNG ({exc})") from None
    if image.format not in IMAGE_FORMATS:
        raise invalid("invalid_image", field, f"is {image.format}, expected one of {IMAGE_FORMATS}")
    width, height = image.size
    if width * height > max_pixels:
        raise invalid(
            "invalid_image",
            field,
            f"is {width}×{height} pixels, more than the limit of {max_pixels}",
        )
    return image


def load_image(
    image: Image.Image,
    field: str,
    camera: CameraConfig | None = None,
    reduction: int | None = None,
) -> np.ndarray:
    """Decode an opened image's pixels to RGB uint8 [H, W, 3]; with ``camera`` a JPEG decodes
    at ``reduction`` (:func:`artemis.core.features.camera_array`, the training path's
    decoder too)."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error", Image.DecompressionBombWarning)
            if camera is not None:
                return features.camera_array(image, camera, reduction)
            return np.asarray(image.convert("RGB"), dtype=np.uint8)
    except DECODE_ERRORS as exc:
        raise invalid("invalid_image", field, f"is not a decodable JPEG/PNG ({exc})") from None


def decode_image(
    value: str | bytes, field: str, max_pixels: int, camera: CameraConfig | None = None
) -> np.ndarray:
    """A JPEG or PNG (base64 text or bytes) → RGB uint8 array [H, W, 3] (see
    :func:`load_image`)."""
    return load_image(open_image(value, field, max_pixels), field, camera)


def decode_cameras(
    cameras: Mapping[str, str | bytes],
    expected: Sequence[str],
    max_pixels: int,
    camera: CameraConfig | None = None,
    pool: Executor | None = None,
) -> dict[str, np.ndarray]:
    """Every expected camera decoded; missing or unknown names are errors.

    The headers are read first, so that all cameras decode at one JPEG reduction
    (:func:`artemis.core.features.common_reduction`; a PNG decodes at full size and is
    block-averaged to the same size, :func:`artemis.core.features.reduce_pixels`); the
    pixels then decode on ``pool`` in parallel where given (Pillow releases the GIL while it
    decodes).
    """
    missing = [name for name in expected if name not in cameras]
    if missing:
        raise invalid("missing_camera", "cameras", f"missing {missing}; expected {list(expected)}")
    unknown = sorted(set(cameras) - set(expected))
    if unknown:
        raise invalid(
            "unknown_camera", "cameras", f"unknown {name_list(unknown)}; expected {list(expected)}"
        )
    fields = {name: f"cameras.{name}" for name in expected}
    images = {name: open_image(cameras[name], fields[name], max_pixels) for name in expected}
    reduction = features.common_reduction(images.values(), camera) if camera else None
    args = [(images[name], fields[name], camera, reduction) for name in expected]
    if pool is None:
        return {name: load_image(*a) for name, a in zip(expected, args, strict=True)}
    futures = [pool.submit(load_image, *a) for a in args]
    return {name: f.result() for name, f in zip(expected, futures, strict=True)}


def decode_lidar(
    value: str | bytes, num_fields: int, max_points: int, field: str = "lidar.points"
) -> np.ndarray:
    """Little-endian float32 row-major N×C (base64 text or bytes) → float32 array [N, C], all
    finite."""
    row_bytes = num_fields * FLOAT_BYTES
    limit = max_points * row_bytes
    size_limit = limit if isinstance(value, bytes) else 4 * -(-limit // 3)
    if len(value) > size_limit:
        raise invalid("too_many_points", field, f"holds more than the limit of {max_points} points")
    data = payload_bytes(value, field)
    if len(data) % row_bytes:
        raise invalid(
            "invalid_lidar",
            field,
            f"has {len(data)} bytes, not a multiple of num_fields×4 = {row_bytes}",
        )
    count = len(data) // row_bytes
    if count > max_points:
        raise invalid(
            "too_many_points", field, f"holds {count} points, more than the limit of {max_points}"
        )
    points = np.frombuffer(data, dtype="<f4").reshape(count, num_fields).astype(np.float32)
    bad = int(np.count_nonzero(~np.isfinite(points)))
    if bad:
        raise invalid("invalid_lidar", field, f"contains {bad} non-finite value(s)")
    return points


def encode_lidar(points: np.ndarray) -> str:
    """The inverse of ``decode_lidar``'s payload: float32 [N, C] → base64 text."""
    return base64.b64encode(np.ascontiguousarray(points, dtype="<f4").tobytes()).decode("ascii")
