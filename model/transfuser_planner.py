"""The Transfuser-style baseline planner: navsim's TransfuserAgent trajectory head (paper Table I).

One learned planning query is decoded by a transformer decoder against the BEV tokens plus an
ego-status token (navsim: ``Linear(8, d_model)``, in the key/value set with a learned
positional embedding), then an MLP maps it to all T poses at once, heading as π·tanh
(navsim's ``TrajectoryHead``). No autoregression, no MoE, no refinement: it is the
``planner.kind="transfuser"`` configuration of :class:`~artemis.model.artemis_model.ArtemisModel`,
on the same perception and trained with the same data, budget and L1 pose loss.

It returns the autoregressive planner's :class:`~artemis.model.planner.PlannerOutput` so the
model, losses and evaluation are shared: ``mu`` = ``waypoints`` = the poses, ``sigma`` ones
(no uncertainty: the ``transfuser`` preset gives the NLL weight 0), and a single "expert"
that is always chosen (router weights 1, top-1 index 0).

Where navsim decodes the trajectory query together with the 30 agent queries in one decoder,
here the agents are decoded by perception (as for ARTEMIS), so the planning query has its own
decoder of ``PlannerConfig.encoder_layers`` layers with the planner's width and heads.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn

from artemis.core.config import STATUS_DIM
from artemis.model.config import PlannerConfig
from artemis.model.planner import PlannerOutput, status_mask

POSE_DIM = 3


class TransfuserPlanner(nn.Module):
    """status token + BEV tokens → one decoded query → MLP → T poses."""

    num_experts = 1
    top_k = 1

    def __init__(self, config: PlannerConfig, num_bev_tokens: int) -> None:
        super().__init__()
        d = config.d_model
        self.config = config
        self.status_encoding = nn.Linear(STATUS_DIM, d)
        self.keyval_embedding = nn.Parameter(torch.randn(num_bev_tokens + 1, d) * 0.02)
        self.query = nn.Parameter(torch.randn(1, d) * 0.02)
        layer = nn.TransformerDecoderLayer(
            d, config.num_heads, config.d_ffn, config.dropout, batch_first=True
        )
        self.decoder = nn.TransformerDecoder(layer, max(config.encoder_layers, 1))
        self.head = nn.Sequential(
            nn.Linear(d, config.d_ffn),
            nn.ReLU(),
            nn.Linear(config.d_ffn, config.num_steps * POSE_DIM),
        )
        self.register_buffer(
            "waypoint_scale", torch.tensor(config.waypoint_scale), persistent=False
        )
        self.register_buffer("status_mask", status_mask(config), persistent=False)

    def encode_ego(self, status: Tensor) -> Tensor:
        """The ego-status token [B,D] (navsim's ``_status_encoding``)."""
        if status.ndim != 2 or status.shape[1] != STATUS_DIM:
            raise ValueError(f"status must be [B,{STATUS_DIM}], got {tuple(status.shape)}")
        return self.status_encoding(status * self.status_mask)

    def poses(self, bev_tokens: Tensor, ego_query: Tensor) -> tuple[Tensor, Tensor]:
        """(poses [B,T,3], the decoded planning query [B,D])."""
        batch = bev_tokens.shape[0]
        keyval = torch.cat([bev_tokens, ego_query[:, None]], dim=1) + self.keyval_embedding
        query = self.decoder(self.query.expand(batch, -1, -1), keyval)[:, 0]
        raw = self.head(query).reshape(batch, self.config.num_steps, POSE_DIM)
        # x, y in units of waypoint_scale (as the Gaussian head), heading as navsim: π·tanh.
        xy = raw[..., :2] * self.waypoint_scale[:2]
        heading = math.pi * torch.tanh(raw[..., 2:3])
        return torch.cat([xy, heading], dim=-1), query

    def forward(
        self, bev_tokens: Tensor, ego_query: Tensor, route_mask: Tensor, noise: Tensor | None
    ) -> PlannerOutput:
        """The same signature as the ARTEMIS planner; ``route_mask`` and ``noise`` are unused
        (one deterministic plan)."""
        if bev_tokens.ndim != 3 or bev_tokens.shape[2] != self.config.d_model:
            raise ValueError(
                f"bev_tokens must be [B,N,{self.config.d_model}], got {tuple(bev_tokens.shape)}"
            )
        poses, query = self.poses(bev_tokens, ego_query)
        batch, steps = poses.shape[:2]
        return PlannerOutput(
            mu=poses,
            sigma=torch.ones_like(poses),
            waypoints=poses,
            router_weights=poses.new_ones(batch, steps, 1),
            topk_indices=torch.zeros(batch, steps, 1, dtype=torch.int64, device=poses.device),
            ego_query=query,
        )
