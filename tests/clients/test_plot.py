"""``artemis_client.plot``: the centreline skeleton and the one detection threshold."""

from __future__ import annotations

import numpy as np

from artemis_client.models import DETECTION_SCORE, PerceptionOut
from artemis_client.plot import thin


def test_a_band_thins_to_a_one_pixel_line_along_its_middle() -> None:
    band = np.zeros((12, 24), bool)
    band[4:9, 2:22] = True
    line = thin(band)
    rows, cols = np.nonzero(line)
    assert set(rows.tolist()) == {6}, "the middle row of a 5-pixel band"
    assert cols.min() <= 5 and cols.max() >= 18, "it keeps the band's length (ends shortened)"
    assert not (line & ~band).any()
    wedge = np.zeros((20, 20), bool)
    for r in range(20):
        wedge[r, 10 - r // 4 : 11 + r // 4] = True
    skeleton = thin(wedge)
    assert skeleton.sum(axis=1).max() <= 2, "a wedge becomes a line, not a band"
    assert thin(np.zeros((5, 5), bool)).sum() == 0


def test_detections_default_to_the_threshold_the_summary_and_plot_name() -> None:
    agent = {"x": 1.0, "y": 2.0, "heading": 0.0, "length": 4.5, "width": 1.9}
    sem = {
        "classes": ["background", "road"], "height": 1, "width": 1, "pixel_size_m": 1.0,
        "x_range_m": [0.0, 1.0], "y_range_m": [0.0, 1.0], "png": "",
    }  # fmt: skip
    scores = (DETECTION_SCORE - 0.01, DETECTION_SCORE, 0.9)
    seen = PerceptionOut.model_validate(
        {"bev_semantic": sem, "agents": [agent | {"score": s} for s in scores]}
    ).detections()
    assert [a.score for a in seen] == [DETECTION_SCORE, 0.9]
