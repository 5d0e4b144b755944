"""Micro-batcher: compatible requests share a call, others wait; failures stay per request."""

from __future__ import annotations

import threading
from concurrent.futures import wait

import numpy as np
import pytest

from artemis.service.batching import MicroBatcher
from artemis.service.prepared import Prepared


def item(name: str, samples: int = 0, proposals: bool = False) -> Prepared:
    zero = np.zeros(1, dtype=np.float32)
    return Prepared(name, zero, zero, zero, "straight", proposals, samples, None, 0.0, 0.0)


def test_batches_compatible_requests_and_splits_others() -> None:
    calls: list[list[str]] = []
    gate = threading.Event()

    def run(batch: list[Prepared]) -> list[str]:
        gate.wait(5)
        calls.append([p.request_id for p in batch])
        return [p.request_id.upper() for p in batch]

    batcher = MicroBatcher(run, max_batch=3, max_wait_s=0.2)
    futures = [batcher.submit(item("a"))]
    futures += [batcher.submit(item(n)) for n in ("b", "c")]
    futures += [batcher.submit(item("p", proposals=True)), batcher.submit(item("s", samples=2))]
    gate.set()
    wait(futures, timeout=5)
    assert [f.result() for f in futures] == ["A", "B", "C", "P", "S"]
    assert calls[0] == ["a", "b", "c"]
    assert sorted(calls[1:]) == [["p"], ["s"]]
    batcher.close(5)


def test_failed_batch_is_retried_one_by_one() -> None:
    def run(batch: list[Prepared]) -> list[str]:
        if any(p.request_id == "bad" for p in batch):
            raise RuntimeError("onnxruntime failed")
        return [p.request_id for p in batch]

    batcher = MicroBatcher(run, max_batch=4, max_wait_s=0.1)
    good, bad = batcher.submit(item("good")), batcher.submit(item("bad"))
    assert good.result(5) == "good"
    with pytest.raises(RuntimeError, match="onnxruntime"):
        bad.result(5)
    batcher.close(5)
    with pytest.raises(RuntimeError, match="closed"):
        batcher.submit(item("late"))
