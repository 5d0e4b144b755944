"""Evaluation core (torch-free): score a planner on every token of a split, in parallel.

Tokens are cut by :data:`NAVTEST_FILTER` (navtest's 4 + 10 frames, every frame, route
required). Each worker loads its scenes, loads or builds the token's metric cache, plans and
scores; EC is then computed against the previous scene of the same log 0.5 s earlier (NaN and
dropped from EPDMS otherwise). Outputs: ``results.csv`` (the official CSV columns, then the
PDMS v1.1 ones), ``results.json`` (per token) and ``summary.json``; :func:`summary_table`
prints the paper's column order.
"""

from __future__ import annotations

import csv
import json
import math
import traceback
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from artemis.core.parallel import run_tasks
from artemis.world.navsim.scene import SceneFilter, SceneLoader
from artemis.world.scenarios import HISTORY_FRAMES, SCORED_FUTURE_FRAMES
from artemis.world.scoring.cache_store import ScenePool, get_or_build, prepare_root, write_index
from artemis.world.scoring.config import ScoringConfig
from artemis.world.scoring.pdm_score import (
    EPDMS_COLUMNS,
    PDMS_COLUMNS,
    finalize_rows,
    score_trajectory,
)
from artemis.world.scoring.planners import Planner

NAVTEST_FILTER = SceneFilter(
    num_history_frames=HISTORY_FRAMES + 1, num_future_frames=SCORED_FUTURE_FRAMES, frame_interval=1
)
CSV_COLUMNS = ("token", "valid", *EPDMS_COLUMNS, "score", *PDMS_COLUMNS, "pdms")
PDMS_TABLE = (
    ("NC", "pdms_no_at_fault_collisions"),
    ("DAC", "pdms_drivable_area_compliance"),
    ("EP", "pdms_ego_progress"),
    ("TTC", "pdms_time_to_collision_within_bound"),
    ("C", "pdms_comfort"),
    ("PDMS", "pdms"),
)
EPDMS_TABLE = (
    ("NC", "no_at_fault_collisions"),
    ("DAC", "drivable_area_compliance"),
    ("DDC", "driving_direction_compliance"),
    ("TLC", "traffic_light_compliance"),
    ("EP", "ego_progress"),
    ("TTC", "time_to_collision_within_bound"),
    ("LK", "lane_keeping"),
    ("HC", "history_comfort"),
    ("EC", "two_frame_extended_comfort"),
    ("EPDMS", "score"),
)


@dataclass
class EvalResult:
    """Per-token rows (valid and not), the summary and the files written."""

    rows: list[dict[str, Any]]
    summary: dict[str, Any]
    files: dict[str, Path] = field(default_factory=dict)


def select_tokens(
    data_root: Path, split: str, scene_filter: SceneFilter, max_tokens: int | None = None
) -> list[tuple[str, str]]:
    """(log, token) of the split's scenes in loader order, the first ``max_tokens`` if given."""
    if max_tokens is not None and max_tokens < 1:
        raise ValueError(f"max_tokens must be >= 1, got {max_tokens}")
    loader = SceneLoader(data_root, split, scene_filter)
    tokens = loader.tokens[:max_tokens] if max_tokens is not None else loader.tokens
    if not tokens:
        raise ValueError(f"split {split!r} under {data_root} has no scene passing the filter")
    return [(loader.get_scene(t).log_name, t) for t in tokens]


_WORKER: dict[str, Any] = {}


def _init_worker(data_root, split, scene_filter, config, cache_dir, planner) -> None:
    _WORKER.update(
        pool=ScenePool(data_root, split, scene_filter),
        config=config,
        root=cache_dir,
        planner=planner,
    )


def _score_one(task: tuple[str, str]) -> dict[str, Any]:
    log_name, token = task
    config, pool = _WORKER["config"], _WORKER["pool"]
    row: dict[str, Any] = {"token": token, "log_name": log_name}
    try:
        cache = get_or_build(pool, log_name, token, config, _WORKER["root"])
        poses = _WORKER["planner"].plan(pool.scene(log_name, token), cache)
        row.update(score_trajectory(cache, poses, config))
        row["trajectory"] = np.asarray(poses, dtype=np.float64).tolist()
        row.update(valid=True, start_time_s=cache.start_time_s)
    except Exception as exc:  # one bad token must not stop the run; it is reported
        row.update(valid=False, error=f"{type(exc).__name__}: {exc}")
        row["traceback"] = traceback.format_exc(limit=3)
    return row


def score_tokens(
    data_root: Path,
    split: str,
    planner: Planner,
    tasks: Sequence[tuple[str, str]],
    config: ScoringConfig,
    scene_filter: SceneFilter = NAVTEST_FILTER,
    cache_dir: Path | None = None,
    workers: int = 1,
    progress: bool = True,
    engine: str = "auto",
    ray_address: str | None = None,
) -> list[dict[str, Any]]:
    """Rows of every (log, token) task, EC and scores included, in task order; ``workers``
    score on ``engine`` (:mod:`artemis.core.parallel`: a process pool, or Ray)."""
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    if cache_dir is not None:
        prepare_root(Path(cache_dir), config, scene_filter)
    init = (Path(data_root), split, scene_filter, config, cache_dir, planner)
    ordered = sorted(tasks)
    bar = tqdm(
        total=len(ordered), desc=f"scoring {planner.name}", unit="token", disable=not progress
    )
    rows: list[dict[str, Any]] = []
    try:
        workers = min(workers, max(len(ordered), 1))
        for row in run_tasks(_score_one, ordered, workers, engine, ray_address, _init_worker, init):
            rows.append(row)
            bar.update()
    finally:
        bar.close()
    if cache_dir is not None:
        write_index(Path(cache_dir), {t: log for log, t in tasks})
    valid = [r for r in rows if r["valid"]]
    finalize_rows(valid, config)
    order = {t: i for i, (_, t) in enumerate(tasks)}
    return sorted(rows, key=lambda r: order[r["token"]])


def summarize(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Means over valid tokens (EC over the tokens that have it), and counts."""
    valid = [r for r in rows if r["valid"]]
    means = {}
    for column in (*EPDMS_COLUMNS, "score", *PDMS_COLUMNS, "pdms"):
        values = np.array([r[column] for r in valid], dtype=np.float64)
        values = values[~np.isnan(values)]
        means[column] = float(values.mean()) if len(values) else math.nan
    return {
        "tokens": len(rows),
        "valid": len(valid),
        "invalid": {r["token"]: r["error"] for r in rows if not r["valid"]},
        "ec_tokens": sum(1 for r in valid if not math.isnan(r["two_frame_extended_comfort"])),
        "means": means,
    }


def summary_table(summary: dict[str, Any], title: str = "") -> str:
    """The two tables as the paper prints them (percent, one decimal)."""
    lines = [title] if title else []
    for columns in (PDMS_TABLE, EPDMS_TABLE):
        header = " ".join(f"{name:>6}" for name, _ in columns)
        values = " ".join(f"{100 * summary['means'][key]:6.1f}" for _, key in columns)
        lines += [header, values]
    lines.append(f"tokens: {summary['valid']} valid of {summary['tokens']}")
    return "\n".join(lines)


def nan_to_none(value: Any) -> Any:
    """NaN as JSON's null (json.dumps would write the non-standard NaN)."""
    if isinstance(value, float) and math.isnan(value):
        return None
    return value


def write_results(out_dir: Path, rows: list[dict[str, Any]], summary: dict[str, Any], meta: dict):
    """Write results.csv, results.json and summary.json under ``out_dir``."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    files = {k: out_dir / f"{k}.{ext}" for k, ext in (("results", "csv"), ("summary", "json"))}
    files["results_json"] = out_dir / "results.json"
    with files["results"].open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(["", *CSV_COLUMNS])
        for i, row in enumerate(rows):
            writer.writerow([i, *_csv_row(row)])
        writer.writerow(
            [
                len(rows),
                "average_all_frames",
                True,
                *(_csv(summary["means"][c]) for c in CSV_COLUMNS[2:]),
            ]
        )
    per_token = {
        r["token"]: {
            k: nan_to_none(v)
            for k, v in r.items()
            if k not in ("token", "simulated_states", "traceback")
        }
        for r in rows
    }
    files["results_json"].write_text(json.dumps({**meta, "tokens": per_token}, indent=1))
    files["summary"].write_text(
        json.dumps(
            {**meta, **summary, "means": {k: nan_to_none(v) for k, v in summary["means"].items()}},
            indent=1,
        )
    )
    return files


def _csv_row(row: dict[str, Any]) -> list[Any]:
    if not row["valid"]:
        return [row["token"], False, *([""] * (len(CSV_COLUMNS) - 2))]
    return [_csv(row[c]) for c in CSV_COLUMNS]


def _csv(value: Any) -> Any:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return ""
    return value


def evaluate(
    data_root: Path,
    split: str,
    planner: Planner,
    out_dir: Path | None = None,
    config: ScoringConfig | None = None,
    scene_filter: SceneFilter = NAVTEST_FILTER,
    cache_dir: Path | None = None,
    workers: int = 1,
    max_tokens: int | None = None,
    tasks: Sequence[tuple[str, str]] | None = None,
    progress: bool = True,
    engine: str = "auto",
    ray_address: str | None = None,
) -> EvalResult:
    """Score ``planner`` on ``split`` (or on ``tasks``), write the files when ``out_dir`` is set;
    ``workers`` run on ``engine`` (a process pool by default, Ray with ``ray_address``)."""
    config = config or ScoringConfig()
    if tasks is None:
        tasks = select_tokens(data_root, split, scene_filter, max_tokens)
    check = getattr(planner, "check_tokens", None)
    extra = check([t for _, t in tasks]) if check is not None else []
    rows = score_tokens(
        data_root,
        split,
        planner,
        tasks,
        config,
        scene_filter,
        cache_dir,
        workers,
        progress,
        engine,
        ray_address,
    )
    summary = summarize(rows)
    summary["tokens_not_in_split"] = extra
    result = EvalResult(rows, summary)
    if out_dir is not None:
        meta = {"planner": planner.name, "data": str(data_root), "split": split}
        result.files = write_results(out_dir, rows, summary, meta)
    return result
