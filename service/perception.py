"""What the model saw, compactly (``options.perception``): the BEV semantic map as a small
palette PNG of class indices, and every detection query as a scored box in the ego frame.

The network's map has rows along x (row 0 at the ego, forward) and columns along y (column 0
at the right edge); the PNG is the picture of it, forward up and the ego's left on the left,
so it reads as a map in any image viewer and its pixel values are still the class indices.
"""

from __future__ import annotations

import base64
import io
from collections.abc import Mapping

import numpy as np
from PIL import Image

from artemis.core.config import BEV_CLASS_NAMES, TargetConfig
from artemis.service.schemas import AgentOut, BevSemanticOut, PerceptionOut

# One RGB colour per class index (the PNG's palette): the picture a viewer shows.
PALETTE: tuple[tuple[int, int, int], ...] = (
    (255, 255, 255),  # background
    (200, 200, 200),  # road
    (236, 214, 168),  # walkway
    (250, 200, 40),  # centerline
    (150, 110, 80),  # static object
    (40, 110, 220),  # vehicle
    (220, 60, 160),  # pedestrian
)
LENGTH_DECIMALS, ANGLE_DECIMALS, SCORE_DECIMALS = 3, 4, 4


def class_picture(logits: np.ndarray) -> np.ndarray:
    """uint8 [H, W] class indices of logits [C, H, W], flipped to forward up, left on the left."""
    if logits.ndim != 3:
        raise ValueError(f"BEV semantic logits must be [C, H, W], got {list(logits.shape)}")
    if logits.shape[0] > len(PALETTE):
        raise ValueError(f"{logits.shape[0]} BEV classes; the palette has {len(PALETTE)}")
    return np.ascontiguousarray(np.argmax(logits, axis=0).astype(np.uint8)[::-1, ::-1])


def encode_png(picture: np.ndarray) -> str:
    """Base64 of an 8-bit palette PNG of class indices."""
    height, width = picture.shape
    image = Image.frombytes("P", (width, height), np.ascontiguousarray(picture, np.uint8).tobytes())
    image.putpalette([v for rgb in PALETTE for v in rgb])
    buffer = io.BytesIO()
    image.save(buffer, format="PNG", optimize=True)
    return base64.b64encode(buffer.getvalue()).decode("ascii")


def semantic_map(logits: np.ndarray, target: TargetConfig) -> BevSemanticOut:
    """The BEV semantic answer of one sample's logits [C, H, W]."""
    channels, height, width = logits.shape
    size = float(target.bev_pixel_size)
    half_width = width * size / 2.0
    classes = list(BEV_CLASS_NAMES[:channels])
    classes += [f"class_{i}" for i in range(len(classes), channels)]
    return BevSemanticOut(
        png=encode_png(class_picture(logits)),
        classes=classes,
        height=height,
        width=width,
        pixel_size_m=size,
        x_range_m=(0.0, height * size),
        y_range_m=(-half_width, half_width),
    )


def _rounded(value: float, decimals: int) -> float:
    return round(float(value), decimals) + 0.0  # + 0.0: no "-0.0" in the answer


def agent_boxes(states: np.ndarray, logits: np.ndarray) -> list[AgentOut]:
    """Boxes of states [A, 5] (x, y, heading, length, width) with sigmoid scores, best first;
    rounded to what a box means (1 mm, 1e-4 rad, scores to 1e-4) to keep the answer small."""
    scores = 1.0 / (1.0 + np.exp(-np.asarray(logits, dtype=np.float64)))
    order = np.argsort(-scores, kind="stable")
    boxes = np.asarray(states, dtype=np.float64)
    return [
        AgentOut(
            x=_rounded(boxes[a, 0], LENGTH_DECIMALS),
            y=_rounded(boxes[a, 1], LENGTH_DECIMALS),
            heading=_rounded(boxes[a, 2], ANGLE_DECIMALS),
            length=_rounded(boxes[a, 3], LENGTH_DECIMALS),
            width=_rounded(boxes[a, 4], LENGTH_DECIMALS),
            score=_rounded(scores[a], SCORE_DECIMALS),
        )
        for a in order
    ]


def perception_out(
    perception: Mapping[str, np.ndarray], index: int, target: TargetConfig
) -> PerceptionOut:
    """Sample ``index`` of the runtime's ``PlanResult.perception`` as the ``/plan`` answer."""
    return PerceptionOut(
        bev_semantic=semantic_map(np.asarray(perception["bev_semantic"][index]), target),
        agents=agent_boxes(perception["agent_states"][index], perception["agent_logits"][index]),
    )
