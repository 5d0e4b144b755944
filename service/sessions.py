"""A bundle's onnxruntime sessions: options, providers, fallbacks, and their thread tuning.

:class:`GraphSessions` opens one session per graph on the provider its graph group resolved
to (:mod:`.execution`); a graph OpenVINO cannot compile runs on the CPU provider instead, and
the reason is kept. :class:`ExpertPools` holds the thread pools that run the expert blocks of
a decoder step at once. :func:`tune_threads` and :func:`tune_expert_parallelism` time the
candidates on warm-up plans and keep the fastest. Planning itself is :mod:`.runtime`'s.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
import onnxruntime as ort

from artemis.core.manifest import (
    GRAPH_GROUPS,
    BundleError,
    GraphSpec,
    Layout,
    Manifest,
    graph_group,
    graph_io,
)
from artemis.service.execution import Resolved, session_providers

# The plan stages (``PlanResult.timings_ms``) each graph group runs in.
GROUP_STAGES: dict[str, tuple[str, ...]] = {
    "perception": ("perception", "bev_kv"),
    "decoder": ("decoder",),
    "refinement": ("refinement",),
}
# A warm-up plan: ``warmup(proposals=...)`` returning a result with ``timings_ms``.
Warmup = Callable[..., Any]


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


def check_session(
    name: str, session: ort.InferenceSession, spec: GraphSpec, layout: Layout
) -> None:
    """The graph file, the manifest and the runtime must agree on every input/output name."""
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


class GraphSessions:
    """One onnxruntime session per graph of a bundle, on its group's resolved provider.

    ``load`` (re)creates them with a thread count for all graph groups or per group;
    ``fallbacks`` names each graph that runs on the CPU provider instead, with the reason.
    """

    def __init__(
        self,
        bundle_dir: Path,
        manifest: Manifest,
        execution: Mapping[str, Resolved],
        inter_op_threads: int = 1,
        spinning: bool = False,
    ) -> None:
        self.bundle_dir = bundle_dir
        self.manifest = manifest
        self.execution = execution
        self.inter_op_threads = inter_op_threads
        self.spinning = spinning
        self.sessions: dict[str, ort.InferenceSession] = {}
        self.fallbacks: dict[str, str] = {}
        self.group_threads: dict[str, int | None] = dict.fromkeys(GRAPH_GROUPS)
        self.expert_sessions: list[ort.InferenceSession] = []

    def __getitem__(self, name: str) -> ort.InferenceSession:
        return self.sessions[name]

    def load(self, intra_op_threads: int | Mapping[str, int | None] | None) -> None:
        """(Re)create every graph's session: ``intra_op_threads`` threads each, or per graph
        group (``{"perception": 2, "decoder": 1, "refinement": 1}``)."""
        if intra_op_threads is None or isinstance(intra_op_threads, int):
            intra_op_threads = dict.fromkeys(GRAPH_GROUPS, intra_op_threads)
        missing = [g for g in GRAPH_GROUPS if g not in intra_op_threads]
        if missing:
            raise ValueError(f"intra_op_threads lacks the graph groups {missing}")
        self.group_threads = {g: intra_op_threads[g] for g in GRAPH_GROUPS}
        self.fallbacks = {}
        sessions = {name: self._open(name, spec) for name, spec in self.manifest.graphs.items()}
        self.sessions = sessions
        # private experts in router order, then the shared ones: the BEV keys' expert axis
        names = self.manifest.experts.all_names
        self.expert_sessions = [sessions[n] for n in names if n in sessions]

    def _open(self, name: str, spec: GraphSpec) -> ort.InferenceSession:
        """The graph's session on its group's provider, else (OpenVINO failing) on the CPU."""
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
            self.fallbacks[name] = f"OpenVINO could not compile it: {first_line}"
            try:
                session = ort.InferenceSession(
                    path, options, providers=session_providers(Resolved("cpu", "fp32"), threads)
                )
            except Exception as cpu_exc:
                raise BundleError(f"onnxruntime cannot load {spec.file}: {cpu_exc}") from exc
        check_session(name, session, spec, self.manifest.layout)
        return session

    @property
    def intra_op_threads(self) -> int | None:
        """The most threads any graph group uses."""
        counts = [t for t in self.group_threads.values() if t is not None]
        return max(counts) if counts else None

    def providers_in_use(self) -> dict[str, list[str]]:
        """Graph → the providers onnxruntime actually assigned to its session."""
        return {name: list(session.get_providers()) for name, session in self.sessions.items()}


class ExpertPools:
    """The thread pools that run up to ``parallelism`` expert blocks of a step at once (1: one
    after another), for routed plans and for "wide" plans (with proposals or samples, whose
    steps have a block per private expert) each."""

    def __init__(self, parallelism: int = 1) -> None:
        self._pools: dict[bool, ThreadPoolExecutor] = {}
        self._parallelism: dict[bool, int] = {}
        self.set(parallelism)

    def set(self, parallelism: int, wide: bool | None = None) -> None:
        """Run up to ``parallelism`` blocks at once in routed plans (``wide=False``), in wide
        plans (``wide=True``), or in both (``None``)."""
        if parallelism < 1:
            raise ValueError(f"expert_parallelism must be >= 1, got {parallelism}")
        for is_wide in (False, True) if wide is None else (wide,):
            pool = self._pools.pop(is_wide, None)
            if pool is not None:
                pool.shutdown(wait=True)
            if parallelism > 1:
                self._pools[is_wide] = ThreadPoolExecutor(
                    parallelism, thread_name_prefix="artemis-expert"
                )
            self._parallelism[is_wide] = parallelism

    def parallelism(self, wide: bool) -> int:
        return self._parallelism[wide]

    def pool(self, wide: bool) -> ThreadPoolExecutor | None:
        """The pool running a step's expert blocks at once (None: one after another)."""
        return self._pools.get(wide)


def tune_threads(
    graphs: GraphSessions, warmup: Warmup, candidates: Sequence[int], plans: int = 3
) -> dict[str, dict[int, float]]:
    """Per graph group, the candidate intra-op thread count whose stage of a plan is fastest
    (best of ``plans`` timings of the warm-up plan), kept loaded. The groups run one after
    another, so each can take its own count: convolutions gain from threads where the small
    decoder graphs lose to the hand-offs. Returns group → candidate → best stage time in ms."""
    timings: dict[str, dict[int, float]] = {group: {} for group in GRAPH_GROUPS}
    for threads in dict.fromkeys(candidates):
        graphs.load(threads)
        warmup()
        best = dict.fromkeys(GRAPH_GROUPS, float("inf"))
        for _ in range(plans):
            result = warmup(proposals=False)
            for group, names in GROUP_STAGES.items():
                stage = sum(result.timings_ms.get(n, 0.0) for n in names)
                best[group] = min(best[group], stage)
        for group in GRAPH_GROUPS:
            timings[group][threads] = best[group]
    graphs.load({g: min(t, key=t.get) for g, t in timings.items()})
    warmup()
    return timings


def tune_expert_parallelism(
    pools: ExpertPools,
    warmup: Warmup,
    candidates: Sequence[int],
    plans: int = 5,
    wide: bool = False,
) -> dict[int, float]:
    """Keep the candidate expert parallelism whose decoder stage is fastest (median of
    ``plans``, the candidates taking turns so that a drift of the machine hits them alike),
    timed on routed plans or, ``wide``, on plans with proposals; returns candidate → median
    decoder time in ms. On a quiet multi-core machine the blocks of a step gain from running
    at once (each graph is too small to use a second core by itself); on a busy one they may
    not, and a routed step has fewer blocks to share out than one with proposals."""
    samples: dict[int, list[float]] = {p: [] for p in dict.fromkeys(candidates)}
    for parallelism in samples:
        pools.set(parallelism, wide)
        warmup(proposals=wide)
    for _ in range(plans):
        for parallelism, times in samples.items():
            pools.set(parallelism, wide)
            times.append(warmup(proposals=wide).timings_ms["decoder"])
    timings = {p: float(np.median(times)) for p, times in samples.items()}
    pools.set(min(timings, key=timings.get), wide)
    return timings
