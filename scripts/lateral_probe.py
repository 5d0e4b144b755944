"""Does perception know where the ego is across its lane? A linear probe on frozen features
(docs/closed-loop.md, cause (c)).

The samples of a recovery split (``artemis sim recovery``) are scenes rendered from perturbed
poses, each with its true lateral offset and heading error from the lane centre. A ridge
regression from a checkpoint's frozen BEV tokens (and, for comparison, from its predicted BEV
semantic map, from the ground-truth semantic map, and from the ego status alone) to the offset
and the heading error, scored by 5-fold cross-validated R² and RMSE. A probe that cannot read
the offset from the BEV features means the planner head cannot either.

    .venv/bin/python scripts/lateral_probe.py --checkpoint bundles/artemis-demo.pt \\
        --data DATA --split rec-train --cache CACHE --json docs/results/lateral-probe.json
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np
import torch

from artemis.core.provenance import git_commit
from artemis.model.checkpoint import load_model
from artemis.model.data.cache import CacheBuildConfig, build_cache
from artemis.model.data.dataset import CachedDataset
from artemis.sim.recovery import HISTORY_FRAMES, RECOVERY_DIR, frame_token, records_in

RIDGE = (1e-2, 1e-1, 1.0, 10.0, 100.0, 1000.0)  # λ grid, relative to the mean kernel diagonal
FOLDS = 5


def _records(data: Path, split: str) -> dict[str, dict]:
    """Kept recovery records by the token of their current frame."""
    return {
        frame_token(split, r["log_name"], HISTORY_FRAMES): r
        for r in records_in(data / RECOVERY_DIR / split)
        if r["kept"]
    }


def _cv_ridge(x: np.ndarray, y: np.ndarray, seed: int = 0) -> dict[str, float]:
    """5-fold cross-validated kernel ridge (linear kernel) at the best λ of the grid."""
    x = (x - x.mean(0)) / (x.std(0) + 1e-6)
    n = len(x)
    folds = np.random.default_rng(seed).permutation(n) % FOLDS
    gram = x @ x.T
    scale = float(np.mean(np.diag(gram)))
    best = None
    for lam in RIDGE:
        pred = np.zeros(n)
        for f in range(FOLDS):
            tr, te = folds != f, folds == f
            mean = y[tr].mean()
            alpha = np.linalg.solve(
                gram[np.ix_(tr, tr)] + lam * scale * np.eye(tr.sum()), y[tr] - mean
            )
            pred[te] = gram[np.ix_(te, tr)] @ alpha + mean
        ss = float(((y - pred) ** 2).sum())
        r2 = 1.0 - ss / float(((y - y.mean()) ** 2).sum())
        if best is None or r2 > best["r2"]:
            best = {"r2": r2, "rmse": math.sqrt(ss / n), "lambda": lam}
    return best


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--checkpoint", type=Path, required=True)
    p.add_argument("--data", type=Path, required=True)
    p.add_argument("--split", required=True, help="a recovery split")
    p.add_argument("--cache", type=Path, required=True)
    p.add_argument("--limit", type=int, default=800)
    p.add_argument(
        "--max-offset-m",
        type=float,
        default=None,
        help="only samples this close to the lane centre (beyond half a lane the nearest lane "
        "centre is another lane's, and the route's lane is not in the scene)",
    )
    p.add_argument("--json", type=Path, default=None)
    args = p.parse_args()
    torch.set_grad_enabled(False)
    model, config = load_model(args.checkpoint)
    build_cache(
        args.data, args.split, config.features, args.cache, CacheBuildConfig(progress=False)
    )
    dataset = CachedDataset(args.cache, args.split, config.features)
    records = _records(args.data, args.split)
    if args.max_offset_m is not None:
        records = {
            t: r for t, r in records.items() if abs(r["start_offset_m"]) <= args.max_offset_m
        }
    picks = [i for i, t in enumerate(dataset.tokens) if t in records][: args.limit]
    feats: dict[str, list[np.ndarray]] = {
        "bev_tokens": [],
        "bev_semantic_pred": [],
        "bev_semantic_true": [],
        "status": [],
    }
    offsets, headings = [], []
    for start in range(0, len(picks), 16):
        batch = [dataset[i] for i in picks[start : start + 16]]
        camera = torch.stack([b["camera"] for b in batch]).float()
        lidar = torch.stack([b["lidar"] for b in batch]).float()
        out = model.perception(camera, lidar)
        feats["bev_tokens"].append(out.bev_tokens.flatten(1).numpy())
        pred = torch.nn.functional.avg_pool2d(out.bev_semantic, 4).flatten(1)
        feats["bev_semantic_pred"].append(pred.numpy())
        true = torch.stack([b["bev_semantic_map"] for b in batch]).long()
        onehot = torch.nn.functional.one_hot(true, out.bev_semantic.shape[1])
        true_pooled = torch.nn.functional.avg_pool2d(onehot.permute(0, 3, 1, 2).float(), 4).flatten(
            1
        )
        feats["bev_semantic_true"].append(true_pooled.numpy())
        feats["status"].append(torch.stack([b["status"] for b in batch]).float().numpy())
        for b in batch:
            r = records[b["token"]]
            offsets.append(r["start_offset_m"])
            headings.append(r["start_heading_error_deg"])
    y_off, y_head = np.array(offsets), np.array(headings)
    result = {
        "checkpoint": str(args.checkpoint),
        "split": args.split,
        "max_offset_m": args.max_offset_m,
        "samples": len(y_off),
        "offset_m_std": float(y_off.std()),
        "heading_deg_std": float(y_head.std()),
        "commit": git_commit(),
        "probes": {},
    }
    for name, chunks in feats.items():
        x = np.concatenate(chunks).astype(np.float64)
        result["probes"][name] = {
            "dims": int(x.shape[1]),
            "lateral_offset": _cv_ridge(x, y_off),
            "heading_error": _cv_ridge(x, y_head),
        }
        print(name, json.dumps(result["probes"][name]))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=1) + "\n")


if __name__ == "__main__":
    main()
