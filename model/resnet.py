"""A ResNet with basic blocks (ResNet-18/34 family), written by hand because torchvision is absent.

Module names follow torchvision's ``resnet34`` (``conv1``, ``bn1``, ``layer1.0.conv1``, …,
``downsample.0/1``) so a torchvision or timm ResNet-34 ``state_dict`` saved to a local file
loads directly (the classifier ``fc.*`` is ignored). The network exposes its stem and its
stages separately because Transfuser fuses the image and LiDAR branches after every stage.
"""

from __future__ import annotations

from pathlib import Path

import torch
from torch import Tensor, nn

from artemis.model.config import BackboneConfig


class BasicBlock(nn.Module):
    """Two 3×3 convolutions with batch norm and an identity (or 1×1 projection) shortcut."""

    def __init__(self, in_channels: int, out_channels: int, stride: int) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(in_channels, out_channels, 3, stride=stride, padding=1, bias=False)
        self.bn1 = nn.BatchNorm2d(out_channels)
        self.relu = nn.ReLU(inplace=True)
        self.conv2 = nn.Conv2d(out_channels, out_channels, 3, padding=1, bias=False)
        self.bn2 = nn.BatchNorm2d(out_channels)
        self.downsample: nn.Module | None = None
        if stride != 1 or in_channels != out_channels:
            self.downsample = nn.Sequential(
                nn.Conv2d(in_channels, out_channels, 1, stride=stride, bias=False),
                nn.BatchNorm2d(out_channels),
            )

    def forward(self, x: Tensor) -> Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        return self.relu(out + identity)


class ResNet(nn.Module):
    """Stem + 4 stages of basic blocks; strides 4/8/16/32 after stages 1..4."""

    def __init__(self, config: BackboneConfig, in_channels: int) -> None:
        super().__init__()
        if len(config.blocks) != 4 or len(config.channels) != 4:
            raise ValueError(
                f"BackboneConfig needs 4 stages, got blocks={config.blocks} "
                f"channels={config.channels}"
            )
        if in_channels < 1:
            raise ValueError(f"ResNet in_channels must be >= 1, got {in_channels}")
        self.conv1 = nn.Conv2d(
            in_channels, config.stem_channels, 7, stride=2, padding=3, bias=False
        )
        self.bn1 = nn.BatchNorm2d(config.stem_channels)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(kernel_size=3, stride=2, padding=1)
        previous = config.stem_channels
        stages = []
        for index, (num_blocks, channels) in enumerate(zip(config.blocks, config.channels)):
            stride = 1 if index == 0 else 2
            blocks = [BasicBlock(previous, channels, stride)]
            blocks += [BasicBlock(channels, channels, 1) for _ in range(num_blocks - 1)]
            stages.append(nn.Sequential(*blocks))
            previous = channels
        self.layer1, self.layer2, self.layer3, self.layer4 = stages
        self.channels: tuple[int, ...] = tuple(config.channels)
        self._init_weights()

    @property
    def stages(self) -> tuple[nn.Sequential, ...]:
        return (self.layer1, self.layer2, self.layer3, self.layer4)

    def _init_weights(self) -> None:
        """torchvision's initialisation: Kaiming-normal convolutions, unit batch norms."""
        for module in self.modules():
            if isinstance(module, nn.Conv2d):
                nn.init.kaiming_normal_(module.weight, mode="fan_out", nonlinearity="relu")
            elif isinstance(module, nn.BatchNorm2d):
                nn.init.ones_(module.weight)
                nn.init.zeros_(module.bias)

    def stem(self, x: Tensor) -> Tensor:
        return self.maxpool(self.relu(self.bn1(self.conv1(x))))

    def forward(self, x: Tensor) -> list[Tensor]:
        """The feature map after each of the 4 stages (no fusion; Transfuser fuses in between)."""
        features = []
        x = self.stem(x)
        for stage in self.stages:
            x = stage(x)
            features.append(x)
        return features


def stage_sizes(height: int, width: int) -> list[tuple[int, int]]:
    """Spatial size after each stage for an input of ``height``×``width`` (conv arithmetic)."""

    def down(n: int) -> int:  # one stride-2 op with the padding used above (k=3,p=1 / k=7,p=3)
        return (n - 1) // 2 + 1

    h, w = down(down(height)), down(down(width))
    sizes = [(h, w)]
    for _ in range(3):
        h, w = down(h), down(w)
        sizes.append((h, w))
    return sizes


def load_pretrained(resnet: ResNet, path: str | Path) -> None:
    """Load a local ResNet ``state_dict`` (torchvision/timm key names) into ``resnet``.

    Accepts a bare state dict or one wrapped under ``"state_dict"`` or ``"model"``. The
    classifier (``fc.*``) is dropped; any other missing or unexpected key, or a shape
    mismatch, raises a ``ValueError`` naming the keys. Relative paths resolve from the
    current directory.
    """
    file = Path(path)
    if not file.is_file():
        raise FileNotFoundError(f"pretrained backbone weights {str(file)!r} not found")
    loaded = torch.load(file, map_location="cpu", weights_only=True)
    for wrapper in ("state_dict", "model"):
        if isinstance(loaded, dict) and isinstance(loaded.get(wrapper), dict):
            loaded = loaded[wrapper]
    if not isinstance(loaded, dict):
        raise ValueError(f"{str(file)!r} does not hold a state dict (got {type(loaded).__name__})")
    state = {k: v for k, v in loaded.items() if not k.startswith("fc.")}
    own = resnet.state_dict()
    missing = sorted(set(own) - set(state))
    unexpected = sorted(set(state) - set(own))
    wrong_shape = sorted(
        k for k in set(own) & set(state) if tuple(own[k].shape) != tuple(state[k].shape)
    )
    if missing or unexpected or wrong_shape:
        raise ValueError(
            f"pretrained weights {str(file)!r} do not fit the backbone: "
            f"missing {missing[:5]}{'…' if len(missing) > 5 else ''}, "
            f"unexpected {unexpected[:5]}{'…' if len(unexpected) > 5 else ''}, "
            f"wrong shape {wrong_shape[:5]}{'…' if len(wrong_shape) > 5 else ''}"
        )
    resnet.load_state_dict(state, strict=True)
