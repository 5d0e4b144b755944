"""One set of dataclasses for every ARTEMIS variant; ``paper`` and ``demo`` are two presets.

A config round-trips through JSON (``save``/``load``) and every checkpoint carries its resolved
config (``to_dict``). Ablations used by the paper's tables are fields here, not code forks.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

from artemis.core.config import (
    CameraConfig,
    FeatureConfig,
    LidarConfig,
    TargetConfig,
    dataclass_from_dict,
)

Dispatch = Literal["batch-reallocation", "dense", "per-sample"]
RoutingMode = Literal["learned", "forced", "command"]
WaypointFeedback = Literal["embed", "none"]
PlannerKind = Literal["artemis", "transfuser"]


@dataclass(frozen=True)
class BackboneConfig:
    """A ResNet with basic blocks (ResNet-34: blocks (3, 4, 6, 3), channels 64..512)."""

    blocks: tuple[int, ...] = (3, 4, 6, 3)
    channels: tuple[int, ...] = (64, 128, 256, 512)
    stem_channels: int = 64


@dataclass(frozen=True)
class PerceptionConfig:
    """Transfuser: image + LiDAR ResNets fused by a GPT after each of the 4 stages.

    ``gpt_init_std``: normal std of the fusion GPT's linear layers (navsim's
    ``gpt_linear_layer_init_std``). ``pretrained_image_weights``: optional local ResNet
    ``state_dict`` file for the image branch (the LiDAR branch starts from scratch, as in
    Transfuser); ``None`` trains from scratch because weights cannot be downloaded here.
    """

    image_backbone: BackboneConfig = field(default_factory=BackboneConfig)
    lidar_backbone: BackboneConfig = field(default_factory=BackboneConfig)
    image_anchors: tuple[int, int] = (8, 32)
    lidar_anchors: tuple[int, int] = (8, 8)
    gpt_layers: int = 2
    gpt_heads: int = 4
    gpt_block_exp: int = 4
    gpt_dropout: float = 0.1
    gpt_init_std: float = 0.02
    bev_features_channels: int = 64
    bev_down_sample_factor: int = 4
    bev_upsample_factor: int = 2
    d_model: int = 256
    d_ffn: int = 1024
    num_heads: int = 8
    decoder_layers: int = 3
    dropout: float = 0.0
    num_agents: int = 30
    pretrained_image_weights: str | None = None


@dataclass(frozen=True)
class PlannerConfig:
    """Autoregressive MoE planner (paper §III-B).

    Choices where the paper is silent (each documented where it is used):
    ``expert_layers`` pre-norm decoder layers per expert (self-attention over C_t, then
    cross-attention to F_bev, then FFN); 8 in the paper preset, because with d_model 256 an
    expert is then ≈8.4M parameters, which reproduces the authors' ≈110M total / ≈85M active;
    ``normalize_topk`` renormalises the top-k gates so
    the paper's batch-reallocation equation and the DeepSeekMoE sum coincide;
    ``waypoint_feedback`` says how a (sampled) waypoint feeds the next step;
    ``command_experts`` maps the driving command (left, straight, right, unknown) to the
    private expert used by command routing; ``forced_expert`` is the expert of forced routing.
    ``ego_acceleration`` False zeroes the acceleration of the ego status inside the network
    (a constant mask before the status encoder, so the exported graphs and every caller
    agree): in closed loop the measured acceleration echoes the planner's own last plan, a
    copycat shortcut (Codevilla et al. 2019; PlanTF drops the state for the same reason);
    Transfuser feeds it, hence the default.
    ``kind="transfuser"`` replaces the whole planner by the Transfuser-style baseline
    (``model/transfuser_planner.py``: one query, decoder, MLP to all poses), using
    ``d_model``, ``num_heads``, ``d_ffn``, ``dropout``, ``encoder_layers`` (its decoder
    depth), ``num_steps`` and ``waypoint_scale``; the MoE fields are then unused.
    """

    kind: PlannerKind = "artemis"
    d_model: int = 256
    num_heads: int = 8
    d_ffn: int = 1024
    dropout: float = 0.0
    num_steps: int = 8
    encoder_layers: int = 1
    num_private_experts: int = 5
    num_shared_experts: int = 1
    top_k: int = 2
    router_hidden: int = 64
    expert_layers: int = 8
    dispatch: Dispatch = "batch-reallocation"
    routing: RoutingMode = "learned"
    autoregressive: bool = True
    use_moe: bool = True
    min_sigma: float = 1e-3
    normalize_topk: bool = True
    waypoint_feedback: WaypointFeedback = "embed"
    waypoint_scale: tuple[float, float, float] = (32.0, 32.0, 1.0)
    command_experts: tuple[int, int, int, int] = (0, 1, 2, 3)
    forced_expert: int = 0
    head_hidden: int = 256
    ego_acceleration: bool = True


@dataclass(frozen=True)
class RefinementConfig:
    """Semantic-kinematic refinement followed by cascaded cross-attention (paper §III-C).

    ``semantic_pool`` is the grid the semantic conv features are pooled to before the fusion
    network; ``kinematic_iterations`` unrolled gradient steps (step size ``kinematic_step``,
    normalised by the energy's curvature bound) minimise the fidelity + smoothness + heading
    smoothness + non-holonomic energy whose weights start at ``initial_constraint_weight``.
    """

    enabled: bool = True
    semantic_channels: tuple[int, ...] = (32, 64, 128)
    semantic_pool: tuple[int, int] = (4, 4)
    gru_hidden: int = 256
    cross_attention_layers: int = 2
    num_heads: int = 8
    d_ffn: int = 1024
    dropout: float = 0.0
    kinematic_iterations: int = 3
    kinematic_step: float = 0.5
    initial_constraint_weight: float = 0.1


@dataclass(frozen=True)
class LossWeights:
    trajectory: float = 0.0
    nll: float = 0.0
    bev_semantic: float = 0.0
    agent_class: float = 0.0
    agent_box: float = 0.0


@dataclass(frozen=True)
class LossConfig:
    """Paper, implementation details: perception 10/10/5; end-to-end 15/0.2/1/1/0.5.

    The Hungarian costs are navsim Transfuser's (10·BCE + 1·L1 on x, y).
    ``initial_trajectory_l1`` (paper silent): extra L1 weight, inside L_traj, on the
    autoregressive means before refinement. 1: with only the NLL (weight 0.2, divided by a
    learned σ² that starts metres wide) the means barely learned in the demo run and the
    refinement alone carried the plan, straight ahead; supervising every stage's output is
    also what DiffusionDrive does for its decoder layers. 0 keeps the paper's single L1.
    ``pose_l1_weights`` (paper silent): weights of x, y and heading in the trajectory L1s,
    scaled to mean 1 so ``trajectory`` keeps its meaning; (1, 1, 1) is the paper's plain L1.
    """

    perception: LossWeights = field(
        default_factory=lambda: LossWeights(bev_semantic=10.0, agent_class=10.0, agent_box=5.0)
    )
    end_to_end: LossWeights = field(
        default_factory=lambda: LossWeights(
            trajectory=15.0, nll=0.2, bev_semantic=1.0, agent_class=1.0, agent_box=0.5
        )
    )
    hungarian_class_cost: float = 10.0
    hungarian_box_cost: float = 1.0
    initial_trajectory_l1: float = 1.0
    pose_l1_weights: tuple[float, float, float] = (1.0, 1.0, 1.0)

    def __post_init__(self) -> None:
        if len(self.pose_l1_weights) != 3 or min(self.pose_l1_weights) <= 0:
            raise ValueError(
                f"loss.pose_l1_weights: 3 positive weights (x, y, heading), got "
                f"{self.pose_l1_weights}"
            )


@dataclass(frozen=True)
class ArtemisConfig:
    name: str = "paper"
    features: FeatureConfig = field(default_factory=FeatureConfig)
    perception: PerceptionConfig = field(default_factory=PerceptionConfig)
    planner: PlannerConfig = field(default_factory=PlannerConfig)
    refinement: RefinementConfig = field(default_factory=RefinementConfig)
    loss: LossConfig = field(default_factory=LossConfig)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ArtemisConfig:
        return dataclass_from_dict(cls, data)

    def save(self, path: str | Path) -> None:
        Path(path).write_text(json.dumps(self.to_dict(), indent=2) + "\n")

    @classmethod
    def load(cls, path: str | Path) -> ArtemisConfig:
        return cls.from_dict(json.loads(Path(path).read_text()))

    def replace(self, **changes: Any) -> ArtemisConfig:
        return replace(self, **changes)


def same_architecture(a: ArtemisConfig, b: ArtemisConfig) -> bool:
    """Whether ``b`` can start from ``a``'s weights: equal configs once ``a`` takes ``b``'s camera
    input size, losses and ego-acceleration mask (none changes a parameter; see the training
    loop's ``--init-from``)."""
    camera = replace(
        a.features.camera, width=b.features.camera.width, height=b.features.camera.height
    )
    planner = replace(a.planner, ego_acceleration=b.planner.ego_acceleration)
    return a.replace(features=replace(a.features, camera=camera), loss=b.loss, planner=planner) == b


def paper_config() -> ArtemisConfig:
    """The paper's model: ResNet-34 branches, 1024×256 camera, 256×256 LiDAR, d_model 256."""
    return ArtemisConfig(name="paper")


def demo_config() -> ArtemisConfig:
    """Same code paths, small enough to train on 2 CPU cores (1/4 resolution, narrow nets)."""
    small = BackboneConfig(blocks=(1, 1, 1, 1), channels=(16, 32, 64, 128), stem_channels=16)
    features = FeatureConfig(
        camera=CameraConfig(width=256, height=64),
        lidar=LidarConfig(pixels_per_meter=2.0),
        target=TargetConfig(bev_pixel_size=1.0, bev_height=32, bev_width=64),
    )
    return ArtemisConfig(
        name="demo",
        features=features,
        perception=PerceptionConfig(
            image_backbone=small,
            lidar_backbone=small,
            image_anchors=(2, 8),
            lidar_anchors=(2, 2),
            gpt_layers=1,
            gpt_heads=2,
            bev_features_channels=16,
            d_model=64,
            d_ffn=128,
            num_heads=4,
            decoder_layers=1,
        ),
        planner=PlannerConfig(
            d_model=64,
            num_heads=4,
            d_ffn=128,
            router_hidden=32,
            head_hidden=64,
            expert_layers=2,
        ),
        refinement=RefinementConfig(
            semantic_channels=(8, 16, 32), gru_hidden=64, num_heads=4, d_ffn=128
        ),
    )


def transfuser_variant(config: ArtemisConfig) -> ArtemisConfig:
    """The Transfuser-style baseline on ``config``'s perception and data: its planner kind,
    no refinement, and the losses without the NLL (no σ) and the pre-refinement L1 (the plan
    is the one L1 target), so it trains on L1 of the poses with the same auxiliary losses."""
    loss = config.loss
    end_to_end = replace(loss.end_to_end, nll=0.0)
    return config.replace(
        name=f"{config.name}-transfuser",
        planner=replace(config.planner, kind="transfuser", encoder_layers=3),
        refinement=replace(config.refinement, enabled=False),
        loss=replace(loss, end_to_end=end_to_end, initial_trajectory_l1=0.0),
    )


PRESETS = {
    "paper": paper_config,
    "demo": demo_config,
    "paper-transfuser": lambda: transfuser_variant(paper_config()),
    "demo-transfuser": lambda: transfuser_variant(demo_config()),
}


def resolve_config(name_or_path: str) -> ArtemisConfig:
    """``paper``, ``demo`` or a path to a saved JSON config."""
    if name_or_path in PRESETS:
        return PRESETS[name_or_path]()
    path = Path(name_or_path)
    if not path.is_file():
        raise FileNotFoundError(
            f"config {name_or_path!r} is neither a preset ({', '.join(PRESETS)}) nor a file"
        )
    return ArtemisConfig.load(path)
