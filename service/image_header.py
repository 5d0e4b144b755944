"""The size a PNG or JPEG claims, read from its header before Pillow sees any pixel.

A 45-byte PNG can claim 20000×20000 pixels; Pillow would refuse it only with its own
``DecompressionBombError`` (or decode it, below its global limit). Reading the PNG IHDR or the
JPEG frame header here lets the service refuse such an image with a 422 that names the camera
and the claimed size, under the service's own pixel limit.
"""

from __future__ import annotations

import struct

from artemis.service.errors import ApiError

IMAGE_FORMATS = ("JPEG", "PNG")
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
JPEG_SOI = b"\xff\xd8"
# Start-of-frame markers (they carry the size); C4, C8 and CC are other segments.
JPEG_SOF = frozenset(range(0xC0, 0xD0)) - {0xC4, 0xC8, 0xCC}
JPEG_STANDALONE = frozenset({0x01, *range(0xD0, 0xD8)})
JPEG_SCAN_OR_END = frozenset({0xD9, 0xDA})
OTHER_FORMATS = {b"GIF8": "GIF", b"BM": "BMP", b"RIFF": "RIFF (WebP?)", b"II*\0": "TIFF"}


def _jpeg_size(data: bytes) -> tuple[int, int] | None:
    """(width, height) of the first JPEG frame header, skipping segments by their length."""
    i = len(JPEG_SOI)
    while i + 4 <= len(data):
        if data[i] != 0xFF:
            return None
        marker = data[i + 1]
        if marker == 0xFF:  # fill byte
            i += 1
        elif marker in JPEG_STANDALONE:
            i += 2
        elif marker in JPEG_SCAN_OR_END:
            return None
        elif marker in JPEG_SOF:
            if i + 9 > len(data):
                return None
            height, width = struct.unpack(">HH", data[i + 5 : i + 9])
            return width, height
        else:
            i += 2 + struct.unpack(">H", data[i + 2 : i + 4])[0]
    return None


def image_header(data: bytes) -> tuple[str, int, int] | None:
    """(format, width, height) as a PNG or JPEG header claims it; None if it is neither."""
    if data.startswith(PNG_SIGNATURE):
        if len(data) < 24 or data[12:16] != b"IHDR":
            return None
        width, height = struct.unpack(">II", data[16:24])
        return "PNG", width, height
    if data.startswith(JPEG_SOI):
        size = _jpeg_size(data)
        return None if size is None else ("JPEG", *size)
    return None


def check_image_header(data: bytes, field: str, max_pixels: int) -> None:
    """Refuse (422 ``invalid_image``) anything but a JPEG/PNG whose header claims a size of
    1..``max_pixels`` pixels, before any pixel is decoded."""
    header = image_header(data)
    if header is None:
        found = next((name for magic, name in OTHER_FORMATS.items() if data.startswith(magic)), "")
        what = f"is {found}" if found else "has no JPEG/PNG header"
        raise ApiError(422, "invalid_image", f"{field}: {what}; expected one of {IMAGE_FORMATS}")
    fmt, width, height = header
    if width < 1 or height < 1 or width * height > max_pixels:
        raise ApiError(
            422,
            "invalid_image",
            f"{field}: {fmt} header claims {width}×{height} pixels; allowed are 1 to {max_pixels}",
        )
