"""The numpy + onnxruntime planner: perception and BEV keys/values once, 8 sparse MoE decoder
steps, refinement.

This is the reference inference pipeline the service runs and the export parity tests check
against the PyTorch model. It imports numpy, onnxruntime, :mod:`artemis.core` and the service
modules it builds on; the sessions it runs (providers, fallbacks, thread tuning) are
:mod:`artemis.service.sessions`'.

One :meth:`PlannerRuntime.plan` call stacks every decoder run it needs along the batch axis,
run-major (row ``r * B + b`` is run ``r`` of sample ``b``): run 0 is the routed plan (the
bundle's routing mode: learned, forced or by command), runs ``1..E`` force each private expert
when ``proposals`` is asked, and the last ``samples`` runs are routed like run 0 but draw the
waypoint from the Gaussian head with noise from ``np.random.default_rng(seed)`` (see
:func:`artemis.core.plan.sample_noise`). Each step runs the step encoder and router once on
every row, routes in numpy (:mod:`artemis.service.moe`), runs each expert once on the block of
rows that needs it (batch reallocation: a routed row needs its top-k experts, a forced row one,
and the shared experts every row), then the head once; the experts attend to BEV keys and
values computed once per plan. The refinement is a single call over all runs: proposals and
samples are refined trajectories, exactly as the PyTorch model refines them.

A ``transfuser`` bundle (the Transfuser-style baseline) plans with perception and its one
``trajectory`` graph (:class:`TransfuserPlanner`). It is deterministic and has one planning
head, which it reports as its one always-chosen expert (router weight 1 at every step), σ as
ones, its single proposal and every sample as that same trajectory: what the PyTorch baseline
returns.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import onnxruntime as ort

from artemis.core.config import DRIVING_COMMANDS, STATUS_DIM, FeatureConfig
from artemis.core.manifest import BundleError, ExecutionPlan, GraphSpec, Layout, Manifest, graph_io
from artemis.core.plan import POSE_DIM, PlanOptions
from artemis.core.plan import sample_noise as sample_noise  # re-exported: its home before core
from artemis.service.execution import Resolved, int8_saturation_warning, resolve_execution
from artemis.service.loaded_bundle import LoadedBundle, load_bundle
from artemis.service.moe import ExpertBlock, dispatch_experts, route
from artemis.service.sessions import (
    ExpertPools,
    GraphSessions,
    tune_expert_parallelism,
    tune_threads,
)
from artemis.service.sessions import (  # re-exported: its home before sessions.py
    session_options as session_options,
)

NUM_COMMANDS = len(DRIVING_COMMANDS)
PERCEIVED: tuple[str, ...] = ("bev_semantic", "agent_states", "agent_logits")
ROUTING_MODES: tuple[str, ...] = ("learned", "forced", "command")  # model/config.py RoutingMode
# The per-step decoder outputs, stacked on axis 1 by :meth:`PlannerRuntime.decode`.
DECODED: tuple[str, ...] = ("mu", "sigma", "waypoint", "router_weights", "topk_indices")


@dataclass
class PlanResult:
    """One plan per sample (all numpy): trajectories [B,T,3] in the current ego frame.

    ``perception`` holds what the model saw, per sample: ``bev_semantic`` [B,C,H,W] logits,
    ``agent_states`` [B,A,5] (x, y, heading, length, width) and ``agent_logits`` [B,A];
    ``expert_rows`` how many rows each expert ran on over the steps (sparse dispatch)."""

    trajectory: np.ndarray
    initial_trajectory: np.ndarray
    sigma: np.ndarray
    router_weights: np.ndarray
    topk_indices: np.ndarray
    proposals: np.ndarray | None = None
    samples: np.ndarray | None = None
    timings_ms: dict[str, float] = field(default_factory=dict)
    perception: dict[str, np.ndarray] = field(default_factory=dict)
    expert_rows: dict[str, int] = field(default_factory=dict)


def command_indices(status: np.ndarray) -> np.ndarray:
    """Driving-command index per sample from the status one-hot (first 4 entries)."""
    return np.argmax(status[:, :NUM_COMMANDS], axis=-1).astype(np.int64)


def one_hot(indices: np.ndarray, depth: int) -> np.ndarray:
    return (np.asarray(indices)[:, None] == np.arange(depth)[None, :]).astype(np.float32)


def _static_dim(spec: GraphSpec, tensor: str, axis: int) -> int:
    dim = spec.input(tensor).shape[axis]
    if not isinstance(dim, int):
        raise BundleError(f"{spec.file}: input {tensor} axis {axis} must be static, got {dim!r}")
    return dim


def _routing(manifest: Manifest) -> tuple[str, int | None]:
    """The routing mode and (for forced routing) the forced expert from
    ``model_config.planner``, the resolved model config; a missing or invalid field is a
    :class:`BundleError`, never a silent default."""
    planner = manifest.config.get("planner")
    if not isinstance(planner, Mapping):
        raise BundleError("manifest model_config has no planner section (routing is unknown)")
    routing = planner.get("routing")
    if routing not in ROUTING_MODES:
        raise BundleError(
            f"manifest model_config.planner.routing must be one of {list(ROUTING_MODES)}, "
            f"got {routing!r}"
        )
    if routing != "forced":
        return routing, None
    forced = planner.get("forced_expert")
    valid = isinstance(forced, int) and not isinstance(forced, bool)
    if not valid or not 0 <= forced < manifest.experts.num_private:
        raise BundleError(
            "manifest model_config.planner.forced_expert must be an expert index in "
            f"0..{manifest.experts.num_private - 1} for forced routing, got {forced!r}"
        )
    return routing, forced


def _normalize_topk(manifest: Manifest) -> bool:
    """``model_config.planner.normalize_topk`` (whether the top-k gates are renormalised)."""
    value = manifest.config.get("planner", {}).get("normalize_topk")
    if not isinstance(value, bool):
        raise BundleError(
            f"manifest model_config.planner.normalize_topk must be true or false, got {value!r}"
        )
    return value


class ExpertKeyValues:
    """Every expert's BEV keys and values for the blocks of rows it runs on.

    Per expert: its keys/values per sample, and (built on first use) per row. At batch 1
    every row is sample 0, so a block of n rows takes the first n of the per-row arrays (a
    contiguous view: no copy per call); at larger batches a block gathers its rows.
    """

    def __init__(self, bev_kv: tuple[np.ndarray, np.ndarray], rows: int, batch: int) -> None:
        keys, values = bev_kv
        self.rows, self.batch = rows, batch
        self.sample = np.arange(rows) % batch
        self.per_sample = [
            (np.ascontiguousarray(keys[:, x]), np.ascontiguousarray(values[:, x]))
            for x in range(keys.shape[1])
        ]
        self.per_row: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    def __len__(self) -> int:
        return len(self.per_sample)

    def _row_key_values(self, index: int) -> tuple[np.ndarray, np.ndarray]:
        if index not in self.per_row:
            k, v = self.per_sample[index]
            same = self.rows == self.batch
            self.per_row[index] = (k, v) if same else (k[self.sample], v[self.sample])
        return self.per_row[index]

    def feeds(self, index: int, context: np.ndarray, picked: np.ndarray) -> dict[str, np.ndarray]:
        """Expert ``index``'s inputs on the rows ``picked`` (ascending, unique)."""
        n = picked.shape[0]
        if n == self.rows or self.batch == 1:  # the first n per-row keys/values: no gather
            k, v = self._row_key_values(index)
            feed_context = context if n == self.rows else context[picked]
            return {"context": feed_context, "bev_keys": k[:n], "bev_values": v[:n]}
        k, v = self.per_sample[index]
        samples = self.sample[picked]
        return {"context": context[picked], "bev_keys": k[samples], "bev_values": v[samples]}


def perceive(
    graphs: GraphSessions, layout: Layout, camera: np.ndarray, lidar: np.ndarray, status: np.ndarray
) -> dict[str, np.ndarray]:
    """The perception graph's outputs by name."""
    outputs = graphs["perception"].run(None, {"camera": camera, "lidar": lidar, "status": status})
    return dict(zip(graph_io("perception", layout)[1], outputs, strict=True))


class TransfuserPlanner:
    """A ``transfuser`` bundle's plan: perception, then all poses at once from its one
    ``trajectory`` graph (see the module docstring)."""

    def __init__(self, graphs: GraphSessions, manifest: Manifest) -> None:
        self.graphs = graphs
        self.layout = manifest.layout
        self.expert = manifest.experts.names[0]

    def plan(
        self,
        camera: np.ndarray,
        lidar: np.ndarray,
        status: np.ndarray,
        options: PlanOptions,
        start: float,
    ) -> PlanResult:
        """``start``: when the plan call began (``time.perf_counter``), for the total."""
        t0 = time.perf_counter()
        perception = perceive(self.graphs, self.layout, camera, lidar, status)
        t1 = time.perf_counter()
        feeds = {"bev_tokens": perception["bev_tokens"], "ego_query": perception["ego_query"]}
        trajectory = self.graphs["trajectory"].run(None, feeds)[0]
        t2 = time.perf_counter()
        batch, steps = trajectory.shape[:2]
        samples = options.samples
        return PlanResult(
            trajectory=trajectory,
            initial_trajectory=trajectory,
            sigma=np.ones_like(trajectory),
            router_weights=np.ones((batch, steps, 1), dtype=np.float32),
            topk_indices=np.zeros((batch, steps, 1), dtype=np.int64),
            proposals=trajectory[:, None] if options.proposals else None,
            samples=np.repeat(trajectory[:, None], samples, axis=1) if samples else None,
            perception={k: perception[k] for k in PERCEIVED},
            timings_ms={
                "perception": (t1 - t0) * 1e3,
                "decoder": (t2 - t1) * 1e3,
                "total": (t2 - start) * 1e3,
            },
            expert_rows={self.expert: batch},
        )


class PlannerRuntime:
    """Loads a bundle into onnxruntime and plans: see the module docstring.

    ``bundle_dir`` is a :class:`~artemis.service.loaded_bundle.LoadedBundle` (parsed and
    verified once, at start-up) or a bundle directory, which is loaded here (``verify``: check
    every graph's checksum). ``provider`` / ``precision`` ("auto": the manifest's execution
    plan where this machine can run it) choose the execution provider per graph group
    (:mod:`.execution`); ``spinning`` is onnxruntime's thread spin-waiting (off suits a shared
    machine); ``plan`` replaces the manifest's execution plan (benchmarks, accuracy checks);
    ``expert_parallelism`` > 1 runs the experts of a step concurrently on that many threads.
    The sessions and their tuning are :mod:`.sessions`'.
    """

    def __init__(
        self,
        bundle_dir: LoadedBundle | str | Path,
        intra_op_threads: int | None = None,
        inter_op_threads: int = 1,
        *,
        verify: bool = True,
        provider: str = "auto",
        precision: str = "auto",
        spinning: bool = False,
        plan: ExecutionPlan | None = None,
        expert_parallelism: int = 1,
    ) -> None:
        self.bundle = load_bundle(bundle_dir, verify=verify)
        self.bundle_dir = self.bundle.path
        self.manifest: Manifest = self.bundle.manifest
        self.digest = self.bundle.digest
        self.layout: Layout = self.manifest.layout
        self.feature_config = FeatureConfig.from_dict(self.manifest.preprocessing)
        self.execution: dict[str, Resolved] = resolve_execution(
            plan or self.manifest.execution, provider, precision
        )
        self.inter_op_threads = inter_op_threads
        self.spinning = spinning
        self.expert_pools = ExpertPools(expert_parallelism)
        experts = self.manifest.experts
        self.num_experts = experts.num_private
        self.top_k = experts.top_k
        self.normalize_topk = _normalize_topk(self.manifest)
        self.num_steps = self.manifest.trajectory.num_poses
        self.routing, self.forced_expert = _routing(self.manifest)
        # The manifest's ExpertLayout validator guarantees every driving command is mapped.
        self.command_to_expert = np.array(
            [experts.command_to_expert[c] for c in DRIVING_COMMANDS], dtype=np.int64
        )
        perception = self.manifest.graphs.perception
        self.camera_shape = tuple(_static_dim(perception, "camera", a) for a in (1, 2, 3))
        self.lidar_shape = tuple(_static_dim(perception, "lidar", a) for a in (1, 2, 3))
        warning = int8_saturation_warning(self.manifest.precision)
        self.warnings: list[str] = [warning] if warning else []
        self.graphs = GraphSessions(
            self.bundle_dir, self.manifest, self.execution, inter_op_threads, spinning
        )
        self.graphs.load(intra_op_threads)
        self.transfuser = (
            TransfuserPlanner(self.graphs, self.manifest) if self.layout == "transfuser" else None
        )

    # ------------------------------------------------------------------ sessions
    def load_sessions(self, intra_op_threads: int | Mapping[str, int | None] | None) -> None:
        """(Re)create every graph's session (:meth:`.sessions.GraphSessions.load`)."""
        self.graphs.load(intra_op_threads)

    @property
    def sessions(self) -> dict[str, ort.InferenceSession]:
        return self.graphs.sessions

    @property
    def expert_sessions(self) -> list[ort.InferenceSession]:
        """Private experts in router order, then the shared ones: the BEV keys' expert axis."""
        return self.graphs.expert_sessions

    @property
    def graph_fallbacks(self) -> dict[str, str]:
        """Graph → why it runs on the CPU provider instead of its group's."""
        return self.graphs.fallbacks

    @property
    def group_threads(self) -> dict[str, int | None]:
        return self.graphs.group_threads

    @property
    def intra_op_threads(self) -> int | None:
        """The most threads any graph group uses."""
        return self.graphs.intra_op_threads

    def providers_in_use(self) -> dict[str, list[str]]:
        """Graph → the providers onnxruntime actually assigned to its session."""
        return self.graphs.providers_in_use()

    def serving_info(self) -> dict[str, Any]:
        """What really runs: provider and precision per graph group (with the reason of any
        fallback), the sessions' providers, threads and spinning."""
        return {
            "layout": self.layout,
            "execution": {group: r.describe() for group, r in self.execution.items()},
            "session_providers": self.providers_in_use(),
            "graph_fallbacks": dict(self.graph_fallbacks),
            "warnings": list(self.warnings),
            "intra_op_threads": dict(self.group_threads),
            "spinning": self.spinning,
            "expert_parallelism": self.expert_parallelism,
            "expert_parallelism_proposals": self.wide_expert_parallelism,
        }

    def tune_threads(
        self, candidates: Sequence[int], plans: int = 3
    ) -> dict[str, dict[int, float]]:
        """Per graph group, keep the fastest candidate thread count
        (:func:`.sessions.tune_threads`); returns group → candidate → best stage time in ms."""
        return tune_threads(self.graphs, self.warmup, candidates, plans)

    @property
    def blocks_per_step(self) -> int:
        """Expert blocks of a routed step: its top-k private experts and the shared ones."""
        return self.top_k + self.manifest.experts.num_shared

    def set_expert_parallelism(self, parallelism: int, wide: bool | None = None) -> None:
        """Run up to ``parallelism`` expert blocks of a step at once (1: one after another):
        in routed plans (``wide=False``), in plans with proposals or samples (``wide=True``,
        whose steps have a block per private expert), or in both (``None``)."""
        self.expert_pools.set(parallelism, wide)

    def expert_parallelism_of(self, wide: bool) -> int:
        """The expert parallelism of routed plans, or (``wide``) of plans with proposals."""
        return self.expert_pools.parallelism(wide)

    @property
    def expert_parallelism(self) -> int:
        return self.expert_parallelism_of(False)

    @property
    def wide_expert_parallelism(self) -> int:
        return self.expert_parallelism_of(True)

    def expert_pool(self, wide: bool) -> ThreadPoolExecutor | None:
        """The pool running a step's expert blocks at once (None: one after another)."""
        return self.expert_pools.pool(wide)

    def tune_expert_parallelism(
        self, candidates: Sequence[int], plans: int = 5, wide: bool = False
    ) -> dict[int, float]:
        """Keep the fastest candidate expert parallelism for routed plans or (``wide``) plans
        with proposals (:func:`.sessions.tune_expert_parallelism`); returns candidate →
        median decoder time in ms."""
        return tune_expert_parallelism(self.expert_pools, self.warmup, candidates, plans, wide)

    # ------------------------------------------------------------------ inputs
    def _validated(self, camera: Any, lidar: Any, status: Any) -> tuple[np.ndarray, ...]:
        arrays = []
        for name, value, shape in (
            ("camera", camera, self.camera_shape),
            ("lidar", lidar, self.lidar_shape),
            ("status", status, (STATUS_DIM,)),
        ):
            array = np.asarray(value)
            if not np.issubdtype(array.dtype, np.floating):
                raise ValueError(f"{name} must be a float array, got dtype {array.dtype}")
            if array.ndim != 1 + len(shape) or tuple(array.shape[1:]) != shape:
                raise ValueError(
                    f"{name} must have shape [B, {', '.join(map(str, shape))}], "
                    f"got {list(array.shape)}"
                )
            if not np.isfinite(array).all():
                raise ValueError(f"{name} contains non-finite values")
            arrays.append(np.ascontiguousarray(array, dtype=np.float32))
        batches = {a.shape[0] for a in arrays}
        if len(batches) != 1:
            raise ValueError(
                f"camera, lidar and status batch sizes differ: {[a.shape[0] for a in arrays]}"
            )
        if arrays[0].shape[0] < 1:
            raise ValueError("batch is empty")
        return tuple(arrays)

    def route_mask(self, status: np.ndarray, command: np.ndarray | None = None) -> np.ndarray:
        """The routed run's mask [B,E]: ``command`` (indices into DRIVING_COMMANDS) forces
        command routing; otherwise the bundle's routing mode (learned / forced / command)."""
        batch = status.shape[0]
        if command is not None:
            command = np.asarray(command)
            if command.shape != (batch,) or not np.issubdtype(command.dtype, np.integer):
                raise ValueError(f"command must be {batch} integer indices, got {command!r}")
            if ((command < 0) | (command >= NUM_COMMANDS)).any():
                raise ValueError(f"command indices must be in 0..{NUM_COMMANDS - 1}")
            return one_hot(self.command_to_expert[command], self.num_experts)
        if self.routing == "forced":
            return one_hot(np.full(batch, self.forced_expert), self.num_experts)
        if self.routing == "command":
            return one_hot(self.command_to_expert[command_indices(status)], self.num_experts)
        return np.ones((batch, self.num_experts), dtype=np.float32)

    # ------------------------------------------------------------------ stages
    def perceive(self, camera: np.ndarray, lidar: np.ndarray, status: np.ndarray) -> dict:
        return perceive(self.graphs, self.layout, camera, lidar, status)

    def bev_key_values(self, bev_tokens: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Every expert layer's cross-attention keys and values, [B, X, layers, N, D] each
        ([B, X, layers, H, N, D/H] in bundles exported before the heads were merged: the
        expert graphs of a bundle take what its ``bev_kv`` gives); the expert axis is the
        manifest's ``experts.all_names`` order."""
        keys, values = self.graphs["bev_kv"].run(None, {"bev_tokens": bev_tokens})
        return keys, values

    def decode(
        self,
        perception: Mapping[str, np.ndarray],
        bev_kv: tuple[np.ndarray, np.ndarray],
        route_mask: np.ndarray,
        noise: np.ndarray,
    ) -> dict[str, np.ndarray]:
        """The T autoregressive steps for R·B stacked runs; ``noise`` [T, R·B, 3].

        Returns per-step values stacked on axis 1, ``planning_query`` [R·B, D] (the last
        step's Q_{t+1}: the ego planning query the refinement attends to) and
        ``expert_rows`` [X] (rows each expert ran on, summed over the steps).
        """
        rows = route_mask.shape[0]
        batch = perception["bev_tokens"].shape[0]
        repeats = rows // batch
        ego = np.tile(perception["ego_query"], (repeats, 1))
        queries = np.tile(perception["plan_queries"], (repeats, 1, 1))
        key_values = ExpertKeyValues(bev_kv, rows, batch)
        expert_rows = np.zeros(len(key_values), dtype=np.int64)
        shared_blocks = self._shared_blocks(rows)
        pool = self.expert_pool(wide=rows > batch)
        collected: dict[str, list[np.ndarray]] = {k: [] for k in DECODED}
        query = ego
        for step in range(self.num_steps):
            context, routing = self._encode_and_route(step, queries, ego, route_mask)

            def run_expert(index: int, picked: np.ndarray, context=context) -> np.ndarray:
                """Expert ``index`` on the rows ``picked`` (ascending, unique)."""
                expert_rows[index] += picked.shape[0]
                feeds = key_values.feeds(index, context, picked)
                return self.expert_sessions[index].run(None, feeds)[0]

            moe, _ = dispatch_experts(run_expert, routing, shared_blocks, pool)
            query = context[:, -1] + moe
            mu, sigma, waypoint = self._head(step, query, noise[step], queries)
            for key, value in zip(
                DECODED, (mu, sigma, waypoint, routing.weights, routing.topk_indices), strict=True
            ):
                collected[key].append(value)
        decoded = {k: np.stack(v, axis=1) for k, v in collected.items()}
        decoded["planning_query"] = query
        decoded["expert_rows"] = expert_rows
        return decoded

    def _shared_blocks(self, rows: int) -> list[ExpertBlock]:
        """The shared experts' blocks: every row, gate 1."""
        every_row = np.arange(rows)
        return [
            ExpertBlock(x, every_row, np.ones(rows, dtype=np.float32))
            for x in range(self.num_experts, len(self.expert_sessions))
        ]

    def _encode_and_route(
        self, step: int, queries: np.ndarray, ego: np.ndarray, route_mask: np.ndarray
    ) -> tuple[np.ndarray, Any]:
        """The step encoder over the queries filled so far, then the top-k routing in numpy:
        the context [R·B, step + 1, D] and the :func:`.moe.route` result."""
        context, logits = self.graphs["step_encoder"].run(
            None,
            {
                "filled_queries": np.ascontiguousarray(queries[:, : step + 1]),
                "ego_query": ego,
                "step": np.array(step, dtype=np.int64),
            },
        )
        return context, route(logits, route_mask, self.top_k, self.normalize_topk)

    def _head(
        self, step: int, query: np.ndarray, noise: np.ndarray, queries: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The Gaussian head: μ, σ and the waypoint of this step; the query it stores for the
        next step goes into ``queries``."""
        mu, sigma, waypoint, stored = self.graphs["step_head"].run(
            None, {"query": query, "noise": noise}
        )
        if step + 1 < self.num_steps:
            queries[:, step + 1] = stored
        return mu, sigma, waypoint

    def refine(
        self,
        trajectory: np.ndarray,
        planning_query: np.ndarray,
        perception: Mapping[str, np.ndarray],
    ) -> np.ndarray:
        """Refine R·B stacked trajectories [R·B,T,3] against their own planning queries."""
        repeats = trajectory.shape[0] // perception["semantic_features"].shape[0]
        feeds = {
            "trajectory": trajectory,
            "semantic_features": np.tile(perception["semantic_features"], (repeats, 1)),
            "agent_queries": np.tile(perception["agent_queries"], (repeats, 1, 1)),
            "ego_query": planning_query,
        }
        return self.graphs["refinement"].run(None, feeds)[0]

    # ------------------------------------------------------------------ plan
    def plan(
        self,
        camera: np.ndarray,
        lidar: np.ndarray,
        status: np.ndarray,
        *,
        proposals: bool = False,
        samples: int = 0,
        seed: int | None = None,
        command: np.ndarray | None = None,
    ) -> PlanResult:
        """Plan for a batch of feature arrays with the :class:`~artemis.core.plan.PlanOptions`
        ``proposals``, ``samples`` and ``seed`` (see the module docstring for the run layout);
        ``command`` forces command routing (indices into ``DRIVING_COMMANDS``)."""
        options = PlanOptions(proposals=proposals, samples=samples, seed=seed)
        start = time.perf_counter()
        camera, lidar, status = self._validated(camera, lidar, status)
        routed = self.route_mask(status, command)
        if self.transfuser is not None:
            return self.transfuser.plan(camera, lidar, status, options, start)
        masks = self._run_masks(routed, options)
        noise = self._run_noise(options, len(masks), status.shape[0])

        t0 = time.perf_counter()
        perception = self.perceive(camera, lidar, status)
        t1 = time.perf_counter()
        bev_kv = self.bev_key_values(perception["bev_tokens"])
        t2 = time.perf_counter()
        decoded = self.decode(perception, bev_kv, np.concatenate(masks, axis=0), noise)
        t3 = time.perf_counter()
        refined = self.refine(decoded["waypoint"], decoded["planning_query"], perception)
        t4 = time.perf_counter()
        timings = {
            "perception": (t1 - t0) * 1e3,
            "bev_kv": (t2 - t1) * 1e3,
            "decoder": (t3 - t2) * 1e3,
            "refinement": (t4 - t3) * 1e3,
            "total": (t4 - start) * 1e3,
        }
        return self._result(options, len(masks), perception, decoded, refined, timings)

    def _run_masks(self, routed: np.ndarray, options: PlanOptions) -> list[np.ndarray]:
        """The route mask of every run: the routed one, one per forced expert with
        proposals, then the routed one again per sample."""
        batch = routed.shape[0]
        masks = [routed]
        if options.proposals:
            masks += [one_hot(np.full(batch, e), self.num_experts) for e in range(self.num_experts)]
        return masks + [routed] * options.samples

    def _run_noise(self, options: PlanOptions, runs: int, batch: int) -> np.ndarray:
        """The head's noise [T, R·B, 3]: zero, except the sampled runs' (the last ones)."""
        noise = np.zeros((self.num_steps, runs, batch, POSE_DIM), dtype=np.float32)
        if options.samples:
            noise[:, runs - options.samples :] = options.noise(self.num_steps, batch)
        return noise.reshape(self.num_steps, runs * batch, POSE_DIM)

    def _result(
        self,
        options: PlanOptions,
        runs: int,
        perception: Mapping[str, np.ndarray],
        decoded: Mapping[str, np.ndarray],
        refined: np.ndarray,
        timings: dict[str, float],
    ) -> PlanResult:
        """Split the stacked runs back into the routed plan, proposals and samples."""
        batch = refined.shape[0] // runs

        def per_run(array: np.ndarray) -> np.ndarray:
            return array.reshape(runs, batch, *array.shape[1:])

        refined_runs = per_run(refined)
        first_sample = 1 + (self.num_experts if options.proposals else 0)
        return PlanResult(
            trajectory=refined_runs[0],
            initial_trajectory=per_run(decoded["waypoint"])[0],
            sigma=per_run(decoded["sigma"])[0],
            router_weights=per_run(decoded["router_weights"])[0],
            topk_indices=per_run(decoded["topk_indices"])[0],
            proposals=refined_runs[1:first_sample].swapaxes(0, 1) if options.proposals else None,
            samples=refined_runs[first_sample:].swapaxes(0, 1) if options.samples else None,
            perception={k: perception[k] for k in PERCEIVED},
            timings_ms=timings,
            expert_rows=dict(
                zip(self.manifest.experts.all_names, decoded["expert_rows"].tolist(), strict=True)
            ),
        )

    def warmup(self, runs: int = 1, proposals: bool = True) -> PlanResult:
        """Plan zeros (with proposals and one sample) so every graph and shape is initialised;
        ``proposals=False`` is one plain routed plan. Returns the last plan."""
        camera = np.zeros((1, *self.camera_shape), dtype=np.float32)
        lidar = np.zeros((1, *self.lidar_shape), dtype=np.float32)
        status = np.zeros((1, STATUS_DIM), dtype=np.float32)
        status[0, DRIVING_COMMANDS.index("straight")] = 1.0
        for _ in range(runs):
            if proposals:
                result = self.plan(camera, lidar, status, proposals=True, samples=1, seed=0)
            else:
                result = self.plan(camera, lidar, status)
        return result
