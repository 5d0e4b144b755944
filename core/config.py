"""Torch-free preprocessing and target conventions shared by training, data and serving.

These dataclasses are the single source of truth for how sensors become feature arrays and
how targets are laid out; the model config embeds them and the bundle manifest records them,
so the service builds features with exactly the parameters the model was trained with.
Defaults follow NAVSIM's Transfuser (NAVSIM devkit ``agents/transfuser``).
"""

from __future__ import annotations

import types
from dataclasses import asdict, dataclass, field, fields, is_dataclass
from typing import Any, TypeVar, Union, get_args, get_origin, get_type_hints

T = TypeVar("T")

# NAVSIM's three front cameras, left to right: the cameras the model sees, in stitching order.
CAMERA_NAMES: tuple[str, ...] = ("cam_l0", "cam_f0", "cam_r0")


@dataclass(frozen=True)
class CameraConfig:
    """Front-camera stitching: crop l0/f0/r0 as NAVSIM's Transfuser, concat, resize.

    The crop is given for NAVSIM's 1920×1080 images (28 px top/bottom, 416 px at the sides
    of l0 and r0) and scales with the raw image size, so smaller synthetic images stitch the
    same field of view.

    ``jpeg_draft``: decode a JPEG at the largest DCT reduction (1/2, 1/4 or 1/8, Pillow's
    draft mode) at which the stitched crops still cover ``width`` × ``height``, in training
    and serving alike. A 1920×1080 camera for the 1024×256 input decodes at 1/4, which makes
    the stitch a plain crop; the reduction averages 4×4 blocks inside the IDCT where the
    full-size path samples two of every four pixels bilinearly (the difference is measured:
    ``camera_feature_abs_diff`` of the ``draft`` variant in
    ``bench/results/serving_accuracy_demo*.json`` and ``serving_accuracy_paper_random.json``).
    PNGs always decode at full size.
    """

    width: int = 1024
    height: int = 256
    reference_width: int = 1920
    reference_height: int = 1080
    crop_top_bottom: int = 28
    crop_sides: int = 416
    cameras: tuple[str, ...] = CAMERA_NAMES
    jpeg_draft: bool = True


@dataclass(frozen=True)
class LidarConfig:
    """BEV histogram of the merged point cloud (Transfuser: 256×256 over [-32, 32]² m)."""

    min_x: float = -32.0
    max_x: float = 32.0
    min_y: float = -32.0
    max_y: float = 32.0
    pixels_per_meter: float = 4.0
    hist_max_per_pixel: float = 5.0
    max_height: float = 100.0
    split_height: float = 0.2
    use_ground_plane: bool = False
    max_points: int = 2_000_000

    @property
    def width(self) -> int:
        return round((self.max_y - self.min_y) * self.pixels_per_meter)

    @property
    def height(self) -> int:
        return round((self.max_x - self.min_x) * self.pixels_per_meter)

    @property
    def channels(self) -> int:
        return 2 if self.use_ground_plane else 1


@dataclass(frozen=True)
class TrajectoryConfig:
    """Trajectory sampling: NAVSIM's 8 poses (x, y, heading) at 0.5 s in the current ego frame."""

    num_poses: int = 8
    interval_s: float = 0.5

    @property
    def horizon_s(self) -> float:
        return self.num_poses * self.interval_s


@dataclass(frozen=True)
class TargetConfig:
    """Training targets (Transfuser): agents and the BEV semantic map."""

    num_agents: int = 30
    agent_range_m: float = 32.0
    bev_pixel_size: float = 0.25
    bev_height: int = 128
    bev_width: int = 256
    bev_num_classes: int = 7
    bev_map_radius: float = 32.0


# The BEV semantic map's classes by index, in the target (world/targets.py paints them in this
# order) and in the perception head's output.
BEV_CLASS_NAMES: tuple[str, ...] = (
    "background",
    "road",
    "walkway",
    "centerline",
    "static_object",
    "vehicle",
    "pedestrian",
)
STATUS_DIM = 8  # driving command one-hot (4) + velocity (2) + acceleration (2)
STATUS_VELOCITY = slice(4, 6)  # the ego velocity (x, y) within the status vector
STATUS_ACCELERATION = slice(6, 8)  # the ego acceleration (x, y) within the status vector
DRIVING_COMMANDS: tuple[str, ...] = ("left", "straight", "right", "unknown")


@dataclass(frozen=True)
class FeatureConfig:
    """Everything that turns a sensor payload into model inputs and targets."""

    camera: CameraConfig = field(default_factory=CameraConfig)
    lidar: LidarConfig = field(default_factory=LidarConfig)
    trajectory: TrajectoryConfig = field(default_factory=TrajectoryConfig)
    target: TargetConfig = field(default_factory=TargetConfig)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> FeatureConfig:
        return dataclass_from_dict(cls, data)


def dataclass_from_dict(cls: type[T], data: dict[str, Any], path: str = "") -> T:
    """Recursively build a (frozen) dataclass from a JSON-style dict.

    Nested dataclass fields are built from nested dicts, lists become tuples where the field
    is a tuple (JSON has no tuples), missing keys keep their defaults, and an unknown key is
    rejected with its dotted path (e.g. ``ArtemisConfig.planner``).
    """
    where = path or cls.__name__
    if not isinstance(data, dict):
        raise ValueError(f"{where}: expected a dict, got {type(data).__name__}")
    known = {f.name for f in fields(cls)}
    unknown = set(data) - known
    if unknown:
        raise ValueError(f"{where}: unknown field(s) {sorted(unknown)}")
    hints = get_type_hints(cls)
    values: dict[str, Any] = {}
    for name, value in data.items():
        hint = hints[name]
        if isinstance(hint, type) and is_dataclass(hint) and not isinstance(value, hint):
            values[name] = dataclass_from_dict(hint, value, f"{where}.{name}")
        elif isinstance(value, list) and _is_tuple_hint(hint):
            values[name] = _as_tuple(value)
        else:
            values[name] = value
    return cls(**values)


def _is_tuple_hint(hint: Any) -> bool:
    """``tuple[...]``, or a union (``tuple[...] | None``) with a tuple member."""
    origin = get_origin(hint)
    if origin in (Union, types.UnionType):
        return any(_is_tuple_hint(arg) for arg in get_args(hint))
    return hint is tuple or origin is tuple


def _as_tuple(value: Any) -> Any:
    return tuple(_as_tuple(v) for v in value) if isinstance(value, list) else value
