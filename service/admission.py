"""Bounded admission: a fixed executor plus a bounded waiting queue, refusing at once beyond.

A request is admitted if fewer than ``workers + queue_size`` are in the system; otherwise it
gets 503 with ``Retry-After`` immediately instead of queueing without bound. ``reserve``
decides this from the headers alone, before the body is read or parsed, so a refusal costs
almost nothing; the slot then covers reading the body, waiting and the work. It is freed when
the work really ends (not when a client disconnects), so the count stays honest.
"""

from __future__ import annotations

import asyncio
import threading
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any, TypeVar

from artemis.service.errors import ApiError

T = TypeVar("T")


class AdmissionController:
    """Runs blocking work off the event loop with bounded concurrency and queueing."""

    def __init__(self, workers: int, queue_size: int, retry_after_s: int) -> None:
        if workers < 1 or queue_size < 0:
            raise ValueError(f"workers must be ≥ 1 and queue_size ≥ 0, got {workers}, {queue_size}")
        self.workers = workers
        self.queue_size = queue_size
        self.retry_after_s = retry_after_s
        self._executor = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="artemis-plan")
        self._lock = threading.Lock()
        self._admitted = 0
        self._running = 0
        self._closed = False
        self._rejected = 0

    @property
    def capacity(self) -> int:
        return self.workers + self.queue_size

    @property
    def in_flight(self) -> int:
        """Requests whose work is running now."""
        return self._running

    @property
    def queue_depth(self) -> int:
        """Requests admitted and waiting for a worker."""
        with self._lock:
            return self._admitted - self._running

    @property
    def rejected(self) -> int:
        return self._rejected

    def _refuse(self, code: str, message: str) -> ApiError:
        self._rejected += 1
        return ApiError(503, code, message, headers={"Retry-After": str(self.retry_after_s)})

    def reserve(self) -> Slot:
        """Take a slot, or raise 503 (``overloaded`` / ``shutting_down``) at once."""
        with self._lock:
            if self._closed:
                raise self._refuse("shutting_down", "the service is shutting down")
            if self._admitted >= self.capacity:
                raise self._refuse(
                    "overloaded",
                    f"{self._admitted} requests in progress or queued (capacity {self.capacity})",
                )
            self._admitted += 1
        return Slot(self)

    def submit(self, fn: Callable[..., T], *args: Any) -> Future[T]:
        """Admit and start ``fn(*args)`` on the executor, or raise 503 at once."""
        return self.reserve().start(fn, *args)

    def _start(self, fn: Callable[..., T], *args: Any) -> Future[T]:
        try:
            future = self._executor.submit(self._run, fn, *args)
        except RuntimeError:
            self._release(started=False)
            raise self._refuse("shutting_down", "the service is shutting down") from None
        # Cancelled before it ran (shutdown): ``_run`` never frees the slot, so free it here.
        future.add_done_callback(lambda f: self._release(started=False) if f.cancelled() else None)
        return future

    async def run(self, fn: Callable[..., T], *args: Any) -> T:
        """``submit`` and await the result on the running loop."""
        return await asyncio.wrap_future(self.submit(fn, *args))

    def _run(self, fn: Callable[..., T], *args: Any) -> T:
        with self._lock:
            self._running += 1
        try:
            return fn(*args)
        finally:
            self._release(started=True)

    def _release(self, started: bool) -> None:
        with self._lock:
            self._admitted -= 1
            if started:
                self._running -= 1

    def close(self, wait: bool = True) -> None:
        """Refuse new work and drop work that has not started (its requests were already
        answered when the server's grace period ended); with ``wait`` block until running
        work has finished."""
        with self._lock:
            self._closed = True
        self._executor.shutdown(wait=wait, cancel_futures=True)


class Slot:
    """One admitted request: ``start`` hands its work to the executor (which frees the slot
    when the work ends); ``release`` frees a slot whose work never started (bad body, client
    gone). Used as a context manager, an unstarted slot is released on exit."""

    def __init__(self, controller: AdmissionController) -> None:
        self._controller = controller
        self._done = False

    def start(self, fn: Callable[..., T], *args: Any) -> Future[T]:
        if self._done:
            raise RuntimeError("slot already used")
        self._done = True
        return self._controller._start(fn, *args)

    def release(self) -> None:
        if not self._done:
            self._done = True
            self._controller._release(started=False)

    def __enter__(self) -> Slot:
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()
