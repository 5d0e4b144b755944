"""Per-step metrics as JSON lines (``RUN/metrics.jsonl``) and the training-curve plot."""

from __future__ import annotations

import json
import math
from collections import defaultdict
from pathlib import Path
from typing import Any

METRICS_NAME = "metrics.jsonl"


class MetricsLog:
    """Append-only JSONL log; one record per optimizer step (``kind="train"``) or validation."""

    def __init__(self, run_dir: str | Path) -> None:
        self.path = Path(run_dir) / METRICS_NAME
        self.path.parent.mkdir(parents=True, exist_ok=True)

    def truncate_after(self, step: int) -> None:
        """Drop records of steps after ``step`` (written before an interruption, then redone)."""
        if not self.path.is_file():
            return
        kept = [line for line in self.path.read_text().splitlines() if line.strip()]
        kept = [line for line in kept if json.loads(line).get("step", 0) <= step]
        self.path.write_text("".join(line + "\n" for line in kept))

    def write(self, record: dict[str, Any]) -> None:
        with self.path.open("a") as handle:
            handle.write(json.dumps(record, sort_keys=True) + "\n")


def read_metrics(run_dir: str | Path) -> list[dict[str, Any]]:
    path = Path(run_dir) / METRICS_NAME
    if not path.is_file():
        raise FileNotFoundError(f"no {METRICS_NAME} in {run_dir}: is it a training run folder?")
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def _series(records: list[dict[str, Any]], kind: str) -> dict[str, tuple[list[int], list[float]]]:
    series: dict[str, tuple[list[int], list[float]]] = defaultdict(lambda: ([], []))
    for rec in records:
        if rec.get("kind") != kind:
            continue
        for key, value in rec.items():
            if key in {"step", "kind", "stage", "time"} or not isinstance(value, int | float):
                continue
            if isinstance(value, float) and not math.isfinite(value):
                continue
            series[key][0].append(rec["step"])
            series[key][1].append(float(value))
    return dict(series)


def plot_run(run_dir: str | Path, out: str | Path | None = None) -> Path:
    """PNG of the losses (total and components), the lr and the validation ADE/FDE/L1."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    records = read_metrics(run_dir)
    train, val = _series(records, "train"), _series(records, "val")
    if not train:
        raise ValueError(f"{run_dir}: metrics.jsonl has no training records to plot")
    stage_starts = {}
    for rec in records:
        if rec.get("kind") == "train":
            stage_starts.setdefault(rec["stage"], rec["step"])
    fig, axes = plt.subplots(1, 3, figsize=(16, 4.5))
    loss_keys = [k for k in train if k == "loss" or k.startswith("loss/")]
    for key in loss_keys:
        steps, values = train[key]
        axes[0].plot(steps, values, label=key, lw=1.4 if key == "loss" else 0.9)
    axes[0].set_yscale("log")
    axes[0].set_title("training losses")
    if "lr" in train:
        axes[1].plot(*train["lr"], color="tab:gray")
    axes[1].set_title("learning rate")
    for key in ("ade", "fde", "l1"):
        if key in val:
            axes[2].plot(*val[key], marker="o", label=f"val {key}")
    axes[2].set_title("validation (m)")
    for ax in axes:
        for stage, start in stage_starts.items():
            ax.axvline(start, color="k", ls=":", lw=0.8)
            ax.text(start, 1.0, f" {stage}", transform=ax.get_xaxis_transform(), va="top")
        ax.set_xlabel("step")
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7)
    fig.tight_layout()
    out = Path(out) if out is not None else Path(run_dir) / "training_curves.png"
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
