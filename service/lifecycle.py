"""Start-up, warm-up and shutdown of the service: the lifespan of the app.

:func:`start` loads the bundle once (unless ``artemis serve`` already did and handed it on),
creates the runtime with thread counts from the CPUs really available, and builds the planner,
the admission controller and the micro-batcher; a bad bundle fails start-up. :func:`warm_up`
then runs in a background thread, tuning threads and expert parallelism where they are not
configured, so that ``/healthz`` answers at once while ``/readyz`` and ``/plan`` say 503 until
it is done.
"""

from __future__ import annotations

import asyncio
import logging
import threading
import time
from collections.abc import AsyncIterator, Callable
from contextlib import AbstractAsyncContextManager, asynccontextmanager

from fastapi import FastAPI

from artemis.core.config import DRIVING_COMMANDS
from artemis.core.manifest import BundleError
from artemis.service.admission import AdmissionController
from artemis.service.batching import MicroBatcher
from artemis.service.cpu import available_cpus, intra_op_threads
from artemis.service.diagnostics import RoutingDiagnostics
from artemis.service.errors import BAD_BUNDLE
from artemis.service.loaded_bundle import LoadedBundle, load_bundle
from artemis.service.logging import LOGGER_NAME
from artemis.service.pipeline import Planner, Runtime
from artemis.service.state import ServiceState

log = logging.getLogger(LOGGER_NAME)
# Called as ``factory(bundle, intra_op_threads=..., inter_op_threads=..., provider=...,
# precision=..., expert_parallelism=...)``; the bundle is a LoadedBundle (path-like).
RuntimeFactory = Callable[..., Runtime]
OnFatal = Callable[[str], None]


def default_runtime_factory() -> RuntimeFactory:
    from artemis.service.runtime import PlannerRuntime

    return PlannerRuntime


def start(
    state: ServiceState, runtime_factory: RuntimeFactory, bundle: LoadedBundle | None = None
) -> None:
    """Create the runtime on the bundle, verified once here or by the caller (``BundleError``
    on a bad one); the manifest and digest are the runtime's."""
    s = state.settings
    bundle = bundle if bundle is not None else load_bundle(s.bundle_dir, verify=True)
    cpus = available_cpus()
    concurrent_runs = 1 if s.batch_max > 1 else s.workers
    intra = intra_op_threads(cpus, concurrent_runs, s.threads)
    state.threads = {"available_cpus": cpus, "intra_op": intra, "runs": concurrent_runs}
    runtime = runtime_factory(
        bundle,
        intra_op_threads=intra,
        inter_op_threads=1,
        provider=s.provider,
        precision=s.precision,
        expert_parallelism=s.expert_parallelism or 1,
    )
    state.runtime = runtime
    state.manifest = runtime.manifest
    state.digest = runtime.digest
    state.diagnostics = RoutingDiagnostics(
        state.manifest.experts.names, state.manifest.trajectory.num_poses, DRIVING_COMMANDS
    )
    state.planner = Planner(
        runtime,
        state.manifest,
        state.diagnostics,
        state.metrics,
        max_samples=s.max_samples,
        max_image_pixels=s.max_image_pixels,
        digest=state.digest,
        max_points=s.max_points,
        decode_threads=cpus,
    )
    _start_admission(state)
    log.info(
        "bundle verified",
        extra={"bundle": str(bundle.path), "digest": state.digest, **state.threads},
    )
    _report_execution(state, str(bundle.path), intra)


def _start_admission(state: ServiceState) -> None:
    """The admission controller and, with ``batch_max`` > 1, the micro-batcher."""
    s = state.settings
    workers = max(s.workers, s.batch_max) if s.batch_max > 1 else s.workers
    admission = AdmissionController(workers, s.queue_size, s.retry_after_s)
    state.admission = admission
    state.metrics.bind_admission(lambda: admission.queue_depth, lambda: admission.in_flight)
    if s.batch_max > 1:
        state.batcher = MicroBatcher(state.planner.run, s.batch_max, s.batch_wait_ms / 1000.0)


def _report_execution(state: ServiceState, bundle: str, intra: int) -> None:
    """Log every fallback and warning of the runtime once; export the execution metrics.

    A group's fallback to CPU fp32 is expected where this machine lacks what the plan needs (a
    provider package, a bf16 CPU), so it is ``info``; a graph its provider cannot run and a
    bundle the CPU runs wrong are warnings."""
    runtime = state.runtime
    for group, resolved in runtime.execution.items():
        if resolved.fallback:
            log.info(
                f"{group} graphs run on {resolved.provider}/{resolved.precision} instead of "
                f"the bundle's plan: {resolved.fallback}"
            )
    for graph, reason in getattr(runtime, "graph_fallbacks", {}).items():
        log.warning(f"graph {graph} runs on the CPU provider: {reason}")
    for warning in getattr(runtime, "warnings", []):
        log.warning(f"bundle {bundle}: {warning}")
    state.metrics.observe_execution(runtime.execution)
    for group in runtime.execution:
        state.metrics.intra_op_threads.labels(group=group).set(intra)


def warm_up(state: ServiceState, on_fatal: OnFatal | None) -> None:
    """Tune, run the runtime's warm-up ``warmup_runs`` times, then mark the service ready."""
    try:
        start_time = time.perf_counter()
        tune_threads(state)
        tune_expert_parallelism(state)
        for _ in range(state.settings.warmup_runs):
            state.runtime.warmup()
        state.ready.set()
        state.metrics.ready.set(1)
        warmup_ms = round((time.perf_counter() - start_time) * 1e3, 1)
        log.info("ready", extra={"warmup_ms": warmup_ms})
    except Exception as exc:
        state.warmup_error = f"warm-up failed: {type(exc).__name__}: {exc}"
        log.exception(state.warmup_error)
        if on_fatal is not None:
            on_fatal(state.warmup_error)


def tune_threads(state: ServiceState) -> None:
    """Without a configured thread count, time 1 thread against the CPU share per run for each
    graph group and keep the faster (small graphs often lose more to thread hand-offs than
    they gain)."""
    share = state.threads["intra_op"]
    if state.settings.threads is not None or share <= 1:
        return
    runtime = state.runtime
    timings = runtime.tune_threads((share, 1))
    state.threads["intra_op"] = runtime.intra_op_threads
    state.threads["tuned_ms"] = {
        group: {str(k): round(v, 2) for k, v in by_count.items()}
        for group, by_count in timings.items()
    }
    for group, threads in runtime.group_threads.items():
        state.metrics.intra_op_threads.labels(group=group).set(threads or 0)
    log.info("threads tuned", extra={"threads": runtime.group_threads, "timings": timings})


def tune_expert_parallelism(state: ServiceState) -> None:
    """Without a configured expert parallelism, on a multi-core machine that one run has to
    itself, time the blocks of a step one at a time against all at once."""
    runtime = state.runtime
    state.threads["expert_parallelism"] = runtime.expert_parallelism
    state.threads["expert_parallelism_proposals"] = runtime.wide_expert_parallelism
    alone = state.threads["runs"] == 1 and state.threads["available_cpus"] > 1
    if state.settings.expert_parallelism is not None or not alone:
        return
    candidates = (1, runtime.blocks_per_step)
    for wide, key in ((False, "expert_parallelism"), (True, "expert_parallelism_proposals")):
        timings = runtime.tune_expert_parallelism(candidates, wide=wide)
        state.threads[key] = runtime.expert_parallelism_of(wide)
        state.threads[f"{key}_ms"] = {str(k): round(v, 2) for k, v in timings.items()}
        log.info("expert parallelism tuned", extra={"proposals": wide, "timings": timings})


def lifespan(
    state: ServiceState,
    runtime_factory: RuntimeFactory | None = None,
    on_fatal: OnFatal | None = None,
    bundle: LoadedBundle | None = None,
) -> Callable[[FastAPI], AbstractAsyncContextManager[None]]:
    """The app's lifespan: start (a ``BundleError`` is fatal), warm up in the background,
    and on shutdown close the admission, the batcher and the planner."""

    @asynccontextmanager
    async def run(app: FastAPI) -> AsyncIterator[None]:
        factory = runtime_factory or default_runtime_factory()
        try:
            await asyncio.to_thread(start, state, factory, bundle)
        except BundleError as exc:  # the manifest, a checksum, or the graphs' I/O and routing
            if on_fatal is not None:
                on_fatal(f"{BAD_BUNDLE}: {exc}")
            raise
        threading.Thread(
            target=warm_up, args=(state, on_fatal), name="artemis-warmup", daemon=True
        ).start()
        try:
            yield
        finally:
            await asyncio.to_thread(state.close)
            log.info("stopped")

    return run
