"""Bounded admission: refuses beyond workers + queue at once, frees slots when work ends."""

from __future__ import annotations

import asyncio
import threading

import pytest

from artemis.service.admission import AdmissionController
from artemis.service.errors import ApiError


def test_refuses_beyond_capacity_and_recovers() -> None:
    gate = threading.Event()
    admission = AdmissionController(workers=1, queue_size=2, retry_after_s=3)
    futures = [admission.submit(gate.wait, 5) for _ in range(3)]
    with pytest.raises(ApiError) as info:
        admission.submit(gate.wait, 5)
    assert info.value.status_code == 503 and info.value.code == "overloaded"
    assert info.value.headers == {"Retry-After": "3"}
    assert admission.in_flight == 1 and admission.queue_depth == 2 and admission.rejected == 1
    gate.set()
    assert all(f.result(5) for f in futures)
    assert admission.submit(lambda: 7).result(5) == 7
    assert admission.queue_depth == 0 and admission.in_flight == 0
    admission.close()


def test_errors_propagate_and_free_the_slot() -> None:
    admission = AdmissionController(workers=1, queue_size=0, retry_after_s=1)

    def fail() -> None:
        raise RuntimeError("onnxruntime exploded")

    with pytest.raises(RuntimeError, match="exploded"):
        asyncio.run(admission.run(fail))
    assert asyncio.run(admission.run(lambda: "ok")) == "ok"
    admission.close()


def test_close_waits_for_work_then_refuses() -> None:
    admission = AdmissionController(workers=1, queue_size=1, retry_after_s=1)
    done = []
    started = threading.Event()

    def slow() -> None:
        started.set()
        threading.Event().wait(0.2)
        done.append(1)

    admission.submit(slow)
    started.wait(5)
    admission.close(wait=True)
    assert done == [1]
    with pytest.raises(ApiError) as info:
        admission.submit(slow)
    assert info.value.code == "shutting_down"


def test_reserve_refuses_before_any_work_and_unused_slots_are_freed() -> None:
    """Admission is decided before the body is read: a slot is taken (or 503) up front; a slot
    whose work never starts (bad body, client gone) is given back on leaving the block."""
    admission = AdmissionController(workers=1, queue_size=1, retry_after_s=2)
    first, second = admission.reserve(), admission.reserve()
    with pytest.raises(ApiError) as info:
        admission.reserve()
    assert info.value.code == "overloaded" and info.value.headers == {"Retry-After": "2"}
    assert admission.queue_depth == 2 and admission.in_flight == 0
    with first:
        pass  # e.g. the body timed out: never started
    assert admission.queue_depth == 1
    with second:
        assert second.start(lambda: 5).result(5) == 5
    assert admission.queue_depth == 0
    with pytest.raises(RuntimeError):
        second.start(lambda: 6)
    admission.close()
