"""Perception (Transfuser) and its hand-written ResNet: shapes, weights, gradients, export."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest
import torch

from artemis.model.config import BackboneConfig, demo_config, paper_config
from artemis.model.losses import ArtemisLoss
from artemis.model.resnet import ResNet, load_pretrained, stage_sizes
from artemis.model.transfuser import (
    PerceptionOutput,
    TransfuserPerception,
    perception_parameter_counts,
)

torch.set_num_threads(1)

RESNET34_WITHOUT_FC = 21_284_672  # torchvision resnet34: 21,797,672 minus fc (512·1000 + 1000)


def inputs(config, batch: int, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    gen = torch.Generator().manual_seed(seed)
    cam, lidar = config.features.camera, config.features.lidar
    camera = torch.rand(batch, 3, cam.height, cam.width, generator=gen)
    bev = torch.rand(batch, lidar.channels, lidar.height, lidar.width, generator=gen)
    return camera, bev


def random_targets(config, batch: int, seed: int = 0) -> dict[str, torch.Tensor]:
    gen = torch.Generator().manual_seed(seed)
    t = config.features.target
    labels = torch.zeros(batch, t.num_agents, dtype=torch.bool)
    labels[:, :3] = True
    return {
        "agent_states": torch.randn(batch, t.num_agents, 5, generator=gen) * 5,
        "agent_labels": labels,
        "bev_semantic_map": torch.randint(
            0, t.bev_num_classes, (batch, t.bev_height, t.bev_width), generator=gen
        ),
    }


def as_predictions(out: PerceptionOutput) -> dict[str, torch.Tensor]:
    return {
        "bev_semantic": out.bev_semantic,
        "agent_states": out.agent_states,
        "agent_logits": out.agent_logits,
    }


@pytest.mark.parametrize("size", [(64, 256), (37, 50), (128, 128)])
def test_stage_sizes_match_the_network(size: tuple[int, int]) -> None:
    net = ResNet(BackboneConfig(blocks=(1, 1, 1, 1), channels=(8, 8, 8, 8), stem_channels=8), 2)
    features = net(torch.zeros(1, 2, *size))
    assert [tuple(f.shape[-2:]) for f in features] == stage_sizes(*size)
    assert [f.shape[1] for f in features] == [8, 8, 8, 8]


def test_resnet34_has_torchvision_parameter_count_and_key_names() -> None:
    with torch.device("meta"):
        net = ResNet(BackboneConfig(), 3)
    assert sum(p.numel() for p in net.parameters()) == RESNET34_WITHOUT_FC
    keys = set(net.state_dict())
    assert {"conv1.weight", "bn1.running_mean", "layer2.0.downsample.0.weight"} <= keys
    assert "layer4.2.conv2.weight" in keys and "layer4.3.conv1.weight" not in keys


def test_load_pretrained_round_trip_and_errors(tmp_path) -> None:
    small = BackboneConfig(blocks=(1, 1, 1, 1), channels=(8, 8, 16, 16), stem_channels=8)
    source = ResNet(small, 3)
    state = dict(source.state_dict())
    state["fc.weight"] = torch.zeros(10, 16)  # classifier keys of a checkpoint are ignored
    good = tmp_path / "resnet.pt"
    torch.save({"state_dict": state}, good)
    target = ResNet(small, 3)
    load_pretrained(target, good)
    for key, value in source.state_dict().items():
        assert torch.equal(target.state_dict()[key], value), key

    wrong = tmp_path / "wrong.pt"
    torch.save(ResNet(small, 1).state_dict(), wrong)  # 1-channel stem: conv1 shape differs
    with pytest.raises(ValueError, match=r"conv1\.weight"):
        load_pretrained(ResNet(small, 3), wrong)
    with pytest.raises(FileNotFoundError, match=r"missing\.pt"):
        load_pretrained(ResNet(small, 3), tmp_path / "missing.pt")

    config = demo_config()
    saved = tmp_path / "demo_image.pt"
    torch.save(ResNet(config.perception.image_backbone, 3).state_dict(), saved)
    with_weights = config.replace(
        perception=replace(config.perception, pretrained_image_weights=str(saved))
    )
    model = TransfuserPerception(with_weights)
    expected = torch.load(saved, weights_only=True)
    assert torch.equal(model.backbone.image_encoder.conv1.weight, expected["conv1.weight"])


def test_demo_forward_shapes_dtypes_and_ranges() -> None:
    config = demo_config()
    model = TransfuserPerception(config).eval()
    p, t = config.perception, config.features.target
    with torch.no_grad():
        out = model(*inputs(config, batch=3))
    assert isinstance(out, PerceptionOutput)
    assert out.bev_tokens.shape == (3, 16, p.d_model)  # 128 px LiDAR / 32 → 4×4 tokens
    assert out.bev_semantic.shape == (3, t.bev_num_classes, t.bev_height, t.bev_width)
    assert out.agent_states.shape == (3, p.num_agents, 5)
    assert out.agent_logits.shape == (3, p.num_agents)
    assert out.agent_queries.shape == (3, p.num_agents, p.d_model)
    for value in vars(out).values():
        assert value.dtype == torch.float32 and torch.isfinite(value).all()
    assert out.agent_states[..., :2].abs().max() <= t.agent_range_m
    assert out.agent_states[..., 2].abs().max() <= math.pi


def test_paper_forward_full_resolution_batch_1_and_2() -> None:
    config = paper_config()
    torch.manual_seed(0)
    model = TransfuserPerception(config).eval()
    camera, lidar = inputs(config, batch=2)
    with torch.no_grad():
        pair = model(camera, lidar)
        single = model(camera[:1], lidar[:1])
    assert pair.bev_tokens.shape == (2, 64, 256)
    assert single.bev_tokens.shape == (1, 64, 256)
    assert pair.bev_semantic.shape == (2, 7, 128, 256)
    assert single.agent_states.shape == (1, 30, 5) and pair.agent_logits.shape == (2, 30)
    assert pair.agent_queries.shape == (2, 30, 256)
    # Eval mode: a sample's output does not depend on its batch, up to fp32 rounding, which
    # scales with the tensor (the convolution kernels summing in another order per batch size
    # moved bev_tokens, |x| ≤ 140, by 2e-4 on an AVX2 CPU): 1e-4 of each tensor's largest value.
    for name in vars(single):
        reference = getattr(pair, name)[0]
        tolerance = 1e-4 * float(reference.abs().max())
        torch.testing.assert_close(getattr(single, name)[0], reference, atol=tolerance, rtol=0)
    assert not torch.allclose(pair.bev_tokens[0], pair.bev_tokens[1])


def test_bad_inputs_are_rejected_with_clear_errors() -> None:
    config = demo_config()
    model = TransfuserPerception(config).eval()
    camera, lidar = inputs(config, batch=2)
    with pytest.raises(ValueError, match="camera must be"):
        model(camera[:, :, :-1], lidar)
    with pytest.raises(ValueError, match="lidar must be"):
        model(camera, lidar[:, :, :, :64])
    with pytest.raises(ValueError, match="batch"):
        model(camera, lidar[:1])
    bad = config.replace(perception=replace(config.perception, num_heads=3))
    with pytest.raises(ValueError, match="num_heads"):
        TransfuserPerception(bad)
    bad_gpt = config.replace(perception=replace(config.perception, gpt_heads=3))
    with pytest.raises(ValueError, match="gpt_heads"):
        TransfuserPerception(bad_gpt)


def test_gradients_reach_every_perception_parameter() -> None:
    config = demo_config()
    torch.manual_seed(0)
    model = TransfuserPerception(config).train()
    out = model(*inputs(config, batch=2))
    loss, _ = ArtemisLoss(config.loss, stage="perception")(
        as_predictions(out), random_targets(config, batch=2)
    )
    loss.backward()
    dead = [
        name
        for name, p in model.named_parameters()
        if p.grad is None or not torch.isfinite(p.grad).all() or p.grad.abs().sum() == 0
    ]
    assert not dead, f"no gradient reached {dead}"


def test_parameter_counts_cover_the_module() -> None:
    config = demo_config()
    model = TransfuserPerception(config)
    counts = perception_parameter_counts(model)
    assert counts == perception_parameter_counts(config)
    assert counts["total"] == sum(p.numel() for p in model.parameters())
    paper = perception_parameter_counts(paper_config())
    assert paper["image_backbone"] == RESNET34_WITHOUT_FC
    assert paper["lidar_backbone"] == RESNET34_WITHOUT_FC - 2 * 7 * 7 * 64  # 1-channel stem
    assert 50e6 < paper["total"] < 65e6  # the authors report about 60M for perception


def test_perception_exports_strict_with_dynamic_batch_and_to_onnx(tmp_path) -> None:
    """torch.export (strict, dynamic batch) matches eager; the same program runs in ORT."""
    ort = pytest.importorskip("onnxruntime")
    config = demo_config()
    model = TransfuserPerception(config).eval()
    camera, lidar = inputs(config, batch=2)
    batch = torch.export.Dim("batch", min=1, max=16)
    exported = torch.export.export(
        model,
        (camera, lidar),
        dynamic_shapes={"camera": {0: batch}, "lidar": {0: batch}},
        strict=True,
    )
    camera, lidar = inputs(config, batch=3, seed=1)
    with torch.no_grad():
        expected = model(camera, lidar)
        traced = exported.module()(camera, lidar)
    names = list(vars(expected))  # dataclass field order = graph output order
    for name in names:
        torch.testing.assert_close(getattr(traced, name), getattr(expected, name))

    program = torch.onnx.export(
        exported,
        (camera, lidar),
        dynamo=True,
        input_names=["camera", "lidar"],
        output_names=names,
        verbose=False,
    )
    path = tmp_path / "perception.onnx"
    program.save(str(path))
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    got = session.run(names, {"camera": camera.numpy(), "lidar": lidar.numpy()})
    for name, value in zip(names, got):
        torch.testing.assert_close(
            torch.from_numpy(value), getattr(expected, name), atol=1e-4, rtol=1e-4
        )
