"""PDMS / EPDMS of the predicted validation trajectories, a :func:`validate` hook.

Built once per run: it selects the held-out split's tokens with the feature cache's scene
filter (so they are the validation set's tokens), builds their metric caches once under a
folder (``artemis.world.scoring.cache_store``, reused across runs when the scoring config
matches) and keeps them in memory. Each call scores the predicted poses with
``score_trajectory``, adds EC against the previous scene of the same log with
``finalize_rows`` and averages with ``summarize``: the same code path as ``artemis eval``.
Tokens without a prediction (``val_max_batches``) are left out, as are their EC pairs.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from torch import Tensor

from artemis.world.navsim.scene import SceneFilter
from artemis.world.scoring.cache_store import build_caches, cache_path, load_cache
from artemis.world.scoring.config import ScoringConfig
from artemis.world.scoring.evaluate import select_tokens, summarize
from artemis.world.scoring.metric_cache import MetricCache
from artemis.world.scoring.pdm_score import finalize_rows, score_trajectory


class PDMSHook:
    """``hook({token: Tensor[8, 3]}) -> {"pdms", "epdms", "pdms_tokens"}`` on one split."""

    def __init__(
        self,
        data_root: str | Path,
        split: str,
        cache_dir: str | Path,
        scene_filter: SceneFilter,
        config: ScoringConfig | None = None,
        max_tokens: int | None = None,
        workers: int = 1,
        progress: bool = True,
    ) -> None:
        self.config = config or ScoringConfig()
        tasks = select_tokens(Path(data_root), split, scene_filter, max_tokens)
        build_caches(
            Path(data_root),
            split,
            Path(cache_dir),
            self.config,
            scene_filter,
            tokens=[t for _, t in tasks],
            workers=workers,
            progress=progress,
        )
        self.caches: dict[str, MetricCache] = {
            token: load_cache(cache_path(Path(cache_dir), log, token)) for log, token in tasks
        }
        self.logs = {token: log for log, token in tasks}

    @property
    def tokens(self) -> list[str]:
        return list(self.caches)

    def score_rows(self, trajectories: Mapping[str, Any]) -> list[dict[str, Any]]:
        """Per-token rows (valid or with ``error``) of the tokens that have a trajectory."""
        rows: list[dict[str, Any]] = []
        for token in sorted(self.caches, key=lambda t: (self.logs[t], t)):
            if token not in trajectories:
                continue
            cache = self.caches[token]
            row: dict[str, Any] = {"token": token, "log_name": self.logs[token]}
            poses = trajectories[token]
            if isinstance(poses, Tensor):
                poses = poses.detach().cpu().double().numpy()
            try:
                row.update(score_trajectory(cache, np.asarray(poses, np.float64), self.config))
                row.update(valid=True, start_time_s=cache.start_time_s)
            except ValueError as exc:  # e.g. non-finite poses: reported, not fatal
                row.update(valid=False, error=f"{type(exc).__name__}: {exc}")
            rows.append(row)
        finalize_rows([r for r in rows if r["valid"]], self.config)
        return rows

    def __call__(self, trajectories: Mapping[str, Any]) -> dict[str, float]:
        rows = self.score_rows(trajectories)
        if not rows:
            return {"pdms": math.nan, "epdms": math.nan, "pdms_tokens": 0.0}
        summary = summarize(rows)
        return {
            "pdms": summary["means"]["pdms"],
            "epdms": summary["means"]["score"],
            "pdms_tokens": float(summary["valid"]),
        }
