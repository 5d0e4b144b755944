"""Micro-batching: concurrent compatible requests share one runtime call (perception once).

A single batcher thread takes the first waiting request, then collects up to ``max_batch``
requests with the same ``batch_key`` for at most ``max_wait_s``; the others wait for the
next batch. If a batched call fails, its requests are retried one by one so that only the
request that really fails gets the error.
"""

from __future__ import annotations

import queue
import threading
import time
from collections import deque
from collections.abc import Callable
from concurrent.futures import Future
from typing import Generic, TypeVar

from artemis.service.prepared import Prepared

R = TypeVar("R")


class MicroBatcher(Generic[R]):
    """Runs ``run_batch`` on a dedicated thread over batches of submitted items."""

    def __init__(
        self, run_batch: Callable[[list[Prepared]], list[R]], max_batch: int, max_wait_s: float
    ) -> None:
        if max_batch < 1 or max_wait_s < 0:
            raise ValueError(
                f"max_batch must be ≥ 1 and max_wait_s ≥ 0, got {max_batch}, {max_wait_s}"
            )
        self.run_batch = run_batch
        self.max_batch = max_batch
        self.max_wait_s = max_wait_s
        self._queue: queue.Queue[tuple[Prepared, Future[R]] | None] = queue.Queue()
        self._carry: deque[tuple[Prepared, Future[R]]] = deque()
        self._stopping = False
        self._thread = threading.Thread(target=self._loop, name="artemis-batcher", daemon=True)
        self._thread.start()

    def submit(self, item: Prepared) -> Future[R]:
        if self._stopping:
            raise RuntimeError("the micro-batcher is closed")
        future: Future[R] = Future()
        self._queue.put((item, future))
        return future

    def close(self, timeout_s: float | None = None) -> None:
        """Finish what was submitted, then stop the thread."""
        self._stopping = True
        self._queue.put(None)
        self._thread.join(timeout_s)

    def _next(self, timeout_s: float | None) -> tuple[Prepared, Future[R]] | None:
        try:
            job = self._queue.get(timeout=timeout_s)
        except queue.Empty:
            return None
        if job is None:
            self._stopping = True
        return job

    def _collect(self, first: tuple[Prepared, Future[R]]) -> list[tuple[Prepared, Future[R]]]:
        batch = [first]
        key = first[0].batch_key
        if key is None:
            return batch
        for job in list(self._carry):
            if len(batch) < self.max_batch and job[0].batch_key == key:
                self._carry.remove(job)
                batch.append(job)
        deadline = time.monotonic() + self.max_wait_s
        while len(batch) < self.max_batch and not self._stopping:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                break
            job = self._next(remaining)
            if job is None:
                break
            (batch if job[0].batch_key == key else self._carry).append(job)
        return batch

    def _loop(self) -> None:
        while True:
            if self._carry:
                first = self._carry.popleft()
            else:
                job = self._next(0.0 if self._stopping else None)
                if job is None:
                    if self._stopping and self._queue.empty():
                        return
                    continue
                first = job
            self._execute(self._collect(first))

    def _execute(self, batch: list[tuple[Prepared, Future[R]]]) -> None:
        items = [item for item, _ in batch]
        try:
            results = self.run_batch(items)
        except Exception as exc:
            if len(batch) == 1:
                batch[0][1].set_exception(exc)
                return
            for job in batch:
                self._execute([job])
            return
        for (_, future), result in zip(batch, results, strict=True):
            future.set_result(result)
