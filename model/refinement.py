"""Trajectory refinement of ARTEMIS (paper §III-B3).

``refinement(trajectory [B,T,3], bev_semantic [B,C,H,W] logits, agent_queries [B,A,D],
ego_query [B,D]) -> [B,T,3]``; serving splits it into :meth:`TrajectoryRefinement.semantic_features`
(once per plan, in ``perception.onnx``) and :meth:`TrajectoryRefinement.refine` (the
``refinement.onnx`` contract, once per refined trajectory).

Stage 1, semantic-kinematic optimisation:

* φ_sem: strided 3×3 convs (``semantic_channels``) on the softmax of the BEV semantic logits,
  average-pooled to a ``semantic_pool`` grid and projected to F_sem.
* A GRU over the initial trajectory (poses divided by ``waypoint_scale``) gives h_traj.
* φ_optimizer: an MLP on [F_sem, h_traj] gives F_combined.
* Point-by-point decoding: a GRUCell started from F_combined takes, per point, the initial point
  and the previous optimised point; φ_output predicts a correction added to the initial point
  (zero-initialised, so the module starts as the identity and cannot wreck a good plan).
* Kinematic optimisation (the paper gives no formula; this is ours): ``kinematic_iterations``
  unrolled gradient steps on
  ``E(ŷ) = ‖ŷ − y'‖² + λ_s‖Δ²p‖² + λ_h‖Δ²θ‖² + λ_k Σ_i (−sin θ_i Δx_i + cos θ_i Δy_i)²``
  with positions p, heading θ, differences taken from the ego origin (the pose at t=0), and
  learnable weights λ = softplus(·). The last term is the non-holonomic (no side-slip)
  constraint of a car. Gradients are written out analytically, so the stage is plain tensor
  algebra (exportable); the step ``kinematic_step / (1 + 16λ_s + 16λ_h + 4λ_k)`` is bounded by
  the curvature of the quadratic terms, so the iteration is stable for any learned λ.

Stage 2, cascaded cross-attention (``cross_attention_layers``, 0..3): per layer, tokens =
state + embedding of the current points; cross-attention to the agent queries, then to the ego
planning query, then an FFN; a zero-initialised head on the normalised state adds an offset
(metres, radians; unscaled so one optimiser step moves a point by centimetres, not metres) to
the points (the DiffusionDrive pattern: BEV → agents → ego, refine, repeat).
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from artemis.model.config import PlannerConfig, RefinementConfig

MAX_CROSS_ATTENTION_LAYERS = 3


def _difference_matrices(steps: int) -> tuple[Tensor, Tensor]:
    """D1 [T,T] (x_i − x_{i−1}, x_{−1} = 0) and D2 [T,T] (second differences from the origin)."""
    eye = torch.eye(steps)
    d1 = eye - torch.diag(torch.ones(steps - 1), diagonal=-1)
    d2 = d1 @ d1
    return d1, d2


class SemanticEncoder(nn.Module):
    """φ_sem: strided convs on the class probabilities, pooled and projected to a vector."""

    def __init__(self, num_classes: int, config: RefinementConfig) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        channels = num_classes
        for out in config.semantic_channels:
            layers += [nn.Conv2d(channels, out, 3, stride=2, padding=1), nn.GELU()]
            channels = out
        self.convs = nn.Sequential(*layers)
        self.pool = nn.AdaptiveAvgPool2d(config.semantic_pool)
        cells = config.semantic_pool[0] * config.semantic_pool[1]
        self.project = nn.Linear(channels * cells, config.gru_hidden)

    def forward(self, bev_semantic: Tensor) -> Tensor:
        probs = torch.softmax(bev_semantic, dim=1)
        return self.project(torch.flatten(self.pool(self.convs(probs)), 1))


class KinematicOptimizer(nn.Module):
    """Unrolled gradient descent on fidelity + smoothness + non-holonomic energy (see module)."""

    def __init__(self, steps: int, config: RefinementConfig) -> None:
        super().__init__()
        if config.initial_constraint_weight <= 0:
            raise ValueError("refinement.initial_constraint_weight must be > 0")
        d1, d2 = _difference_matrices(steps)
        self.register_buffer("d1", d1, persistent=False)
        self.register_buffer("d2tq2", d2.T @ d2, persistent=False)
        inverse_softplus = torch.log(torch.expm1(torch.tensor(config.initial_constraint_weight)))
        self.raw_weights = nn.Parameter(inverse_softplus.repeat(3))
        self.iterations = config.kinematic_iterations
        self.step_size = config.kinematic_step

    def constraint_weights(self) -> Tensor:
        """λ_s (position smoothness), λ_h (heading smoothness), λ_k (non-holonomic)."""
        return nn.functional.softplus(self.raw_weights)

    def forward(self, points: Tensor) -> Tensor:
        lam_s, lam_h, lam_k = self.constraint_weights()
        step = self.step_size / (1.0 + 16.0 * lam_s + 16.0 * lam_h + 4.0 * lam_k)
        target, y = points, points
        for _ in range(self.iterations):
            xy, heading = y[..., :2], y[..., 2]
            delta = torch.einsum("ij,bjc->bic", self.d1, xy)
            sin, cos = torch.sin(heading), torch.cos(heading)
            slip = -sin * delta[..., 0] + cos * delta[..., 1]
            slip_grad_delta = torch.stack([-sin * slip, cos * slip], dim=-1)
            grad_xy = lam_s * torch.einsum("ij,bjc->bic", self.d2tq2, xy) + lam_k * torch.einsum(
                "ji,bjc->bic", self.d1, slip_grad_delta
            )
            grad_heading = lam_h * torch.einsum("ij,bj->bi", self.d2tq2, heading) - lam_k * (
                slip * (cos * delta[..., 0] + sin * delta[..., 1])
            )
            grad = (y - target) + torch.cat([grad_xy, grad_heading[..., None]], dim=-1)
            y = y - 2.0 * step * grad
        return y


class CrossAttentionRefiner(nn.Module):
    """One cascaded layer: agents, then the ego planning query, then FFN, then point offsets."""

    def __init__(self, d_model: int, config: RefinementConfig) -> None:
        super().__init__()
        heads, drop = config.num_heads, config.dropout
        self.point_embed = nn.Linear(3, d_model)
        self.agent_norm = nn.LayerNorm(d_model)
        self.agent_attn = nn.MultiheadAttention(d_model, heads, drop, batch_first=True)
        self.ego_norm = nn.LayerNorm(d_model)
        self.ego_attn = nn.MultiheadAttention(d_model, heads, drop, batch_first=True)
        self.ffn_norm = nn.LayerNorm(d_model)
        self.ffn = nn.Sequential(
            nn.Linear(d_model, config.d_ffn), nn.GELU(), nn.Linear(config.d_ffn, d_model)
        )
        self.offset_norm = nn.LayerNorm(d_model)
        self.offset = nn.Linear(d_model, 3)
        nn.init.zeros_(self.offset.weight)
        nn.init.zeros_(self.offset.bias)

    def forward(
        self, state: Tensor, points: Tensor, scale: Tensor, agents: Tensor, ego: Tensor
    ) -> tuple[Tensor, Tensor]:
        x = state + self.point_embed(points / scale)
        h = self.agent_norm(x)
        x = x + self.agent_attn(h, agents, agents, need_weights=False)[0]
        h = self.ego_norm(x)
        x = x + self.ego_attn(h, ego, ego, need_weights=False)[0]
        x = x + self.ffn(self.ffn_norm(x))
        return x, points + self.offset(self.offset_norm(x))


class TrajectoryRefinement(nn.Module):
    """Semantic-kinematic optimisation followed by cascaded cross-attention refinement."""

    def __init__(
        self, config: RefinementConfig, planner: PlannerConfig, num_semantic_classes: int
    ) -> None:
        super().__init__()
        if not 0 <= config.cross_attention_layers <= MAX_CROSS_ATTENTION_LAYERS:
            raise ValueError(
                f"refinement.cross_attention_layers={config.cross_attention_layers} must be in "
                f"0..{MAX_CROSS_ATTENTION_LAYERS}"
            )
        if config.kinematic_iterations < 0:
            raise ValueError("refinement.kinematic_iterations must be >= 0")
        d, hidden, steps = planner.d_model, config.gru_hidden, planner.num_steps
        self.num_steps = steps
        self.num_classes = num_semantic_classes
        self.register_buffer("scale", torch.tensor(planner.waypoint_scale), persistent=False)
        self.semantic = SemanticEncoder(num_semantic_classes, config)
        self.trajectory_gru = nn.GRU(3, hidden, batch_first=True)
        self.fusion = nn.Sequential(
            nn.Linear(2 * hidden, hidden), nn.GELU(), nn.Linear(hidden, hidden), nn.Tanh()
        )
        self.decoder = nn.GRUCell(6, hidden)
        self.output = nn.Sequential(nn.Linear(hidden, hidden), nn.GELU(), nn.Linear(hidden, 3))
        nn.init.zeros_(self.output[-1].weight)
        nn.init.zeros_(self.output[-1].bias)
        self.kinematic = KinematicOptimizer(steps, config)
        self.state_init = nn.Parameter(torch.randn(steps, d) * 0.02)
        self.cross = nn.ModuleList(
            CrossAttentionRefiner(d, config) for _ in range(config.cross_attention_layers)
        )

    def semantic_features(self, bev_semantic: Tensor) -> Tensor:
        """F_sem [B, gru_hidden] of the BEV semantic logits [B, C, H, W] (φ_sem).

        It depends on the scene alone, not on the trajectory, so serving computes it once per
        plan (a perception output) however many trajectories it refines."""
        batch = bev_semantic.shape[0]
        if bev_semantic.ndim != 4 or bev_semantic.shape[:2] != (batch, self.num_classes):
            raise ValueError(
                f"bev_semantic must be [B,{self.num_classes},H,W], got {tuple(bev_semantic.shape)}"
            )
        return self.semantic(bev_semantic)

    def semantic_stage(self, trajectory: Tensor, f_sem: Tensor) -> Tensor:
        """y' by the point-by-point GRU decoder, then ŷ by the kinematic optimiser."""
        normalised = trajectory / self.scale
        _, h_traj = self.trajectory_gru(normalised)
        hidden = self.fusion(torch.cat([f_sem, h_traj[0]], dim=-1))
        previous = torch.zeros_like(normalised[:, 0])
        points = []
        for i in range(self.num_steps):
            hidden = self.decoder(torch.cat([normalised[:, i], previous], dim=-1), hidden)
            previous = normalised[:, i] + self.output(hidden)
            points.append(previous)
        return self.kinematic(torch.stack(points, dim=1) * self.scale)

    def refine(
        self, trajectory: Tensor, f_sem: Tensor, agent_queries: Tensor, ego_query: Tensor
    ) -> Tensor:
        """Refine trajectory [B,T,3] given F_sem [B, gru_hidden] (:meth:`semantic_features`),
        the agent queries [B,A,D] and the ego planning query [B,D] (the ``refinement.onnx``
        contract)."""
        batch = trajectory.shape[0]
        if trajectory.ndim != 3 or trajectory.shape[1:] != (self.num_steps, 3):
            raise ValueError(
                f"trajectory must be [B,{self.num_steps},3], got {tuple(trajectory.shape)}"
            )
        points = self.semantic_stage(trajectory, f_sem)
        state = self.state_init.unsqueeze(0).expand(batch, -1, -1)
        ego = ego_query[:, None]
        for layer in self.cross:
            state, points = layer(state, points, self.scale, agent_queries, ego)
        return points

    def forward(
        self, trajectory: Tensor, bev_semantic: Tensor, agent_queries: Tensor, ego_query: Tensor
    ) -> Tensor:
        if bev_semantic.shape[0] != trajectory.shape[0]:
            raise ValueError(
                f"bev_semantic batch {bev_semantic.shape[0]} differs from the trajectory's "
                f"{trajectory.shape[0]}"
            )
        f_sem = self.semantic_features(bev_semantic)
        return self.refine(trajectory, f_sem, agent_queries, ego_query)
