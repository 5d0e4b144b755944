"""The assembled ARTEMIS network: Transfuser perception → autoregressive MoE planner → refinement.

``forward(camera, lidar, status, route_mask=None, noise=None)`` returns the prediction dict the
losses consume (``trajectory``, ``mu``, ``sigma``, ``bev_semantic``, ``agent_states``,
``agent_logits``) plus ``initial_trajectory`` (before refinement), ``router_weights`` [B,T,E],
``topk_indices`` [B,T,k] and ``ego_query`` [B,D]. :meth:`ArtemisModel.propose` adds the
proposal of every private expert from the same decoder calls (routed run and E forced runs
stacked along the batch).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import torch
from torch import Tensor, nn

from artemis.model.config import ArtemisConfig
from artemis.model.moe import default_route_mask, forced_route_mask, validate_route_mask
from artemis.model.planner import AutoregressivePlanner, PlannerOutput
from artemis.model.refinement import TrajectoryRefinement
from artemis.model.transfuser import TransfuserPerception
from artemis.model.transfuser_planner import TransfuserPlanner


def _validate(config: ArtemisConfig) -> None:
    perception, planner = config.perception, config.planner
    if perception.d_model != planner.d_model:
        raise ValueError(
            f"perception.d_model={perception.d_model} must equal planner.d_model="
            f"{planner.d_model}: the planner attends to the BEV tokens and agent queries"
        )
    if planner.num_steps != config.features.trajectory.num_poses:
        raise ValueError(
            f"planner.num_steps={planner.num_steps} must equal "
            f"features.trajectory.num_poses={config.features.trajectory.num_poses}"
        )
    if planner.routing == "forced" and not 0 <= planner.forced_expert < (
        planner.num_private_experts
    ):
        raise ValueError(
            f"planner.forced_expert={planner.forced_expert} is not in "
            f"0..{planner.num_private_experts - 1}"
        )


class ArtemisModel(nn.Module):
    """camera [B,3,H,W], lidar [B,C,Hl,Wl], status [B,8] → predictions."""

    def __init__(self, config: ArtemisConfig) -> None:
        super().__init__()
        _validate(config)
        self.config = config
        self.perception = TransfuserPerception(config)
        self.planner: AutoregressivePlanner | TransfuserPlanner = (
            TransfuserPlanner(config.planner, self.perception.num_bev_tokens)
            if config.planner.kind == "transfuser"
            else AutoregressivePlanner(config.planner)
        )
        self.refinement = (
            TrajectoryRefinement(
                config.refinement, config.planner, config.features.target.bev_num_classes
            )
            if config.refinement.enabled
            else None
        )

    @property
    def num_experts(self) -> int:
        return self.planner.num_experts

    def route_mask_for(self, status: Tensor) -> Tensor:
        """The configured routing mode (learned / forced / command) as a route mask [B,E]."""
        return default_route_mask(self.config.planner, status, self.num_experts)

    def _resolve_route_mask(self, status: Tensor, route_mask: Tensor | None) -> Tensor:
        """The configured mask (valid by construction), or the caller's mask, validated."""
        if route_mask is None:
            return self.route_mask_for(status)
        validate_route_mask(route_mask, status.shape[0], self.num_experts)
        return route_mask

    def _refine(self, plan: PlannerOutput, bev_semantic: Tensor, agent_queries: Tensor) -> Tensor:
        if self.refinement is None:
            return plan.waypoints
        return self.refinement(plan.waypoints, bev_semantic, agent_queries, plan.ego_query)

    def forward(
        self,
        camera: Tensor,
        lidar: Tensor,
        status: Tensor,
        route_mask: Tensor | None = None,
        noise: Tensor | None = None,
    ) -> dict[str, Tensor]:
        """route_mask [B,E] (default: ``planner.routing``), noise [B,T,3] (default: the mean)."""
        perception = self.perception(camera, lidar)
        ego = self.planner.encode_ego(status)
        mask = self._resolve_route_mask(status, route_mask)
        plan = self.planner(perception.bev_tokens, ego, mask, noise)
        return {
            "trajectory": self._refine(plan, perception.bev_semantic, perception.agent_queries),
            "initial_trajectory": plan.waypoints,
            "mu": plan.mu,
            "sigma": plan.sigma,
            "router_weights": plan.router_weights,
            "topk_indices": plan.topk_indices,
            "ego_query": plan.ego_query,
            "bev_semantic": perception.bev_semantic,
            "agent_states": perception.agent_states,
            "agent_logits": perception.agent_logits,
        }

    def propose(
        self,
        camera: Tensor,
        lidar: Tensor,
        status: Tensor,
        route_mask: Tensor | None = None,
        noise: Tensor | None = None,
    ) -> dict[str, Tensor]:
        """The routed plan plus one proposal per private expert, ``proposals`` [B,E,T,3].

        Perception runs once; the decoder and refinement run once per step on a batch of
        (1+E)·B: the routed masks followed by the E one-hot masks, each over the whole batch.
        """
        perception = self.perception(camera, lidar)
        batch, experts = camera.shape[0], self.num_experts
        ego = self.planner.encode_ego(status)
        routed = self._resolve_route_mask(status, route_mask)
        masks = [routed] + [
            forced_route_mask(batch, experts, e, device=camera.device) for e in range(experts)
        ]
        copies = 1 + experts

        def tile(x: Tensor) -> Tensor:
            return x.repeat(copies, *([1] * (x.ndim - 1)))

        plan = self.planner(
            tile(perception.bev_tokens),
            tile(ego),
            torch.cat(masks, dim=0),
            None if noise is None else tile(noise),
        )
        refined = self._refine(plan, tile(perception.bev_semantic), tile(perception.agent_queries))

        def split(x: Tensor) -> tuple[Tensor, Tensor]:
            x = x.reshape(copies, batch, *x.shape[1:])
            return x[0], x[1:].transpose(0, 1)

        trajectory, proposals = split(refined)
        return {
            "trajectory": trajectory,
            "proposals": proposals,
            "initial_trajectory": split(plan.waypoints)[0],
            "mu": split(plan.mu)[0],
            "sigma": split(plan.sigma)[0],
            "router_weights": split(plan.router_weights)[0],
            "topk_indices": split(plan.topk_indices)[0],
            "bev_semantic": perception.bev_semantic,
            "agent_states": perception.agent_states,
            "agent_logits": perception.agent_logits,
        }


@dataclass(frozen=True)
class ParameterCounts:
    """Trainable parameters: all of them, and those active in one plan (top-k of the private
    experts run per step; everything else runs always)."""

    total: int
    active: int
    per_expert: int
    perception: int
    planner: int
    refinement: int


def _count(module: nn.Module | None) -> int:
    if module is None:
        return 0
    return sum(p.numel() for p in module.parameters() if p.requires_grad)


def parameter_counts(model: ArtemisModel | ArtemisConfig) -> ParameterCounts:
    """Total and active-per-step parameter counts (a config is built on the meta device)."""
    if isinstance(model, ArtemisConfig):
        config = model.replace(
            perception=replace(model.perception, pretrained_image_weights=None)
        )  # counting needs no weights file
        with torch.device("meta"):
            model = ArtemisModel(config)
    planner = model.planner
    total = _count(model)
    if isinstance(planner, TransfuserPlanner):
        per_expert, inactive = 0, 0
    elif planner.config.use_moe:
        per_expert = _count(planner.moe.private[0])
        inactive = (planner.num_experts - planner.top_k) * per_expert
    else:
        per_expert, inactive = _count(planner.moe.expert), 0
    return ParameterCounts(
        total=total,
        active=total - inactive,
        per_expert=per_expert,
        perception=_count(model.perception),
        planner=_count(planner),
        refinement=_count(model.refinement),
    )
