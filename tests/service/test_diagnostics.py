"""Routing statistics: counts, means, shares and entropy; thread-safe accumulation."""

from __future__ import annotations

import math
import threading

import numpy as np
import pytest

from artemis.service.diagnostics import RoutingDiagnostics

NAMES = ["e0", "e1", "e2"]
COMMANDS = ["left", "straight", "right", "unknown"]


def test_counts_means_and_entropy() -> None:
    diag = RoutingDiagnostics(NAMES, num_steps=2, commands=COMMANDS)
    weights = np.array([[[0.6, 0.3, 0.1], [1 / 3, 1 / 3, 1 / 3]]])
    topk = np.array([[[0, 1], [2, 1]]])
    diag.record(weights, topk, ["left"])
    snap = diag.snapshot()
    assert snap["requests"] == 1 and snap["decisions"] == 2
    overall = {e["name"]: e for e in snap["overall"]["experts"]}
    assert overall["e1"]["activations"] == 2 and overall["e0"]["activations"] == 1
    assert overall["e0"]["mean_weight"] == pytest.approx((0.6 + 1 / 3) / 2)
    assert overall["e0"]["top1"] == 2  # argmax of a uniform row is the first expert
    step1 = snap["per_step"][1]
    assert step1["normalized_entropy"] == pytest.approx(1.0)
    h0 = -sum(p * math.log(p) for p in (0.6, 0.3, 0.1))
    assert snap["per_step"][0]["entropy"] == pytest.approx(h0)
    assert snap["per_command"]["left"]["requests"] == 1
    assert snap["per_command"]["right"]["requests"] == 0
    assert snap["per_command"]["right"]["entropy"] is None


def test_rejects_wrong_shapes() -> None:
    diag = RoutingDiagnostics(NAMES, num_steps=2, commands=COMMANDS)
    with pytest.raises(ValueError, match="router weights"):
        diag.record(np.zeros((1, 3, 3)), np.zeros((1, 3, 2), dtype=int), ["left"])
    with pytest.raises(ValueError, match="commands"):
        diag.record(np.zeros((2, 2, 3)), np.zeros((2, 2, 2), dtype=int), ["left"])


def test_concurrent_records_are_all_counted() -> None:
    diag = RoutingDiagnostics(NAMES, num_steps=8, commands=COMMANDS)
    rng = np.random.default_rng(0)
    weights = rng.dirichlet(np.ones(3), size=(2, 8))
    topk = np.argsort(-weights, axis=2)[..., :2]

    def worker() -> None:
        for _ in range(50):
            diag.record(weights, topk, ["straight", "right"])

    threads = [threading.Thread(target=worker) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    snap = diag.snapshot()
    assert snap["requests"] == 400
    total = sum(e["activations"] for e in snap["overall"]["experts"])
    assert total == 400 * 8 * 2
    assert snap["per_command"]["straight"]["requests"] == 200
