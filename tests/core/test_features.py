"""Known-value checks of the torch-free feature builders (camera stitch, LiDAR BEV, status)."""

from __future__ import annotations

import numpy as np
import pytest

from artemis.core.config import CameraConfig, LidarConfig
from artemis.core.features import (
    camera_crop,
    ego_status,
    lidar_bev,
    resize_bilinear,
    stitch_cameras,
)


def _cams(h: int, w: int) -> dict[str, np.ndarray]:
    """Each camera's pixel holds (camera id, row % 256, column % 256) so crops can be traced."""
    rows, cols = np.mgrid[0:h, 0:w]
    out = {}
    for k, name in enumerate(("cam_l0", "cam_f0", "cam_r0")):
        out[name] = np.stack([np.full((h, w), 50 * (k + 1)), rows % 256, cols % 256], -1).astype(
            np.uint8
        )
    return out


def test_stitch_size_and_crop_offsets_at_reference_size() -> None:
    """1920×1080 at identity resize: the stitched image is l0[28:-28, 416:-416] | f0[28:-28] | r0[...]."""
    cams = _cams(1080, 1920)
    cfg = CameraConfig(width=1088 + 1920 + 1088, height=1024)
    out = stitch_cameras(cams, cfg)
    assert out.shape == (3, 1024, 4096) and out.dtype == np.float32
    pix = np.rint(out * 255).astype(int)
    assert pix[0, 0, 0] == 50 and pix[0, 0, 1087] == 50 and pix[0, 0, 1088] == 100
    assert pix[0, 0, 3007] == 100 and pix[0, 0, 3008] == 150
    assert pix[1, 0, 0] == 28 and pix[1, 1023, 0] == (1051 % 256)  # rows 28..1051
    assert pix[2, 0, 0] == 416 % 256 and pix[2, 0, 1087] == 1503 % 256  # l0 columns 416..1503
    assert pix[2, 0, 1088] == 0 and pix[2, 0, 3007] == 1919 % 256  # f0 keeps every column


def test_stitch_default_size_and_crop_scaling() -> None:
    small = _cams(270, 480)  # a quarter of 1920×1080: crop 7 and 104 px
    assert camera_crop(270, 480, CameraConfig()) == (7, 104)
    out = stitch_cameras(
        {k.upper(): v for k, v in small.items()}, CameraConfig(width=256, height=64)
    )
    assert out.shape == (3, 64, 256) and out.min() >= 0.0 and out.max() <= 1.0
    # 272 + 480 + 272 = 1024 source columns → 256: 4:1, so f0 starts at output column 68
    assert np.allclose(out[0, :, :68], 50 / 255) and np.allclose(out[0, :, 68:188], 100 / 255)
    with pytest.raises(ValueError, match=r"missing camera image\(s\) \['cam_r0'\]"):
        stitch_cameras({"cam_l0": small["cam_l0"], "cam_f0": small["cam_f0"]}, CameraConfig())
    with pytest.raises(ValueError, match="differ in size"):
        stitch_cameras({**small, "cam_r0": small["cam_r0"][:100]}, CameraConfig())
    with pytest.raises(ValueError, match="uint8"):
        stitch_cameras({**small, "cam_f0": small["cam_f0"].astype(float)}, CameraConfig())


def test_resize_matches_half_pixel_bilinear() -> None:
    img = np.arange(8, dtype=np.uint8).reshape(1, 8, 1) * 10
    # 8 → 4: sample at 0.5, 2.5, 4.5, 6.5 → averages of neighbours
    np.testing.assert_allclose(resize_bilinear(img, 1, 4)[0, :, 0], [5, 25, 45, 65])
    # 8 → 16: sample at -0.25 (clamped), 0.25, ... 7.25 (clamped)
    up = resize_bilinear(img, 1, 16)[0, :, 0]
    assert up[0] == 0 and up[1] == pytest.approx(2.5) and up[-1] == 70


def test_lidar_point_lands_in_expected_cell() -> None:
    cfg = LidarConfig()  # [-32, 32]² m at 4 px/m → 256×256
    pts = np.array(
        [[10.1, -5.3, 1.0], [10.1, -5.3, 1.0], [0.0, 0.0, 0.1], [3.0, 3.0, 150.0]], np.float32
    )
    bev = lidar_bev(pts, cfg)
    assert bev.shape == (1, 256, 256) and bev.dtype == np.float32
    row, col = int((10.1 + 32) * 4), int((-5.3 + 32) * 4)  # (168, 106)
    assert bev[0, row, col] == pytest.approx(2 / 5)
    assert bev.sum() == pytest.approx(2 / 5)  # below split height and above max height dropped
    ground = lidar_bev(pts, LidarConfig(use_ground_plane=True))
    assert ground.shape == (2, 256, 256) and ground[0, 128, 128] == pytest.approx(1 / 5)
    assert ground[1, row, col] == pytest.approx(2 / 5)
    many = np.tile([[-32.0, 32.0, 5.0]], (9, 1))  # both on the outer edges: last bin of y
    assert lidar_bev(many, cfg)[0, 0, 255] == 1.0  # clipped at hist_max_per_pixel


def test_lidar_matches_histogramdd_and_errors() -> None:
    rng = np.random.default_rng(0)
    pts = np.concatenate(
        [rng.uniform(-40, 40, (5000, 3)), np.linspace(-32, 32, 257)[:, None].repeat(3, 1)]
    )
    pts[:, 2] = rng.uniform(-1, 3, len(pts))
    cfg = LidarConfig(pixels_per_meter=2.0)
    above = pts[pts[:, 2] > cfg.split_height]
    edges = np.linspace(-32, 32, 129)
    ref = np.minimum(np.histogramdd(above[:, :2], bins=(edges, edges))[0], 5) / 5
    np.testing.assert_array_equal(lidar_bev(pts, cfg)[0], ref.astype(np.float32))
    assert lidar_bev(np.zeros((0, 6)), cfg).sum() == 0
    with pytest.raises(ValueError, match=r"\[N, C>=3\]"):
        lidar_bev(np.zeros((10, 2)), cfg)
    with pytest.raises(ValueError, match="max_points"):
        lidar_bev(np.zeros((11, 3)), LidarConfig(max_points=10))


def test_ego_status_order_and_errors() -> None:
    status = ego_status([3.0, 0.5], [-1.0, 0.25], [0, 1, 0, 0])
    assert status.dtype == np.float32
    assert status.tolist() == [0, 1, 0, 0, 3.0, 0.5, -1.0, 0.25]
    with pytest.raises(ValueError, match="command must have 4 entries"):
        ego_status([1, 0], [0, 0], [1, 0, 0])
    with pytest.raises(ValueError, match="velocity has non-finite"):
        ego_status([np.nan, 0], [0, 0], [1, 0, 0, 0])


def _scene_jpeg(width: int, height: int, seed: int = 0, quality: int = 90) -> bytes:
    """A camera-like JPEG: smooth sky and road gradients, blocky objects, lane marks, noise."""
    import io

    from PIL import Image

    rng = np.random.default_rng(seed)
    rows, cols = np.mgrid[0:height, 0:width].astype(np.float32)
    image = np.empty((height, width, 3), dtype=np.float32)
    horizon = height * 0.48
    sky = rows < horizon
    image[..., 0] = np.where(sky, 120 + 60 * rows / horizon, 70 + 30 * rows / height)
    image[..., 1] = np.where(sky, 160 + 50 * rows / horizon, 70 + 25 * rows / height)
    image[..., 2] = np.where(sky, 230 - 20 * rows / horizon, 75 + 20 * rows / height)
    for _ in range(12):
        x, y = rng.integers(0, width - 200), rng.integers(int(horizon) - 80, height - 120)
        w, h = rng.integers(40, 200), rng.integers(30, 120)
        image[y : y + h, x : x + w] = rng.integers(20, 240, 3)
    lane = (np.abs(cols - width / 2 - (rows - horizon) * 0.9) < 4) & (rows > horizon)
    image[lane] = 235
    image += rng.normal(0, 6, image.shape)
    buffer = io.BytesIO()
    Image.fromarray(np.clip(image, 0, 255).astype(np.uint8)).save(buffer, "JPEG", quality=quality)
    return buffer.getvalue()


@pytest.mark.parametrize(
    ("size", "target", "reduction"),
    [
        ((1920, 1080), (1024, 256), 4),  # paper input from NAVSIM cameras: a plain crop
        ((1920, 1080), (256, 64), 8),  # demo input
        ((640, 360), (1024, 256), 1),  # smaller than the input needs: full size
        ((640, 360), (256, 64), 4),
        ((1921, 1081), (1024, 256), 4),  # odd sizes round up
    ],
)
def test_jpeg_reduction_is_the_largest_that_still_covers_the_input(size, target, reduction):
    from artemis.core.features import jpeg_reduction, stitched_size

    cfg = CameraConfig(width=target[0], height=target[1])
    assert jpeg_reduction(*size, cfg) == reduction
    if reduction < 8:  # one step further would not cover the input
        finer = -(-size[0] // (2 * reduction)), -(-size[1] // (2 * reduction))
        width, height = stitched_size(*finer, cfg)
        assert width < target[0] or height < target[1]
    assert (
        jpeg_reduction(*size, CameraConfig(width=target[0], height=target[1], jpeg_draft=False))
        == 1
    )


def test_draft_decoding_makes_the_paper_stitch_a_crop_and_stays_close_to_full_size() -> None:
    """1920×1080 JPEGs for the 1024×256 input: decoded at 1/4 (480×270), the stitched crops are
    exactly the input size (no resize), and the features stay within a bounded distance of the
    full-size decode + bilinear resize (the training path of older bundles)."""
    import io

    from PIL import Image

    from artemis.core.features import camera_array

    draft_cfg = CameraConfig()
    full_cfg = CameraConfig(jpeg_draft=False)
    jpegs = {n: _scene_jpeg(1920, 1080, seed=i) for i, n in enumerate(draft_cfg.cameras)}
    drafted = {n: camera_array(Image.open(io.BytesIO(b)), draft_cfg) for n, b in jpegs.items()}
    full = {n: camera_array(Image.open(io.BytesIO(b)), full_cfg) for n, b in jpegs.items()}
    assert {a.shape for a in drafted.values()} == {(270, 480, 3)}
    assert {a.shape for a in full.values()} == {(1080, 1920, 3)}
    fast = stitch_cameras(drafted, draft_cfg)
    slow = stitch_cameras(full, full_cfg)
    assert fast.shape == slow.shape == (3, 256, 1024)
    diff = np.abs(fast - slow)
    # measured on these images: mean 0.007 (1.7 grey levels), p99 0.035, driven by the noise
    # that the block average removes and two-tap bilinear sampling keeps
    assert diff.mean() < 0.015, diff.mean()
    assert np.percentile(diff, 99) < 0.08


def test_an_exact_size_stitch_equals_the_interpolating_path() -> None:
    """The crop-only fast path returns what the bilinear path computes at scale 1."""
    cams = _cams(270, 480)
    cfg = CameraConfig()
    fast = stitch_cameras(cams, cfg)
    top, side = camera_crop(270, 480, cfg)
    crops = [
        cams["cam_l0"][top:-top, side:-side],
        cams["cam_f0"][top:-top],
        cams["cam_r0"][top:-top, side:-side],
    ]
    expected = resize_bilinear(np.concatenate(crops, axis=1), 256, 1024) / 255.0
    np.testing.assert_allclose(fast, expected.transpose(2, 0, 1), atol=1e-7)


def test_one_frame_decodes_at_one_reduction_even_with_a_png_among_jpegs() -> None:
    """The fuzzer's find: draft-decoded JPEGs beside a full-size PNG differed in size. All
    cameras of a frame share one reduction; a PNG is block-averaged to it."""
    import base64
    import io

    from PIL import Image

    from artemis.core.features import camera_arrays, common_reduction
    from artemis.service.decode import decode_cameras

    cfg = CameraConfig()
    jpeg = _scene_jpeg(1920, 1080)
    png = io.BytesIO()
    Image.open(io.BytesIO(jpeg)).save(png, "PNG")
    files = {"cam_l0": png.getvalue(), "cam_f0": jpeg, "cam_r0": jpeg}
    opened = {n: Image.open(io.BytesIO(b)) for n, b in files.items()}
    assert common_reduction(opened.values(), cfg) == 4
    arrays = camera_arrays(opened, cfg)
    assert {a.shape for a in arrays.values()} == {(270, 480, 3)}
    assert np.abs(arrays["cam_l0"].astype(int) - arrays["cam_f0"]).mean() < 0.5
    payload = {n: base64.b64encode(b).decode() for n, b in files.items()}
    decoded = decode_cameras(payload, cfg.cameras, 4096 * 4096, cfg)
    assert {a.shape for a in decoded.values()} == {(270, 480, 3)}
    assert stitch_cameras(decoded, cfg).shape == (3, 256, 1024)
    payload["cam_l0"] = payload["cam_f0"]
    decoded = decode_cameras(payload, cfg.cameras, 4096 * 4096, cfg)
    assert {a.shape for a in decoded.values()} == {(270, 480, 3)}


def test_pixels_are_reduced_as_a_jpeg_draft_decodes_them() -> None:
    """Cameras that arrive decoded (PNG, a NAVSIM AgentInput's arrays) get the features of
    their draft-decoded JPEG: block averaging matches libjpeg's scaled IDCT closely."""
    import io

    from PIL import Image

    from artemis.core.features import camera_array, pixel_arrays, reduce_pixels

    cfg = CameraConfig()
    jpeg = _scene_jpeg(1920, 1080)
    drafted = camera_array(Image.open(io.BytesIO(jpeg)), cfg)
    full = np.asarray(Image.open(io.BytesIO(jpeg)).convert("RGB"))
    reduced = pixel_arrays(dict.fromkeys(cfg.cameras, full), cfg)
    assert {a.shape for a in reduced.values()} == {drafted.shape} == {(270, 480, 3)}
    assert np.abs(reduced["cam_f0"].astype(int) - drafted).mean() < 0.5
    np.testing.assert_allclose(
        stitch_cameras(reduced, cfg),
        stitch_cameras(dict.fromkeys(cfg.cameras, drafted), cfg),
        atol=0.1,
    )
    odd = np.arange(5 * 7 * 3, dtype=np.uint8).reshape(5, 7, 3)
    out = reduce_pixels(odd, 4)
    assert out.shape == (2, 2, 3)
    np.testing.assert_array_equal(out[1, 1], np.round(odd[4:, 4:].reshape(-1, 3).mean(0)))
    assert reduce_pixels(odd, 1) is odd
