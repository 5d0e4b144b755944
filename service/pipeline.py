"""One planning request end to end: decode → features → ``runtime.plan`` → response.

``Planner.prepare`` does the per-request CPU work (decoding, features: the LiDAR's beside the
cameras', on the decode pool); ``Planner.run`` stacks
prepared requests into one batch for a single runtime call (perception once, the batched
decoder steps, refinement) and splits the result back, feeding diagnostics and metrics.
"""

from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor
from typing import Any, Protocol

import numpy as np

from artemis.core.config import FeatureConfig
from artemis.core.manifest import Manifest
from artemis.service.decode import decode_cameras, decode_lidar, invalid
from artemis.service.diagnostics import RoutingDiagnostics
from artemis.service.metrics import ServiceMetrics
from artemis.service.parsing import BinaryPlanRequest
from artemis.service.perception import perception_out
from artemis.service.prepared import Prepared
from artemis.service.request_features import camera_features, lidar_features, status_features
from artemis.service.schemas import (
    ModelInfo,
    PlanRequest,
    PlanResponse,
    Pose,
    Proposal,
    RoutingStep,
)


class Runtime(Protocol):
    """What the service needs of ``artemis.service.runtime.PlannerRuntime``; ``plan`` takes
    the :class:`~artemis.core.plan.PlanOptions` as keywords."""

    manifest: Manifest
    digest: str
    feature_config: FeatureConfig

    execution: dict[str, Any]
    intra_op_threads: int | None

    def warmup(self) -> Any: ...

    def serving_info(self) -> dict[str, Any]: ...

    def tune_threads(self, candidates: Any) -> dict[str, dict[int, float]]: ...

    expert_parallelism: int
    wide_expert_parallelism: int
    blocks_per_step: int

    def expert_parallelism_of(self, wide: bool) -> int: ...

    def tune_expert_parallelism(self, candidates: Any, wide: bool = False) -> dict[int, float]: ...

    def plan(
        self,
        camera: np.ndarray,
        lidar: np.ndarray,
        status: np.ndarray,
        *,
        proposals: bool = False,
        samples: int = 0,
        seed: int | None = None,
    ) -> Any: ...


def _ms(start: float) -> float:
    return (time.perf_counter() - start) * 1000.0


class Planner:
    """Turns validated requests into responses with one runtime."""

    def __init__(
        self,
        runtime: Runtime,
        manifest: Manifest,
        diagnostics: RoutingDiagnostics,
        metrics: ServiceMetrics,
        max_samples: int,
        max_image_pixels: int,
        digest: str,
        max_points: int | None = None,
        decode_threads: int = 1,
    ) -> None:
        self.runtime = runtime
        self.manifest = manifest
        self.feature_config = runtime.feature_config
        self.diagnostics = diagnostics
        self.metrics = metrics
        self.max_samples = max_samples
        self.max_image_pixels = max_image_pixels
        bundle_limit = self.feature_config.lidar.max_points
        self.max_points = bundle_limit if max_points is None else min(max_points, bundle_limit)
        self.model_info = ModelInfo(name=manifest.name, version=manifest.version, digest=digest)
        # Camera decoding in parallel: one thread per camera, bounded by the CPUs.
        self.decode_pool = ThreadPoolExecutor(
            max_workers=max(1, min(len(self.feature_config.camera.cameras), decode_threads)),
            thread_name_prefix="artemis-decode",
        )
        self.interval_s = manifest.trajectory.interval_s

    def close(self) -> None:
        self.decode_pool.shutdown(wait=True)

    def prepare(
        self,
        request: PlanRequest | BinaryPlanRequest,
        request_id: str,
        admitted_at: float | None = None,
    ) -> Prepared:
        """Decode the payload (base64 fields of a JSON body, or the raw parts of a binary
        one) and build features (raises 422 ``ApiError`` naming the field).

        ``admitted_at`` (``time.perf_counter``) is when the request entered the admission
        queue; the waiting time until here counts as ``queue`` in the timings.
        """
        options = request.options
        if options.samples > self.max_samples:
            raise invalid(
                "too_many_samples",
                "options.samples",
                f"{options.samples} exceeds the limit of {self.max_samples}",
            )
        start = time.perf_counter()
        admitted_at = start if admitted_at is None else admitted_at
        ego = request.ego
        status = status_features(ego.velocity, ego.acceleration, ego.driving_command)
        # The LiDAR (bytes → points → BEV histogram) runs beside the camera decoding; a camera
        # error is reported first, as the cameras come first in the contract.
        lidar_job = self.decode_pool.submit(self._lidar, request)
        try:
            camera_config = self.feature_config.camera
            images = decode_cameras(
                request.cameras,
                camera_config.cameras,
                self.max_image_pixels,
                camera_config,
                self.decode_pool,
            )
        except BaseException:
            lidar_job.cancel()
            raise
        lidar = lidar_job.result()
        decoded = time.perf_counter()
        camera = camera_features(images, self.feature_config)
        return Prepared(
            request_id=request_id,
            camera=camera,
            lidar=lidar,
            status=status,
            command=ego.driving_command,
            proposals=options.proposals,
            samples=options.samples,
            seed=options.seed,
            admitted_at=admitted_at,
            ready_at=time.perf_counter(),
            timings_ms={
                "queue": (start - admitted_at) * 1000.0,
                "decode": (decoded - start) * 1000.0,
                "features": _ms(decoded),
            },
            perception=options.perception,
        )

    def _lidar(self, request: PlanRequest | BinaryPlanRequest) -> np.ndarray:
        field = "lidar" if isinstance(request, BinaryPlanRequest) else "lidar.points"
        lidar = request.lidar
        points = decode_lidar(lidar.points, lidar.num_fields, self.max_points, field)
        return lidar_features(points, self.feature_config, field)

    def run(self, batch: list[Prepared]) -> list[PlanResponse]:
        """One runtime call for the whole batch (all with the same ``batch_key``)."""
        if not batch:
            return []
        first = batch[0]
        if len(batch) > 1 and any(
            p.batch_key != first.batch_key or p.batch_key is None for p in batch
        ):
            raise ValueError("a batch must share proposals and have no sampling")
        started = time.perf_counter()
        result = self.runtime.plan(
            np.stack([p.camera for p in batch]),
            np.stack([p.lidar for p in batch]),
            np.stack([p.status for p in batch]),
            **first.options.as_kwargs(),
        )
        runtime_ms = _ms(started)
        weights = np.asarray(result.router_weights)
        topk = np.asarray(result.topk_indices)
        self.diagnostics.record(weights, topk, [p.command for p in batch])
        self.metrics.observe_routing(topk, self.manifest.experts.names)
        self.metrics.batch_size.observe(len(batch))
        self.metrics.observe_expert_rows(getattr(result, "expert_rows", {}))
        stage_ms = {k: float(v) for k, v in result.timings_ms.items() if k != "total"}
        responses = []
        for i, item in enumerate(batch):
            timings = {
                **item.timings_ms,
                "batch_wait": max(0.0, (started - item.ready_at) * 1000.0),
                **stage_ms,
                "runtime": runtime_ms,
                "total": _ms(item.admitted_at),
            }
            self.metrics.observe_stages(timings)
            responses.append(self._response(item, result, i, weights[i], topk[i], timings))
        return responses

    def plan(
        self,
        request: PlanRequest | BinaryPlanRequest,
        request_id: str,
        admitted_at: float | None = None,
    ) -> PlanResponse:
        """Prepare and run one request on its own."""
        return self.run([self.prepare(request, request_id, admitted_at)])[0]

    def _poses(self, trajectory: np.ndarray) -> list[Pose]:
        return [
            Pose(t=(j + 1) * self.interval_s, x=float(p[0]), y=float(p[1]), heading=float(p[2]))
            for j, p in enumerate(np.asarray(trajectory, dtype=np.float64))
        ]

    def _response(
        self,
        item: Prepared,
        result: Any,
        i: int,
        weights: np.ndarray,
        topk: np.ndarray,
        timings: dict[str, float],
    ) -> PlanResponse:
        names = self.manifest.experts.names
        routing = [
            RoutingStep(
                step=s,
                t=(s + 1) * self.interval_s,
                weights=[float(w) for w in weights[s]],
                top_k=[int(k) for k in topk[s]],
                experts=[names[int(k)] for k in topk[s]],
            )
            for s in range(weights.shape[0])
        ]
        proposals = None
        if item.proposals and result.proposals is not None:
            proposals = [
                Proposal(expert=names[e], index=e, trajectory=self._poses(traj))
                for e, traj in enumerate(result.proposals[i])
            ]
        samples = None
        if item.samples and result.samples is not None:
            samples = [self._poses(traj) for traj in result.samples[i]]
        perception = None
        if item.perception:
            perception = perception_out(result.perception, i, self.feature_config.target)
        return PlanResponse(
            request_id=item.request_id,
            trajectory=self._poses(result.trajectory[i]),
            initial_trajectory=self._poses(result.initial_trajectory[i]),
            uncertainty=self._poses(result.sigma[i]),
            routing=routing,
            proposals=proposals,
            samples=samples,
            perception=perception,
            driving_command=item.command,
            timing_ms={k: round(v, 3) for k, v in timings.items()},
            model=self.model_info,
        )
