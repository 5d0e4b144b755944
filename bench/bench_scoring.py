"""Scoring speed: tokens per second per core, with and without the on-disk metric cache.

Without the cache a token costs the metric-cache build (observations, PDM-Closed, the human
filter's simulation) plus scoring; with it, an lzma load plus scoring. Single process (one
core), ``torch``-free. Writes ``bench/results/scoring.json``.

    .venv/bin/python bench/bench_scoring.py [--data DIR --split NAME] [--repeats N]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from results_io import emit, machine

from artemis.world.navsim.scene import SceneLoader
from artemis.world.scoring.cache_store import build_caches
from artemis.world.scoring.config import ScoringConfig
from artemis.world.scoring.evaluate import NAVTEST_FILTER, evaluate
from artemis.world.scoring.planners import builtin_planner

ROOT = Path(__file__).resolve().parents[1]
FIXTURE = ROOT / "tests" / "fixtures" / "navsim-micro"


def _rate(fn, tokens: int, repeats: int) -> float:
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - start)
    return tokens / best


def bench(data: Path, split: str, repeats: int) -> dict:
    cfg = ScoringConfig()
    planner = builtin_planner("constant-velocity", cfg)
    tokens = len(SceneLoader(data, split, NAVTEST_FILTER))
    with tempfile.TemporaryDirectory() as tmp:
        cache = Path(tmp) / "cache"
        t0 = time.perf_counter()
        build_caches(data, split, cache, cfg, NAVTEST_FILTER, progress=False)
        build_s = time.perf_counter() - t0

        def cold() -> None:
            evaluate(data, split, planner, config=cfg, progress=False)

        def warm() -> None:
            evaluate(data, split, planner, config=cfg, cache_dir=cache, progress=False)

        return {
            "data": str(data.relative_to(ROOT) if data.is_relative_to(ROOT) else data),
            "split": split,
            "tokens": tokens,
            "workers": 1,
            "cache_build_tokens_per_s": tokens / build_s,
            "tokens_per_s_per_core_without_cache": _rate(cold, tokens, repeats),
            "tokens_per_s_per_core_with_cache": _rate(warm, tokens, repeats),
        }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", type=Path, default=FIXTURE)
    p.add_argument("--split", default="mini")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "scoring.json")
    args = p.parse_args()
    machine_start = machine()
    result = bench(args.data.resolve(), args.split, args.repeats)
    result["speedup_with_cache"] = (
        result["tokens_per_s_per_core_with_cache"] / result["tokens_per_s_per_core_without_cache"]
    )
    result["machine"] = machine_start
    result["note"] = "best of --repeats runs"
    emit(result, args.out, indent=1)


if __name__ == "__main__":
    main()
