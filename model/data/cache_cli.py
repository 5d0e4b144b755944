"""``artemis cache``: build the feature cache of one split for a model config."""

from __future__ import annotations

import argparse
import os
import sys

from artemis.core.parallel import ENGINES
from artemis.model.config import resolve_config
from artemis.model.data.cache import CacheBuildConfig, build_cache
from artemis.model.data.store import CacheError

MAX_ERRORS_SHOWN = 5


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="artemis cache", description=__doc__)
    p.add_argument("--data", required=True, help="data root (navsim_logs/, sensor_blobs/, maps/)")
    p.add_argument("--split", required=True, help="split name under navsim_logs/")
    p.add_argument("--config", default="demo", help="demo | paper | path to a config JSON")
    p.add_argument("--out", required=True, help="cache root (one folder per feature config)")
    p.add_argument(
        "--workers", type=int, default=max(1, (os.cpu_count() or 2) - 1), help="processes"
    )
    p.add_argument(
        "--engine",
        choices=ENGINES,
        default="auto",
        help="where the workers run: a process pool (auto), or Ray (auto with --ray-address)",
    )
    p.add_argument("--ray-address", default=None, help="build on this Ray cluster")
    p.add_argument("--history-frames", type=int, default=CacheBuildConfig.num_history_frames)
    p.add_argument("--future-frames", type=int, default=CacheBuildConfig.num_future_frames)
    p.add_argument(
        "--frame-interval",
        type=int,
        default=CacheBuildConfig.frame_interval,
        help="frames between window starts (navtrain: 1; 0 = non-overlapping windows)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    if args.workers < 1:
        print("artemis cache: --workers must be >= 1", file=sys.stderr)
        return 2
    try:
        config = resolve_config(args.config).features
        build = CacheBuildConfig(
            workers=args.workers,
            num_history_frames=args.history_frames,
            num_future_frames=args.future_frames,
            frame_interval=args.frame_interval or None,
            progress=not args.no_progress,
            engine=args.engine,
            ray_address=args.ray_address,
        )
        summary = build_cache(args.data, args.split, config, args.out, build)
    except (CacheError, FileNotFoundError, ValueError) as exc:
        print(f"artemis cache: {exc}", file=sys.stderr)
        return 2
    print(
        f"cache {summary.folder}: {summary.total} tokens, {summary.written} written, "
        f"{summary.skipped} already cached, {len(summary.failed)} failed"
    )
    for token, error in list(summary.failed.items())[:MAX_ERRORS_SHOWN]:
        print(f"  {token}: {error}", file=sys.stderr)
    return 0 if summary.ok else 1
