"""On-disk metric caches: one lzma pickle per token, built once, in parallel, resumable.

Layout as navsim's metric caching: ``<root>/<log>/<token>/metric_cache.pkl`` plus
``<root>/metadata/index.csv`` (token, log, relative path) and ``<root>/metadata/config.json``
(the scoring config and scene filter the caches were built with). A root built with another
config is refused rather than silently mixed. Entries are written atomically (temp file +
rename), so an interrupted build resumes where it stopped.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import lzma
import os
import pickle
from collections import OrderedDict
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from tqdm import tqdm

from artemis.core.parallel import run_tasks
from artemis.world.navsim.scene import Scene, SceneFilter, SceneLoader
from artemis.world.scoring.config import ScoringConfig
from artemis.world.scoring.metric_cache import MetricCache, build_metric_cache

CACHE_FILE = "metric_cache.pkl"
METADATA = "metadata"
INDEX_FILE = "index.csv"
CONFIG_FILE = "config.json"
# Bumped whenever a MetricCache gains or changes content; part of config.json, so a root
# built by an older scorer is refused. 2: the 5 s PDMS v1.1 observation (``pdms_observation``).
# 3: the ego status read as float32, as navsim does (initial state, history, PDM-Closed's plan).
# 4: the drivable map boxed around the ego's centre, as the devkit's (was its rear axle).
CACHE_FORMAT_VERSION = 4
LOADER_CACHE_LOGS = 4  # per-process log loaders kept (tasks arrive sorted by log)


class CacheError(ValueError):
    """A metric cache root or entry is unusable; the message names the path."""


def cache_path(root: Path, log_name: str, token: str) -> Path:
    return Path(root) / log_name / token / CACHE_FILE


def save_cache(path: Path, cache: MetricCache) -> None:
    """Write one entry atomically."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with lzma.open(tmp, "wb") as handle:
        pickle.dump(cache, handle, protocol=pickle.HIGHEST_PROTOCOL)
    os.replace(tmp, path)


def load_cache(path: Path) -> MetricCache:
    try:
        with lzma.open(path, "rb") as handle:
            cache = pickle.load(handle)
    except FileNotFoundError:
        raise CacheError(f"{path}: metric cache entry not found") from None
    except (lzma.LZMAError, EOFError, pickle.UnpicklingError, AttributeError) as exc:
        raise CacheError(f"{path}: corrupt metric cache entry ({exc})") from exc
    if not isinstance(cache, MetricCache):
        raise CacheError(f"{path}: holds a {type(cache).__name__}, not a MetricCache")
    return cache


def _fingerprint(config: ScoringConfig, scene_filter: SceneFilter) -> dict[str, Any]:
    filt = dataclasses.asdict(scene_filter)
    for key in ("log_names", "tokens", "max_scenes"):  # selection, not content
        filt.pop(key, None)
    fingerprint = {
        "format_version": CACHE_FORMAT_VERSION,
        "scoring": dataclasses.asdict(config),
        "scene_filter": filt,
    }
    return json.loads(json.dumps(fingerprint))


def prepare_root(root: Path, config: ScoringConfig, scene_filter: SceneFilter) -> None:
    """Create ``root`` or check that it was built with the same config."""
    meta = Path(root) / METADATA / CONFIG_FILE
    want = _fingerprint(config, scene_filter)
    if meta.is_file():
        have = json.loads(meta.read_text())
        if have != want:
            raise CacheError(
                f"{meta}: metric caches under {root} were built with another scoring config or "
                "scene filter; use a new cache folder"
            )
        return
    meta.parent.mkdir(parents=True, exist_ok=True)
    meta.write_text(json.dumps(want, indent=1, sort_keys=True))


def write_index(root: Path, entries: dict[str, str]) -> Path:
    """Rewrite the index from ``{token: log}`` of the entries present on disk."""
    path = Path(root) / METADATA / INDEX_FILE
    path.parent.mkdir(parents=True, exist_ok=True)
    known = read_index(root)
    known.update(entries)
    tmp = path.with_name(f".{path.name}.tmp")
    with tmp.open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(["token", "log_name", "path"])
        for token, log in sorted(known.items(), key=lambda kv: (kv[1], kv[0])):
            if cache_path(root, log, token).is_file():
                writer.writerow([token, log, f"{log}/{token}/{CACHE_FILE}"])
    os.replace(tmp, path)
    return path


def read_index(root: Path) -> dict[str, str]:
    """``{token: log}`` from the index (empty when there is none yet)."""
    path = Path(root) / METADATA / INDEX_FILE
    if not path.is_file():
        return {}
    with path.open(newline="") as handle:
        return {row["token"]: row["log_name"] for row in csv.DictReader(handle)}


class ScenePool:
    """Per-process scenes by (log, token), one SceneLoader per log, a few kept at a time."""

    def __init__(self, data_root: Path, split: str, scene_filter: SceneFilter):
        self.data_root, self.split, self.scene_filter = Path(data_root), split, scene_filter
        self._loaders: OrderedDict[str, SceneLoader] = OrderedDict()

    def scene(self, log_name: str, token: str) -> Scene:
        if log_name not in self._loaders:
            filt = dataclasses.replace(
                self.scene_filter, log_names=[log_name], tokens=None, max_scenes=None
            )
            self._loaders[log_name] = SceneLoader(self.data_root, self.split, filt)
            while len(self._loaders) > LOADER_CACHE_LOGS:
                self._loaders.popitem(last=False)
        self._loaders.move_to_end(log_name)
        return self._loaders[log_name].get_scene(token)


def get_or_build(
    pool: ScenePool, log_name: str, token: str, config: ScoringConfig, root: Path | None
) -> MetricCache:
    """The cache of ``token``: loaded from ``root`` when present, else built (and saved there)."""
    if root is not None:
        path = cache_path(root, log_name, token)
        if path.is_file():
            return load_cache(path)
    cache = build_metric_cache(pool.scene(log_name, token), config)
    if root is not None:
        save_cache(cache_path(root, log_name, token), cache)
    return cache


_WORKER: dict[str, Any] = {}


def _init_worker(data_root: Path, split: str, scene_filter: SceneFilter, config, root) -> None:
    _WORKER.update(pool=ScenePool(data_root, split, scene_filter), config=config, root=root)


def _build_one(task: tuple[str, str]) -> tuple[str, str]:
    log_name, token = task
    get_or_build(_WORKER["pool"], log_name, token, _WORKER["config"], _WORKER["root"])
    return token, log_name


def build_caches(
    data_root: Path,
    split: str,
    root: Path,
    config: ScoringConfig,
    scene_filter: SceneFilter,
    tokens: Sequence[str] | None = None,
    workers: int = 1,
    progress: bool = True,
    engine: str = "auto",
    ray_address: str | None = None,
) -> dict[str, str]:
    """Build the missing caches of ``split`` (or of ``tokens``) under ``root``; ``{token: log}``.
    ``workers`` / ``engine`` / ``ray_address`` as :func:`artemis.core.parallel.run_tasks`."""
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    root = Path(root)
    prepare_root(root, config, scene_filter)
    loader = SceneLoader(data_root, split, scene_filter)
    wanted = loader.tokens if tokens is None else list(tokens)
    unknown = [t for t in wanted if t not in set(loader.tokens)]
    if unknown:
        raise CacheError(f"tokens not in split {split!r}: {unknown[:10]}")
    logs = {t: loader.get_scene(t).log_name for t in wanted}
    todo = sorted(
        ((logs[t], t) for t in wanted if not cache_path(root, logs[t], t).is_file()),
    )
    bar = tqdm(total=len(todo), desc="metric cache", unit="token", disable=not progress)
    init = (Path(data_root), split, scene_filter, config, root)
    if len(todo) <= 1:
        engine, workers = "local", 1
    try:
        built = run_tasks(
            _build_one, todo, workers, engine, ray_address, _init_worker, init, ordered=False
        )
        for _ in built:
            bar.update()
    finally:
        bar.close()
        write_index(root, logs)
    return logs
