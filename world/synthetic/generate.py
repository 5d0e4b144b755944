"""Orchestrate a synthetic split: per-log networks, simulation, sensors, logs and maps.

Determinism: each log draws from two generators seeded by ``SeedSequence([seed, split_key,
index, stream])`` (stream 0: the road network, 1: everything else), so a log's bytes depend
only on (split, seed, index, config), never on worker count or order. Each log lives on its
own tile of the location's map; a split's tiles form a band keyed by the split name, so the
splits of one data root never overlap and their layouts differ. ``maps/synthetic_world.json``
records every split generated into the root; the gpkgs are rewritten from all of them, so
generating ``test`` after ``train`` keeps ``train``'s roads. Distinct splits must use distinct
seeds (checked against that registry).
"""

from __future__ import annotations

import hashlib
import json
import shutil
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from artemis.core.parallel import run_tasks
from artemis.world.layouts import LAYOUTS
from artemis.world.scenarios import SCENARIO_DIR, write_scenario
from artemis.world.synthetic.config import LOCATIONS, REGISTRY_JSON, WorldConfig
from artemis.world.synthetic.map_writer import write_maps
from artemis.world.synthetic.roads import Network, build_network
from artemis.world.synthetic.scenario_labels import label_log
from artemis.world.synthetic.simulate import simulate_log
from artemis.world.synthetic.writer import LogIdentity, write_log

NETWORK_STREAM, WORLD_STREAM = 0, 1
IDS_PER_TILE = 100_000


def split_key(split: str) -> int:
    """A stable 32-bit key of the split name."""
    return int(hashlib.sha256(split.encode()).hexdigest()[:8], 16)


@dataclass(frozen=True)
class TileSpec:
    split: str
    seed: int
    index: int
    layout: str
    location: str
    origin: tuple[float, float]
    base_id: int
    n_frames: int


def tile_spec(
    split: str, seed: int, index: int, config: WorldConfig
) -> tuple[TileSpec, np.random.Generator]:
    """Where and what log ``index`` of a split is, plus its network generator."""
    rc = config.road
    if not 0 <= index < rc.max_tiles_per_split:
        raise ValueError(
            f"log index {index} out of range: a split holds at most {rc.max_tiles_per_split} logs"
        )
    rng = np.random.default_rng(
        np.random.SeedSequence([seed, split_key(split), index, NETWORK_STREAM])
    )
    layout = _draw_layout(rng, config)
    location = sorted(LOCATIONS)[int(rng.integers(len(LOCATIONS)))]
    band = split_key(split) % rc.split_bands
    ox, oy = LOCATIONS[location]["origin"]
    origin = (
        ox + (index % rc.tiles_per_row) * rc.tile_pitch,
        oy + (index // rc.tiles_per_row) * rc.tile_pitch + band * rc.band_pitch,
    )
    base_id = (band * rc.max_tiles_per_split + index + 1) * IDS_PER_TILE
    n_frames = int(rng.integers(config.frames_per_log[0], config.frames_per_log[1] + 1))
    return TileSpec(split, seed, index, layout, location, origin, base_id, n_frames), rng


def _draw_layout(rng: np.random.Generator, config: WorldConfig) -> str:
    """A layout of ``config.road.layouts``: uniform, or by ``config.mix.layouts`` (LAYOUTS order)."""
    layouts = config.road.layouts
    if config.mix.layouts is None:
        return str(layouts[int(rng.integers(len(layouts)))])
    weights = np.array([config.mix.layouts[LAYOUTS.index(name)] for name in layouts], float)
    if weights.sum() <= 0:
        raise ValueError(f"the mix gives weight 0 to every layout of {layouts}")
    return str(layouts[int(rng.choice(len(layouts), p=weights / weights.sum()))])


def tile_network(spec: TileSpec, rng: np.random.Generator, config: WorldConfig) -> Network:
    return build_network(spec.layout, np.array(spec.origin), spec.base_id, config.road, rng)


def generate_log(
    data_root: Path, split: str, seed: int, index: int, config: WorldConfig, sensors: bool = True
) -> dict[str, Any]:
    """Build, simulate and write one log (``sensors=False``: the pickle only) and its scenario
    sidecar (``world/scenarios.py``); return its summary."""
    spec, net_rng = tile_spec(split, seed, index, config)
    net = tile_network(spec, net_rng, config)
    rng = np.random.default_rng(
        np.random.SeedSequence([seed, split_key(split), index, WORLD_STREAM])
    )
    sim = simulate_log(net, config, spec.n_frames, rng)
    ident = LogIdentity(split, seed, index, spec.location)
    summary = write_log(sim, ident, data_root, config, rng, sensors)
    label = label_log(sim, ident.log_name)
    write_scenario(data_root, split, label)
    summary |= {
        "layout": spec.layout,
        "location": spec.location,
        "frames": spec.n_frames,
        "manoeuvre": label.manoeuvre,
        "events": sorted(label.events),
    }
    return summary


def _registry(data_root: Path) -> dict[str, Any]:
    path = data_root / "maps" / REGISTRY_JSON
    if not path.exists():
        return {"splits": {}}
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: not valid JSON ({exc})") from exc


def register_split(
    data_root: Path, split: str, seed: int, scenes: int, config: WorldConfig
) -> dict[str, Any]:
    """Add a split to the root's registry, refusing a seed or band another split holds."""
    reg = _registry(data_root)
    for other, entry in reg["splits"].items():
        if other == split:
            continue
        if entry["seed"] == seed:
            raise ValueError(
                f"seed {seed} is already used by split {other!r} in {data_root}; splits need distinct seeds"
            )
        if split_key(other) % config.road.split_bands == split_key(split) % config.road.split_bands:
            raise ValueError(
                f"split names {split!r} and {other!r} map to the same map band; rename one"
            )
    reg["splits"][split] = {"seed": seed, "scenes": scenes, "config": config.to_dict()}
    return reg


def write_all_maps(data_root: Path, registry: dict[str, Any]) -> None:
    by_location: dict[str, list[Network]] = {}
    for split, entry in sorted(registry["splits"].items()):
        config = WorldConfig.from_dict(entry["config"])
        for index in range(entry["scenes"]):
            spec, rng = tile_spec(split, entry["seed"], index, config)
            by_location.setdefault(spec.location, []).append(tile_network(spec, rng, config))
    write_maps(data_root / "maps", by_location)
    path = data_root / "maps" / REGISTRY_JSON
    path.write_text(json.dumps(registry, indent=1, sort_keys=True) + "\n")


def log_layouts(data_root: Path, split: str) -> dict[str, str]:
    """Road layout of each synthetic log of ``split``, by log name, from the root's registry
    (recomputed from the seed, as generation drew it); empty for data of another source."""
    entry = _registry(Path(data_root))["splits"].get(split)
    if entry is None:
        return {}
    config = WorldConfig.from_dict(entry["config"])
    layouts = {}
    for index in range(entry["scenes"]):
        spec, _ = tile_spec(split, entry["seed"], index, config)
        layouts[LogIdentity(split, entry["seed"], index, spec.location).log_name] = spec.layout
    return layouts


def _run(args: tuple[Path, str, int, int, WorldConfig, bool]) -> dict[str, Any]:
    return generate_log(*args)


def generate_split(
    data_root: Path,
    split: str,
    scenes: int,
    seed: int,
    config: WorldConfig,
    workers: int = 1,
    sensors: bool = True,
) -> Iterator[dict[str, Any]]:
    """Generate ``scenes`` logs of a split (yields each log's summary as it is done), then maps.

    ``sensors=False`` skips camera and LiDAR files (logs and maps only, for scoring).
    """
    if scenes < 1:
        raise ValueError(f"--scenes must be at least 1, got {scenes}")
    if not split or "/" in split or split.startswith("."):
        raise ValueError(f"invalid split name {split!r}")
    data_root = Path(data_root)
    registry = register_split(data_root, split, seed, scenes, config)
    for sub in ("navsim_logs", "sensor_blobs", SCENARIO_DIR):
        stale = data_root / sub / split
        if stale.exists() and split in _registry(data_root)["splits"]:
            shutil.rmtree(stale)
    jobs = [(data_root, split, seed, i, config, sensors) for i in range(scenes)]
    yield from run_tasks(_run, jobs, max(workers, 1))  # spawned workers: nothing forks threads
    write_all_maps(data_root, registry)
