"""The NAVSIM agent's parts that need no devkit: AgentInput → arrays, and both backends.

The AgentInput here is built the way navsim's loader builds it (``np.array(Image.open(path))``
per requested camera, the ``.pcd`` as ``[6, N]``, the other history frames empty), from a
synthetic split written in the NAVSIM format. The backends run for real: the shipped demo
bundle on onnxruntime, and a real ``artemis serve`` over HTTP.
"""

from __future__ import annotations

import ast
import importlib
import importlib.util
import re
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from PIL import Image

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "e2e"))

from service_server import free_port, serve_until_done

from artemis.evaluate import bundle_planner
from artemis.evaluate import main as eval_main
from artemis.navsim_agent.backends import BundleBackend, ServiceBackend
from artemis.navsim_agent.inputs import CURRENT_FRAME, frame_inputs
from artemis.service.settings import default_bundle_dir
from artemis.world.navsim.scene import SceneLoader
from artemis.world.scoring.evaluate import NAVTEST_FILTER

ROOT = Path(__file__).resolve().parents[2]
BUNDLE = default_bundle_dir()
SPLIT = "agent"
TOKENS = 3
POSE_TOL_M = 1e-4
# An AgentInput holds decoded pixels, block-averaged to the draft size the bundle was trained
# on (core.features.reduce_pixels); artemis eval draft-decodes the JPEG files: 0.8 mm apart
# at most on these 640×360 scenes, measured.
PIXELS_TOL_M = 5e-3
CAMERAS = ("cam_l0", "cam_f0", "cam_r0")


@pytest.fixture(scope="module")
def split(tmp_path_factory) -> Path:
    from artemis.world.synthetic.config import WorldConfig
    from artemis.world.synthetic.generate import generate_split

    root = tmp_path_factory.mktemp("navsim_agent")
    list(generate_split(root, SPLIT, 1, 11, WorldConfig(frames_per_log=(16, 16))))
    return root


@pytest.fixture(scope="module")
def scenes(split: Path) -> list:
    loader = SceneLoader(split, SPLIT, NAVTEST_FILTER)
    assert len(loader.tokens) >= TOKENS
    return [loader.get_scene(t) for t in loader.tokens[:TOKENS]]


def agent_input(scene, cameras=CAMERAS) -> SimpleNamespace:
    """What navsim's SceneLoader hands an agent whose sensor config asks for the current frame."""
    frames = range(CURRENT_FRAME + 1)
    empty = SimpleNamespace(**{name: SimpleNamespace(image=None) for name in CAMERAS})
    current = SimpleNamespace(
        **{
            name: SimpleNamespace(
                image=np.array(Image.open(scene.camera_path(scene.current_index, name)))
            )
            for name in cameras
        }
    )
    statuses = []
    for i in frames:
        velocity, acceleration, command = scene.ego_status(i)
        statuses.append(
            SimpleNamespace(
                ego_velocity=velocity, ego_acceleration=acceleration, driving_command=command
            )
        )
    lidars = [SimpleNamespace(lidar_pc=None) for _ in frames]
    lidars[-1] = SimpleNamespace(lidar_pc=scene.lidar_points(scene.current_index))
    cameras_per_frame = [empty] * CURRENT_FRAME + [current]
    return SimpleNamespace(ego_statuses=statuses, cameras=cameras_per_frame, lidars=lidars)


@pytest.fixture(scope="module")
def bundle_backend() -> BundleBackend:
    return BundleBackend(BUNDLE, threads=1)


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    yield from serve_until_done(BUNDLE, tmp_path_factory.mktemp("agent_server") / "server.log")


def test_frame_inputs_is_the_current_frame(scenes) -> None:
    scene = scenes[0]
    frame = frame_inputs(agent_input(scene), ("CAM_F0", "cam_l0", "cam_r0"))
    assert sorted(frame.images) == sorted(CAMERAS)
    assert all(image.dtype == np.uint8 and image.ndim == 3 for image in frame.images.values())
    points = scene.lidar_points(scene.current_index)
    np.testing.assert_array_equal(frame.points, points.T)
    velocity, acceleration, command = scene.ego_status()
    np.testing.assert_allclose(frame.velocity, velocity, rtol=1e-6)
    np.testing.assert_allclose(frame.acceleration, acceleration, rtol=1e-6)
    np.testing.assert_array_equal(frame.command, command)


def test_frame_inputs_names_what_the_sensor_config_did_not_load(scenes) -> None:
    partial = agent_input(scenes[0], cameras=("cam_f0",))
    with pytest.raises(
        ValueError, match=r"no cam_l0, cam_r0: build the SceneLoader with the agent"
    ):
        frame_inputs(partial, CAMERAS)
    no_lidar = agent_input(scenes[0])
    no_lidar.lidars[-1] = SimpleNamespace(lidar_pc=None)
    with pytest.raises(ValueError, match="no lidar_pc"):
        frame_inputs(no_lidar, CAMERAS)


def test_frame_inputs_refuses_malformed_sensors(scenes) -> None:
    flat = agent_input(scenes[0])
    flat.lidars[-1] = SimpleNamespace(lidar_pc=np.zeros(30, dtype=np.float32))
    with pytest.raises(ValueError, match=r"lidar_pc: expected \[C>=3, N\]"):
        frame_inputs(flat, CAMERAS)
    gray = agent_input(scenes[0])
    gray.cameras[-1].cam_f0 = SimpleNamespace(image=np.zeros((36, 64), dtype=np.uint8))
    with pytest.raises(ValueError, match="cam_f0: expected an HxWx3 uint8 RGB image"):
        frame_inputs(gray, CAMERAS)


def test_bundle_backend_plans_what_artemis_eval_plans(scenes, bundle_backend) -> None:
    offline, _ = bundle_planner(BUNDLE)
    expected = offline(scenes)
    for scene, want in zip(scenes, expected):
        got = bundle_backend.plan(frame_inputs(agent_input(scene), bundle_backend.cameras))
        assert got.shape == (bundle_backend.num_poses, 3) and got.dtype == np.float32
        np.testing.assert_allclose(got, want, atol=PIXELS_TOL_M)
    assert BundleBackend.cameras_of(BUNDLE) == bundle_backend.cameras


def test_service_backend_plans_what_the_bundle_plans(scenes, bundle_backend, server) -> None:
    backend = ServiceBackend(server.url, ready_wait_s=10)
    try:
        assert (backend.num_poses, backend.interval_s) == (
            bundle_backend.num_poses,
            bundle_backend.interval_s,
        )
        for scene in scenes:
            frame = frame_inputs(agent_input(scene), CAMERAS)
            served = backend.plan(frame)
            assert np.abs(served - bundle_backend.plan(frame)).max() <= POSE_TOL_M
    finally:
        backend.close()
    lossy = ServiceBackend(server.url, image_format="jpeg")
    try:
        plan = lossy.plan(frame_inputs(agent_input(scenes[0]), CAMERAS))
        assert plan.shape == (8, 3) and np.isfinite(plan).all()
    finally:
        lossy.close()


def test_service_backend_that_cannot_reach_the_service_says_so() -> None:
    from artemis_client.errors import ConnectionFailedError

    url = f"http://127.0.0.1:{free_port()}"
    with pytest.raises(ConnectionFailedError, match=f"cannot reach the service at {url}/readyz"):
        ServiceBackend(url, ready_wait_s=0.3)


def test_eval_url_scores_the_served_plans(split, server, tmp_path) -> None:
    """``artemis eval --url`` (the SDK over HTTP) plans what ``--bundle`` plans."""
    import json

    runs = {}
    for name, source in (("url", ["--url", server.url]), ("bundle", ["--bundle", str(BUNDLE)])):
        out = tmp_path / name
        args = ["--data", str(split), "--split", SPLIT, "--out", str(out), "--no-progress"]
        assert eval_main([*args, "--max-tokens", str(TOKENS), *source]) == 0
        runs[name] = json.loads((out / "results.json").read_text())["tokens"]
    assert sorted(runs["url"]) == sorted(runs["bundle"]) and len(runs["url"]) == TOKENS
    for token, row in runs["bundle"].items():
        served = np.asarray(runs["url"][token]["trajectory"])
        assert np.abs(served - np.asarray(row["trajectory"])).max() <= POSE_TOL_M


@pytest.mark.skipif(
    importlib.util.find_spec("navsim") is not None, reason="the NAVSIM devkit is installed here"
)
def test_the_agent_without_the_devkit_names_what_is_missing() -> None:
    sys.modules.pop("artemis.navsim_agent.agent", None)
    with pytest.raises(ImportError, match=r"needs the NAVSIM devkit \(navsim and nuplan-devkit\)"):
        importlib.import_module("artemis.navsim_agent.agent")
    import artemis.navsim_agent as package

    with pytest.raises(ImportError, match=re.escape("docs/training-on-navsim.md")):
        _ = package.ArtemisAgent


def test_hydra_config_sets_every_agent_parameter() -> None:
    yaml = pytest.importorskip("yaml")
    config = yaml.safe_load((ROOT / "navsim_agent/config/agent/artemis_agent.yaml").read_text())
    assert config["_target_"] == "artemis.navsim_agent.ArtemisAgent"
    tree = ast.parse((ROOT / "navsim_agent/agent.py").read_text())
    agent = next(n for n in tree.body if isinstance(n, ast.ClassDef) and n.name == "ArtemisAgent")
    init = next(n for n in agent.body if isinstance(n, ast.FunctionDef) and n.name == "__init__")
    params = [a.arg for a in init.args.args[1:]]
    assert sorted(k for k in config if not k.startswith("_")) == sorted(params)
    sampling = config["trajectory_sampling"]
    assert (sampling["time_horizon"], sampling["interval_length"]) == (4, 0.5)
