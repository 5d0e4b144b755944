"""A cache of random entries with the right shapes, written through the real cache format.

For tests and benchmarks that need training data without sensor rendering: features are
uniform noise, targets are random but valid (class ids in range, some agents labelled, a
smooth forward trajectory), and driving commands can be chosen per sample to force a routing.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from artemis.core.config import STATUS_ACCELERATION, STATUS_VELOCITY, FeatureConfig
from artemis.model.data.store import Manifest, SplitRecord, cache_dir, entry_relpath, write_entry

RANDOM_LOG = "random-log"


def random_entry(
    config: FeatureConfig, rng: np.random.Generator, command: int
) -> dict[str, np.ndarray]:
    """One entry: noise features, ego status with the one-hot ``command`` (index into
    left/straight/right/unknown), forward trajectory, ~1/3 of the agents labelled."""
    cam, lid, tgt = config.camera, config.lidar, config.target
    poses = config.trajectory.num_poses
    speed = rng.uniform(0.0, 10.0)
    t = np.arange(1, poses + 1) * config.trajectory.interval_s
    curvature = rng.uniform(-0.05, 0.05)
    heading = curvature * speed * t
    trajectory = np.stack([speed * t, 0.5 * curvature * (speed * t) ** 2, heading], axis=-1)
    status = np.zeros(8, np.float32)
    status[command] = 1.0
    status[STATUS_VELOCITY] = (speed, 0.0)
    status[STATUS_ACCELERATION] = rng.normal(0.0, 0.5, 2)
    agents = np.zeros((tgt.num_agents, 5), np.float32)
    agents[:, :2] = rng.uniform(-tgt.agent_range_m, tgt.agent_range_m, (tgt.num_agents, 2))
    agents[:, 2] = rng.uniform(-np.pi, np.pi, tgt.num_agents)
    agents[:, 3:] = rng.uniform((3.5, 1.6), (5.5, 2.2), (tgt.num_agents, 2))
    return {
        "camera": rng.random((3, cam.height, cam.width), dtype=np.float32),
        "lidar": rng.random((lid.channels, lid.height, lid.width), dtype=np.float32),
        "status": status,
        "trajectory": trajectory.astype(np.float32),
        "agent_states": agents,
        "agent_labels": rng.random(tgt.num_agents) < 1 / 3,
        "bev_semantic_map": rng.integers(0, tgt.bev_num_classes, (tgt.bev_height, tgt.bev_width)),
    }


def write_random_cache(
    root: str | Path,
    split: str,
    config: FeatureConfig,
    num: int,
    seed: int = 0,
    commands: Sequence[int] | None = None,
    token_prefix: str = "tok",
) -> Path:
    """Write ``num`` random entries of ``split`` (tokens ``tok-00000``..., ``token_prefix``
    names them) and a complete manifest; ``commands[i]`` is sample i's driving command
    (default: random)."""
    if num < 1:
        raise ValueError(f"a random cache needs at least one entry, got {num}")
    if commands is not None and len(commands) != num:
        raise ValueError(f"{len(commands)} commands for {num} entries")
    rng = np.random.default_rng(seed)
    folder = cache_dir(root, config)
    try:
        manifest = Manifest.load(folder)
    except Exception:
        manifest = Manifest.create(config)
    record = SplitRecord(data_root=f"random:{seed}", scene_filter={}, complete=True)
    for i in range(num):
        token = f"{token_prefix}-{i:05d}"
        command = int(commands[i]) if commands is not None else int(rng.integers(0, 4))
        rel = entry_relpath(split, RANDOM_LOG, token)
        write_entry(folder / rel, random_entry(config, rng, command))
        record.entries[token] = rel
    manifest.splits[split] = record
    manifest.save(folder)
    return folder
