"""Payload decoding: every bad-input class gives a 422 ApiError naming the field."""

from __future__ import annotations

import base64
import io

import numpy as np
import pytest
from PIL import Image

from artemis.core.config import CAMERA_NAMES
from artemis.service.decode import decode_cameras, decode_image, decode_lidar, encode_lidar
from artemis.service.errors import ApiError

CAMS = CAMERA_NAMES


def image_b64(fmt: str = "JPEG", size: tuple[int, int] = (32, 16)) -> str:
    buffer = io.BytesIO()
    Image.new("RGB", size, (200, 30, 10)).save(buffer, format=fmt)
    return base64.b64encode(buffer.getvalue()).decode()


def error_of(call, *args) -> ApiError:
    with pytest.raises(ApiError) as info:
        call(*args)
    assert info.value.status_code == 422
    return info.value


@pytest.mark.parametrize("fmt", ["JPEG", "PNG"])
def test_image_round_trip(fmt: str) -> None:
    array = decode_image(image_b64(fmt), "cameras.cam_f0", 10_000)
    assert array.shape == (16, 32, 3) and array.dtype == np.uint8
    assert abs(int(array[8, 16, 0]) - 200) < 8


def test_bad_base64_names_the_field() -> None:
    err = error_of(decode_image, "not*base64!", "cameras.cam_f0", 10_000)
    assert err.code == "invalid_base64" and err.message.startswith("cameras.cam_f0:")


def test_undecodable_and_wrong_format_images() -> None:
    junk = base64.b64encode(b"\x00garbage" * 20).decode()
    assert error_of(decode_image, junk, "cameras.cam_l0", 10_000).code == "invalid_image"
    gif = error_of(decode_image, image_b64("GIF"), "cameras.cam_l0", 10_000)
    assert "GIF" in gif.message


def test_image_pixel_limit_checked_from_header() -> None:
    err = error_of(decode_image, image_b64("PNG", (200, 100)), "cameras.cam_r0", 1000)
    assert "200×100" in err.message


def test_truncated_jpeg_is_rejected() -> None:
    data = base64.b64decode(image_b64("JPEG", (64, 64)))
    truncated = base64.b64encode(data[: len(data) // 2]).decode()
    assert error_of(decode_image, truncated, "cameras.cam_f0", 10_000).code == "invalid_image"


def test_cameras_missing_and_unknown() -> None:
    good = {name: image_b64() for name in CAMS}
    decoded = decode_cameras(good, CAMS, 10_000)
    assert list(decoded) == list(CAMS)
    missing = error_of(decode_cameras, {"cam_f0": good["cam_f0"]}, CAMS, 10_000)
    assert missing.code == "missing_camera" and "cam_l0" in missing.message
    extra = error_of(decode_cameras, {**good, "cam_b0": good["cam_f0"]}, CAMS, 10_000)
    assert extra.code == "unknown_camera" and "cam_b0" in extra.message


def test_lidar_round_trip() -> None:
    points = np.arange(24, dtype=np.float32).reshape(4, 6)
    out = decode_lidar(encode_lidar(points), 6, 100)
    np.testing.assert_array_equal(out, points)


def test_lidar_wrong_length() -> None:
    text = base64.b64encode(np.zeros(7, dtype="<f4").tobytes()).decode()
    err = error_of(decode_lidar, text, 3, 100)
    assert err.code == "invalid_lidar" and err.message.startswith("lidar.points:")
    assert "28 bytes" in err.message


def test_lidar_non_finite_and_too_many_points() -> None:
    points = np.zeros((5, 3), dtype=np.float32)
    points[2, 1] = np.nan
    assert "non-finite" in error_of(decode_lidar, encode_lidar(points), 3, 100).message
    many = encode_lidar(np.zeros((11, 3), dtype=np.float32))
    assert error_of(decode_lidar, many, 3, 10).code == "too_many_points"
    huge = "A" * 10_000
    assert error_of(decode_lidar, huge, 3, 10).code == "too_many_points"
