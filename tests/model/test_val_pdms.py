"""The PDMS/EPDMS validation hook equals ``artemis.world.scoring.evaluate`` on the same poses."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch

from artemis.model import train as train_cli
from artemis.model.config import demo_config
from artemis.model.data.random_cache import RANDOM_LOG, random_entry, write_random_cache
from artemis.model.data.store import Manifest, SplitRecord, cache_dir, entry_relpath, write_entry
from artemis.model.training.metrics import read_metrics
from artemis.model.training.val_pdms import PDMSHook
from artemis.world.navsim.scene import SceneFilter
from artemis.world.scoring.config import ScoringConfig
from artemis.world.scoring.evaluate import evaluate
from artemis.world.scoring.planners import TrajectoriesPlanner, constant_velocity_poses
from artemis.world.synthetic.config import WorldConfig
from artemis.world.synthetic.generate import generate_split

CFG = ScoringConfig()
FILTER = SceneFilter(num_history_frames=4, num_future_frames=10, frame_interval=1)


@pytest.fixture(scope="module")
def data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("synthetic")
    world = WorldConfig(frames_per_log=(18, 18))
    list(generate_split(root, "val", 2, 5, world, sensors=False))
    return root


@pytest.fixture(scope="module")
def hook(data: Path, tmp_path_factory: pytest.TempPathFactory) -> PDMSHook:
    cache = tmp_path_factory.mktemp("metric_cache")
    return PDMSHook(data, "val", cache, FILTER, CFG, progress=False)


def _predictions(hook: PDMSHook) -> dict[str, torch.Tensor]:
    """Float32 poses of varied quality: constant velocity, swerves, a stop."""
    rng = np.random.default_rng(0)
    out = {}
    for i, token in enumerate(hook.tokens):
        poses = constant_velocity_poses(2.0 + 3.0 * i, CFG)
        poses[:, 1] += rng.normal(0, 1.5) * np.linspace(0, 1, len(poses)) ** 2
        out[token] = torch.tensor(poses, dtype=torch.float32)
    return out


def test_hook_matches_evaluate(data: Path, hook: PDMSHook) -> None:
    assert len(hook.tokens) >= 4 and len(set(hook.logs.values())) == 2
    preds = _predictions(hook)
    metrics = hook(preds)
    planner = TrajectoriesPlanner({t: p.double().numpy() for t, p in preds.items()}, CFG)
    summary = evaluate(data, "val", planner, None, CFG, FILTER, progress=False).summary
    assert summary["valid"] == len(hook.tokens) and summary["ec_tokens"] > 0
    assert metrics["pdms"] == pytest.approx(summary["means"]["pdms"], abs=1e-12)
    assert metrics["epdms"] == pytest.approx(summary["means"]["score"], abs=1e-12)
    assert metrics["pdms_tokens"] == len(hook.tokens)
    assert 0.0 <= metrics["epdms"] <= 1.0 and 0.0 < metrics["pdms"] <= 1.0


def test_hook_scores_only_predicted_tokens_and_reports_bad_poses(hook: PDMSHook) -> None:
    preds = _predictions(hook)
    first = hook.tokens[0]
    one = hook({first: preds[first]})
    assert one["pdms_tokens"] == 1 and not math.isnan(one["pdms"])
    bad = dict(preds, **{first: torch.full((8, 3), float("nan"))})
    rows = {r["token"]: r for r in hook.score_rows(bad)}
    assert not rows[first]["valid"] and "non-finite" in rows[first]["error"].lower()
    assert hook(bad)["pdms_tokens"] == len(hook.tokens) - 1
    assert math.isnan(hook({})["pdms"])


def test_val_pdms_tokens_limits_the_hook(data: Path, tmp_path: Path) -> None:
    hook = PDMSHook(data, "val", tmp_path / "mc", FILTER, CFG, max_tokens=2, progress=False)
    assert len(hook.tokens) == 2


def test_cli_flags() -> None:
    base = ["--data", "D", "--split", "train", "--out", "R"]
    args = train_cli.parser().parse_args([*base, "--val-split", "val"])
    assert train_cli.val_pdms_enabled(args)
    args = train_cli.parser().parse_args([*base, "--val-split", "val", "--no-val-pdms"])
    assert not train_cli.val_pdms_enabled(args)
    assert not train_cli.val_pdms_enabled(train_cli.parser().parse_args(base))
    with pytest.raises(ValueError, match="--val-split"):
        train_cli.val_pdms_enabled(train_cli.parser().parse_args([*base, "--val-pdms"]))
    with pytest.raises(ValueError, match="--val-pdms-tokens"):
        train_cli.val_pdms_enabled(
            train_cli.parser().parse_args([*base, "--val-split", "v", "--val-pdms-tokens", "0"])
        )


def _random_features(root: Path, split: str, tokens: list[str]) -> None:
    """Random feature entries under the synthetic split's own tokens (sensor-free data)."""
    features = demo_config().features
    folder = cache_dir(root, features)
    write_random_cache(root, "train", features, 4, seed=0)
    manifest = Manifest.load(folder)
    record = SplitRecord(data_root="random:tokens", scene_filter={}, complete=True)
    rng = np.random.default_rng(1)
    for token in tokens:
        rel = entry_relpath(split, RANDOM_LOG, token)
        write_entry(folder / rel, random_entry(features, rng, int(rng.integers(0, 4))))
        record.entries[token] = rel
    manifest.splits[split] = record
    manifest.save(folder)


def test_cli_validation_records_carry_pdms(data: Path, hook: PDMSHook, tmp_path: Path) -> None:
    cache, run = tmp_path / "features", tmp_path / "run"
    _random_features(cache, "val", hook.tokens)
    args = ["--data", str(data), "--cache", str(cache), "--split", "train", "--val-split", "val"]
    args += ["--out", str(run), "--no-progress", "--steps-perception", "1", "--steps-e2e", "1"]
    args += ["--batch-size", "2", "--val-pdms-tokens", "3"]
    assert train_cli.main(args) == 0
    val = [r for r in read_metrics(run) if r["kind"] == "val"]
    assert len(val) == 2 and all(r["pdms_tokens"] == 3 for r in val)
    assert all(0.0 <= r["pdms"] <= 1.0 and 0.0 <= r["epdms"] <= 1.0 for r in val)
    assert len(list((run / "metric-cache").rglob("metric_cache.pkl"))) == 3
