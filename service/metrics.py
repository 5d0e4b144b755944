"""Prometheus metrics of one service instance (own registry, so app instances never clash).

Names follow common serving systems (Triton, TorchServe, BentoML): request counts by route and
status, latency histograms per request and per pipeline stage, queue depth and in-flight
gauges, refused requests, micro-batch sizes and expert activations.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np
from prometheus_client import (
    CONTENT_TYPE_LATEST,
    CollectorRegistry,
    Counter,
    Gauge,
    Histogram,
    generate_latest,
)

LATENCY_BUCKETS_S = (0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0, 30.0)
BATCH_BUCKETS = (1, 2, 4, 8, 16, 32)
PREFIX = "artemis"


class ServiceMetrics:
    """The service's collectors; ``render()`` gives the exposition text."""

    content_type = CONTENT_TYPE_LATEST

    def __init__(self) -> None:
        self.registry = CollectorRegistry(auto_describe=True)
        r = self.registry
        self.requests = Counter(
            f"{PREFIX}_http_requests",
            "HTTP requests by route and status",
            ["route", "method", "status"],
            registry=r,
        )
        self.latency = Histogram(
            f"{PREFIX}_http_request_duration_seconds",
            "HTTP request latency by route",
            ["route"],
            buckets=LATENCY_BUCKETS_S,
            registry=r,
        )
        self.stage = Histogram(
            f"{PREFIX}_stage_duration_seconds",
            "Planner pipeline stage latency",
            ["stage"],
            buckets=LATENCY_BUCKETS_S,
            registry=r,
        )
        self.queue_depth = Gauge(
            f"{PREFIX}_queue_depth", "Admitted requests waiting for a worker", registry=r
        )
        self.in_flight = Gauge(
            f"{PREFIX}_in_flight", "Requests whose planning runs now", registry=r
        )
        self.rejected = Counter(
            f"{PREFIX}_rejected", "Requests refused by admission", ["reason"], registry=r
        )
        self.abandoned = Counter(
            f"{PREFIX}_abandoned",
            "Requests dropped unplanned because the client disconnected, by stage",
            ["stage"],
            registry=r,
        )
        self.batch_size = Histogram(
            f"{PREFIX}_batch_size", "Samples per runtime call", buckets=BATCH_BUCKETS, registry=r
        )
        self.expert_activations = Counter(
            f"{PREFIX}_expert_activations",
            "Times a private expert was in the top-k, by decoding step",
            ["expert", "step"],
            registry=r,
        )
        self.ready = Gauge(f"{PREFIX}_ready", "1 once warm-up has finished", registry=r)
        self.execution = Gauge(
            f"{PREFIX}_execution_info",
            "1 for the execution provider and precision each graph group runs on",
            ["group", "provider", "precision"],
            registry=r,
        )
        self.intra_op_threads = Gauge(
            f"{PREFIX}_intra_op_threads",
            "onnxruntime intra-op threads per run, by graph group",
            ["group"],
            registry=r,
        )
        self.expert_rows = Counter(
            f"{PREFIX}_expert_rows",
            "Decoder rows each expert ran on (sparse dispatch: only the experts a row needs)",
            ["expert"],
            registry=r,
        )

    def bind_admission(
        self, queue_depth: Callable[[], float], in_flight: Callable[[], float]
    ) -> None:
        """Read the gauges from the admission controller at scrape time."""
        self.queue_depth.set_function(queue_depth)
        self.in_flight.set_function(in_flight)

    def observe_execution(self, execution: Mapping[str, Any]) -> None:
        """One series per graph group: what it really runs on (after any fallback)."""
        for group, resolved in execution.items():
            self.execution.labels(
                group=group, provider=resolved.provider, precision=resolved.precision
            ).set(1)

    def observe_expert_rows(self, rows: Mapping[str, int]) -> None:
        for expert, count in rows.items():
            if count:
                self.expert_rows.labels(expert=expert).inc(count)

    def observe_request(self, route: str, method: str, status: int, seconds: float) -> None:
        self.requests.labels(route=route, method=method, status=str(status)).inc()
        self.latency.labels(route=route).observe(seconds)

    def observe_stages(self, timings_ms: Mapping[str, float]) -> None:
        for stage, ms in timings_ms.items():
            self.stage.labels(stage=stage).observe(ms / 1000.0)

    def observe_routing(self, topk: np.ndarray, expert_names: Sequence[str]) -> None:
        """Count activations from top-k indices [B, T, k]."""
        counts = np.zeros((topk.shape[1], len(expert_names)), dtype=np.int64)
        for step in range(topk.shape[1]):
            counts[step] = np.bincount(topk[:, step].ravel(), minlength=len(expert_names))
        for step, row in enumerate(counts):
            for index, count in enumerate(row):
                if count:
                    self.expert_activations.labels(expert=expert_names[index], step=str(step)).inc(
                        int(count)
                    )

    def render(self) -> bytes:
        return generate_latest(self.registry)
