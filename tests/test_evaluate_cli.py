"""``artemis eval`` with torch planners: the ego-status MLP and a PyTorch checkpoint.

The checkpoint path needs sensor files; navsim-micro has none, so a copy gets small random
JPEGs and PCDs at the paths its pickles name (the scores are not the point, the plumbing is).
"""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import torch
from PIL import Image

from artemis.core.config import CAMERA_NAMES
from artemis.evaluate import main
from artemis.model.baselines import (
    EgoMLPConfig,
    load_ego_mlp,
    save_ego_mlp,
    scene_status,
    train_ego_mlp,
)
from artemis.model.checkpoint import build_model, save_checkpoint
from artemis.model.config import demo_config
from artemis.model.data.cache import compute_features
from artemis.world.navsim.logs import list_logs, load_log
from artemis.world.navsim.pcd import write_pcd
from artemis.world.navsim.scene import SceneLoader
from artemis.world.scoring.evaluate import NAVTEST_FILTER

CAMERAS = tuple(name.upper() for name in CAMERA_NAMES)


@pytest.fixture(scope="module")
def data_with_sensors(navsim_micro, tmp_path_factory):
    root = tmp_path_factory.mktemp("micro_sensors")
    shutil.copytree(navsim_micro / "maps", root / "maps")
    shutil.copytree(navsim_micro / "navsim_logs", root / "navsim_logs")
    rng = np.random.default_rng(0)
    blobs = root / "sensor_blobs" / "mini"
    for log in list_logs(root, "mini"):
        for frame in load_log(log):
            for cam in CAMERAS:
                path = blobs / frame["cams"][cam]["data_path"]
                path.parent.mkdir(parents=True, exist_ok=True)
                Image.fromarray(rng.integers(0, 255, (135, 240, 3), dtype=np.uint8)).save(path)
            points = rng.uniform(-20, 20, (6, 300)).astype(np.float32)
            (blobs / frame["lidar_path"]).parent.mkdir(parents=True, exist_ok=True)
            write_pcd(blobs / frame["lidar_path"], points)
    return root


def test_ego_mlp_learns_the_split_and_round_trips(navsim_micro, tmp_path):
    loader = SceneLoader(navsim_micro, "mini", NAVTEST_FILTER)
    scenes = [loader.get_scene(t) for t in loader.tokens]
    model = train_ego_mlp(scenes, EgoMLPConfig(steps=200))
    status = torch.as_tensor(np.stack([scene_status(s) for s in scenes]), dtype=torch.float32)
    target = torch.as_tensor(np.stack([s.ego_future_trajectory(8) for s in scenes]))
    with torch.no_grad():
        err = (model(status).double() - target).abs().mean().item()
    assert err < 1.0  # targets reach ~40 m; an untrained net is off by tens of metres
    save_ego_mlp(model, tmp_path / "mlp.pt")
    with torch.no_grad():
        assert torch.equal(load_ego_mlp(tmp_path / "mlp.pt")(status), model(status))


def test_eval_cli_ego_mlp(navsim_micro, tmp_path, capsys):
    out = tmp_path / "out"
    args = ["--data", str(navsim_micro), "--split", "mini", "--out", str(out)]
    assert main([*args, "--planner", "ego-mlp", "--max-tokens", "4", "--no-progress"]) == 0
    printed = capsys.readouterr().out
    assert "EPDMS" in printed and "tokens: 4 valid of 4" in printed
    rows = json.loads((out / "results.json").read_text())["tokens"]
    assert len(rows) == 4 and all(r["valid"] for r in rows.values())


def test_eval_cli_checkpoint_plans_with_the_model(data_with_sensors, tmp_path):
    torch.manual_seed(0)
    config = demo_config()
    model = build_model(config).eval()
    ckpt = tmp_path / "model.pt"
    save_checkpoint(
        ckpt,
        model=model,
        config=config,
        optimizer=None,
        scheduler=None,
        step=0,
        stage="end_to_end",
        data_position={},
        rng=[],
        seed=0,
    )
    out = tmp_path / "out"
    argv = ["--data", str(data_with_sensors), "--split", "mini", "--out", str(out)]
    assert main([*argv, "--checkpoint", str(ckpt), "--max-tokens", "2", "--no-progress"]) == 0
    rows = json.loads((out / "results.json").read_text())["tokens"]
    loader = SceneLoader(data_with_sensors, "mini", NAVTEST_FILTER)
    scene = loader.get_scene(loader.tokens[0])
    feats = compute_features(scene, config.features)
    with torch.no_grad():
        want = model(*(torch.as_tensor(feats[k])[None] for k in ("camera", "lidar", "status")))
    got = np.asarray(rows[scene.token]["trajectory"])
    np.testing.assert_allclose(got, want["trajectory"][0].double().numpy(), atol=1e-5)
    assert all(r["valid"] for r in rows.values()) and len(rows) == 2
    routing = json.loads((out / "routing.json").read_text())
    assert sorted(routing) == sorted(rows)
    topk = np.asarray(routing[scene.token]["topk"])
    np.testing.assert_array_equal(topk, want["topk_indices"][0].numpy())
    assert np.asarray(routing[scene.token]["weights"]).shape == (8, 5)

    forced = tmp_path / "forced"
    argv = ["--data", str(data_with_sensors), "--split", "mini", "--out", str(forced)]
    argv += ["--checkpoint", str(ckpt), "--max-tokens", "2", "--no-progress"]
    assert main([*argv, "--force-expert", "3"]) == 0
    forced_routing = json.loads((forced / "routing.json").read_text())
    # Only the forced expert ran: the top-k's other slot had gate 0.
    assert all(r["topk"] == [[3]] * 8 for r in forced_routing.values()), forced_routing
    with torch.no_grad():
        mask = torch.zeros(1, 5)
        mask[0, 3] = 1.0
        alone = model(
            *(torch.as_tensor(feats[k])[None] for k in ("camera", "lidar", "status")),
            route_mask=mask,
        )
    got = np.asarray(
        json.loads((forced / "results.json").read_text())["tokens"][scene.token]["trajectory"]
    )
    np.testing.assert_allclose(got, alone["trajectory"][0].double().numpy(), atol=1e-5)
    with pytest.raises(ValueError, match=r"the model has experts 0\.\.4"):
        main([*argv, "--force-expert", "9"])
    planner_argv = ["--data", str(data_with_sensors), "--split", "mini", "--out", str(forced)]
    assert main([*planner_argv, "--planner", "human", "--force-expert", "1"]) == 2


def test_eval_cli_scores_only_the_listed_tokens(navsim_micro, tmp_path, capsys):
    loader = SceneLoader(navsim_micro, "mini", NAVTEST_FILTER)
    chosen = [loader.tokens[1], loader.tokens[3]]
    (tmp_path / "tokens.txt").write_text("\n".join(chosen) + "\n")
    args = ["--data", str(navsim_micro), "--split", "mini", "--no-progress"]
    out = tmp_path / "out"
    listed = ["--tokens", str(tmp_path / "tokens.txt")]
    assert main([*args, "--out", str(out), "--planner", "constant-velocity", *listed]) == 0
    assert sorted(json.loads((out / "results.json").read_text())["tokens"]) == sorted(chosen)
    (tmp_path / "bad.txt").write_text("not-a-token\n")
    bad = ["--tokens", str(tmp_path / "bad.txt")]
    assert main([*args, "--out", str(tmp_path / "o2"), "--planner", "human", *bad]) == 2
    assert "not scored scenes of the split" in capsys.readouterr().err


@pytest.mark.parametrize("engine", ["process", "ray"])
def test_eval_cli_workers_on_each_engine_score_alike(navsim_micro, tmp_path, engine):
    if engine == "ray":
        pytest.importorskip("ray", reason="Ray is the sim extra")
    args = [
        "--data",
        str(navsim_micro),
        "--split",
        "mini",
        "--planner",
        "constant-velocity",
        "--max-tokens",
        "4",
        "--no-progress",
    ]
    assert main([*args, "--out", str(tmp_path / "one")]) == 0
    assert main([*args, "--out", str(tmp_path / "two"), "--workers", "2", "--engine", engine]) == 0
    one, two = (
        json.loads((tmp_path / f / "results.json").read_text())["tokens"] for f in ("one", "two")
    )
    assert {t: r["score"] for t, r in one.items()} == {t: r["score"] for t, r in two.items()}
