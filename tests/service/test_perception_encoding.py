"""``options.perception`` encoding: the BEV map as a palette PNG of class indices (forward up,
left on the left) and the agents as scored boxes, best first."""

from __future__ import annotations

import base64
import io

import numpy as np
import pytest
from PIL import Image

from artemis.core.config import BEV_CLASS_NAMES, TargetConfig
from artemis.service.perception import (
    PALETTE,
    agent_boxes,
    class_picture,
    perception_out,
    semantic_map,
)
from artemis.world.targets import BEV_CLASSES

TARGET = TargetConfig(bev_pixel_size=1.0, bev_height=32, bev_width=64)


def one_hot_logits(classes: np.ndarray, channels: int = 7) -> np.ndarray:
    return (np.arange(channels)[:, None, None] == classes[None]).astype(np.float32) * 5.0


def test_class_names_follow_the_painted_target_classes() -> None:
    assert len(BEV_CLASS_NAMES) == len(BEV_CLASSES) + 1 == len(PALETTE)
    by_label = {label: sources for label, _, sources in BEV_CLASSES}
    assert "vehicle" in by_label[BEV_CLASS_NAMES.index("vehicle")]
    assert "pedestrian" in by_label[BEV_CLASS_NAMES.index("pedestrian")]
    assert "walkways" in by_label[BEV_CLASS_NAMES.index("walkway")]
    assert "baseline_paths" in by_label[BEV_CLASS_NAMES.index("centerline")]


def test_picture_puts_forward_up_and_left_on_the_left() -> None:
    # Model grid: rows along x (row 0 at the ego), columns along y (column 0 at the right edge).
    grid = np.zeros((32, 64), dtype=np.int64)
    grid[31, 63] = 5  # far ahead, far left
    grid[0, 0] = 6  # at the ego, far right
    picture = class_picture(one_hot_logits(grid))
    assert picture[0, 0] == 5 and picture[31, 63] == 6
    assert picture.dtype == np.uint8 and picture.sum() == 11


@pytest.mark.parametrize("present", [tuple(range(7)), (0, 3), (6,)])
def test_semantic_png_round_trips_class_indices_and_geometry(present: tuple[int, ...]) -> None:
    # PNG writers may shrink a palette to the colours used; the indices must survive that.
    grid = np.random.default_rng(0).choice(present, (32, 64))
    out = semantic_map(one_hot_logits(grid), TARGET)
    png = base64.b64decode(out.png)
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    with Image.open(io.BytesIO(png)) as image:
        assert image.mode == "P" and image.size == (64, 32)
        np.testing.assert_array_equal(np.asarray(image), grid[::-1, ::-1])
        assert image.getpalette()[: 3 * len(PALETTE)] == [v for rgb in PALETTE for v in rgb]
    assert out.classes == list(BEV_CLASS_NAMES)
    assert (out.height, out.width, out.pixel_size_m) == (32, 64, 1.0)
    assert out.x_range_m == (0.0, 32.0) and out.y_range_m == (-32.0, 32.0)


def test_paper_resolution_map_stays_small() -> None:
    paper = TargetConfig()  # 128 × 256 at 0.25 m
    grid = np.zeros((128, 256), dtype=np.int64)
    grid[:, 100:156] = 1
    grid[:, 126:130] = 3
    out = semantic_map(one_hot_logits(grid), paper)
    assert out.x_range_m == (0.0, 32.0) and out.y_range_m == (-32.0, 32.0)
    assert len(out.png) < 2_000, "a plain road map compresses to well under 2 KB of base64"


def test_agents_are_scored_by_sigmoid_and_sorted() -> None:
    states = np.array([[1, 2, 0.1, 4.5, 2.0], [10, -3, -1.0, 5.0, 2.1], [0, 0, 0, 1, 1]])
    boxes = agent_boxes(states, np.array([-2.0, 3.0, 0.0]))
    assert [round(b.score, 4) for b in boxes] == [0.9526, 0.5, 0.1192]
    first = boxes[0]
    assert (first.x, first.y, first.heading, first.length, first.width) == (10, -3, -1.0, 5.0, 2.1)
    precise = agent_boxes(np.array([[1.23456, -0.00049, 0.123456, 4.56789, 1.98765]]), [0.3])
    assert str(precise[0].y) == "0.0"
    assert precise[0].model_dump() == {
        "x": 1.235,
        "y": 0.0,
        "heading": 0.1235,
        "length": 4.568,
        "width": 1.988,
        "score": 0.5744,
    }


def test_perception_out_picks_the_sample() -> None:
    grids = [np.full((32, 64), 1), np.full((32, 64), 2)]
    perception = {
        "bev_semantic": np.stack([one_hot_logits(g) for g in grids]),
        "agent_states": np.arange(2 * 3 * 5, dtype=np.float32).reshape(2, 3, 5),
        "agent_logits": np.zeros((2, 3), dtype=np.float32),
    }
    out = perception_out(perception, 1, TARGET)
    with Image.open(io.BytesIO(base64.b64decode(out.bev_semantic.png))) as image:
        assert set(np.unique(np.asarray(image)).tolist()) == {2}
    assert len(out.agents) == 3 and out.agents[0].x == 15.0


def test_bad_logits_are_refused() -> None:
    with pytest.raises(ValueError, match=r"\[C, H, W\]"):
        class_picture(np.zeros((32, 64)))
    with pytest.raises(ValueError, match="palette"):
        class_picture(np.zeros((9, 4, 4)))
