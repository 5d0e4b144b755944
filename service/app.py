"""The FastAPI application: factory, lifespan (verify → runtime → warm-up → ready), routes.

Start-up verifies the bundle's manifest and checksums and creates the onnxruntime sessions
with thread counts from the CPUs really available; a bad bundle fails start-up. Warm-up then
runs in a background thread so ``/healthz`` answers at once while ``/readyz`` and ``/plan``
say 503 until it is done.

``POST /plan`` takes a JSON body or the binary one (``service/parsing.py``) and decides in
this order, the cheap checks first: ready, Content-Type (415),
admission (503, from the headers alone), the body within ``read_timeout_s`` (408, 413); then,
on an admission worker thread and never on the event loop: JSON (400), the strict schema
(422), decoding (422), planning and the JSON answer. A client that disconnects while its
request waits is not planned.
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
from fastapi.responses import JSONResponse, PlainTextResponse, Response
from starlette.exceptions import HTTPException as StarletteHTTPException

from artemis.core.config import DRIVING_COMMANDS, CameraConfig
from artemis.core.manifest import BundleError, Manifest
from artemis.service.admission import AdmissionController
from artemis.service.batching import MicroBatcher
from artemis.service.cpu import available_cpus, intra_op_threads
from artemis.service.diagnostics import RoutingDiagnostics
from artemis.service.errors import (
    BAD_BUNDLE,
    ApiError,
    ClientGone,
    code_for_status,
    error_body,
)
from artemis.service.logging import LOGGER_NAME
from artemis.service.metrics import ServiceMetrics
from artemis.service.middleware import (
    CLIENT_CLOSED_STATUS,
    ApiKeyMiddleware,
    BodyLimitMiddleware,
    RequestContextMiddleware,
    request_id_of,
)
from artemis.service.openapi import build_openapi
from artemis.service.parsing import (
    BINARY_MEDIA_TYPE,
    HEADER_LENGTH,
    is_binary_media_type,
    is_json_media_type,
    parse_binary_plan_request,
    parse_plan_request,
    validation_message,
)
from artemis.service.pipeline import Planner, Runtime
from artemis.service.request_body import DisconnectWatch, read_body
from artemis.service.schemas import ErrorResponse, HealthResponse, PlanResponse
from artemis.service.settings import ServiceSettings

log = logging.getLogger(LOGGER_NAME)
PROTECTED_PATHS = ("/plan", "/experts")
ERROR_DESCRIPTIONS: dict[int, str] = {
    400: "malformed JSON (invalid_json, duplicate keys), a binary body framed otherwise than "
    "its header says (invalid_binary_body) or HTTP framing (bad_request)",
    401: "missing or wrong bearer token (only with ARTEMIS_API_KEY)",
    408: "the body did not arrive within the read timeout (read_timeout)",
    413: "the body exceeds the size limit (body_too_large)",
    415: "Content-Type is neither JSON nor application/octet-stream (unsupported_media_type)",
    422: "the body breaks the schema or its content is unusable (the message names the field)",
    500: "this request failed inside the service (runtime_error, internal)",
    503: "overloaded, shutting_down or not_ready; with Retry-After",
}


def error_responses(*statuses: int) -> dict[int | str, dict[str, Any]]:
    """OpenAPI ``responses`` for the error statuses a route really answers."""
    return {
        status: {"model": ErrorResponse, "description": ERROR_DESCRIPTIONS[status]}
        for status in statuses
    }


PLAN_ERRORS = error_responses(400, 401, 408, 413, 415, 422, 500, 503)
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
            expert_parallelism=s.expert_parallelism or 1,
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
        for warning in getattr(self.runtime, "warnings", []):
            log.warning(f"bundle {bundle}: {warning}")
        self.metrics.observe_execution(self.runtime.execution)
        for group in self.runtime.execution:
            self.metrics.intra_op_threads.labels(group=group).set(intra)

    def warm_up(self, on_fatal: Callable[[str], None] | None) -> None:
        """Run the runtime's warm-up ``warmup_runs`` times, then mark the service ready."""
        try:
            start = time.perf_counter()
            self.tune_threads()
            self.tune_expert_parallelism()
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

    def tune_expert_parallelism(self) -> None:
        """Without a configured expert parallelism, on a multi-core machine that one run has
        to itself, time the blocks of a step one at a time against all at once."""
        self.threads["expert_parallelism"] = self.runtime.expert_parallelism
        self.threads["expert_parallelism_proposals"] = self.runtime.wide_expert_parallelism
        alone = self.threads["runs"] == 1 and self.threads["available_cpus"] > 1
        if self.settings.expert_parallelism is not None or not alone:
            return
        candidates = (1, self.runtime.blocks_per_step)
        for wide, key in ((False, "expert_parallelism"), (True, "expert_parallelism_proposals")):
            timings = self.runtime.tune_expert_parallelism(candidates, wide=wide)
            self.threads[key] = self.runtime.expert_parallelism_of(wide)
            self.threads[f"{key}_ms"] = {str(k): round(v, 2) for k, v in timings.items()}
            log.info("expert parallelism tuned", extra={"proposals": wide, "timings": timings})

    def plan_blocking(
        self,
        body: bytes,
        request_id: str,
        admitted_at: float,
        gone: threading.Event,
        binary_header_length: str | None = None,
        binary: bool = False,
    ) -> bytes:
        """The work of one ``/plan`` request, on an admission worker thread: parse, validate,
        decode, plan, serialise. Dropped (``ClientGone``) if its client has left meanwhile.
        ``binary``: the body is the binary encoding, its JSON header
        ``binary_header_length`` bytes long (the request's header, unchecked yet)."""
        if gone.is_set():
            raise ClientGone("queued")
        if binary:
            request = parse_binary_plan_request(body, binary_header_length)
        else:
            request = parse_plan_request(body)
        item = self.planner.prepare(request, request_id, admitted_at)
        if gone.is_set():
            raise ClientGone("prepared")
        if self.batcher is None:
            response = self.planner.run([item])[0]
        else:
            response = self.batcher.submit(item).result()
        return response.model_dump_json().encode()

    @property
    def cameras(self) -> tuple[str, ...]:
        """The bundle's camera names (the default ones before the bundle is loaded)."""
        if self.planner is None:
            return CameraConfig().cameras
        return tuple(self.planner.feature_config.camera.cameras)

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
        return _envelope(request, 422, "validation_error", validation_message(exc.errors()))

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
        try:
            await asyncio.to_thread(state.start, runtime_factory or default_runtime_factory())
        except BundleError as exc:  # what only the runtime checks (graph I/O, routing)
            if on_fatal is not None:
                on_fatal(f"{BAD_BUNDLE}: {exc}")
            raise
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
        responses=error_responses(500, 503),
        tags=["health"],
    )
    async def readyz(request: Request) -> Any:
        """Readiness: the bundle is loaded and warmed up."""
        if not state.ready.is_set():
            return not_ready(request)
        return HealthResponse(status="ready")

    @app.post("/plan", response_model=PlanResponse, responses=PLAN_ERRORS, tags=["planner"])
    async def plan(request: Request) -> Response:
        """Plan 8 waypoints from three front cameras, the LiDAR sweep and the ego state."""
        if not state.ready.is_set():
            return not_ready(request)
        content_type = request.headers.get("content-type")
        binary = is_binary_media_type(content_type)
        if not binary and not is_json_media_type(content_type):
            raise ApiError(
                415,
                "unsupported_media_type",
                f"body: Content-Type {content_type!r}; send application/json, or "
                f"{BINARY_MEDIA_TYPE} with the {HEADER_LENGTH} header (binary body)",
            )
        request_id = request_id_of(request.scope) or ""
        admitted_at = time.perf_counter()
        try:
            slot = state.admission.reserve()
        except ApiError as exc:
            state.metrics.rejected.labels(reason=exc.code).inc()
            raise
        with slot:
            try:
                body = await read_body(request.receive, settings.read_timeout_s)
            except ClientGone:
                state.metrics.abandoned.labels(stage="body").inc()
                return Response(status_code=CLIENT_CLOSED_STATUS)
            watch = DisconnectWatch(request.receive)
            try:
                future = slot.start(
                    state.plan_blocking,
                    body,
                    request_id,
                    admitted_at,
                    watch.gone,
                    request.headers.get(HEADER_LENGTH),
                    binary,
                )
                content = await asyncio.wrap_future(future)
            except ApiError:
                raise
            except ClientGone as gone:
                state.metrics.abandoned.labels(stage=str(gone)).inc()
                return Response(status_code=CLIENT_CLOSED_STATUS)
            except Exception as exc:
                # The details stay in the log (found by the request id); the client gets none.
                log.exception("planning failed", extra={"request_id": request_id})
                raise ApiError(
                    500,
                    "runtime_error",
                    f"planning failed (internal error); see the server log for request {request_id}",
                ) from exc
            finally:
                watch.stop()
        return Response(content, media_type="application/json")

    @app.get("/experts", tags=["planner"], responses=error_responses(401, 500, 503))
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

    @app.get("/model", tags=["planner"], responses=error_responses(500, 503))
    async def model(request: Request) -> Any:
        """The manifest's public parts and the serving configuration."""
        if state.manifest is None:
            return not_ready(request)
        serving = {**state.threads, **state.runtime.serving_info()}
        return {**_public_manifest(state.manifest, state.digest), "serving": serving}

    @app.get("/metrics", tags=["health"], response_class=PlainTextResponse)
    async def metrics() -> Response:
        """Prometheus exposition."""
        return Response(state.metrics.render(), media_type=state.metrics.content_type)

    def openapi() -> dict[str, Any]:
        if app.openapi_schema is None or state.planner is None:
            protected = PROTECTED_PATHS if settings.api_key else ()
            document = build_openapi(app, state.cameras, settings.max_samples, protected)
            if state.planner is None:  # before start-up: the default cameras, not cached
                return document
            app.openapi_schema = document
        return app.openapi_schema

    app.openapi = openapi
    app.add_middleware(ApiKeyMiddleware, api_key=settings.api_key, protected=PROTECTED_PATHS)
    app.add_middleware(BodyLimitMiddleware, max_body_bytes=settings.max_body_bytes)
    app.add_middleware(
        RequestContextMiddleware, metrics=state.metrics, retry_after_s=settings.retry_after_s
    )
    return app
