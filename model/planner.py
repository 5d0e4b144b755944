"""Autoregressive MoE planner of ARTEMIS (paper §III-B2).

One decoder step (:meth:`AutoregressivePlanner.step`) is a pure tensor function with the step
index as a tensor input; the 8-step loop (:meth:`AutoregressivePlanner.forward`) calls it, so
training and evaluation run the same code; the serving graphs export its pieces
(:meth:`AutoregressivePlanner.step_context`, the experts, :meth:`AutoregressivePlanner.step_head`).

Indexing: the buffer holds T planning queries Q_1..Q_T (slots 0..T-1), initialised as learned
queries plus the positional embedding (added once, here only). Step t (0-based) encodes the
buffer with a causal mask, builds C_t = [TE_t, Q_s, Q_1..Q_T] where the slots after t are
masked out of every attention (fixed shapes, same result as the variable-length C_t), runs the
MoE block and reads its output at slot t — the position whose successor is planned — as
Q_{t+1}. The Gaussian head turns Q_{t+1} into μ_t, σ_t and y_t = μ_t + σ_t·noise_t; Q_{t+1}
replaces slot t+1 (the last step has no slot left and changes nothing).

Choices where the paper is silent:

* ``waypoint_feedback="embed"`` (default): the waypoint y_t (the mean, or the sample when noise
  is given) is embedded by a linear layer (after dividing by ``waypoint_scale``) and added to
  Q_{t+1} before it is stored, so later steps are conditioned on y_<t as p(y_t | y_<t, S)
  states and a sampled plan stays self-consistent; ``"none"`` feeds back the query only.
  The loop feeds back its own outputs in training too (no teacher forcing), so training and
  inference run the same computation.
* The Gaussian head is an MLP on Q_{t+1}: μ for x, y as is and heading as π·tanh (Transfuser's
  convention), σ = softplus + ``min_sigma``.
* ``autoregressive=False`` (ablation) is a one-shot head: the encoder sees all T queries, the
  MoE block runs once with TE_0 and the routing query [TE_0, Q_s, mean(Q)], and the head reads
  all T positions.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch
from torch import Tensor, nn

from artemis.core.config import STATUS_ACCELERATION, STATUS_DIM
from artemis.model.attention import attend, key_values
from artemis.model.config import PlannerConfig
from artemis.model.moe import DISPATCH_MODES, build_moe, check_route_mask_shape

_NEG = -1e9
CONTEXT_PREFIX = 2  # TE_t and Q_s precede the planning queries in C_t


def status_mask(config: PlannerConfig) -> Tensor:
    """[STATUS_DIM] ones, with zeros at the acceleration where ``config.ego_acceleration`` is
    off: the status encoder's input is ``status * mask``, one graph for both settings."""
    mask = torch.ones(STATUS_DIM)
    if not config.ego_acceleration:
        mask[STATUS_ACCELERATION] = 0.0
    return mask


class StepOutput(NamedTuple):
    """One decoder step (``query`` is Q_{t+1}, the ego planning query after the last step)."""

    next_queries: Tensor  # [B,T,D] buffer with slot t+1 replaced
    mu: Tensor  # [B,3]
    sigma: Tensor  # [B,3]
    waypoint: Tensor  # [B,3]
    router_weights: Tensor  # [B,E] softmax over all private experts
    topk_indices: Tensor  # [B,k] int64
    query: Tensor  # [B,D] Q_{t+1} as produced (the ego planning query of the last step)


class PlannerOutput(NamedTuple):
    """The whole plan: per-step values stacked along dim 1."""

    mu: Tensor  # [B,T,3]
    sigma: Tensor  # [B,T,3]
    waypoints: Tensor  # [B,T,3]
    router_weights: Tensor  # [B,T,E]
    topk_indices: Tensor  # [B,T,k]
    ego_query: Tensor  # [B,D] the last planning query


class EncoderLayer(nn.Module):
    """Pre-norm transformer encoder layer with an additive attention mask [L,L] (or None)."""

    def __init__(self, d_model: int, num_heads: int, d_ffn: int, dropout: float) -> None:
        super().__init__()
        self.norm_attn = nn.LayerNorm(d_model)
        self.attn = nn.MultiheadAttention(d_model, num_heads, dropout, batch_first=True)
        self.norm_ffn = nn.LayerNorm(d_model)
        self.ffn = nn.Sequential(
            nn.Linear(d_model, d_ffn), nn.GELU(), nn.Dropout(dropout), nn.Linear(d_ffn, d_model)
        )
        self.dropout = nn.Dropout(dropout)

    def forward(self, x: Tensor, attn_mask: Tensor | None) -> Tensor:
        h = self.norm_attn(x)
        x = x + self.dropout(attend(self.attn, h, *key_values(self.attn, h), attn_mask))
        return x + self.dropout(self.ffn(self.norm_ffn(x)))


class GaussianHead(nn.Module):
    """MLP: query [B,...,D] -> μ, σ [B,...,3] for (x, y, heading).

    x, y and their σ come out in units of ``scale`` (``PlannerConfig.waypoint_scale``, 32 m as
    Transfuser's tanh·32 agent head): a freshly initialised layer then spans tens of metres, where
    raw metres would take thousands of Adam steps to reach a 4 s waypoint at speed.
    """

    def __init__(
        self, d_model: int, hidden: int, min_sigma: float, scale: tuple[float, float, float]
    ) -> None:
        super().__init__()
        self.mlp = nn.Sequential(
            nn.Linear(d_model, hidden), nn.GELU(), nn.Linear(hidden, hidden), nn.GELU()
        )
        self.out = nn.Linear(hidden, 6)
        self.min_sigma = min_sigma
        self.register_buffer("scale", torch.tensor(scale), persistent=False)

    def forward(self, query: Tensor) -> tuple[Tensor, Tensor]:
        raw = self.out(self.mlp(query))
        xy, heading, raw_sigma = raw[..., :2], raw[..., 2:3], raw[..., 3:]
        mu = torch.cat([xy * self.scale[:2], math.pi * torch.tanh(heading)], dim=-1)
        sigma = nn.functional.softplus(raw_sigma) * self.scale + self.min_sigma
        return mu, sigma


class AutoregressivePlanner(nn.Module):
    """Ego MLP, query buffer, causal encoder, time embedding, MoE block, Gaussian head."""

    def __init__(self, config: PlannerConfig) -> None:
        super().__init__()
        if config.num_steps < 1:
            raise ValueError(f"planner.num_steps={config.num_steps} must be >= 1")
        if config.d_model % config.num_heads:
            raise ValueError(
                f"planner.d_model={config.d_model} is not divisible by num_heads={config.num_heads}"
            )
        if config.waypoint_feedback not in ("embed", "none"):
            raise ValueError(
                f"planner.waypoint_feedback={config.waypoint_feedback!r}; expected embed or none"
            )
        d, steps = config.d_model, config.num_steps
        self.config = config
        self.ego_mlp = nn.Sequential(nn.Linear(STATUS_DIM, d), nn.ReLU(), nn.Linear(d, d))
        self.query_embed = nn.Parameter(torch.randn(steps, d) * 0.02)
        self.pos_embed = nn.Parameter(torch.randn(steps, d) * 0.02)
        self.time_embed = nn.Embedding(steps, d)
        self.encoder = nn.ModuleList(
            EncoderLayer(d, config.num_heads, config.d_ffn, config.dropout)
            for _ in range(config.encoder_layers)
        )
        self.encoder_norm = nn.LayerNorm(d)
        self.moe = build_moe(config)
        self.head = GaussianHead(d, config.head_hidden, config.min_sigma, config.waypoint_scale)
        self.waypoint_embed = nn.Linear(3, d) if config.waypoint_feedback == "embed" else None
        causal = torch.triu(torch.full((steps, steps), _NEG), diagonal=1)
        self.register_buffer("causal_mask", causal, persistent=False)
        self.register_buffer(
            "waypoint_scale", torch.tensor(config.waypoint_scale), persistent=False
        )
        self.register_buffer("status_mask", status_mask(config), persistent=False)

    @property
    def num_experts(self) -> int:
        """Private experts the router chooses among (1 for the no-MoE ablation)."""
        return self.moe.num_private

    @property
    def top_k(self) -> int:
        return self.config.top_k if self.config.use_moe else 1

    def set_dispatch(self, mode: str) -> None:
        """Switch the MoE dispatch implementation (export uses ``dense``)."""
        if mode not in DISPATCH_MODES:
            raise ValueError(f"unknown MoE dispatch {mode!r}; expected one of {DISPATCH_MODES}")
        if self.config.use_moe:
            self.moe.dispatch = mode

    def encode_ego(self, status: Tensor) -> Tensor:
        """Q_s from the current ego status only: status [B,8] -> [B,D]."""
        if status.ndim != 2 or status.shape[1] != STATUS_DIM:
            raise ValueError(f"status must be [B,{STATUS_DIM}], got {tuple(status.shape)}")
        return self.ego_mlp(status * self.status_mask)

    def initial_queries(self, batch: int) -> Tensor:
        """The query buffer [B,T,D]: learned queries plus the positional embedding (once)."""
        return (self.query_embed + self.pos_embed).unsqueeze(0).expand(batch, -1, -1)

    def _encode(self, queries: Tensor, attn_mask: Tensor | None) -> Tensor:
        for layer in self.encoder:
            queries = layer(queries, attn_mask)
        return self.encoder_norm(queries)

    def _feedback(self, query: Tensor, waypoint: Tensor) -> Tensor:
        if self.waypoint_embed is None:
            return query
        return query + self.waypoint_embed(waypoint / self.waypoint_scale)

    @staticmethod
    def _context(time: Tensor, ego_query: Tensor, encoded: Tensor) -> Tensor:
        """C_t = [TE_t, Q_s, Q_1..]: [B, 2 + slots, D]."""
        return torch.cat([time[:, None], ego_query[:, None], encoded], dim=1)

    def step_head(self, query: Tensor, noise: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """Q_{t+1} [B,D] -> μ_t, σ_t, y_t = μ_t + σ_t·noise [B,3] and the query to store in
        slot t+1 (Q_{t+1} with the waypoint fed back)."""
        mu, sigma = self.head(query)
        waypoint = mu + sigma * noise
        return mu, sigma, waypoint, self._feedback(query, waypoint)

    def step_context(
        self, filled: Tensor, ego_query: Tensor, step: Tensor
    ) -> tuple[Tensor, Tensor]:
        """The serving form of a step's context: the filled slots only, no padding.

        filled [B,t+1,D] (the buffer's slots 0..t), ego_query [B,D], step (int64 scalar t) ->
        C_t [B,t+3,D] and the router logits [B,E]. The encoder is causal and the slots after t
        are masked out of every attention in :meth:`step`, so this C_t is :meth:`step`'s with
        the masked rows dropped, and an expert's output at its last row is :meth:`step`'s
        Q_{t+1}.
        """
        batch, length, d = filled.shape
        slots = torch.arange(length, device=filled.device)
        causal = torch.where(slots[None, :] > slots[:, None], _NEG, 0.0).to(filled.dtype)
        encoded = self._encode(filled, causal)
        time = self.time_embed(step.reshape(1)).expand(batch, d)
        routing_query = torch.cat([time, ego_query, encoded[:, -1]], dim=-1)
        return self._context(time, ego_query, encoded), self.moe.router(routing_query)

    def step(
        self,
        bev_tokens: Tensor,
        ego_query: Tensor,
        queries: Tensor,
        step: Tensor,
        route_mask: Tensor,
        noise: Tensor,
    ) -> StepOutput:
        """One autoregressive step; ``step`` is an int64 scalar tensor in 0..T-1.

        bev_tokens [B,N,D], ego_query Q_s [B,D], queries [B,T,D], route_mask [B,E] (> 0 =
        allowed), noise [B,3] (zeros for the mean). Pure tensor function (exportable).
        """
        batch, steps, d = queries.shape
        index = step.reshape(1)
        positions = torch.arange(steps, device=queries.device)
        encoded = self._encode(queries, self.causal_mask)
        time = self.time_embed(index).expand(batch, d)
        context = self._context(time, ego_query, encoded)
        slot_bias = torch.where(positions <= step, 0.0, _NEG).to(queries.dtype)
        prefix = torch.zeros(CONTEXT_PREFIX, dtype=queries.dtype, device=queries.device)
        key_bias = torch.cat([prefix, slot_bias]).expand(batch, steps + CONTEXT_PREFIX)
        current = torch.index_select(encoded, 1, index).squeeze(1)
        routing_query = torch.cat([time, ego_query, current], dim=-1)
        moe = self.moe(bev_tokens, context, key_bias, routing_query, route_mask)
        query = torch.index_select(moe.output, 1, index + CONTEXT_PREFIX).squeeze(1)
        mu, sigma, waypoint, stored = self.step_head(query, noise)
        replace = (positions == step + 1)[None, :, None]
        next_queries = torch.where(replace, stored[:, None], queries)
        return StepOutput(
            next_queries=next_queries,
            mu=mu,
            sigma=sigma,
            waypoint=waypoint,
            router_weights=moe.routing.weights,
            topk_indices=moe.routing.topk_indices,
            query=query,
        )

    def one_shot(
        self, bev_tokens: Tensor, ego_query: Tensor, route_mask: Tensor, noise: Tensor
    ) -> PlannerOutput:
        """The ``autoregressive=False`` ablation: all T waypoints from one MoE pass."""
        batch, steps = bev_tokens.shape[0], self.config.num_steps
        encoded = self._encode(self.initial_queries(batch), None)
        time = self.time_embed.weight[:1].expand(batch, -1)
        context = self._context(time, ego_query, encoded)
        key_bias = torch.zeros(context.shape[:2], dtype=context.dtype, device=context.device)
        routing_query = torch.cat([time, ego_query, encoded.mean(dim=1)], dim=-1)
        moe = self.moe(bev_tokens, context, key_bias, routing_query, route_mask)
        queries = moe.output[:, CONTEXT_PREFIX:]
        mu, sigma = self.head(queries)

        def per_step(x: Tensor) -> Tensor:
            return x[:, None].expand(batch, steps, *x.shape[1:])

        return PlannerOutput(
            mu=mu,
            sigma=sigma,
            waypoints=mu + sigma * noise,
            router_weights=per_step(moe.routing.weights),
            topk_indices=per_step(moe.routing.topk_indices),
            ego_query=queries.mean(dim=1),
        )

    def forward(
        self, bev_tokens: Tensor, ego_query: Tensor, route_mask: Tensor, noise: Tensor | None
    ) -> PlannerOutput:
        """The T-step plan. noise [B,T,3] or None (the mean at every step).

        Only shapes are checked here (no host sync); mask values are checked where a mask
        enters from outside (:func:`artemis.model.moe.validate_route_mask`).
        """
        batch, steps = bev_tokens.shape[0], self.config.num_steps
        if bev_tokens.ndim != 3 or bev_tokens.shape[2] != self.config.d_model:
            raise ValueError(
                f"bev_tokens must be [B,N,{self.config.d_model}], got {tuple(bev_tokens.shape)}"
            )
        if noise is None:
            noise = bev_tokens.new_zeros(batch, steps, 3)
        if noise.shape != (batch, steps, 3):
            raise ValueError(f"noise must be [{batch},{steps},3], got {tuple(noise.shape)}")
        check_route_mask_shape(route_mask, batch, self.num_experts)
        if not self.config.autoregressive:
            return self.one_shot(bev_tokens, ego_query, route_mask, noise)
        queries = self.initial_queries(batch)
        outputs: list[StepOutput] = []
        for t in range(steps):
            step = torch.tensor(t, dtype=torch.int64, device=bev_tokens.device)
            out = self.step(bev_tokens, ego_query, queries, step, route_mask, noise[:, t])
            queries = out.next_queries
            outputs.append(out)
        return PlannerOutput(
            mu=torch.stack([o.mu for o in outputs], dim=1),
            sigma=torch.stack([o.sigma for o in outputs], dim=1),
            waypoints=torch.stack([o.waypoint for o in outputs], dim=1),
            router_weights=torch.stack([o.router_weights for o in outputs], dim=1),
            topk_indices=torch.stack([o.topk_indices for o in outputs], dim=1),
            ego_query=outputs[-1].query,
        )
