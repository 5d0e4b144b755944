"""What the routes share: :class:`ServiceState`, on ``app.state.service``.

The lifespan (:mod:`.lifecycle`) fills it in: the bundle and its runtime, the planner, the
admission controller and the micro-batcher; the routes (:mod:`.routes`) read it from the
request's app.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from fastapi import Request

from artemis.core.config import CAMERA_NAMES
from artemis.core.manifest import Manifest
from artemis.service.admission import AdmissionController
from artemis.service.batching import MicroBatcher
from artemis.service.diagnostics import RoutingDiagnostics
from artemis.service.errors import ClientGone
from artemis.service.metrics import ServiceMetrics
from artemis.service.parsing import (
    BinaryPlanRequest,
    parse_binary_plan_request,
    parse_plan_request,
)
from artemis.service.pipeline import Planner, Runtime
from artemis.service.schemas import PlanRequest, PlanResponse
from artemis.service.settings import ServiceSettings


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

        def parse() -> PlanRequest | BinaryPlanRequest:
            if binary:
                return parse_binary_plan_request(body, binary_header_length)
            return parse_plan_request(body)

        return (
            self.respond_blocking(parse, request_id, admitted_at, gone).model_dump_json().encode()
        )

    def respond_blocking(
        self,
        parse: Callable[[], PlanRequest | BinaryPlanRequest],
        request_id: str,
        admitted_at: float,
        gone: threading.Event,
    ) -> PlanResponse:
        """One request's plan on an admission worker thread, whatever route and encoding it
        came by: ``parse`` (the route's parsing and validation), decode, plan (micro-batched
        where enabled). Dropped (``ClientGone``) if its client has left meanwhile."""
        if gone.is_set():
            raise ClientGone("queued")
        request = parse()
        item = self.planner.prepare(request, request_id, admitted_at)
        if gone.is_set():
            raise ClientGone("prepared")
        if self.batcher is None:
            return self.planner.run([item])[0]
        return self.batcher.submit(item).result()

    @property
    def cameras(self) -> tuple[str, ...]:
        """The bundle's camera names (the default ones before the bundle is loaded)."""
        if self.planner is None:
            return CAMERA_NAMES
        return tuple(self.planner.feature_config.camera.cameras)

    def close(self) -> None:
        if self.admission is not None:
            self.admission.close(wait=True)
        if self.batcher is not None:
            self.batcher.close(self.settings.shutdown_grace_s)
        if self.planner is not None:
            self.planner.close()


def state_of(request: Request) -> ServiceState:
    """The state of the app serving ``request``."""
    return request.app.state.service
