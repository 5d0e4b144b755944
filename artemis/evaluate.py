"""``artemis eval``: PDMS / EPDMS of a planner on a NAVSIM-format split.

Exactly one planner source: ``--planner`` (constant-velocity, constant-turn-rate, human,
pdm-closed: torch-free, run inside the scoring workers; ego-mlp: trained on ``--train-split``,
default the evaluated split), ``--trajectories FILE`` ({token: [[x, y, heading] × 8]}, current
ego frame), ``--checkpoint FILE`` (the PyTorch ARTEMIS model), ``--bundle DIR`` (onnxruntime,
as the service runs it) or ``--url URL`` (a running service, through the artemis_client SDK).
Model planners plan every token first in this process; the poses are then scored in parallel.
``--checkpoint`` also writes each token's routing (the experts that ran and the router's
softmax per step) to ``routing.json``; ``--force-expert K`` plans with private expert K alone
(no retraining).
``--by scenario`` also breaks every score down by the split's scenario labels (layout,
manoeuvre, events; ``world/scenarios.py``) into ``by_scenario.json`` and a printed table.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
import warnings
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from artemis.core.parallel import ENGINES
from artemis.world.navsim.scene import Scene, SceneLoader
from artemis.world.scoring.config import ScoringConfig
from artemis.world.scoring.evaluate import NAVTEST_FILTER, evaluate, select_tokens, summary_table
from artemis.world.scoring.planners import BUILTIN, TrajectoriesPlanner, builtin_planner
from artemis.world.scoring.trajectory import TrajectoryError

PLANNERS = (*BUILTIN, "ego-mlp")
MODEL_BATCH = 4  # scenes per forward pass of the checkpoint / bundle planners


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="artemis eval", description=__doc__.splitlines()[0])
    p.add_argument("--data", type=Path, required=True, help="NAVSIM-format data root")
    p.add_argument("--split", required=True, help="split under navsim_logs/")
    p.add_argument("--out", type=Path, required=True, help="output folder")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--planner", choices=PLANNERS)
    src.add_argument("--trajectories", type=Path, help="JSON {token: [[x, y, heading] x 8]}")
    src.add_argument("--checkpoint", type=Path, help="ARTEMIS PyTorch checkpoint")
    src.add_argument("--bundle", type=Path, help="exported ONNX bundle folder")
    src.add_argument("--url", help="base URL of a running artemis service")
    p.add_argument("--workers", type=int, default=1, help="scoring workers")
    p.add_argument(
        "--engine",
        choices=ENGINES,
        default="auto",
        help="where the workers run: a process pool (auto), or Ray (auto with --ray-address)",
    )
    p.add_argument("--ray-address", default=None, help="score on this Ray cluster")
    p.add_argument("--max-tokens", type=int, default=None, help="score the first N tokens")
    p.add_argument(
        "--tokens",
        type=Path,
        default=None,
        help="score only these tokens: a file with one per line (e.g. closed-loop start frames)",
    )
    p.add_argument("--cache", type=Path, default=None, help="metric cache folder (reused)")
    p.add_argument("--train-split", default=None, help="ego-mlp training split (default --split)")
    p.add_argument("--api-key", default=None, help="--url: API key")
    p.add_argument(
        "--force-expert",
        type=int,
        default=None,
        help="--checkpoint: route every step to this private expert alone",
    )
    p.add_argument(
        "--by",
        choices=("scenario",),
        default=None,
        help="also break the scores down by scenario label (synthetic splits carry them)",
    )
    p.add_argument("--no-progress", action="store_true")
    return p


def _scenes(loader: SceneLoader, tokens: Sequence[str]) -> Iterator[list[Scene]]:
    for i in range(0, len(tokens), MODEL_BATCH):
        yield [loader.get_scene(t) for t in tokens[i : i + MODEL_BATCH]]


def checkpoint_planner(
    path: Path, force_expert: int | None = None, routing: dict[str, dict] | None = None
) -> tuple[Callable[[list[Scene]], np.ndarray], str]:
    """The PyTorch model; ``routing`` (when given) collects each token's top-k and weights."""
    import torch

    from artemis.model.checkpoint import load_model
    from artemis.model.data.cache import compute_features
    from artemis.model.moe import forced_route_mask

    model, config = load_model(path)
    experts = model.num_experts
    if force_expert is not None and not 0 <= force_expert < experts:
        raise ValueError(f"--force-expert {force_expert}: the model has experts 0..{experts - 1}")

    @torch.no_grad()
    def plan(scenes: list[Scene]) -> np.ndarray:
        feats = [compute_features(s, config.features) for s in scenes]
        batch = {k: torch.as_tensor(np.stack([f[k] for f in feats])) for k in feats[0]}
        mask = None
        if force_expert is not None:
            mask = forced_route_mask(len(scenes), experts, force_expert)
        out = model(batch["camera"], batch["lidar"], batch["status"], route_mask=mask)
        if routing is not None:
            allowed = (mask if mask is not None else model.route_mask_for(batch["status"])) > 0
            for i, scene in enumerate(scenes):
                # The experts that ran: a forced or command mask leaves one, the top-k's
                # other slots then carry gate 0.
                topk = [[int(k) for k in step if allowed[i, k]] for step in out["topk_indices"][i]]
                routing[scene.token] = {
                    "topk": topk,
                    "weights": out["router_weights"][i].double().tolist(),
                }
        return out["trajectory"].double().numpy()

    name = f"checkpoint:{path.name}" + (
        f":expert{force_expert}" if force_expert is not None else ""
    )
    return plan, name


def bundle_planner(path: Path) -> tuple[Callable[[list[Scene]], np.ndarray], str]:
    from artemis.model.data.cache import compute_features
    from artemis.service.runtime import PlannerRuntime

    runtime = PlannerRuntime(path)

    def plan(scenes: list[Scene]) -> np.ndarray:
        feats = [compute_features(s, runtime.feature_config) for s in scenes]
        arrays = [np.stack([f[k] for f in feats]) for k in ("camera", "lidar", "status")]
        return np.asarray(runtime.plan(*arrays).trajectory, dtype=np.float64)

    return plan, f"bundle:{runtime.manifest.name}"


def url_planner(client: Any) -> tuple[Callable[[list[Scene]], np.ndarray], str]:
    """Plans through a running service with ``client`` (an ``ArtemisClient``)."""
    from artemis_client.builders import CAMERAS, PlanRequestBuilder

    def plan(scenes: list[Scene]) -> np.ndarray:
        out = []
        for scene in scenes:
            velocity, acceleration, command = scene.ego_status()
            builder = PlanRequestBuilder().ego(velocity, acceleration, command)
            for name in CAMERAS:
                builder.camera(name, scene.camera_path(scene.current_index, name))
            builder.lidar(scene.lidar_path(scene.current_index))
            builder.options(proposals=False)
            response = client.plan(builder.build())
            out.append(response.trajectory_array())
        return np.asarray(out, dtype=np.float64)

    return plan, f"url:{client.settings.base_url}"


def ego_mlp_planner(
    data_root: Path, train_split: str
) -> tuple[Callable[[list[Scene]], np.ndarray], str]:
    """The ego-status MLP trained on ``train_split``'s tokens, planning any scenes."""
    from artemis.model.baselines import predict, train_ego_mlp

    train = SceneLoader(data_root, train_split, NAVTEST_FILTER)
    model = train_ego_mlp([train.get_scene(t) for t in train.tokens])

    def plan(scenes: list[Scene]) -> np.ndarray:
        poses = predict(model, scenes)
        return np.stack([poses[scene.token] for scene in scenes])

    return plan, f"ego-mlp:{train_split}"


def _ego_mlp(args: argparse.Namespace, tokens: Sequence[str]) -> TrajectoriesPlanner:
    plan, _ = ego_mlp_planner(args.data, args.train_split or args.split)
    test = SceneLoader(args.data, args.split, NAVTEST_FILTER)
    scenes = [test.get_scene(t) for t in tokens]
    poses = dict(zip(tokens, plan(scenes))) if scenes else {}
    return TrajectoriesPlanner(poses, ScoringConfig(), source="ego-mlp", name="ego-mlp")


def _model_planner(
    args: argparse.Namespace, tokens: Sequence[str], routing: dict[str, dict]
) -> TrajectoriesPlanner:
    with contextlib.ExitStack() as stack:
        if args.checkpoint is not None:
            plan, name = checkpoint_planner(args.checkpoint, args.force_expert, routing)
        elif args.bundle is not None:
            plan, name = bundle_planner(args.bundle)
        else:
            from artemis_client import ArtemisClient

            client = stack.enter_context(ArtemisClient(args.url, api_key=args.api_key))
            plan, name = url_planner(client)
        loader = SceneLoader(args.data, args.split, NAVTEST_FILTER)
        poses: dict[str, np.ndarray] = {}
        for scenes in _scenes(loader, tokens):
            for scene, trajectory in zip(scenes, plan(scenes)):
                poses[scene.token] = trajectory
    return TrajectoriesPlanner(poses, ScoringConfig(), source=name, name=name)


def only_tokens(tasks: list[tuple[str, str]], path: Path) -> list[tuple[str, str]]:
    """The (log, token) tasks of the tokens listed in ``path``, in the split's order; a listed
    token the split lacks is an error."""
    wanted = [line.strip() for line in Path(path).read_text().splitlines() if line.strip()]
    if not wanted:
        raise ValueError(f"{path}: lists no token")
    known = {token for _, token in tasks}
    missing = [t for t in wanted if t not in known]
    if missing:
        raise ValueError(
            f"{path}: {len(missing)} token(s) are not scored scenes of the split: {missing[:10]}"
        )
    keep = set(wanted)
    return [task for task in tasks if task[1] in keep]


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    config = ScoringConfig()
    if args.force_expert is not None and args.checkpoint is None:
        print("artemis eval: --force-expert needs --checkpoint", file=sys.stderr)
        return 2
    routing: dict[str, dict] = {}
    labels = None
    if args.by == "scenario":
        from artemis.world.scoring.breakdown import NoScenarioLabels, split_token_labels

        try:
            labels = split_token_labels(args.data, args.split, NAVTEST_FILTER)
        except NoScenarioLabels as exc:
            print(f"artemis eval: {exc}", file=sys.stderr)
            return 2
    tasks = select_tokens(args.data, args.split, NAVTEST_FILTER, args.max_tokens)
    if args.tokens is not None:
        try:
            tasks = only_tokens(tasks, args.tokens)
        except (OSError, ValueError) as exc:
            print(f"artemis eval: {exc}", file=sys.stderr)
            return 2
    tokens = [t for _, t in tasks]
    if args.planner in BUILTIN:
        planner = builtin_planner(args.planner, config)
    elif args.planner == "ego-mlp":
        planner = _ego_mlp(args, tokens)
    elif args.trajectories is not None:
        try:
            planner = TrajectoriesPlanner.from_file(args.trajectories, config)
        except TrajectoryError as exc:
            print(f"artemis eval: {exc}", file=sys.stderr)
            return 2
    else:
        planner = _model_planner(args, tokens, routing)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        result = evaluate(
            args.data,
            args.split,
            planner,
            args.out,
            config,
            NAVTEST_FILTER,
            cache_dir=args.cache,
            workers=args.workers,
            engine=args.engine,
            ray_address=args.ray_address,
            tasks=tasks,
            progress=not args.no_progress,
        )
    for warning in caught:
        print(f"warning: {warning.message}")
    print(summary_table(result.summary, f"{planner.name} on {args.split}"))
    for token, error in result.summary["invalid"].items():
        print(f"invalid token {token}: {error}")
    if routing:
        (args.out / "routing.json").write_text(json.dumps(routing))
    if labels is not None:
        from artemis.world.scoring.breakdown import breakdown, breakdown_table, write_breakdown

        entries = breakdown(result.rows, labels)
        meta = {"planner": planner.name, "data": str(args.data), "split": args.split}
        write_breakdown(args.out, entries, meta)
        print(breakdown_table(entries))
    print(f"results: {args.out}")
    return 0 if result.summary["valid"] else 1
