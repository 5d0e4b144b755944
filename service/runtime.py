"""The numpy + onnxruntime planner: perception and BEV keys/values once, 8 sparse MoE decoder
steps, refinement.

This is the reference inference pipeline the service runs and the export parity tests check
against the PyTorch model. It imports numpy, onnxruntime and :mod:`artemis.core` only.

One :meth:`PlannerRuntime.plan` call stacks every decoder run it needs along the batch axis,
run-major (row ``r * B + b`` is run ``r`` of sample ``b``): run 0 is the routed plan (the
bundle's routing mode: learned, forced or by command), runs ``1..E`` force each private expert
when ``proposals`` is asked, and the last ``samples`` runs are routed like run 0 but draw the
waypoint from the Gaussian head with noise from ``np.random.default_rng(seed)`` (see
:func:`sample_noise`). Each step runs the step encoder and router once on every row, routes
in numpy (:mod:`artemis.service.moe`), runs each expert once on the block of rows that needs
it (batch reallocation: a routed row needs its top-k experts, a forced row one, and the shared
experts every row), then the head once; the experts attend to BEV keys and values computed
once per plan. The refinement is a single call over all runs: proposals and samples are
refined trajectories, exactly as the PyTorch model refines them.

A ``transfuser`` bundle (the Transfuser-style baseline) plans with perception and its one
``trajectory`` graph. It is deterministic and has one planning head, which it reports as
its one always-chosen expert (router weight 1 at every step), σ as ones, its single proposal
and every sample as that same trajectory: what the PyTorch baseline returns.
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
from artemis.core.manifest import (
    GRAPH_GROUPS,
    BundleError,
    ExecutionPlan,
    GraphSpec,
    Layout,
    Manifest,
    bundle_digest,
    graph_group,
    graph_io,
    load_bundle_manifest,
)
from artemis.service.execution import (
    Resolved,
    int8_saturation_warning,
    resolve_execution,
    session_providers,
)
from artemis.service.moe import ExpertBlock, dispatch_experts, route

POSE_DIM = 3  # x, y, heading
NUM_COMMANDS = len(DRIVING_COMMANDS)
PERCEIVED: tuple[str, ...] = ("bev_semantic", "agent_states", "agent_logits")
ROUTING_MODES: tuple[str, ...] = ("learned", "forced", "command")  # model/config.py RoutingMode
# The plan stages (``PlanResult.timings_ms``) each graph group runs in.
GROUP_STAGES: dict[str, tuple[str, ...]] = {
    "perception": ("perception", "bev_kv"),
    "decoder": ("decoder",),
    "refinement": ("refinement",),
}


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


def sample_noise(rng: np.random.Generator, samples: int, num_steps: int, batch: int) -> np.ndarray:
    """Standard normal noise [num_steps, samples, batch, 3] (float32) for the sampled runs."""
    return rng.standard_normal((num_steps, samples, batch, POSE_DIM)).astype(np.float32)


def command_indices(status: np.ndarray) -> np.ndarray:
    """Driving-command index per sample from the status one-hot (first 4 entries)."""
    return np.argmax(status[:, :NUM_COMMANDS], axis=-1).astype(np.int64)


def one_hot(indices: np.ndarray, depth: int) -> np.ndarray:
    return (np.asarray(indices)[:, None] == np.arange(depth)[None, :]).astype(np.float32)


def session_options(
    intra_op_threads: int | None, inter_op_threads: int, spinning: bool = False
) -> ort.SessionOptions:
    """Sequential execution; ``intra_op_threads=None`` keeps onnxruntime's default (0 = auto).

    ``spinning=False`` (default) lets idle pool threads sleep instead of busy-waiting between
    ops: on a shared or oversubscribed machine spinning threads steal the cores that the other
    requests and processes need (reference: onnxruntime's thread-management notes).
    """
    options = ort.SessionOptions()
    if intra_op_threads is not None:
        if intra_op_threads < 1:
            raise ValueError(f"intra_op_threads must be >= 1 or None, got {intra_op_threads}")
        options.intra_op_num_threads = intra_op_threads
    if inter_op_threads < 1:
        raise ValueError(f"inter_op_threads must be >= 1, got {inter_op_threads}")
    options.inter_op_num_threads = inter_op_threads
    options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    options.add_session_config_entry("session.intra_op.allow_spinning", "1" if spinning else "0")
    options.add_session_config_entry("session.inter_op.allow_spinning", "1" if spinning else "0")
    return options


def _check_session(
    name: str, session: ort.InferenceSession, spec: GraphSpec, layout: Layout
) -> None:
    """The graph file, the manifest and this runtime must agree on every input/output name."""
    expected_in, expected_out = graph_io(name, layout)
    actual_in = tuple(i.name for i in session.get_inputs())
    actual_out = tuple(o.name for o in session.get_outputs())
    declared_in = tuple(s.name for s in spec.inputs)
    declared_out = tuple(s.name for s in spec.outputs)
    if actual_in != declared_in or actual_out != declared_out:
        raise BundleError(
            f"{spec.file}: graph I/O {actual_in} -> {actual_out} differs from the manifest's "
            f"{declared_in} -> {declared_out}"
        )
    if set(actual_in) != set(expected_in) or set(actual_out) != set(expected_out):
        raise BundleError(
            f"{spec.file}: graph I/O {actual_in} -> {actual_out} is not the {name} graph this "
            f"runtime drives ({expected_in} -> {expected_out})"
        )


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


class PlannerRuntime:
    """Loads a bundle into onnxruntime and plans: see the module docstring.

    ``provider`` / ``precision`` ("auto": the manifest's execution plan where this machine
    can run it) choose the execution provider per graph group (:mod:`.execution`);
    ``spinning`` is onnxruntime's thread spin-waiting (off suits a shared machine);
    ``plan`` replaces the manifest's execution plan (benchmarks, accuracy checks);
    ``expert_parallelism`` > 1 runs the experts of a step concurrently on that many threads.
    """

    def __init__(
        self,
        bundle_dir: str | Path,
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
        self.bundle_dir = Path(bundle_dir)
        self.manifest: Manifest = load_bundle_manifest(self.bundle_dir, verify=verify)
        self.digest = bundle_digest(self.bundle_dir)
        self.layout: Layout = self.manifest.layout
        self.feature_config = FeatureConfig.from_dict(self.manifest.preprocessing)
        self.execution: dict[str, Resolved] = resolve_execution(
            plan or self.manifest.execution, provider, precision
        )
        self.inter_op_threads = inter_op_threads
        self.spinning = spinning
        # Keyed by "wide": plans with proposals or samples (True) or routed plans (False).
        self._expert_pools: dict[bool, ThreadPoolExecutor] = {}
        self._expert_parallelism: dict[bool, int] = {}
        self.set_expert_parallelism(expert_parallelism)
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
        self.load_sessions(intra_op_threads)

    def load_sessions(self, intra_op_threads: int | Mapping[str, int | None] | None) -> None:
        """(Re)create every graph's session: ``intra_op_threads`` threads each, or per graph
        group (``{"perception": 2, "decoder": 1, "refinement": 1}``)."""
        if intra_op_threads is None or isinstance(intra_op_threads, int):
            intra_op_threads = dict.fromkeys(GRAPH_GROUPS, intra_op_threads)
        missing = [g for g in GRAPH_GROUPS if g not in intra_op_threads]
        if missing:
            raise ValueError(f"intra_op_threads lacks the graph groups {missing}")
        self.group_threads: dict[str, int | None] = {g: intra_op_threads[g] for g in GRAPH_GROUPS}
        sessions: dict[str, ort.InferenceSession] = {}
        self.graph_fallbacks: dict[str, str] = {}
        for name, spec in self.manifest.graphs.items():
            group = graph_group(name)
            threads = self.group_threads[group]
            options = session_options(threads, self.inter_op_threads, self.spinning)
            path = str(self.bundle_dir / spec.file)
            resolved = self.execution[group]
            try:
                session = ort.InferenceSession(
                    path, options, providers=session_providers(resolved, threads)
                )
            except Exception as exc:
                if resolved.provider == "cpu":
                    raise BundleError(f"onnxruntime cannot load {spec.file}: {exc}") from exc
                # OpenVINO cannot compile every graph (e.g. some int8 QDQ ones): that graph
                # runs on the CPU provider, and the reason is reported, never silent.
                first_line = str(exc).strip().splitlines()[-1][:300]
                self.graph_fallbacks[name] = f"OpenVINO could not compile it: {first_line}"
                try:
                    session = ort.InferenceSession(
                        path, options, providers=session_providers(Resolved("cpu", "fp32"), threads)
                    )
                except Exception as cpu_exc:
                    raise BundleError(f"onnxruntime cannot load {spec.file}: {cpu_exc}") from exc
            _check_session(name, session, spec, self.layout)
            sessions[name] = session
        self.sessions = sessions
        names = self.manifest.experts
        # private experts in router order, then the shared ones: the BEV keys' expert axis
        self.expert_sessions = [sessions[n] for n in names.all_names if n in sessions]

    @property
    def intra_op_threads(self) -> int | None:
        """The most threads any graph group uses."""
        counts = [t for t in self.group_threads.values() if t is not None]
        return max(counts) if counts else None

    def providers_in_use(self) -> dict[str, list[str]]:
        """Graph → the providers onnxruntime actually assigned to its session."""
        return {name: list(session.get_providers()) for name, session in self.sessions.items()}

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
        """Per graph group, the candidate intra-op thread count whose stage of a plan is
        fastest (best of ``plans`` timings of the warm-up plan), kept loaded. The groups run
        one after another, so each can take its own count: convolutions gain from threads
        where the small decoder graphs lose to the hand-offs. Returns group → candidate →
        best stage time in ms."""
        timings: dict[str, dict[int, float]] = {group: {} for group in GRAPH_GROUPS}
        for threads in dict.fromkeys(candidates):
            self.load_sessions(threads)
            self.warmup()
            best = dict.fromkeys(GRAPH_GROUPS, float("inf"))
            for _ in range(plans):
                result = self.warmup(proposals=False)
                for group, names in GROUP_STAGES.items():
                    stage = sum(result.timings_ms.get(n, 0.0) for n in names)
                    best[group] = min(best[group], stage)
            for group in GRAPH_GROUPS:
                timings[group][threads] = best[group]
        self.load_sessions({g: min(t, key=t.get) for g, t in timings.items()})
        self.warmup()
        return timings

    @property
    def blocks_per_step(self) -> int:
        """Expert blocks of a routed step: its top-k private experts and the shared ones."""
        return self.top_k + self.manifest.experts.num_shared

    def set_expert_parallelism(self, parallelism: int, wide: bool | None = None) -> None:
        """Run up to ``parallelism`` expert blocks of a step at once (1: one after another):
        in routed plans (``wide=False``), in plans with proposals or samples (``wide=True``,
        whose steps have a block per private expert), or in both (``None``)."""
        if parallelism < 1:
            raise ValueError(f"expert_parallelism must be >= 1, got {parallelism}")
        for is_wide in (False, True) if wide is None else (wide,):
            pool = self._expert_pools.pop(is_wide, None)
            if pool is not None:
                pool.shutdown(wait=True)
            if parallelism > 1:
                self._expert_pools[is_wide] = ThreadPoolExecutor(
                    parallelism, thread_name_prefix="artemis-expert"
                )
            self._expert_parallelism[is_wide] = parallelism

    def expert_parallelism_of(self, wide: bool) -> int:
        """The expert parallelism of routed plans, or (``wide``) of plans with proposals."""
        return self._expert_parallelism[wide]

    @property
    def expert_parallelism(self) -> int:
        return self.expert_parallelism_of(False)

    @property
    def wide_expert_parallelism(self) -> int:
        return self.expert_parallelism_of(True)

    def expert_pool(self, wide: bool) -> ThreadPoolExecutor | None:
        """The pool running a step's expert blocks at once (None: one after another)."""
        return self._expert_pools.get(wide)

    def tune_expert_parallelism(
        self, candidates: Sequence[int], plans: int = 5, wide: bool = False
    ) -> dict[int, float]:
        """Keep the candidate expert parallelism whose decoder stage is fastest (median of
        ``plans``, the candidates taking turns so that a drift of the machine hits them
        alike), timed on routed plans or, ``wide``, on plans with proposals; returns
        candidate → median decoder time in ms. On a quiet multi-core machine the blocks of a
        step gain from running at once (each graph is too small to use a second core by
        itself); on a busy one they may not, and a routed step has fewer blocks to share
        out than one with proposals."""
        samples: dict[int, list[float]] = {p: [] for p in dict.fromkeys(candidates)}
        for parallelism in samples:
            self.set_expert_parallelism(parallelism, wide)
            self.warmup(proposals=wide)
        for _ in range(plans):
            for parallelism, times in samples.items():
                self.set_expert_parallelism(parallelism, wide)
                times.append(self.warmup(proposals=wide).timings_ms["decoder"])
        timings = {p: float(np.median(times)) for p, times in samples.items()}
        self.set_expert_parallelism(min(timings, key=timings.get), wide)
        return timings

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
        outputs = self.sessions["perception"].run(
            None, {"camera": camera, "lidar": lidar, "status": status}
        )
        return dict(zip(graph_io("perception", self.layout)[1], outputs, strict=True))

    def bev_key_values(self, bev_tokens: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Every expert layer's cross-attention keys and values, [B, X, layers, N, D] each
        ([B, X, layers, H, N, D/H] in bundles exported before the heads were merged: the
        expert graphs of a bundle take what its ``bev_kv`` gives); the expert axis is the
        manifest's ``experts.all_names`` order."""
        keys, values = self.sessions["bev_kv"].run(None, {"bev_tokens": bev_tokens})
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
        sample = np.arange(rows) % batch
        ego = np.tile(perception["ego_query"], (repeats, 1))
        queries = np.tile(perception["plan_queries"], (repeats, 1, 1))
        keys, values = bev_kv
        # Per expert: its keys/values per sample, and (built on first use) per row. At batch 1
        # every row is sample 0, so a block of n rows takes the first n of the per-row arrays
        # (a contiguous view: no copy per call); at larger batches a block gathers its rows.
        per_sample = [
            (np.ascontiguousarray(keys[:, x]), np.ascontiguousarray(values[:, x]))
            for x in range(keys.shape[1])
        ]
        per_row: dict[int, tuple[np.ndarray, np.ndarray]] = {}

        def row_key_values(index: int) -> tuple[np.ndarray, np.ndarray]:
            if index not in per_row:
                k, v = per_sample[index]
                per_row[index] = (k, v) if rows == batch else (k[sample], v[sample])
            return per_row[index]

        expert_rows = np.zeros(keys.shape[1], dtype=np.int64)
        names = ("mu", "sigma", "waypoint", "router_weights", "topk_indices")
        collected: dict[str, list[np.ndarray]] = {k: [] for k in names}
        encoder, head = self.sessions["step_encoder"], self.sessions["step_head"]
        pool = self.expert_pool(wide=rows > batch)
        every_row = np.arange(rows)
        shared_blocks = [
            ExpertBlock(x, every_row, np.ones(rows, dtype=np.float32))
            for x in range(self.num_experts, len(self.expert_sessions))
        ]
        query = ego
        for step in range(self.num_steps):
            context, logits = encoder.run(
                None,
                {
                    "filled_queries": np.ascontiguousarray(queries[:, : step + 1]),
                    "ego_query": ego,
                    "step": np.array(step, dtype=np.int64),
                },
            )
            routing = route(logits, route_mask, self.top_k, self.normalize_topk)

            def run_expert(index: int, picked: np.ndarray, context=context) -> np.ndarray:
                """Expert ``index`` on the rows ``picked`` (ascending, unique)."""
                session = self.expert_sessions[index]
                n = picked.shape[0]
                if n == rows or batch == 1:  # the first n per-row keys/values: no gather
                    k, v = row_key_values(index)
                    feed_context = context if n == rows else context[picked]
                    feed_keys, feed_values = k[:n], v[:n]
                else:
                    k, v = per_sample[index]
                    feed_context, feed_keys, feed_values = (
                        context[picked],
                        k[sample[picked]],
                        v[sample[picked]],
                    )
                expert_rows[index] += n
                feeds = {"context": feed_context, "bev_keys": feed_keys, "bev_values": feed_values}
                return session.run(None, feeds)[0]

            moe, _ = dispatch_experts(run_expert, routing, shared_blocks, pool)
            query = context[:, -1] + moe
            mu, sigma, waypoint, stored = head.run(None, {"query": query, "noise": noise[step]})
            if step + 1 < self.num_steps:
                queries[:, step + 1] = stored
            for key, value in zip(
                names, (mu, sigma, waypoint, routing.weights, routing.topk_indices), strict=True
            ):
                collected[key].append(value)
        decoded = {k: np.stack(v, axis=1) for k, v in collected.items()}
        decoded["planning_query"] = query
        decoded["expert_rows"] = expert_rows
        return decoded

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
        return self.sessions["refinement"].run(None, feeds)[0]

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
        """Plan for a batch of feature arrays (see the module docstring for the run layout)."""
        if samples < 0:
            raise ValueError(f"samples must be >= 0, got {samples}")
        start = time.perf_counter()
        camera, lidar, status = self._validated(camera, lidar, status)
        batch = status.shape[0]
        routed = self.route_mask(status, command)
        if self.layout == "transfuser":
            return self._plan_transfuser(camera, lidar, status, proposals, samples, start)
        masks = [routed]
        if proposals:
            masks += [one_hot(np.full(batch, e), self.num_experts) for e in range(self.num_experts)]
        masks += [routed] * samples
        runs = len(masks)
        noise = np.zeros((self.num_steps, runs, batch, POSE_DIM), dtype=np.float32)
        if samples:
            noise[:, runs - samples :] = sample_noise(
                np.random.default_rng(seed), samples, self.num_steps, batch
            )
        noise = noise.reshape(self.num_steps, runs * batch, POSE_DIM)

        t0 = time.perf_counter()
        perception = self.perceive(camera, lidar, status)
        t1 = time.perf_counter()
        bev_kv = self.bev_key_values(perception["bev_tokens"])
        t2 = time.perf_counter()
        decoded = self.decode(perception, bev_kv, np.concatenate(masks, axis=0), noise)
        t3 = time.perf_counter()
        refined = self.refine(decoded["waypoint"], decoded["planning_query"], perception)
        t4 = time.perf_counter()

        def per_run(array: np.ndarray) -> np.ndarray:
            return array.reshape(runs, batch, *array.shape[1:])

        refined_runs = per_run(refined)
        first_sample = 1 + (self.num_experts if proposals else 0)
        return PlanResult(
            trajectory=refined_runs[0],
            initial_trajectory=per_run(decoded["waypoint"])[0],
            sigma=per_run(decoded["sigma"])[0],
            router_weights=per_run(decoded["router_weights"])[0],
            topk_indices=per_run(decoded["topk_indices"])[0],
            proposals=refined_runs[1:first_sample].swapaxes(0, 1) if proposals else None,
            samples=refined_runs[first_sample:].swapaxes(0, 1) if samples else None,
            perception={k: perception[k] for k in PERCEIVED},
            timings_ms={
                "perception": (t1 - t0) * 1e3,
                "bev_kv": (t2 - t1) * 1e3,
                "decoder": (t3 - t2) * 1e3,
                "refinement": (t4 - t3) * 1e3,
                "total": (t4 - start) * 1e3,
            },
            expert_rows=dict(
                zip(self.manifest.experts.all_names, decoded["expert_rows"].tolist(), strict=True)
            ),
        )

    def _plan_transfuser(
        self,
        camera: np.ndarray,
        lidar: np.ndarray,
        status: np.ndarray,
        proposals: bool,
        samples: int,
        start: float,
    ) -> PlanResult:
        """Perception, then all poses at once (see the module docstring)."""
        t0 = time.perf_counter()
        perception = self.perceive(camera, lidar, status)
        t1 = time.perf_counter()
        feeds = {"bev_tokens": perception["bev_tokens"], "ego_query": perception["ego_query"]}
        trajectory = self.sessions["trajectory"].run(None, feeds)[0]
        t2 = time.perf_counter()
        batch, steps = trajectory.shape[:2]
        return PlanResult(
            trajectory=trajectory,
            initial_trajectory=trajectory,
            sigma=np.ones_like(trajectory),
            router_weights=np.ones((batch, steps, 1), dtype=np.float32),
            topk_indices=np.zeros((batch, steps, 1), dtype=np.int64),
            proposals=trajectory[:, None] if proposals else None,
            samples=np.repeat(trajectory[:, None], samples, axis=1) if samples else None,
            perception={k: perception[k] for k in PERCEIVED},
            timings_ms={
                "perception": (t1 - t0) * 1e3,
                "decoder": (t2 - t1) * 1e3,
                "total": (t2 - start) * 1e3,
            },
            expert_rows={self.manifest.experts.names[0]: batch},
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
