"""The paper's tables on the synthetic benchmark: train and score every row, resumably.

    .venv/bin/python scripts/paper_tables.py prepare          # data + feature caches, once
    .venv/bin/python scripts/paper_tables.py run [--table main] [--rows KEY ...]
    .venv/bin/python scripts/paper_tables.py report           # docs/results.md + PNGs
    .venv/bin/python scripts/paper_tables.py status           # which rows are done

Every trained row uses the same data (a 240-log train split, a 10-log validation split, a
held-out 30-log test split; three distinct seeds), the same ``bench`` schedule (the ``demo``
model, 300 perception + 1,500 end-to-end steps at batch 16: about 15 minutes on 2 cores)
and the same evaluation (``artemis eval --checkpoint … --by scenario`` on the test split),
except the data-against-steps rows, which change exactly one of them: a 480-log train split
(``train-large``, its own seed, generated when first needed) or twice the steps.
A row's result lands in ``docs/results/<key>.json`` with the exact commands that made it;
a row whose JSON exists is skipped, and an interrupted training resumes from its last
checkpoint (``artemis train --resume``). Work files live under ``runs/tables/``.
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import subprocess
import sys
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from artemis.core.provenance import git_commit

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
FRONT = "CAM_F0,CAM_L0,CAM_R0"
TRAIN_SEEDS = (0, 1, 2)
# --smoke: the whole pipeline on a tiny benchmark (a test runs it), nothing to report from.
BENCH = {
    "splits": {"train": (240, 101), "val": (10, 102), "test": (30, 103)},
    "extra_splits": {"train-large": (480, 104)},
    "schedule": {"steps-perception": 300, "steps-e2e": 1500, "batch-size": 16},
}
SMOKE = {
    "splits": {"train": (2, 101), "val": (1, 102), "test": (1, 103)},
    "extra_splits": {"train-large": (3, 104)},
    "schedule": {"steps-perception": 1, "steps-e2e": 1, "batch-size": 2},
}
WORK = ROOT / "runs" / "tables"
RESULTS = ROOT / "docs" / "results"
SPLITS, EXTRA_SPLITS = BENCH["splits"], BENCH["extra_splits"]
SCHEDULE = BENCH["schedule"]
DATA, CACHE, METRIC_CACHE = WORK / "data", WORK / "cache", WORK / "metric-cache"


def configure(work: Path, results: Path, smoke: bool) -> None:
    """Point the run at other folders, or at the tiny smoke benchmark."""
    global WORK, RESULTS, SPLITS, EXTRA_SPLITS, SCHEDULE, DATA, CACHE, METRIC_CACHE
    WORK, RESULTS = work, results
    bench = SMOKE if smoke else BENCH
    SPLITS, EXTRA_SPLITS, SCHEDULE = bench["splits"], bench["extra_splits"], bench["schedule"]
    DATA, CACHE, METRIC_CACHE = WORK / "data", WORK / "cache", WORK / "metric-cache"


@dataclass(frozen=True)
class Row:
    """One row: a model trained on the bench schedule, or a planner scored as it is."""

    key: str
    table: str
    label: str
    preset: str | None = "demo"
    changes: dict[str, Any] = field(default_factory=dict)
    seed: int = 0
    planner: str | None = None  # a built-in planner of `artemis eval --planner` instead
    eval_args: tuple[str, ...] = ()
    checkpoint_of: str | None = None  # score another row's checkpoint (no training)
    train_split: str = "train"
    schedule_scale: int = 1  # multiplies both stages' steps of the bench schedule

    @property
    def schedule(self) -> dict[str, int]:
        steps = ("steps-perception", "steps-e2e")
        return {k: v * self.schedule_scale if k in steps else v for k, v in SCHEDULE.items()}

    @property
    def trained(self) -> bool:
        return self.planner is None and self.checkpoint_of is None


def _rows() -> list[Row]:
    rows: list[Row] = []
    for seed in TRAIN_SEEDS:
        rows.append(Row(f"main-artemis-s{seed}", "main", "ARTEMIS", seed=seed))
        rows.append(
            Row(
                f"main-transfuser-s{seed}",
                "main",
                "Transfuser-style",
                preset="demo-transfuser",
                seed=seed,
            )
        )
    for name, label in (
        ("ego-mlp", "Ego-status MLP"),
        ("constant-velocity", "Constant velocity"),
        ("pdm-closed", "PDM-Closed"),
        ("human", "Human"),
    ):
        rows.append(Row(f"main-{name}", "main", label, preset=None, planner=name))
    ablations = {
        "no-ar": ("−AR", {"planner.autoregressive": False}),
        "no-moe": ("−MoE", {"planner.use_moe": False}),
        "no-refinement": ("−refinement", {"refinement.enabled": False}),
    }
    for seed in TRAIN_SEEDS[:2]:
        for name, (label, changes) in ablations.items():
            rows.append(
                Row(f"components-{name}-s{seed}", "components", label, changes=changes, seed=seed)
            )
        rows.append(
            Row(
                f"routing-command-s{seed}",
                "routing",
                "routing by driving command",
                changes={"planner.routing": "command"},
                seed=seed,
            )
        )
    scale = {
        "experts-3": ("3 private experts", {"planner.num_private_experts": 3}),
        "experts-10": ("10 private experts", {"planner.num_private_experts": 10}),
        "top-1": ("top-1 routing", {"planner.top_k": 1}),
        "top-3": ("top-3 routing", {"planner.top_k": 3}),
        "refinement-1": ("1 refinement layer", {"refinement.cross_attention_layers": 1}),
        "refinement-3": ("3 refinement layers", {"refinement.cross_attention_layers": 3}),
    }
    for name, (label, changes) in scale.items():
        for seed in TRAIN_SEEDS[:2]:
            rows.append(Row(f"scale-{name}-s{seed}", "scale", label, changes=changes, seed=seed))
    rows.append(
        Row("data-480-logs-s0", "data", "480 training logs, 1,800 steps", train_split="train-large")
    )
    rows.append(Row("data-2x-steps-s0", "data", "240 training logs, 3,600 steps", schedule_scale=2))
    for expert in range(5):
        rows.append(
            Row(
                f"experts-forced-{expert}",
                "experts",
                f"expert_{expert} alone",
                eval_args=("--force-expert", str(expert)),
                checkpoint_of="main-artemis-s0",
            )
        )
    return rows


ROWS = {row.key: row for row in _rows()}


def _run(command: list[str], log: Path) -> None:
    log.parent.mkdir(parents=True, exist_ok=True)
    print("$", shlex.join(command), flush=True)
    with log.open("a") as handle:
        handle.write(f"$ {shlex.join(command)}\n")
        handle.flush()
        done = subprocess.run(command, stdout=handle, stderr=subprocess.STDOUT, cwd=ROOT)
    if done.returncode != 0:
        raise SystemExit(f"failed ({done.returncode}): {shlex.join(command)}; see {log}")


def _relative(command: list[str]) -> list[str]:
    """The command as recorded: paths relative to the repository, the venv's tools by name."""
    out = []
    for part in command:
        if part.startswith(str(BIN) + "/"):
            part = Path(part).name
        out.append(part.replace(str(ROOT) + "/", ""))
    return out


def prepare() -> None:
    WORK.mkdir(parents=True, exist_ok=True)
    if not (WORK / "data_commit.txt").is_file():
        (WORK / "data_commit.txt").write_text(git_commit(ROOT) or "unknown" + "\n")
    for split in SPLITS:
        ensure_split(split)


def ensure_split(split: str) -> None:
    """Generate ``split`` unless it is there; cache the features of a training split."""
    log = WORK / "prepare.log"
    logs, seed = {**SPLITS, **EXTRA_SPLITS}[split]
    if not (DATA / "navsim_logs" / split).is_dir():
        _run(
            [str(BIN / "artemis"), "world", "generate", "--out", str(DATA), "--split", split,
             "--scenes", str(logs), "--seed", str(seed), "--cameras", FRONT, "--workers", "2"],
            log,
        )  # fmt: skip
    if split != "test":
        _run(
            [str(BIN / "artemis"), "cache", "--data", str(DATA), "--split", split, "--config",
             "demo", "--out", str(CACHE), "--workers", "2", "--no-progress"],
            log,
        )  # fmt: skip


def _model_config(row: Row) -> Path:
    from artemis.model.config import resolve_config

    config = resolve_config(row.preset)
    for dotted, value in row.changes.items():
        section, name = dotted.split(".")
        config = config.replace(**{section: replace(getattr(config, section), **{name: value})})
    path = WORK / row.key / "model_config.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    config.save(path)
    return path


def _checkpoint(key: str) -> Path:
    return WORK / key / "train" / "checkpoints" / "end_to_end.pt"


def train(row: Row) -> list[str]:
    run = WORK / row.key / "train"
    command = [
        str(BIN / "artemis"), "train", "--data", str(DATA), "--split", row.train_split,
        "--val-split", "val", "--config", str(_model_config(row)), "--cache", str(CACHE),
        "--out", str(run), "--seed", str(row.seed), "--val-every", "500",
        "--checkpoint-every", "100", "--no-progress", "--no-val-pdms",
        *(f"--{k}={v}" for k, v in row.schedule.items()),
    ]  # fmt: skip
    if _checkpoint(row.key).is_file():
        return _relative(command)
    ensure_split(row.train_split)
    resume = ["--resume"] if (run / "checkpoints" / "last.pt").is_file() else []
    _run(command + resume, WORK / row.key / "train.log")
    return _relative(command)


def evaluate(row: Row) -> tuple[list[str], Path]:
    out = WORK / row.key / "eval"
    if row.planner is not None:
        source = ["--planner", row.planner, "--train-split", "train"]
    else:
        source = ["--checkpoint", str(_checkpoint(row.checkpoint_of or row.key))]
    command = [
        str(BIN / "artemis"), "eval", "--data", str(DATA), "--split", "test", "--out", str(out),
        "--cache", str(METRIC_CACHE), "--workers", "2", "--no-progress", "--by", "scenario",
        *source, *row.eval_args,
    ]  # fmt: skip
    _run(command, WORK / row.key / "eval.log")
    return _relative(command), out


def routing_statistics(eval_dir: Path) -> dict[str, Any] | None:
    """Routing share per expert (top-k membership), overall, by driving command and by
    scenario label, and the router entropy per step, from ``routing.json``."""
    import numpy as np

    from artemis.world.scoring.breakdown import split_token_labels
    from artemis.world.scoring.evaluate import NAVTEST_FILTER
    from artemis.world.tokens import list_tokens

    path = eval_dir / "routing.json"
    if not path.is_file():
        return None
    routing = json.loads(path.read_text())
    commands = {r.token: r.command for r in list_tokens(DATA, "test", NAVTEST_FILTER)}
    labels = split_token_labels(DATA, "test", NAVTEST_FILTER)
    experts = len(next(iter(routing.values()))["weights"][0])

    def share(tokens: list[str]) -> list[float]:
        """Each expert's part of all the (token, step) expert runs."""
        counts = np.zeros(experts)
        for t in tokens:
            for step in routing[t]["topk"]:
                counts += np.bincount(step, minlength=experts)
        return (counts / max(counts.sum(), 1)).tolist()

    groups: dict[str, list[str]] = {}
    for token in routing:
        groups.setdefault(f"command={commands[token]}", []).append(token)
        scenario = labels.get(token)
        if scenario:
            groups.setdefault(f"layout={scenario['layout']}", []).append(token)
            groups.setdefault(f"manoeuvre={scenario['manoeuvre']}", []).append(token)
    steps = [step for t in routing for step in routing[t]["topk"]]
    in_steps = [sum(e in step for step in steps) / max(len(steps), 1) for e in range(experts)]
    weights = np.asarray([routing[t]["weights"] for t in routing])  # [N, T, E]
    entropy = -(weights * np.log(np.clip(weights, 1e-12, None))).sum(-1).mean(0)
    return {
        "experts": experts,
        "share": share(list(routing)),
        "in_steps": in_steps,
        "share_by": {k: {"tokens": len(v), "share": share(v)} for k, v in sorted(groups.items())},
        "entropy_per_step": entropy.tolist(),
        "entropy_max": float(np.log(experts)),
    }


def run_row(row: Row) -> Path:
    result = RESULTS / f"{row.key}.json"
    if result.is_file():
        print(f"{row.key}: done ({result})")
        return result
    if row.checkpoint_of and not _checkpoint(row.checkpoint_of).is_file():
        run_row(ROWS[row.checkpoint_of])
    started = time.time()
    load_before = os.getloadavg()
    commands = [train(row)] if row.trained else []
    trained_s = time.time() - started
    eval_command, out = evaluate(row)
    commands.append(eval_command)
    summary = json.loads((out / "summary.json").read_text())
    payload = {
        "key": row.key,
        "table": row.table,
        "label": row.label,
        "seed": row.seed if row.trained else None,
        "preset": row.preset,
        "changes": row.changes,
        "schedule": row.schedule if row.trained else None,
        "splits": {
            k: {"logs": n, "seed": s}
            for k, (n, s) in {**SPLITS, **EXTRA_SPLITS}.items()
            if k in ("val", "test", row.train_split)
        },
        "train_split": row.train_split if row.trained else None,
        "data_commit": (WORK / "data_commit.txt").read_text().strip(),
        "code_commit": git_commit(ROOT) or "unknown",
        "commands": [shlex.join(c) for c in commands],
        "means": summary["means"],
        "tokens": summary["valid"],
        "by_scenario": json.loads((out / "by_scenario.json").read_text())["groups"],
        "routing": routing_statistics(out),
        "train_seconds": trained_s if row.trained else None,
        "load_avg_before": list(load_before),
        "load_avg_after": list(os.getloadavg()),
    }
    RESULTS.mkdir(parents=True, exist_ok=True)
    result.write_text(json.dumps(payload, indent=1) + "\n")
    print(
        f"{row.key}: PDMS {100 * summary['means']['pdms']:.1f}, EPDMS {100 * summary['means']['score']:.1f}"
    )
    return result


def status() -> None:
    for key, row in ROWS.items():
        done = (RESULTS / f"{key}.json").is_file()
        ckpt = _checkpoint(key).is_file() if row.trained else None
        print(f"{'done ' if done else 'open '} {key:<28} {row.table:<11} trained={ckpt}")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--work", type=Path, default=WORK, help="work folder (data, runs)")
    p.add_argument("--results", type=Path, default=RESULTS, help="per-row JSON folder")
    p.add_argument("--smoke", action="store_true", help="tiny splits and schedule (a test)")
    sub = p.add_subparsers(dest="action", required=True)
    sub.add_parser("prepare")
    r = sub.add_parser("run")
    r.add_argument("--table", default=None, help="only the rows of this table")
    r.add_argument("--rows", nargs="*", default=None, help="only these row keys")
    sub.add_parser("report")
    sub.add_parser("status")
    args = p.parse_args(argv)
    configure(args.work.resolve(), args.results.resolve(), args.smoke)
    if args.action == "prepare":
        prepare()
    elif args.action == "run":
        prepare()
        keys = args.rows or [k for k, row in ROWS.items() if args.table in (None, row.table)]
        unknown = sorted(set(keys) - set(ROWS))
        if unknown:
            p.error(f"unknown rows {unknown}; see `status`")
        for key in keys:
            run_row(ROWS[key])
    elif args.action == "report":
        from paper_tables_report import write_report

        write_report(RESULTS, ROWS, _checkpoint("main-artemis-s0"), DATA)
    else:
        status()
    return 0


if __name__ == "__main__":
    sys.exit(main())
