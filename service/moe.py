"""Routing and batch reallocation of the served MoE step, in numpy.

Mirrors :mod:`artemis.model.moe` name for name, with the same tie rule, so the served plan is
the trained one: :func:`route` is the router's top-k gating (softmax over all private experts
reported, masked softmax for the choice, iterated ``argmax`` so the lowest index wins a tie,
renormalised gates), and :func:`dispatch_experts` is the paper's batch reallocation over every
row of a step at once: the (row, expert) assignments with a gate above 0 are sorted by expert
(a stable ``argsort``), split into consecutive blocks (``unique`` with counts, as
``unique_consecutive``), each expert runs once on its block, and the weighted outputs are
scattered back to their rows. An expert that no row needs does not run.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from concurrent.futures import Executor
from dataclasses import dataclass

import numpy as np

_MASKED_LOGIT = np.float32(-1e9)


@dataclass
class Routing:
    """Router decision for one step: weights [R,E] (softmax over all private experts),
    topk_indices [R,k] int64, gates [R,k] (the weights actually applied)."""

    weights: np.ndarray
    topk_indices: np.ndarray
    gates: np.ndarray


def softmax(logits: np.ndarray) -> np.ndarray:
    """Softmax over the last axis in float32, as torch computes it."""
    shifted = logits - logits.max(axis=-1, keepdims=True)
    exp = np.exp(shifted, dtype=np.float32)
    return exp / exp.sum(axis=-1, keepdims=True, dtype=np.float32)


def deterministic_topk(scores: np.ndarray, k: int) -> np.ndarray:
    """Indices [R,k] of the k largest scores (≥ 0); ties go to the lowest index."""
    picked = []
    remaining = scores.copy()
    rows = np.arange(scores.shape[0])
    for _ in range(k):
        index = np.argmax(remaining, axis=-1)
        picked.append(index)
        remaining[rows, index] = -1.0
    return np.stack(picked, axis=-1).astype(np.int64)


def route(logits: np.ndarray, route_mask: np.ndarray, top_k: int, normalize: bool) -> Routing:
    """Top-k gating of router ``logits`` [R,E] restricted to ``route_mask`` [R,E] (> 0 allowed)."""
    logits = np.asarray(logits, dtype=np.float32)
    weights = softmax(logits)
    masked = softmax(np.where(route_mask > 0, logits, _MASKED_LOGIT))
    indices = deterministic_topk(masked, top_k)
    gates = np.take_along_axis(masked, indices, axis=1)
    if normalize:
        gates = gates / np.maximum(gates.sum(axis=-1, keepdims=True), np.float32(1e-12))
    return Routing(weights=weights, topk_indices=indices, gates=gates.astype(np.float32))


@dataclass(frozen=True)
class ExpertBlock:
    """One expert's block of a step: the rows it runs on and each row's gate."""

    expert: int
    rows: np.ndarray
    gates: np.ndarray


def expert_blocks(routing: Routing) -> list[ExpertBlock]:
    """Batch reallocation: the (row, expert) assignments with a gate above 0, grouped by
    expert in ascending order; each row appears at most once per block."""
    rows, slots = np.nonzero(routing.gates > 0)
    experts = routing.topk_indices[rows, slots]
    order = np.argsort(experts, kind="stable")
    blocks, counts = np.unique(experts[order], return_counts=True)
    result, start = [], 0
    for expert, count in zip(blocks.tolist(), counts.tolist()):
        picked = order[start : start + count]
        result.append(
            ExpertBlock(
                expert=expert, rows=rows[picked], gates=routing.gates[rows[picked], slots[picked]]
            )
        )
        start += count
    return result


def combine(blocks: Sequence[ExpertBlock], outputs: Sequence[np.ndarray], rows: int) -> np.ndarray:
    """Scatter each block's gated outputs back to its rows: [rows, dim]."""
    combined = np.zeros((rows, outputs[0].shape[-1]), dtype=np.float32)
    for block, output in zip(blocks, outputs, strict=True):
        combined[block.rows] += block.gates[:, None] * output
    return combined


def dispatch_experts(
    run_expert: Callable[[int, np.ndarray], np.ndarray],
    routing: Routing,
    extra: Sequence[ExpertBlock] = (),
    pool: Executor | None = None,
) -> tuple[np.ndarray, list[ExpertBlock]]:
    """``Σ_j gates[:, j] · expert[topk[:, j]](rows)`` [R,dim], running each needed expert once,
    plus the ``extra`` blocks (the shared experts: every row, gate 1).

    ``run_expert(expert, rows)`` returns that expert's output [len(rows), dim] for those rows;
    with a ``pool`` the blocks of the step run concurrently, the largest submitted first. Also
    returns the blocks that ran.
    """
    blocks = [*expert_blocks(routing), *extra]
    if pool is None:
        outputs = [run_expert(b.expert, b.rows) for b in blocks]
    else:
        # Longest block first (rows as its cost), so the biggest one (with proposals, the
        # shared expert on every row) does not start last; combined in the block order.
        order = sorted(range(len(blocks)), key=lambda i: -len(blocks[i].rows))
        futures = {i: pool.submit(run_expert, blocks[i].expert, blocks[i].rows) for i in order}
        outputs = [futures[i].result() for i in range(len(blocks))]
    return combine(blocks, outputs, routing.gates.shape[0]), blocks
