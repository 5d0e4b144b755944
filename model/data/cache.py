"""Build the feature cache of one (data root, split, feature config): parallel and resumable.

Each token's features (stitched camera, LiDAR BEV, ego status from ``artemis.core.features``,
the exact code the service calls) and targets (``artemis.world.targets``) are computed once and
stored as a compressed npz (see :mod:`artemis.model.data.store`). A re-run skips tokens whose
entry file already exists, so an interrupted build resumes where it stopped. Tokens are spread
over a ``spawn`` process pool (each worker opens its own scene loader); the parent alone writes
the manifest, every ``flush_every`` finished tokens and at the end. Torch-free.
"""

from __future__ import annotations

import traceback
from collections.abc import Iterable, Iterator
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from artemis.core.config import FeatureConfig
from artemis.core.parallel import run_tasks
from artemis.model.data.store import (
    CacheError,
    Manifest,
    SplitRecord,
    cache_dir,
    entry_relpath,
    validate_entry,
    write_entry,
)


@dataclass(frozen=True)
class CacheBuildConfig:
    """How a cache is built (not what is in it: that is the FeatureConfig).

    ``num_history_frames``/``num_future_frames``/``frame_interval`` are the navtrain/navtest
    scene filter (4 + 10 frames, a window starting at every frame; None = non-overlapping);
    ``flush_every`` bounds the manifest's lag behind the entry files during a build.
    """

    workers: int = 1
    num_history_frames: int = 4
    num_future_frames: int = 10
    frame_interval: int | None = 1
    has_route: bool = True
    flush_every: int = 64
    progress: bool = True
    engine: str = "auto"  # artemis.core.parallel: a process pool, or Ray
    ray_address: str | None = None

    def scene_filter_kwargs(self) -> dict[str, Any]:
        return {
            "num_history_frames": self.num_history_frames,
            "num_future_frames": self.num_future_frames,
            "frame_interval": self.frame_interval,
            "has_route": self.has_route,
        }


@dataclass
class CacheSummary:
    """Outcome of a build: where, how many tokens, and which failed with what."""

    folder: Path
    total: int
    written: int
    skipped: int
    failed: dict[str, str] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return not self.failed


def compute_features(scene: Any, config: FeatureConfig) -> dict[str, np.ndarray]:
    """Model inputs (camera, lidar, status) of one scene at its current frame."""
    from artemis.core import features

    i = scene.current_index
    images = scene.camera_images(i, config.camera.cameras, config.camera)
    points = np.asarray(scene.lidar_points(i), dtype=np.float32)
    velocity, acceleration, command = scene.ego_status()
    return {
        "camera": features.stitch_cameras(images, config.camera),
        "lidar": features.lidar_bev(points.T, config.lidar),
        "status": features.ego_status(velocity, acceleration, command),
    }


def compute_entry(scene: Any, config: FeatureConfig) -> dict[str, np.ndarray]:
    """Features and targets of one scene at its current frame, as cache arrays."""
    from artemis.world import targets

    agent_states, agent_labels = targets.agent_targets(scene, config)
    return {
        **compute_features(scene, config),
        "trajectory": targets.trajectory_target(scene, config),
        "agent_states": agent_states,
        "agent_labels": agent_labels,
        "bev_semantic_map": targets.bev_semantic_target(scene, config),
    }


class _TokenWriter:
    """Opens the split once and writes the entry of one token at a time (one per process)."""

    def __init__(
        self,
        data_root: str,
        split: str,
        build: CacheBuildConfig,
        config: FeatureConfig,
        folder: Path,
    ) -> None:
        from artemis.world.navsim.scene import SceneFilter, SceneLoader

        self.config = config
        self.split = split
        self.folder = folder
        self.loader = SceneLoader(data_root, split, SceneFilter(**build.scene_filter_kwargs()))

    def __call__(self, token: str) -> tuple[str, str | None, str | None]:
        try:
            scene = self.loader.get_scene(token)
            rel = entry_relpath(self.split, scene.log_name, token)
            arrays = compute_entry(scene, self.config)
            validate_entry(arrays, self.config, f"token {token}")
            write_entry(self.folder / rel, arrays)
            return token, rel, None
        except Exception as exc:
            detail = "".join(traceback.format_exception_only(type(exc), exc)).strip()
            return token, None, detail


_WORKER: _TokenWriter | None = None


def _init_worker(
    data_root: str, split: str, build: dict[str, Any], config: dict[str, Any], folder: str
) -> None:
    global _WORKER
    _WORKER = _TokenWriter(
        data_root, split, CacheBuildConfig(**build), FeatureConfig.from_dict(config), Path(folder)
    )


def _run_task(token: str) -> tuple[str, str | None, str | None]:
    if _WORKER is None:
        raise RuntimeError("cache worker used before initialisation")
    return _WORKER(token)


def _existing_entries(folder: Path, split: str) -> dict[str, str]:
    """token -> relative path of every entry file already on disk for ``split``."""
    base = folder / split
    if not base.is_dir():
        return {}
    return {p.stem: p.relative_to(folder).as_posix() for p in sorted(base.glob("*/*.npz"))}


def _results(
    todo: list[str],
    data_root: str,
    split: str,
    build: CacheBuildConfig,
    config: FeatureConfig,
    folder: Path,
) -> Iterator[tuple[str, str | None, str | None]]:
    if build.workers <= 1 and build.engine in ("auto", "local"):
        writer = _TokenWriter(data_root, split, build, config, folder)
        yield from (writer(token) for token in todo)
        return
    init_args = (data_root, split, asdict(build), config.to_dict(), str(folder))
    yield from run_tasks(
        _run_task,
        todo,
        build.workers,
        build.engine,
        build.ray_address,
        _init_worker,
        init_args,
        ordered=False,
    )


def _progress(items: Iterable[Any], total: int, enabled: bool, desc: str) -> Iterable[Any]:
    if not enabled:
        return items
    from tqdm import tqdm

    return tqdm(items, total=total, desc=desc, unit="scene", dynamic_ncols=True)


def build_cache(
    data_root: str | Path,
    split: str,
    config: FeatureConfig,
    out: str | Path,
    build: CacheBuildConfig | None = None,
    tokens: list[str] | None = None,
) -> CacheSummary:
    """Cache every token of ``split`` (or the given ``tokens``) under ``out``; resumable."""
    from artemis.world.navsim.scene import SceneFilter, SceneLoader

    build = build or CacheBuildConfig()
    data_root = str(Path(data_root).resolve())
    folder = cache_dir(out, config)
    folder.mkdir(parents=True, exist_ok=True)
    manifest = _open_manifest(folder, config)
    record = manifest.splits.get(split)
    if record is not None and record.data_root != data_root:
        raise CacheError(
            f"cache {folder} split {split!r} was built from {record.data_root}, not {data_root}; "
            "use another --out"
        )
    if record is None or record.scene_filter != build.scene_filter_kwargs():
        record = SplitRecord(data_root=data_root, scene_filter=build.scene_filter_kwargs())
    manifest.splits[split] = record

    if tokens is None:
        tokens = list(
            SceneLoader(data_root, split, SceneFilter(**build.scene_filter_kwargs())).tokens
        )
    existing = _existing_entries(folder, split)
    record.entries = {t: existing[t] for t in tokens if t in existing}
    record.failed = {}
    todo = [t for t in tokens if t not in existing]
    written = 0
    desc = f"cache {split} ({len(existing)} cached)"
    results = _results(todo, data_root, split, build, config, folder)
    for n, (token, rel, error) in enumerate(_progress(results, len(todo), build.progress, desc)):
        if rel is not None:
            record.entries[token] = rel
            written += 1
        else:
            record.failed[token] = error or "unknown error"
        if (n + 1) % build.flush_every == 0:
            manifest.save(folder)
    record.complete = not record.failed and len(record.entries) == len(tokens)
    manifest.save(folder)
    return CacheSummary(folder, len(tokens), written, len(tokens) - len(todo), dict(record.failed))


def _open_manifest(folder: Path, config: FeatureConfig) -> Manifest:
    try:
        manifest = Manifest.load(folder)
    except CacheError:
        if (folder / "manifest.json").exists():
            raise
        return Manifest.create(config)
    if FeatureConfig.from_dict(manifest.feature_config) != config:
        raise CacheError(f"cache {folder}: manifest feature config differs from its key")
    return manifest
