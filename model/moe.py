"""DeepSeekMoE-style block of the ARTEMIS planner (paper §III-A2, §III-B2).

``O = Σ_{i∈topk} g_i·E_i(F_bev, C_t) + Σ_shared E_s(F_bev, C_t) + C_t``; no load-balancing loss.

Choices where the paper is silent:

* **Expert internals.** Every expert (shared or private, same structure as the authors state)
  is ``PlannerConfig.expert_layers`` pre-norm decoder layers: self-attention over C_t (padded
  slots masked), cross-attention to F_bev, FFN, then a final LayerNorm. This is the navsim /
  DiffusionDrive decoder layer, the closest public relative.
* **Gates.** The router's softmax over all private experts is the reported distribution;
  the route mask restricts the candidates (masked softmax), the top-k is taken by iterated
  ``argmax`` (the lowest index wins a tie, in torch and in ONNX alike) and the picked weights
  are renormalised to sum to 1 (``normalize_topk``). With renormalised gates the paper's
  batch-reallocation equation ``Σ g_ij (E_j + E_shared + C_t)`` equals the DeepSeekMoE sum
  above, and a one-hot (forced / command) mask gives its expert weight exactly 1.
* **Dispatch.** Three implementations of ``Σ g_i·E_i`` behind :func:`dispatch_experts`:
  ``batch-reallocation`` (the paper's sort / unique_consecutive / inverse permutation, over
  all top-k slots at once so each expert runs once per step),
  ``dense`` (all experts on all samples, weighted; no data-dependent shapes, the exported one)
  and ``per-sample`` (the naive loop the paper compares against).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import get_args

import torch
from torch import Tensor, nn

from artemis.model.attention import attend, key_values, merged_key_values, split_heads
from artemis.model.config import Dispatch, PlannerConfig

DISPATCH_MODES: tuple[str, ...] = get_args(Dispatch)
_MASKED_LOGIT = -1e9


class ExpertLayer(nn.Module):
    """Pre-norm decoder layer: self-attention over the context, cross-attention to BEV, FFN.

    The cross-attention's keys and values depend on F_bev alone (its queries are normed, its
    memory is not), so :meth:`bev_key_values` can compute them once per plan and
    :meth:`forward_cached` reuse them at every step; :meth:`forward` is the two in sequence.
    """

    def __init__(self, d_model: int, num_heads: int, d_ffn: int, dropout: float) -> None:
        super().__init__()
        self.norm_self = nn.LayerNorm(d_model)
        self.self_attn = nn.MultiheadAttention(d_model, num_heads, dropout, batch_first=True)
        self.norm_cross = nn.LayerNorm(d_model)
        self.cross_attn = nn.MultiheadAttention(d_model, num_heads, dropout, batch_first=True)
        self.norm_ffn = nn.LayerNorm(d_model)
        self.ffn = nn.Sequential(
            nn.Linear(d_model, d_ffn),
            nn.GELU(),
            nn.Dropout(dropout),
            nn.Linear(d_ffn, d_model),
        )
        self.dropout = nn.Dropout(dropout)

    def bev_key_values(self, bev: Tensor) -> tuple[Tensor, Tensor]:
        """The cross-attention's keys and values of bev [B,N,D]: two [B,H,N,D/H]."""
        return key_values(self.cross_attn, bev)

    def forward_cached(
        self,
        context: Tensor,
        bev_keys: Tensor,
        bev_values: Tensor,
        attn_bias: Tensor | None,
        last_row_only: bool = False,
    ) -> Tensor:
        """context [B,L,D] with the BEV keys/values [B,H,N,D/H]; attn_bias [B,L] additive key
        bias or None (no padded slot). ``last_row_only`` computes the output row L-1 alone
        ([B,1,D]): every row still serves as a key and value of the self-attention."""
        h = self.norm_self(context)
        bias = None if attn_bias is None else attn_bias[:, None, None, :]
        query, residual = (h[:, -1:], context[:, -1:]) if last_row_only else (h, context)
        self_keys, self_values = key_values(self.self_attn, h)
        x = residual + self.dropout(attend(self.self_attn, query, self_keys, self_values, bias))
        x = x + self.dropout(attend(self.cross_attn, self.norm_cross(x), bev_keys, bev_values))
        return x + self.dropout(self.ffn(self.norm_ffn(x)))

    def forward(self, context: Tensor, bev: Tensor, attn_bias: Tensor) -> Tensor:
        return self.forward_cached(context, *self.bev_key_values(bev), attn_bias)


class Expert(nn.Module):
    """One expert E(F_bev, C_t): a stack of :class:`ExpertLayer` and a final LayerNorm."""

    def __init__(self, config: PlannerConfig) -> None:
        super().__init__()
        self.layers = nn.ModuleList(
            ExpertLayer(config.d_model, config.num_heads, config.d_ffn, config.dropout)
            for _ in range(config.expert_layers)
        )
        self.norm = nn.LayerNorm(config.d_model)

    def forward(self, bev: Tensor, context: Tensor, attn_bias: Tensor) -> Tensor:
        """bev [B,N,D], context [B,L,D], attn_bias [B,L] additive key bias (0 keeps a slot)."""
        for layer in self.layers:
            context = layer(context, bev, attn_bias)
        return self.norm(context)

    def bev_key_values(self, bev: Tensor) -> tuple[Tensor, Tensor]:
        """Every layer's cross-attention keys and values, heads not split (the serving
        layout): two [B,layers,N,D]."""
        pairs = [merged_key_values(layer.cross_attn, bev) for layer in self.layers]
        return torch.stack([k for k, _ in pairs], dim=1), torch.stack([v for _, v in pairs], dim=1)

    def forward_last_row(self, context: Tensor, bev_keys: Tensor, bev_values: Tensor) -> Tensor:
        """The output at the last row of an unpadded context [B,L,D] -> [B,D] (serving).

        Equal to ``forward(...)[:, L-1]`` when the slots after L-1 are masked out there: a
        masked key gets softmax weight exactly 0, and rows after L-1 never reach row L-1.
        bev_keys / bev_values [B,layers,N,D] from :meth:`bev_key_values`: each layer splits
        its own heads, so the exported attention can take them merged.
        """
        last = len(self.layers) - 1
        for i, layer in enumerate(self.layers):
            heads = layer.cross_attn.num_heads
            keys, values = split_heads(bev_keys[:, i], heads), split_heads(bev_values[:, i], heads)
            context = layer.forward_cached(context, keys, values, None, last_row_only=i == last)
        return self.norm(context[:, -1])


class Router(nn.Module):
    """Two MLPs on Q_r = [TE_t, Q_s, Q_t]: the first reduces the dimension, the second scores."""

    def __init__(self, config: PlannerConfig) -> None:
        super().__init__()
        hidden = config.router_hidden
        self.reduce = nn.Sequential(nn.Linear(3 * config.d_model, hidden), nn.GELU())
        self.score = nn.Sequential(
            nn.Linear(hidden, hidden), nn.GELU(), nn.Linear(hidden, config.num_private_experts)
        )

    def forward(self, routing_query: Tensor) -> Tensor:
        """routing_query [B,3D] -> logits [B,E]."""
        return self.score(self.reduce(routing_query))


@dataclass
class Routing:
    """Router decision for one step: weights [B,E] (softmax over all private experts),
    topk_indices [B,k] int64, gates [B,k] (the weights actually applied)."""

    weights: Tensor
    topk_indices: Tensor
    gates: Tensor


def deterministic_topk(scores: Tensor, k: int) -> Tensor:
    """Indices [B,k] of the k largest scores (≥ 0); ties go to the lowest index.

    Iterated ``argmax`` returns the first maximum in torch and in ONNX ArgMax (default
    ``select_last_index=0``), unlike ``torch.topk`` whose tie order is unspecified.
    """
    picked = []
    remaining = scores
    experts = torch.arange(scores.shape[-1], device=scores.device)
    for _ in range(k):
        index = torch.argmax(remaining, dim=-1)
        picked.append(index)
        remaining = torch.where(experts == index[:, None], -1.0, remaining)
    return torch.stack(picked, dim=-1)


def route(logits: Tensor, route_mask: Tensor, top_k: int, normalize: bool) -> Routing:
    """Top-k gating of router ``logits`` [B,E] restricted to ``route_mask`` [B,E] (> 0 allowed).

    An all-ones mask is learned routing; a one-hot mask forces that expert with weight 1.
    """
    weights = torch.softmax(logits, dim=-1)
    masked = torch.softmax(torch.where(route_mask > 0, logits, _MASKED_LOGIT), dim=-1)
    indices = deterministic_topk(masked, top_k)
    gates = torch.gather(masked, 1, indices)
    if normalize:
        gates = gates / gates.sum(dim=-1, keepdim=True).clamp_min(1e-12)
    return Routing(weights=weights, topk_indices=indices, gates=gates)


def _dispatch_dense(
    experts: nn.ModuleList, bev: Tensor, context: Tensor, bias: Tensor, routing: Routing
) -> Tensor:
    """Every expert on every sample, weighted by its (possibly zero) gate: static shapes."""
    num = len(experts)
    ids = torch.arange(num, device=context.device)
    one_hot = (routing.topk_indices[..., None] == ids).to(context.dtype)  # [B,k,E]
    weight = (one_hot * routing.gates[..., None]).sum(dim=1)  # [B,E]
    outputs = torch.stack([expert(bev, context, bias) for expert in experts], dim=1)
    return (outputs * weight[:, :, None, None]).sum(dim=1)


def _dispatch_batch_reallocation(
    experts: nn.ModuleList, bev: Tensor, context: Tensor, bias: Tensor, routing: Routing
) -> Tensor:
    """The paper's batch reallocation over every top-k slot at once: the (sample, expert)
    assignments are sorted by expert (π, a stable argsort), split into consecutive blocks
    (unique_consecutive), each expert runs once on its block, and the outputs weighted by
    g_ij are scattered back (the inverse permutation, as an index_add). A sample appears at
    most once per block (its top-k experts differ). Experts that receive no sample are not
    run, nor are assignments whose gate is exactly 0 (the second pick of a one-hot route
    mask: its gate and gradient are 0). ``artemis.service.moe`` mirrors this in numpy."""
    rows, slots = torch.nonzero(routing.gates > 0, as_tuple=True)
    assigned = routing.topk_indices[rows, slots]
    order = torch.argsort(assigned, stable=True)
    rows, slots = rows[order], slots[order]
    blocks, counts = torch.unique_consecutive(assigned[order], return_counts=True)
    outputs, start = [], 0
    for expert_id, count in zip(blocks.tolist(), counts.tolist()):
        picked = rows[start : start + count]
        outputs.append(experts[expert_id](bev[picked], context[picked], bias[picked]))
        start += count
    combined = torch.zeros_like(context)
    if not outputs:
        return combined
    weighted = routing.gates[rows, slots, None, None] * torch.cat(outputs, dim=0)
    return combined.index_add(0, rows, weighted)


def _dispatch_per_sample(
    experts: nn.ModuleList, bev: Tensor, context: Tensor, bias: Tensor, routing: Routing
) -> Tensor:
    """The naive reference: a Python loop over samples and their top-k experts."""
    rows = []
    for b in range(context.shape[0]):
        row = torch.zeros_like(context[b : b + 1])
        for slot in range(routing.topk_indices.shape[1]):
            if not routing.gates[b, slot] > 0:
                continue
            expert = experts[int(routing.topk_indices[b, slot])]
            out = expert(bev[b : b + 1], context[b : b + 1], bias[b : b + 1])
            row = row + routing.gates[b, slot] * out
        rows.append(row)
    return torch.cat(rows, dim=0)


_DISPATCHERS = {
    "dense": _dispatch_dense,
    "batch-reallocation": _dispatch_batch_reallocation,
    "per-sample": _dispatch_per_sample,
}


def dispatch_experts(
    mode: str,
    experts: nn.ModuleList,
    bev: Tensor,
    context: Tensor,
    attn_bias: Tensor,
    routing: Routing,
) -> Tensor:
    """``Σ_j gates[:, j] · experts[topk[:, j]](bev, context)`` by the chosen implementation."""
    if mode not in _DISPATCHERS:
        raise ValueError(f"unknown MoE dispatch {mode!r}; expected one of {DISPATCH_MODES}")
    return _DISPATCHERS[mode](experts, bev, context, attn_bias, routing)


@dataclass
class MoEOutput:
    """output [B,L,D]; routing as decided (a single dense expert reports weight 1 on index 0)."""

    output: Tensor
    routing: Routing


class MoEBlock(nn.Module):
    """Router + shared experts + private experts with selectable dispatch."""

    def __init__(self, config: PlannerConfig) -> None:
        super().__init__()
        if not 1 <= config.top_k <= config.num_private_experts:
            raise ValueError(
                f"planner.top_k={config.top_k} must be in 1..num_private_experts="
                f"{config.num_private_experts}"
            )
        if config.dispatch not in DISPATCH_MODES:
            raise ValueError(
                f"planner.dispatch={config.dispatch!r}; expected one of {DISPATCH_MODES}"
            )
        self.top_k = config.top_k
        self.normalize = config.normalize_topk
        self.dispatch = config.dispatch
        self.router = Router(config)
        self.shared = nn.ModuleList(Expert(config) for _ in range(config.num_shared_experts))
        self.private = nn.ModuleList(Expert(config) for _ in range(config.num_private_experts))

    @property
    def num_private(self) -> int:
        return len(self.private)

    def forward(
        self,
        bev: Tensor,
        context: Tensor,
        attn_bias: Tensor,
        routing_query: Tensor,
        route_mask: Tensor,
    ) -> MoEOutput:
        """bev [B,N,D], context C_t [B,L,D], attn_bias [B,L], routing_query Q_r [B,3D],
        route_mask [B,E] -> O [B,L,D]."""
        routing = route(self.router(routing_query), route_mask, self.top_k, self.normalize)
        out = dispatch_experts(self.dispatch, self.private, bev, context, attn_bias, routing)
        for expert in self.shared:
            out = out + expert(bev, context, attn_bias)
        return MoEOutput(output=out + context, routing=routing)


class DenseExpertBlock(nn.Module):
    """The ``use_moe=False`` ablation: one dense expert, ``O = E(F_bev, C_t) + C_t``."""

    def __init__(self, config: PlannerConfig) -> None:
        super().__init__()
        self.expert = Expert(config)

    @property
    def num_private(self) -> int:
        return 1

    def forward(
        self,
        bev: Tensor,
        context: Tensor,
        attn_bias: Tensor,
        routing_query: Tensor,
        route_mask: Tensor,
    ) -> MoEOutput:
        ones = torch.ones_like(routing_query[:, :1])
        routing = Routing(
            weights=ones,
            topk_indices=torch.zeros_like(ones, dtype=torch.int64),
            gates=ones,
        )
        return MoEOutput(output=self.expert(bev, context, attn_bias) + context, routing=routing)


def build_moe(config: PlannerConfig) -> MoEBlock | DenseExpertBlock:
    """The MoE block, or the single dense expert of the ``use_moe=False`` ablation."""
    return MoEBlock(config) if config.use_moe else DenseExpertBlock(config)


def learned_route_mask(batch: int, num_experts: int, device: torch.device | None = None) -> Tensor:
    """All ones: the router's learned top-k over every private expert."""
    return torch.ones(batch, num_experts, device=device)


def forced_route_mask(
    batch: int, num_experts: int, expert: int, device: torch.device | None = None
) -> Tensor:
    """One-hot on ``expert``: that expert alone, with gate 1."""
    if not 0 <= expert < num_experts:
        raise ValueError(f"forced expert {expert} is not in 0..{num_experts - 1}")
    mask = torch.zeros(batch, num_experts, device=device)
    mask[:, expert] = 1.0
    return mask


def command_route_mask(status: Tensor, config: PlannerConfig, num_experts: int) -> Tensor:
    """One-hot from the driving command (status[:, :4]) through ``config.command_experts``."""
    if len(config.command_experts) != 4:
        raise ValueError("planner.command_experts needs one expert per command (4 entries)")
    bad = [e for e in config.command_experts if not 0 <= e < num_experts]
    if bad:
        raise ValueError(f"planner.command_experts {bad} not in 0..{num_experts - 1}")
    table = torch.tensor(config.command_experts, device=status.device)
    experts = table[torch.argmax(status[:, :4], dim=-1)]
    return (experts[:, None] == torch.arange(num_experts, device=status.device)).float()


def default_route_mask(config: PlannerConfig, status: Tensor, num_experts: int) -> Tensor:
    """The route mask of ``config.routing`` (learned / forced / command) for a batch."""
    batch, device = status.shape[0], status.device
    if config.routing == "learned" or num_experts == 1:
        return learned_route_mask(batch, num_experts, device)
    if config.routing == "forced":
        return forced_route_mask(batch, num_experts, config.forced_expert, device)
    if config.routing == "command":
        return command_route_mask(status, config, num_experts)
    raise ValueError(f"planner.routing={config.routing!r}; expected learned, forced or command")


def check_route_mask_shape(route_mask: Tensor, batch: int, num_experts: int) -> None:
    """Static check (no host sync, safe inside ``forward``): route_mask is [B,E]."""
    if route_mask.shape != (batch, num_experts):
        raise ValueError(
            f"route_mask has shape {tuple(route_mask.shape)}, expected ({batch}, {num_experts})"
        )


def validate_route_mask(route_mask: Tensor, batch: int, num_experts: int) -> None:
    """Eager check of a caller-supplied mask (syncs with the device, so call it where a mask
    enters from outside, never inside ``forward``): shape [B,E], finite, one allowed expert
    per row."""
    check_route_mask_shape(route_mask, batch, num_experts)
    if not torch.isfinite(route_mask).all():
        raise ValueError("route_mask contains non-finite values")
    empty = (route_mask <= 0).all(dim=-1)
    if empty.any():
        rows = torch.nonzero(empty).flatten().tolist()
        raise ValueError(f"route_mask rows {rows} allow no expert (need at least one entry > 0)")
