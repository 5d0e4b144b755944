"""Sensor payload → model input arrays, as NAVSIM's Transfuser builds them (NAVSIM devkit ``agents/transfuser``).

Torch-free and shared by the feature cache (training) and the service (serving), so both see
identical inputs. Everything is vectorised numpy.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping

import numpy as np
from PIL import Image

from artemis.core.config import CameraConfig, LidarConfig

FRONT_CAMERA = "cam_f0"
JPEG_REDUCTIONS = (8, 4, 2)  # the DCT scalings of libjpeg that Pillow's draft mode offers


def _linear_taps(n_in: int, n_out: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Source indices and weights of cv2.INTER_LINEAR along one axis (half-pixel centres;
    samples left of the first / right of the last source pixel clamp to it)."""
    src = (np.arange(n_out, dtype=np.float64) + 0.5) * (n_in / n_out) - 0.5
    i0 = np.floor(src).astype(np.int64)
    frac = src - i0
    frac[i0 < 0] = 0.0
    i0 = np.clip(i0, 0, n_in - 1)
    frac[i0 >= n_in - 1] = 0.0
    i1 = np.minimum(i0 + 1, n_in - 1)
    return i0, i1, frac.astype(np.float32)


def resize_bilinear(image: np.ndarray, height: int, width: int) -> np.ndarray:
    """Resize ``[H, W, C]`` like ``cv2.resize(..., interpolation=cv2.INTER_LINEAR)``; float32 out.

    Separable: rows first, then columns. cv2 uses 11-bit fixed-point weights for uint8, so its
    results can differ from this exact arithmetic by at most one grey level.
    """
    if image.ndim != 3:
        raise ValueError(f"image must be [H, W, C], got shape {image.shape}")
    if height < 1 or width < 1:
        raise ValueError(f"target size must be positive, got {height}x{width}")
    r0, r1, fr = _linear_taps(image.shape[0], height)
    top = np.take(image, r0, axis=0).astype(np.float32)
    rows = top + (np.take(image, r1, axis=0).astype(np.float32) - top) * fr[:, None, None]
    c0, c1, fc = _linear_taps(image.shape[1], width)
    left = np.take(rows, c0, axis=1)
    return left + (np.take(rows, c1, axis=1) - left) * fc[None, :, None]


def camera_crop(image_height: int, image_width: int, config: CameraConfig) -> tuple[int, int]:
    """(top/bottom, side) crop in pixels for a raw image size: the reference crop scaled."""
    top = round(config.crop_top_bottom * image_height / config.reference_height)
    side = round(config.crop_sides * image_width / config.reference_width)
    if image_height - 2 * top < 1 or image_width - 2 * side < 1:
        raise ValueError(
            f"crop ({top}, {side}) leaves nothing of a {image_width}x{image_height} image"
        )
    return top, side


def stitched_size(image_width: int, image_height: int, config: CameraConfig) -> tuple[int, int]:
    """(width, height) of the stitched crops of cameras of one raw size, before the resize."""
    top, side = camera_crop(image_height, image_width, config)
    widths = [
        image_width if name.lower() == FRONT_CAMERA else image_width - 2 * side
        for name in config.cameras
    ]
    return sum(widths), image_height - 2 * top


def jpeg_reduction(image_width: int, image_height: int, config: CameraConfig) -> int:
    """The largest DCT reduction (8, 4, 2, else 1) of a raw camera size whose stitched crops
    still cover ``config.width`` × ``config.height`` (1 when ``config.jpeg_draft`` is off)."""
    if not config.jpeg_draft:
        return 1
    for reduction in JPEG_REDUCTIONS:
        width, height = -(-image_width // reduction), -(-image_height // reduction)
        try:
            stitched_width, stitched_height = stitched_size(width, height, config)
        except ValueError:
            continue
        if stitched_width >= config.width and stitched_height >= config.height:
            return reduction
    return 1


def image_reduction(image: Image.Image, config: CameraConfig) -> int:
    """:func:`jpeg_reduction` of an opened camera image (any format, see :func:`camera_array`)."""
    return jpeg_reduction(*image.size, config)


def reduce_pixels(image: np.ndarray, reduction: int) -> np.ndarray:
    """A decoded RGB uint8 image ``[H, W, 3]`` at 1/``reduction`` by block averaging, to the
    size a JPEG draft decode gives (``ceil(H/r) × ceil(W/r)``; the last partial blocks
    average what they hold).

    For cameras that arrive as pixels (a PNG, the arrays of a NAVSIM ``AgentInput``), so that a
    model trained on draft-decoded JPEGs sees the same features: on the synthetic JPEGs the
    block average differs from libjpeg's scaled IDCT by 0.16 levels on average (9 at most).
    """
    if reduction <= 1:
        return image
    height, width = image.shape[:2]
    row_starts, col_starts = np.arange(0, height, reduction), np.arange(0, width, reduction)
    sums = np.add.reduceat(
        np.add.reduceat(image.astype(np.float32), row_starts, axis=0), col_starts, axis=1
    )
    counts = np.outer(
        np.diff(np.append(row_starts, height)), np.diff(np.append(col_starts, width))
    )[:, :, None]
    return np.round(sums / counts).astype(np.uint8)


def camera_array(
    image: Image.Image, config: CameraConfig, reduction: int | None = None
) -> np.ndarray:
    """RGB uint8 ``[H, W, 3]`` of an opened, not yet loaded, camera image at ``reduction``
    (default :func:`image_reduction`).

    A JPEG is decoded at that reduction with ``Image.draft``, so the pixels that the stitch
    would throw away are never computed; anything else decodes at full size and is brought
    to the same size by :func:`reduce_pixels`.
    """
    reduction = image_reduction(image, config) if reduction is None else reduction
    if image.format == "JPEG" and reduction > 1:
        width, height = image.size
        image.draft("RGB", (width // reduction, height // reduction))
        return np.asarray(image.convert("RGB"))
    return reduce_pixels(np.asarray(image.convert("RGB")), reduction)


def pixel_arrays(images: Mapping[str, np.ndarray], config: CameraConfig) -> dict[str, np.ndarray]:
    """Cameras given as decoded full-size pixels, at the :func:`jpeg_reduction` the frame's
    JPEGs would decode at (:func:`reduce_pixels`): the features of a draft-decoded JPEG."""
    reductions = [jpeg_reduction(a.shape[1], a.shape[0], config) for a in images.values()]
    reduction = min(reductions, default=1)
    return {name: reduce_pixels(np.asarray(a), reduction) for name, a in images.items()}


def common_reduction(images: Iterable[Image.Image], config: CameraConfig) -> int:
    """The reduction every camera of one frame can take: all cameras must decode to one size
    (cameras of different sizes take the smallest reduction any of them allows)."""
    return min((image_reduction(image, config) for image in images), default=1)


def camera_arrays(images: Mapping[str, Image.Image], config: CameraConfig) -> dict[str, np.ndarray]:
    """Every opened camera image of one frame decoded at their :func:`common_reduction`."""
    reduction = common_reduction(images.values(), config)
    return {name: camera_array(image, config, reduction) for name, image in images.items()}


def stitch_cameras(images: Mapping[str, np.ndarray], config: CameraConfig) -> np.ndarray:
    """Crop and concatenate the cameras of ``config.cameras`` left to right, resize, scale to [0, 1].

    Transfuser: ``l0[28:-28, 416:-416] | f0[28:-28] | r0[28:-28, 416:-416]`` for 1920×1080,
    ``cv2.resize`` to the configured size, ``ToTensor`` (no normalisation). Every camera but
    ``cam_f0`` gets the side crop. The resized image is rounded to uint8 levels first, as
    cv2.resize on uint8 does. Keys are matched case-insensitively ("CAM_F0" == "cam_f0").
    Returns float32 ``[3, config.height, config.width]``.
    """
    by_name = {str(k).lower(): v for k, v in images.items()}
    missing = [name for name in config.cameras if name.lower() not in by_name]
    if missing:
        raise ValueError(f"missing camera image(s) {missing}; got {sorted(by_name)}")
    arrays = [np.asarray(by_name[name.lower()]) for name in config.cameras]
    for name, arr in zip(config.cameras, arrays):
        if arr.dtype != np.uint8 or arr.ndim != 3 or arr.shape[2] != 3:
            raise ValueError(
                f"camera {name}: expected uint8 [H, W, 3], got {arr.dtype} {arr.shape}"
            )
    if len({arr.shape for arr in arrays}) != 1:
        shapes = {name: arr.shape for name, arr in zip(config.cameras, arrays)}
        raise ValueError(f"camera images differ in size: {shapes}")
    height, width = arrays[0].shape[:2]
    top, side = camera_crop(height, width, config)
    crops = [
        arr[top : height - top]
        if name.lower() == FRONT_CAMERA
        else arr[top : height - top, side : width - side]
        for name, arr in zip(config.cameras, arrays)
    ]
    if (height - 2 * top, sum(c.shape[1] for c in crops)) == (config.height, config.width):
        # already the input size (a JPEG drafted to exactly it): the resize is the identity
        stitched = np.concatenate(crops, axis=1)
        out = stitched.astype(np.float32) / np.float32(255.0)
        return np.ascontiguousarray(out.transpose(2, 0, 1))
    # Vertical interpolation commutes with horizontal concatenation: resize rows per crop
    # (cheap views), then concatenate the few resulting rows and resize the columns.
    r0, r1, fr = _linear_taps(height - 2 * top, config.height)
    rows = []
    for crop in crops:
        upper = np.take(crop, r0, axis=0).astype(np.float32)
        lower = np.take(crop, r1, axis=0).astype(np.float32)
        rows.append(upper + (lower - upper) * fr[:, None, None])
    stitched = np.concatenate(rows, axis=1)
    c0, c1, fc = _linear_taps(stitched.shape[1], config.width)
    left = np.take(stitched, c0, axis=1)
    resized = left + (np.take(stitched, c1, axis=1) - left) * fc[None, :, None]
    out = np.rint(np.clip(resized, 0.0, 255.0)) / np.float32(255.0)
    return np.ascontiguousarray(out.transpose(2, 0, 1), dtype=np.float32)


def _bin_index(values: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """Bin of each value in ``[edges[0], edges[-1]]`` as ``np.histogramdd`` assigns it
    (half-open bins, the last closed). Arithmetic guess, then a one-step correction against
    the exact edges."""
    n = len(edges) - 1
    idx = ((values - edges[0]) * (n / (edges[-1] - edges[0]))).astype(np.int64)
    np.clip(idx, 0, n - 1, out=idx)
    idx -= values < edges[idx]
    idx += values >= edges[idx + 1]
    idx[values == edges[-1]] = n - 1
    return idx


def _splat(
    xy: np.ndarray, x_edges: np.ndarray, y_edges: np.ndarray, config: LidarConfig
) -> np.ndarray:
    """``np.histogramdd(xy, bins=(x_edges, y_edges))``, clipped and normalised, via bincount."""
    nx, ny = len(x_edges) - 1, len(y_edges) - 1
    x, y = xy[:, 0], xy[:, 1]
    keep = (x >= x_edges[0]) & (x <= x_edges[-1]) & (y >= y_edges[0]) & (y <= y_edges[-1])
    x, y = x[keep], y[keep]
    flat = _bin_index(x, x_edges) * ny + _bin_index(y, y_edges)
    hist = np.bincount(flat, minlength=nx * ny).reshape(nx, ny)
    return np.minimum(hist, config.hist_max_per_pixel) / config.hist_max_per_pixel


def lidar_bev(points: np.ndarray, config: LidarConfig) -> np.ndarray:
    """BEV histogram of ego-frame points ``[N, C>=3]`` (x, y, z first): float32 ``[C_l, H, W]``.

    Transfuser: keep z < max_height; the "above" channel counts z > split_height (the "below"
    one, first when ``use_ground_plane``, z <= split_height); bins ``linspace(min, max, n+1)``;
    clip at ``hist_max_per_pixel`` and divide by it. Rows are x bins (min_x → max_x), columns
    y bins (min_y → max_y).
    """
    pts = np.asarray(points)
    if pts.ndim != 2 or pts.shape[1] < 3:
        raise ValueError(f"points must be [N, C>=3] (x, y, z first), got shape {pts.shape}")
    if not np.issubdtype(pts.dtype, np.number):
        raise ValueError(f"points must be numeric, got dtype {pts.dtype}")
    if pts.shape[0] > config.max_points:
        raise ValueError(f"{pts.shape[0]} LiDAR points exceed max_points {config.max_points}")
    xyz = pts[:, :3].astype(np.float64, copy=False)
    z = xyz[:, 2]
    low = z < config.max_height
    x_edges = np.linspace(config.min_x, config.max_x, config.height + 1)
    y_edges = np.linspace(config.min_y, config.max_y, config.width + 1)
    above = _splat(xyz[low & (z > config.split_height), :2], x_edges, y_edges, config)
    channels = [above]
    if config.use_ground_plane:
        below = xyz[low & (z <= config.split_height), :2]
        channels.insert(0, _splat(below, x_edges, y_edges, config))
    return np.stack(channels).astype(np.float32)


def ego_status(velocity: np.ndarray, acceleration: np.ndarray, command: np.ndarray) -> np.ndarray:
    """Transfuser's status vector: concat(command one-hot 4, velocity 2, acceleration 2), float32 [8]."""
    parts = []
    for name, value, size in (
        ("command", command, 4),
        ("velocity", velocity, 2),
        ("acceleration", acceleration, 2),
    ):
        arr = np.asarray(value, dtype=np.float64).reshape(-1)
        if arr.shape != (size,):
            raise ValueError(f"{name} must have {size} entries, got shape {np.shape(value)}")
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"{name} has non-finite entries: {arr.tolist()}")
        parts.append(arr)
    return np.concatenate(parts).astype(np.float32)
