"""``artemis train``: staged (perception, then end-to-end) and distributed ARTEMIS training.

Single process: ``artemis train --data DIR --split NAME --config demo --out RUN`` (``--split
A,B`` trains on the union of splits A and B).
Several processes or machines: ``torchrun --nproc_per_node N -m artemis.model.train ...``
(DDP; gloo on CPU, nccl on GPU). ``artemis train plot RUN`` draws the training curves.
The feature cache of each split is built on first use (rank 0) under ``--cache``; with a
``--val-split``, validation also scores PDMS/EPDMS (rank 0) on metric caches built once under
``--metric-cache`` (default RUN/metric-cache); ``--no-val-pdms`` turns it off.
"""

from __future__ import annotations

import argparse
import dataclasses
import signal
import sys
from pathlib import Path
from typing import Any

from artemis.model.config import ArtemisConfig, resolve_config
from artemis.model.training.config import TrainConfig

DISPATCHES = ("batch-reallocation", "dense", "per-sample")


def parser() -> argparse.ArgumentParser:
    d = TrainConfig()
    p = argparse.ArgumentParser(prog="artemis train", description=__doc__)
    p.add_argument("--data", required=True, help="data root (navsim_logs/, sensor_blobs/, maps/)")
    p.add_argument(
        "--split", required=True, help="training split, or several comma-separated (their union)"
    )
    p.add_argument("--config", default="demo", help="demo | paper | model config JSON")
    p.add_argument("--out", required=True, help="run folder (checkpoints, metrics, configs)")
    p.add_argument("--val-split", default=None, help="held-out split for validation")
    p.add_argument("--cache", default=None, help="feature cache root (default DATA/artemis-cache)")
    p.add_argument("--cache-workers", type=int, default=1, help="processes building the cache")
    p.add_argument("--train-config", default=None, help="TrainConfig JSON (flags override it)")
    p.add_argument(
        "--steps-perception", type=int, default=None, help=f"default {d.steps_perception}"
    )
    p.add_argument("--steps-e2e", type=int, default=None, help=f"default {d.steps_e2e}")
    p.add_argument(
        "--batch-size", type=int, default=None, help=f"global batch, default {d.batch_size}"
    )
    p.add_argument("--grad-accum", type=int, default=None, help="micro-batches per rank and step")
    p.add_argument("--lr", type=float, default=None, help=f"default {d.lr}")
    p.add_argument("--device", choices=("cpu", "cuda"), default=None, help="default cpu")
    p.add_argument("--dispatch", choices=DISPATCHES, default=None, help="MoE dispatch in training")
    p.add_argument(
        "--no-ego-acceleration",
        action="store_true",
        help="the planner never sees the ego acceleration (model config "
        "planner.ego_acceleration=false: masked inside the network, exported with it)",
    )
    p.add_argument("--val-every", type=int, default=None, help=f"steps, default {d.val_every}")
    p.add_argument(
        "--checkpoint-every", type=int, default=None, help=f"default {d.checkpoint_every}"
    )
    p.add_argument("--workers", type=int, default=None, help="data-loader workers per rank")
    p.add_argument("--seed", type=int, default=None, help=f"default {d.seed}")
    p.add_argument(
        "--acceleration-dropout",
        type=float,
        default=None,
        help="probability per sample of zeroing the ego acceleration in the status (default 0)",
    )
    p.add_argument(
        "--status-dropout",
        type=float,
        default=None,
        help="probability per sample of zeroing the ego velocity and acceleration (default 0)",
    )
    p.add_argument(
        "--val-pdms",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="PDMS/EPDMS of the validation trajectories (default: on with --val-split)",
    )
    p.add_argument(
        "--val-pdms-tokens", type=int, default=None, help="score the first N val tokens (all)"
    )
    p.add_argument(
        "--metric-cache", default=None, help="PDMS metric cache folder (default RUN/metric-cache)"
    )
    p.add_argument("--resume", action="store_true", help="continue from RUN/checkpoints/last.pt")
    p.add_argument(
        "--init-from",
        default=None,
        help="fine-tune: start from this checkpoint's weights (fresh optimizer and schedule)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def train_config_from_args(args: argparse.Namespace) -> TrainConfig:
    train_config = TrainConfig.load(args.train_config) if args.train_config else TrainConfig()
    overrides: dict[str, Any] = {
        "steps_perception": args.steps_perception,
        "steps_e2e": args.steps_e2e,
        "batch_size": args.batch_size,
        "grad_accum": args.grad_accum,
        "lr": args.lr,
        "device": args.device,
        "val_every": args.val_every,
        "checkpoint_every": args.checkpoint_every,
        "num_workers": args.workers,
        "seed": args.seed,
        "acceleration_dropout": args.acceleration_dropout,
        "status_dropout": args.status_dropout,
        "init_from": args.init_from,
    }
    if args.no_progress:
        overrides["progress"] = False
    return train_config.replace(**{k: v for k, v in overrides.items() if v is not None})


def model_config_from_args(args: argparse.Namespace) -> ArtemisConfig:
    config = resolve_config(args.config)
    if args.dispatch is not None:
        config = config.replace(planner=dataclasses.replace(config.planner, dispatch=args.dispatch))
    if args.no_ego_acceleration:
        config = config.replace(planner=dataclasses.replace(config.planner, ego_acceleration=False))
    return config


def ensure_cache(data: str, split: str, config: ArtemisConfig, root: Path, workers: int) -> None:
    """Build (or finish) the split's cache unless its manifest says it is complete."""
    from artemis.model.data.cache import CacheBuildConfig, build_cache
    from artemis.model.data.store import CacheError, Manifest, cache_dir

    try:
        record = Manifest.load(cache_dir(root, config.features)).splits.get(split)
    except CacheError:
        record = None
    if record is not None and record.complete:
        return
    summary = build_cache(data, split, config.features, root, CacheBuildConfig(workers=workers))
    if not summary.ok:
        first = next(iter(summary.failed.items()))
        raise RuntimeError(
            f"caching {split}: {len(summary.failed)} scene(s) failed, e.g. {first[0]}: {first[1]}"
        )


def val_pdms_enabled(args: argparse.Namespace) -> bool:
    """Whether validation scores PDMS/EPDMS: on by default when a --val-split is given."""
    if args.val_pdms and not args.val_split:
        raise ValueError("--val-pdms needs a --val-split")
    if args.val_pdms_tokens is not None and args.val_pdms_tokens < 1:
        raise ValueError(f"--val-pdms-tokens must be >= 1, got {args.val_pdms_tokens}")
    return bool(args.val_split) and args.val_pdms is not False


def build_pdms_hook(args: argparse.Namespace, progress: bool) -> Any:
    """The val split's PDMS hook, its metric caches built (or reused) once, before training."""
    from artemis.model.data.cache import CacheBuildConfig
    from artemis.model.training.val_pdms import PDMSHook
    from artemis.world.navsim.scene import SceneFilter

    folder = Path(args.metric_cache) if args.metric_cache else Path(args.out) / "metric-cache"
    return PDMSHook(
        args.data,
        args.val_split,
        folder,
        SceneFilter(**CacheBuildConfig().scene_filter_kwargs()),
        max_tokens=args.val_pdms_tokens,
        workers=args.cache_workers,
        progress=progress,
    )


def _install_stop_handlers(trainer: Any) -> None:
    def handler(signum: int, _frame: Any) -> None:
        if getattr(trainer, "_stop_requested", False):
            raise KeyboardInterrupt
        print(f"\nsignal {signum}: stopping after this step (again to abort)", file=sys.stderr)
        trainer.request_stop()

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, handler)


def run_training(args: argparse.Namespace) -> int:
    from artemis.model.data.dataset import CachedDataset, split_names, splits_dataset
    from artemis.model.training.distributed import barrier, init_distributed, shutdown
    from artemis.model.training.loop import Trainer

    train_config = train_config_from_args(args)
    config = model_config_from_args(args)
    with_pdms = val_pdms_enabled(args)
    ctx = init_distributed(train_config.device)
    try:
        root = Path(args.cache) if args.cache else Path(args.data) / "artemis-cache"
        train_splits = split_names(args.split)
        splits = train_splits + ([args.val_split] if args.val_split else [])
        if ctx.is_main:
            for split in splits:
                ensure_cache(args.data, split, config, root, args.cache_workers)
        hooks = [build_pdms_hook(args, train_config.progress)] if with_pdms and ctx.is_main else []
        barrier(ctx)
        train_set = splits_dataset(root, train_splits, config.features)
        val_set = CachedDataset(root, args.val_split, config.features) if args.val_split else None
        trainer = Trainer(
            config, train_config, train_set, args.out, ctx, val_set, resume=args.resume, hooks=hooks
        )
        _install_stop_handlers(trainer)
        summary = trainer.run()
    finally:
        shutdown(ctx)
    if ctx.is_main:
        state = "interrupted (resume with --resume)" if summary["interrupted"] else "done"
        print(f"train: {state} at step {summary['step']}; validation {summary['val']}")
    return 130 if summary["interrupted"] else 0


def plot_main(argv: list[str]) -> int:
    from artemis.model.training.metrics import plot_run

    p = argparse.ArgumentParser(prog="artemis train plot", description="plot training curves")
    p.add_argument("run", help="run folder with metrics.jsonl")
    p.add_argument("--out", default=None, help="PNG path (default RUN/training_curves.png)")
    args = p.parse_args(argv)
    try:
        out = plot_run(args.run, args.out)
    except (FileNotFoundError, ValueError) as exc:
        print(f"artemis train plot: {exc}", file=sys.stderr)
        return 2
    print(out)
    return 0


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["plot"]:
        return plot_main(argv[1:])
    args = parser().parse_args(argv)
    try:
        return run_training(args)
    except (ValueError, FileNotFoundError, RuntimeError) as exc:
        print(f"artemis train: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
