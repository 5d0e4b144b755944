"""The perception module of ARTEMIS: NAVSIM's Transfuser (paper §III-A; NAVSIM devkit ``agents/transfuser``).

Two ResNets (camera, LiDAR BEV) are fused after each of their 4 stages by a small GPT over
average-pooled tokens of both branches; the fused LiDAR-branch map (512×8×8 in the paper
config) becomes the BEV tokens ``F_bev`` through a 1×1 convolution to ``d_model`` plus a learned
positional embedding. An FPN-style top-down path feeds the BEV semantic head, and learned agent
queries decode the BEV tokens with a transformer decoder into boxes and logits.

Differences from navsim's ``TransfuserModel``, by design: the ego status token is *not* part of
the key/value set (the ARTEMIS planner encodes the ego state itself), and there is no trajectory
query (the planner owns planning). Every shape is fixed by the config, so the module traces with
``torch.export`` without data-dependent control flow.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from artemis.model.config import ArtemisConfig, PerceptionConfig
from artemis.model.resnet import ResNet, load_pretrained, stage_sizes

NUM_BOX_FIELDS = 5  # x, y, heading, length, width
IMAGE_CHANNELS = 3


@dataclass
class PerceptionOutput:
    """What perception hands to the planner, the refinement and the losses."""

    bev_tokens: Tensor  # [B, N_bev, d_model]
    bev_semantic: Tensor  # [B, num_classes, bev_height, bev_width] logits
    agent_states: Tensor  # [B, num_agents, 5]: x, y, heading, length, width
    agent_logits: Tensor  # [B, num_agents]
    agent_queries: Tensor  # [B, num_agents, d_model]


torch.export.register_dataclass(PerceptionOutput, serialized_type_name="artemis.PerceptionOutput")


class FusionBlock(nn.Module):
    """Pre-norm transformer block of the fusion GPT (ReLU MLP, as navsim's ``Block``)."""

    def __init__(self, n_embd: int, heads: int, block_exp: int, dropout: float) -> None:
        super().__init__()
        if n_embd % heads:
            raise ValueError(f"fusion width {n_embd} is not divisible by gpt_heads={heads}")
        self.heads = heads
        self.dropout = dropout
        self.ln1 = nn.LayerNorm(n_embd)
        self.ln2 = nn.LayerNorm(n_embd)
        self.qkv = nn.Linear(n_embd, 3 * n_embd)
        self.proj = nn.Linear(n_embd, n_embd)
        self.resid_drop = nn.Dropout(dropout)
        self.mlp = nn.Sequential(
            nn.Linear(n_embd, block_exp * n_embd),
            nn.ReLU(inplace=True),
            nn.Linear(block_exp * n_embd, n_embd),
            nn.Dropout(dropout),
        )

    def attention(self, x: Tensor) -> Tensor:
        b, t, c = x.shape
        q, k, v = self.qkv(x).view(b, t, 3, self.heads, c // self.heads).permute(2, 0, 3, 1, 4)
        y = F.scaled_dot_product_attention(
            q, k, v, dropout_p=self.dropout if self.training else 0.0
        )
        return self.resid_drop(self.proj(y.transpose(1, 2).reshape(b, t, c)))

    def forward(self, x: Tensor) -> Tensor:
        x = x + self.attention(self.ln1(x))
        return x + self.mlp(self.ln2(x))


class FusionGPT(nn.Module):
    """Self-attention over the image and LiDAR anchor tokens of one stage (navsim's ``GPT``)."""

    def __init__(
        self,
        n_embd: int,
        image_anchors: tuple[int, int],
        lidar_anchors: tuple[int, int],
        config: PerceptionConfig,
    ) -> None:
        super().__init__()
        self.n_embd = n_embd
        self.image_anchors = image_anchors
        self.lidar_anchors = lidar_anchors
        self.num_image_tokens = image_anchors[0] * image_anchors[1]
        num_tokens = self.num_image_tokens + lidar_anchors[0] * lidar_anchors[1]
        self.pos_emb = nn.Parameter(torch.zeros(1, num_tokens, n_embd))
        self.drop = nn.Dropout(config.gpt_dropout)
        self.blocks = nn.Sequential(
            *[
                FusionBlock(n_embd, config.gpt_heads, config.gpt_block_exp, config.gpt_dropout)
                for _ in range(config.gpt_layers)
            ]
        )
        self.ln_f = nn.LayerNorm(n_embd)
        for module in self.modules():
            if isinstance(module, nn.Linear):
                nn.init.normal_(module.weight, mean=0.0, std=config.gpt_init_std)
                nn.init.zeros_(module.bias)

    def forward(self, image: Tensor, lidar: Tensor) -> tuple[Tensor, Tensor]:
        """image [B, C, *image_anchors], lidar [B, C, *lidar_anchors] → same shapes, fused."""
        b = image.shape[0]
        tokens = torch.cat(
            (image.flatten(2).transpose(1, 2), lidar.flatten(2).transpose(1, 2)), dim=1
        )
        x = self.ln_f(self.blocks(self.drop(self.pos_emb + tokens)))
        image_out = x[:, : self.num_image_tokens].transpose(1, 2)
        lidar_out = x[:, self.num_image_tokens :].transpose(1, 2)
        return (
            image_out.reshape(b, self.n_embd, *self.image_anchors),
            lidar_out.reshape(b, self.n_embd, *self.lidar_anchors),
        )


class TransfuserBackbone(nn.Module):
    """Image + LiDAR ResNets with a GPT fusion after every stage and a top-down BEV path."""

    def __init__(self, config: ArtemisConfig) -> None:
        super().__init__()
        p = config.perception
        lidar_cfg = config.features.lidar
        camera_cfg = config.features.camera
        self.image_encoder = ResNet(p.image_backbone, IMAGE_CHANNELS)
        self.lidar_encoder = ResNet(p.lidar_backbone, lidar_cfg.channels)
        if p.pretrained_image_weights is not None:
            load_pretrained(self.image_encoder, p.pretrained_image_weights)
        image_ch, lidar_ch = p.image_backbone.channels, p.lidar_backbone.channels
        self.image_anchors = tuple(p.image_anchors)
        self.lidar_anchors = tuple(p.lidar_anchors)
        self.image_sizes = stage_sizes(camera_cfg.height, camera_cfg.width)
        self.lidar_sizes = stage_sizes(lidar_cfg.height, lidar_cfg.width)
        self.transformers = nn.ModuleList(
            FusionGPT(image_ch[i], self.image_anchors, self.lidar_anchors, p) for i in range(4)
        )
        self.lidar_channel_to_img = nn.ModuleList(
            nn.Conv2d(lidar_ch[i], image_ch[i], kernel_size=1) for i in range(4)
        )
        self.img_channel_to_lidar = nn.ModuleList(
            nn.Conv2d(image_ch[i], lidar_ch[i], kernel_size=1) for i in range(4)
        )
        channels = p.bev_features_channels
        last = self.lidar_sizes[-1]
        self.fpn_mid_size = (last[0] * p.bev_upsample_factor, last[1] * p.bev_upsample_factor)
        self.fpn_out_size = (
            lidar_cfg.height // p.bev_down_sample_factor,
            lidar_cfg.width // p.bev_down_sample_factor,
        )
        self.c5_conv = nn.Conv2d(lidar_ch[-1], channels, 1)
        self.up_conv5 = nn.Conv2d(channels, channels, 3, padding=1)
        self.up_conv4 = nn.Conv2d(channels, channels, 3, padding=1)
        self.relu = nn.ReLU(inplace=True)
        self.out_channels = lidar_ch[-1]

    def fuse(self, image: Tensor, lidar: Tensor, index: int) -> tuple[Tensor, Tensor]:
        """One Transfuser fusion: pool to anchors, GPT, bilinear back, residual add."""
        image_tokens = F.adaptive_avg_pool2d(image, self.image_anchors)
        lidar_tokens = self.lidar_channel_to_img[index](
            F.adaptive_avg_pool2d(lidar, self.lidar_anchors)
        )
        image_tokens, lidar_tokens = self.transformers[index](image_tokens, lidar_tokens)
        lidar_tokens = self.img_channel_to_lidar[index](lidar_tokens)
        image = image + F.interpolate(
            image_tokens, size=self.image_sizes[index], mode="bilinear", align_corners=False
        )
        lidar = lidar + F.interpolate(
            lidar_tokens, size=self.lidar_sizes[index], mode="bilinear", align_corners=False
        )
        return image, lidar

    def top_down(self, x: Tensor) -> Tensor:
        """FPN: 1×1 conv, upsample, 3×3 conv, resize to the BEV feature grid, 3×3 conv."""
        p5 = self.relu(self.c5_conv(x))
        p4 = F.interpolate(p5, size=self.fpn_mid_size, mode="bilinear", align_corners=False)
        p4 = self.relu(self.up_conv5(p4))
        p3 = F.interpolate(p4, size=self.fpn_out_size, mode="bilinear", align_corners=False)
        return self.relu(self.up_conv4(p3))

    def forward(self, camera: Tensor, lidar: Tensor) -> tuple[Tensor, Tensor]:
        """→ (BEV feature map [B, bev_features_channels, *fpn_out_size], fused LiDAR map)."""
        image_features = self.image_encoder.stem(camera)
        lidar_features = self.lidar_encoder.stem(lidar)
        for index, (image_stage, lidar_stage) in enumerate(
            zip(self.image_encoder.stages, self.lidar_encoder.stages)
        ):
            image_features = image_stage(image_features)
            lidar_features = lidar_stage(lidar_features)
            image_features, lidar_features = self.fuse(image_features, lidar_features, index)
        return self.top_down(lidar_features), lidar_features


class AgentHead(nn.Module):
    """Boxes (x, y = tanh·range, heading = tanh·π, length, width) and a logit per agent query."""

    def __init__(self, d_model: int, d_ffn: int, agent_range_m: float) -> None:
        super().__init__()
        self.agent_range_m = agent_range_m
        self.mlp_states = nn.Sequential(
            nn.Linear(d_model, d_ffn), nn.ReLU(), nn.Linear(d_ffn, NUM_BOX_FIELDS)
        )
        self.mlp_label = nn.Linear(d_model, 1)

    def forward(self, queries: Tensor) -> tuple[Tensor, Tensor]:
        raw = self.mlp_states(queries)
        xy = raw[..., 0:2].tanh() * self.agent_range_m
        heading = raw[..., 2:3].tanh() * math.pi
        states = torch.cat((xy, heading, raw[..., 3:5]), dim=-1)
        return states, self.mlp_label(queries).squeeze(-1)


class TransfuserPerception(nn.Module):
    """camera [B,3,H,W] in [0,1] + LiDAR BEV [B,C,Hl,Wl] → :class:`PerceptionOutput`.

    As navsim's Transfuser, the BEV semantic head bilinearly resizes the whole FPN grid
    (all of the LiDAR square) to the target map size (TargetConfig ``bev_height`` ×
    ``bev_width``, which covers only the area ahead); the heads learn that mapping.
    """

    def __init__(self, config: ArtemisConfig) -> None:
        super().__init__()
        p = config.perception
        target = config.features.target
        _validate(config)
        self.camera_shape = (
            IMAGE_CHANNELS,
            config.features.camera.height,
            config.features.camera.width,
        )
        lidar_cfg = config.features.lidar
        self.lidar_shape = (lidar_cfg.channels, lidar_cfg.height, lidar_cfg.width)
        self.backbone = TransfuserBackbone(config)
        grid = self.backbone.lidar_sizes[-1]
        self.num_bev_tokens = grid[0] * grid[1]
        self.bev_downscale = nn.Conv2d(self.backbone.out_channels, p.d_model, kernel_size=1)
        self.bev_pos_embedding = nn.Embedding(self.num_bev_tokens, p.d_model)
        self.agent_query_embedding = nn.Embedding(p.num_agents, p.d_model)
        layer = nn.TransformerDecoderLayer(
            d_model=p.d_model,
            nhead=p.num_heads,
            dim_feedforward=p.d_ffn,
            dropout=p.dropout,
            batch_first=True,
        )
        self.agent_decoder = nn.TransformerDecoder(layer, p.decoder_layers)
        self.agent_head = AgentHead(p.d_model, p.d_ffn, target.agent_range_m)
        channels = p.bev_features_channels
        self.bev_semantic_size = (target.bev_height, target.bev_width)
        self.bev_semantic_head = nn.Sequential(
            nn.Conv2d(channels, channels, 3, padding=1),
            nn.ReLU(inplace=True),
            nn.Conv2d(channels, target.bev_num_classes, 1),
        )

    def forward(self, camera: Tensor, lidar: Tensor) -> PerceptionOutput:
        if camera.dim() != 4 or tuple(camera.shape[1:]) != self.camera_shape:
            raise ValueError(
                f"camera must be [B, {', '.join(map(str, self.camera_shape))}], "
                f"got {list(camera.shape)}"
            )
        if lidar.dim() != 4 or tuple(lidar.shape[1:]) != self.lidar_shape:
            raise ValueError(
                f"lidar must be [B, {', '.join(map(str, self.lidar_shape))}], "
                f"got {list(lidar.shape)}"
            )
        if camera.shape[0] != lidar.shape[0]:
            raise ValueError(
                f"camera batch {camera.shape[0]} differs from lidar batch {lidar.shape[0]}"
            )
        bev_map, fused = self.backbone(camera, lidar)
        bev_tokens = self.bev_downscale(fused).flatten(2).transpose(1, 2)
        bev_tokens = bev_tokens + self.bev_pos_embedding.weight.unsqueeze(0)
        queries = self.agent_query_embedding.weight.unsqueeze(0).expand(camera.shape[0], -1, -1)
        agent_queries = self.agent_decoder(queries, bev_tokens)
        agent_states, agent_logits = self.agent_head(agent_queries)
        bev_semantic = F.interpolate(
            self.bev_semantic_head(bev_map),
            size=self.bev_semantic_size,
            mode="bilinear",
            align_corners=False,
        )
        return PerceptionOutput(
            bev_tokens=bev_tokens,
            bev_semantic=bev_semantic,
            agent_states=agent_states,
            agent_logits=agent_logits,
            agent_queries=agent_queries,
        )


def _validate(config: ArtemisConfig) -> None:
    """Reject configs whose shapes cannot work, naming the field at fault."""
    p = config.perception
    if p.d_model % p.num_heads:
        raise ValueError(f"perception.d_model={p.d_model} not divisible by num_heads={p.num_heads}")
    if p.num_agents < 1:
        raise ValueError(f"perception.num_agents must be >= 1, got {p.num_agents}")
    camera, lidar = config.features.camera, config.features.lidar
    for name, (h, w), anchors in (
        ("camera", (camera.height, camera.width), p.image_anchors),
        ("lidar", (lidar.height, lidar.width), p.lidar_anchors),
    ):
        if anchors[0] < 1 or anchors[1] < 1:
            raise ValueError(f"perception {name} anchors must be positive, got {anchors}")
        if h < 32 or w < 32:
            raise ValueError(f"{name} input {h}x{w} is smaller than the backbone stride 32")
    if lidar.height % p.bev_down_sample_factor or lidar.width % p.bev_down_sample_factor:
        raise ValueError(
            f"lidar grid {lidar.height}x{lidar.width} not divisible by "
            f"perception.bev_down_sample_factor={p.bev_down_sample_factor}"
        )


def perception_parameter_counts(model: TransfuserPerception | ArtemisConfig) -> dict[str, int]:
    """Trainable parameters per part of perception (a config is built on the meta device)."""
    if isinstance(model, ArtemisConfig):
        if model.perception.pretrained_image_weights is not None:
            model = model.replace(
                perception=replace(model.perception, pretrained_image_weights=None)
            )
        with torch.device("meta"):
            model = TransfuserPerception(model)
    backbone = model.backbone
    parts: dict[str, list[nn.Module]] = {
        "image_backbone": [backbone.image_encoder],
        "lidar_backbone": [backbone.lidar_encoder],
        "fusion": [
            backbone.transformers,
            backbone.lidar_channel_to_img,
            backbone.img_channel_to_lidar,
        ],
        "bev_fpn": [backbone.c5_conv, backbone.up_conv5, backbone.up_conv4],
        "bev_semantic_head": [model.bev_semantic_head],
        "bev_tokens": [model.bev_downscale, model.bev_pos_embedding],
        "agent_decoder": [model.agent_query_embedding, model.agent_decoder],
        "agent_head": [model.agent_head],
    }
    counts = {
        name: sum(p.numel() for m in modules for p in m.parameters() if p.requires_grad)
        for name, modules in parts.items()
    }
    counts["total"] = sum(p.numel() for p in model.parameters() if p.requires_grad)
    if counts["total"] != sum(v for k, v in counts.items() if k != "total"):
        raise RuntimeError("perception_parameter_counts: parts do not cover every parameter")
    return counts
