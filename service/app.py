"""The FastAPI application: factory, lifespan (verify → runtime → warm-up → ready), routes.

Start-up verifies the bundle's manifest and checksums and creates the onnxruntime sessions
with thread counts from the CPUs really available; a bad bundle fails start-up. Warm-up then
runs in a background thread so ``/healthz`` answers at once while ``/readyz`` and ``/plan``
say 503 until it is done.
"""

from __future__ import annotations

import asyncio
import logging
import threading
import time
from collections.abc import AsyncIterator, Callable
from contextlib import asynccontextmanager
from dataclasses import dataclass, field
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, Response
from starlette.exceptions import HTTPException as StarletteHTTPException

from artemis.core.config import DRIVING_COMMANDS
from artemis.core.manifest import Manifest
from artemis.service.admission import AdmissionController
from artemis.service.batching import MicroBatcher
from artemis.service.cpu import available_cpus, intra_op_threads
from artemis.service.diagnostics import RoutingDiagnostics
from artemis.service.errors import ApiError, code_for_status, error_body
from artemis.service.logging import LOGGER_NAME
from artemis.service.metrics import ServiceMetrics
from artemis.service.middleware import (
    ApiKeyMiddleware,
    BodyLimitMiddleware,
    RequestContextMiddleware,
    request_id_of,
)
from artemis.service.pipeline import Planner, Runtime
from artemis.service.schemas import ErrorResponse, HealthResponse, PlanRequest, PlanResponse
from artemis.service.settings import ServiceSettings

log = logging.getLogger(LOGGER_NAME)
PROTECTED_PATHS = ("/plan", "/experts")
ERROR_RESPONSES: dict[int | str, dict[str, Any]] = {
    code: {"model": ErrorResponse} for code in (400, 401, 413, 415, 422, 429, 500, 503)
}
RuntimeFactory = Callable[..., Runtime]


def default_runtime_factory() -> RuntimeFactory:
    from artemis.service.runtime import PlannerRuntime

    return PlannerRuntime


@dataclass
class ServiceState:
    """Everything the routes share; filled in by the lifespan."""

    settings: ServiceSettings
    metrics: ServiceMetrics = field(default_factory=ServiceMetrics)
    manifest: Manifest | None = None
    runtime: Runtime | None = None
    planner: Planner | None = None
    diagnostics: RoutingDiagnostics | None = None
    admission: AdmissionController | None = None
    batcher: MicroBatcher | None = None
    threads: dict[str, int] = field(default_factory=dict)
    digest: str = ""
    ready: threading.Event = field(default_factory=threading.Event)
    warmup_error: str | None = None
    started_at: float = field(default_factory=time.time)

    def start(self, runtime_factory: RuntimeFactory) -> None:
        """Create the runtime, which verifies the bundle once (``BundleError`` on a bad one);
        the manifest and digest are the runtime's."""
        s = self.settings
        bundle = s.bundle_dir
        cpus = available_cpus()
        concurrent_runs = 1 if s.batch_max > 1 else s.workers
        intra = intra_op_threads(cpus, concurrent_runs, s.threads)
        self.threads = {"available_cpus": cpus, "intra_op": intra, "runs": concurrent_runs}
        self.runtime = runtime_factory(
            bundle,
            intra_op_threads=intra,
            inter_op_threads=1,
            provider=s.provider,
            precision=s.precision,
        )
        self.manifest = self.runtime.manifest
        self.digest = self.runtime.digest
        experts = self.manifest.experts
        self.diagnostics = RoutingDiagnostics(
            experts.names, self.manifest.trajectory.num_poses, DRIVING_COMMANDS
        )
        self.planner = Planner(
            self.runtime,
            self.manifest,
            self.diagnostics,
            self.metrics,
            max_samples=s.max_samples,
            max_image_pixels=s.max_image_pixels,
            digest=self.digest,
            max_points=s.max_points,
            decode_threads=cpus,
        )
        workers = max(s.workers, s.batch_max) if s.batch_max > 1 else s.workers
        self.admission = AdmissionController(workers, s.queue_size, s.retry_after_s)
        self.metrics.bind_admission(
            lambda: self.admission.queue_depth, lambda: self.admission.in_flight
        )
        if s.batch_max > 1:
            self.batcher = MicroBatcher(self.planner.run, s.batch_max, s.batch_wait_ms / 1000.0)
        log.info(
            "bundle verified",
            extra={"bundle": str(bundle), "digest": self.digest, **self.threads},
        )
        for group, resolved in self.runtime.execution.items():
            if resolved.fallback:
                log.warning(
                    f"{group} graphs run on {resolved.provider}/{resolved.precision} instead of "
                    f"the bundle's plan: {resolved.fallback}"
                )
        for graph, reason in getattr(self.runtime, "graph_fallbacks", {}).items():
            log.warning(f"graph {graph} runs on the CPU provider: {reason}")
        self.metrics.observe_execution(self.runtime.execution)
        for group in self.runtime.execution:
            self.metrics.intra_op_threads.labels(group=group).set(intra)

    def warm_up(self, on_fatal: Callable[[str], None] | None) -> None:
        """Run the runtime's warm-up ``warmup_runs`` times, then mark the service ready."""
        try:
            start = time.perf_counter()
            self.tune_threads()
            for _ in range(self.settings.warmup_runs):
                self.runtime.warmup()
            self.ready.set()
            self.metrics.ready.set(1)
            log.info("ready", extra={"warmup_ms": round((time.perf_counter() - start) * 1e3, 1)})
        except Exception as exc:
            self.warmup_error = f"warm-up failed: {type(exc).__name__}: {exc}"
            log.exception(self.warmup_error)
            if on_fatal is not None:
                on_fatal(self.warmup_error)

    def tune_threads(self) -> None:
        """Without a configured thread count, time 1 thread against the CPU share per run for
        each graph group and keep the faster (small graphs often lose more to thread
        hand-offs than they gain)."""
        share = self.threads["intra_op"]
        if self.settings.threads is not None or share <= 1:
            return
        timings = self.runtime.tune_threads((share, 1))
        self.threads["intra_op"] = self.runtime.intra_op_threads
        self.threads["tuned_ms"] = {
            group: {str(k): round(v, 2) for k, v in by_count.items()}
            for group, by_count in timings.items()
        }
        for group, threads in self.runtime.group_threads.items():
            self.metrics.intra_op_threads.labels(group=group).set(threads or 0)
        log.info("threads tuned", extra={"threads": self.runtime.group_threads, "timings": timings})

    def plan_blocking(self, body: PlanRequest, request_id: str, admitted_at: float) -> PlanResponse:
        """The work of one ``/plan`` request, on an admission worker thread."""
        if self.batcher is None:
            return self.planner.plan(body, request_id, admitted_at)
        item = self.planner.prepare(body, request_id, admitted_at)
        return self.batcher.submit(item).result()

    def close(self) -> None:
        if self.admission is not None:
            self.admission.close(wait=True)
        if self.batcher is not None:
            self.batcher.close(self.settings.shutdown_grace_s)
        if self.planner is not None:
            self.planner.close()


def _envelope(request: Request, status: int, code: str, message: str, headers=None) -> JSONResponse:
    body = error_body(code, message, request_id_of(request.scope))
    return JSONResponse(body, status_code=status, headers=headers)


def _validation_message(exc: RequestValidationError, content_type: str) -> tuple[int, str, str]:
    errors = exc.errors()
    if (
        content_type
        and "json" not in content_type.lower()
        and any(tuple(e.get("loc", ())) == ("body",) for e in errors)
    ):
        return (
            415,
            "unsupported_media_type",
            f"body: Content-Type {content_type!r}; send application/json",
        )
    if any(e.get("type") == "json_invalid" for e in errors):
        detail = errors[0].get("ctx", {}).get("error", "JSON decode error")
        return 400, "invalid_json", f"body: invalid JSON ({detail})"
    parts = []
    for e in errors[:10]:
        loc = [str(p) for p in e.get("loc", ()) if p != "body"]
        parts.append(f"{'.'.join(loc) or 'body'}: {e.get('msg', 'invalid')}")
    return 422, "validation_error", "; ".join(parts)


def _install_handlers(app: FastAPI) -> None:
    @app.exception_handler(StarletteHTTPException)
    async def http_error(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        if isinstance(exc, ApiError):
            return _envelope(request, exc.status_code, exc.code, exc.message, exc.headers)
        return _envelope(
            request, exc.status_code, code_for_status(exc.status_code), str(exc.detail), exc.headers
        )

    @app.exception_handler(RequestValidationError)
    async def invalid_request(request: Request, exc: RequestValidationError) -> JSONResponse:
        content_type = request.headers.get("content-type", "")
        status, code, message = _validation_message(exc, content_type)
        return _envelope(request, status, code, message)

    @app.exception_handler(Exception)
    async def internal(request: Request, exc: Exception) -> JSONResponse:
        log.exception("unhandled error", extra={"request_id": request_id_of(request.scope)})
        return _envelope(request, 500, "internal", f"internal error: {type(exc).__name__}")


def _public_manifest(manifest: Manifest, digest: str) -> dict[str, Any]:
    """The manifest without local paths: the checkpoint is reduced to its file name."""
    data = manifest.model_dump(mode="json", by_alias=True)
    checkpoint = data.get("provenance", {}).get("checkpoint")
    if checkpoint:
        data["provenance"]["checkpoint"] = checkpoint.replace("\\", "/").rsplit("/", 1)[-1]
    data["digest"] = digest
    return data


def create_app(
    settings: ServiceSettings,
    runtime_factory: RuntimeFactory | None = None,
    on_fatal: Callable[[str], None] | None = None,
) -> FastAPI:
    """Build the app; nothing is loaded until the lifespan starts."""
    state = ServiceState(settings)

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        await asyncio.to_thread(state.start, runtime_factory or default_runtime_factory())
        threading.Thread(
            target=state.warm_up, args=(on_fatal,), name="artemis-warmup", daemon=True
        ).start()
        try:
            yield
        finally:
            await asyncio.to_thread(state.close)
            log.info("stopped")

    app = FastAPI(
        title="ARTEMIS planner",
        version="1",
        description="Autoregressive MoE end-to-end driving planner on onnxruntime (CPU).",
        lifespan=lifespan,
        strict_content_type=False,
    )
    app.state.service = state
    _install_handlers(app)

    def not_ready(request: Request) -> JSONResponse:
        message = state.warmup_error or "warming up"
        headers = {"Retry-After": str(settings.retry_after_s)}
        return _envelope(request, 503, "not_ready", message, headers)

    @app.get("/healthz", response_model=HealthResponse, tags=["health"])
    async def healthz() -> HealthResponse:
        """Liveness: the process answers."""
        return HealthResponse(status="ok")

    @app.get(
        "/readyz",
        response_model=HealthResponse,
        responses={503: {"model": ErrorResponse}},
        tags=["health"],
    )
    async def readyz(request: Request) -> Any:
        """Readiness: the bundle is loaded and warmed up."""
        if not state.ready.is_set():
            return not_ready(request)
        return HealthResponse(status="ready")

    @app.post("/plan", response_model=PlanResponse, responses=ERROR_RESPONSES, tags=["planner"])
    async def plan(body: PlanRequest, request: Request) -> Any:
        """Plan 8 waypoints from three front cameras, the LiDAR sweep and the ego state."""
        if not state.ready.is_set():
            return not_ready(request)
        request_id = request_id_of(request.scope) or ""
        try:
            future = state.admission.submit(
                state.plan_blocking, body, request_id, time.perf_counter()
            )
        except ApiError as exc:
            state.metrics.rejected.labels(reason=exc.code).inc()
            raise
        try:
            return await asyncio.wrap_future(future)
        except ApiError:
            raise
        except Exception as exc:
            # The details stay in the log (found by the request id); the client gets no internals.
            log.exception("planning failed", extra={"request_id": request_id})
            raise ApiError(
                500,
                "runtime_error",
                f"planning failed (internal error); see the server log for request {request_id}",
            ) from exc

    @app.get("/experts", tags=["planner"], responses={503: {"model": ErrorResponse}})
    async def experts(request: Request) -> Any:
        """The expert layout and routing statistics since start."""
        if state.manifest is None or state.diagnostics is None:
            return not_ready(request)
        layout = state.manifest.experts.model_dump(mode="json")
        return {
            "layout": layout,
            "since": state.started_at,
            "routing": state.diagnostics.snapshot(),
        }

    @app.get("/model", tags=["planner"])
    async def model(request: Request) -> Any:
        """The manifest's public parts and the serving configuration."""
        if state.manifest is None:
            return not_ready(request)
        serving = {**state.threads, **state.runtime.serving_info()}
        return {**_public_manifest(state.manifest, state.digest), "serving": serving}

    @app.get("/metrics", tags=["health"])
    async def metrics() -> Response:
        """Prometheus exposition."""
        return Response(state.metrics.render(), media_type=state.metrics.content_type)

    app.add_middleware(ApiKeyMiddleware, api_key=settings.api_key, protected=PROTECTED_PATHS)
    app.add_middleware(BodyLimitMiddleware, max_body_bytes=settings.max_body_bytes)
    app.add_middleware(RequestContextMiddleware, metrics=state.metrics)
    return app
