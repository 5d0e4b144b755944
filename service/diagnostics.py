"""Routing statistics since start, for ``GET /experts``; safe under concurrent requests.

Per private expert: how often it was in the top-k (activations), its mean router weight and
how often it was the top-1 — overall, per decoding step and per driving command — plus the
mean routing entropy of the weights (nats, and normalised by log E so 1 means uniform).
"""

from __future__ import annotations

import threading
from collections.abc import Sequence
from typing import Any

import numpy as np

ENTROPY_EPS = 1e-12


class RoutingDiagnostics:
    """Thread-safe accumulator of router weights [B, T, E] and top-k indices [B, T, k]."""

    def __init__(self, expert_names: Sequence[str], num_steps: int, commands: Sequence[str]):
        if not expert_names or num_steps < 1:
            raise ValueError("need at least one expert and one step")
        self.expert_names = list(expert_names)
        self.num_steps = num_steps
        self.commands = list(commands)
        e, t, c = len(self.expert_names), num_steps, len(self.commands)
        self._lock = threading.Lock()
        self._requests = 0
        self._activations = np.zeros((c, t, e), dtype=np.int64)
        self._top1 = np.zeros((c, t, e), dtype=np.int64)
        self._weight_sum = np.zeros((c, t, e), dtype=np.float64)
        self._decisions = np.zeros((c, t), dtype=np.int64)
        self._entropy_sum = np.zeros((c, t), dtype=np.float64)

    def record(self, weights: np.ndarray, topk: np.ndarray, commands: Sequence[str]) -> None:
        """Add one batch: weights [B, T, E], topk [B, T, k] (indices), one command per sample."""
        e, t = len(self.expert_names), self.num_steps
        if weights.ndim != 3 or weights.shape[1:] != (t, e):
            raise ValueError(f"router weights must be [B, {t}, {e}], got {list(weights.shape)}")
        if topk.ndim != 3 or topk.shape[:2] != weights.shape[:2]:
            raise ValueError(f"top-k must be [B, {t}, k], got {list(topk.shape)}")
        if len(commands) != weights.shape[0]:
            raise ValueError(f"{len(commands)} commands for a batch of {weights.shape[0]}")
        rows = [self.commands.index(c) for c in commands]
        w = weights.astype(np.float64)
        active = np.zeros(w.shape, dtype=np.int64)
        np.put_along_axis(active, topk.astype(np.int64), 1, axis=2)
        top1 = np.zeros(w.shape, dtype=np.int64)
        np.put_along_axis(top1, np.argmax(w, axis=2)[..., None], 1, axis=2)
        p = w / np.maximum(w.sum(axis=2, keepdims=True), ENTROPY_EPS)
        entropy = -(p * np.log(np.maximum(p, ENTROPY_EPS))).sum(axis=2)
        with self._lock:
            self._requests += len(rows)
            for i, row in enumerate(rows):
                self._activations[row] += active[i]
                self._top1[row] += top1[i]
                self._weight_sum[row] += w[i]
                self._decisions[row] += 1
                self._entropy_sum[row] += entropy[i]

    def snapshot(self) -> dict[str, Any]:
        """A JSON-ready copy of the statistics."""
        with self._lock:
            act, top1 = self._activations.copy(), self._top1.copy()
            wsum, dec, ent = (
                self._weight_sum.copy(),
                self._decisions.copy(),
                self._entropy_sum.copy(),
            )
            requests = self._requests
        log_e = float(np.log(len(self.expert_names))) if len(self.expert_names) > 1 else 1.0
        return {
            "requests": requests,
            "decisions": int(dec.sum()),
            "overall": self._summary(
                act.sum((0, 1)),
                top1.sum((0, 1)),
                wsum.sum((0, 1)),
                int(dec.sum()),
                float(ent.sum()),
                log_e,
            ),
            "per_step": [
                {
                    "step": s,
                    **self._summary(
                        act[:, s].sum(0),
                        top1[:, s].sum(0),
                        wsum[:, s].sum(0),
                        int(dec[:, s].sum()),
                        float(ent[:, s].sum()),
                        log_e,
                    ),
                }
                for s in range(self.num_steps)
            ],
            "per_command": {
                cmd: {
                    "requests": int(dec[c, 0]),
                    **self._summary(
                        act[c].sum(0),
                        top1[c].sum(0),
                        wsum[c].sum(0),
                        int(dec[c].sum()),
                        float(ent[c].sum()),
                        log_e,
                    ),
                }
                for c, cmd in enumerate(self.commands)
            },
        }

    def _summary(
        self,
        activations: np.ndarray,
        top1: np.ndarray,
        weight_sum: np.ndarray,
        decisions: int,
        entropy_sum: float,
        log_e: float,
    ) -> dict[str, Any]:
        n = max(decisions, 1)
        mean_entropy = entropy_sum / n if decisions else None
        return {
            "decisions": decisions,
            "experts": [
                {
                    "name": name,
                    "index": i,
                    "activations": int(activations[i]),
                    "activation_share": float(activations[i]) / n if decisions else None,
                    "mean_weight": float(weight_sum[i]) / n if decisions else None,
                    "top1": int(top1[i]),
                    "top1_share": float(top1[i]) / n if decisions else None,
                }
                for i, name in enumerate(self.expert_names)
            ],
            "entropy": mean_entropy,
            "normalized_entropy": mean_entropy / log_e if mean_entropy is not None else None,
        }
