"""The official NAVSIM pipeline runs ARTEMIS through ``ArtemisAgent`` and gets our numbers.

On a freshly generated synthetic split, the devkit caches the metrics, then scores with its
one-stage EPDMS script: navsim's human and constant-velocity agents, and the shipped demo bundle
through the agent, in-process (``agent.bundle``) and served (``agent.url``, a real
``artemis serve`` over HTTP). Every token's sub-metrics must match ``artemis eval`` on the same
split within 1e-3 (for the agent: ``artemis eval --trajectories`` on the agent's own plans),
the leaderboard pickles of ``run_create_submission_pickle.py`` must hold the same
trajectories served and in-process within 1e-4 m, and the agent (which gets decoded pixels)
must plan what ``artemis eval --bundle`` (which decodes the JPEG files) plans: median within
2 cm, every plan within 0.5 m. Skipped without a devkit install
(``official_devkit.ENV_VAR``).
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "e2e"))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from official_devkit import SKIP_REASON, OfficialDevkit, artemis_agent, configured_python
from service_server import serve_until_done

from artemis.service.settings import default_bundle_dir

PYTHON = configured_python()
pytestmark = [pytest.mark.slow, pytest.mark.skipif(PYTHON is None, reason=SKIP_REASON)]

SPLIT = "navsim_agent_ci"
LOGS = 2
SEED = 1717
IMAGE_SIZE = (1920, 1080)  # NAVSIM's native camera size, all 8 cameras
BUNDLE = default_bundle_dir()
SCORE_TOL = 1e-3
POSE_TOL_M = 1e-4
# An AgentInput holds decoded pixels, block-averaged to the draft size the bundle was trained
# on (core.features.reduce_pixels); artemis eval draft-decodes the JPEG files.
# Measured on this split (1920×1080, reduction 8): median 5 mm, p90 3.4 cm, max 20 cm. The
# demo model is sensitive to its camera features (docs/training-on-navsim.md §5).
PIXELS_MEDIAN_M = 0.02
PIXELS_MAX_M = 0.5
# The devkit's CSV column → ``artemis eval``'s results.json key (EPDMS sub-metrics and score).
COLUMNS = {
    "no_at_fault_collisions": "no_at_fault_collisions",
    "drivable_area_compliance": "drivable_area_compliance",
    "driving_direction_compliance": "driving_direction_compliance",
    "traffic_light_compliance": "traffic_light_compliance",
    "ego_progress": "ego_progress",
    "time_to_collision_within_bound": "time_to_collision_within_bound",
    "lane_keeping": "lane_keeping",
    "history_comfort": "history_comfort",
    "two_frame_extended_comfort": "two_frame_extended_comfort",
    "score": "score",
}


def _artemis(*args: str) -> None:
    result = subprocess.run(
        [sys.executable, "-m", "artemis.cli", *args], capture_output=True, text=True, timeout=600
    )
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]


@pytest.fixture(scope="module")
def workdir(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("official_navsim")


@pytest.fixture(scope="module")
def devkit(workdir: Path) -> OfficialDevkit:
    data = workdir / "data"
    size = "x".join(map(str, IMAGE_SIZE))
    generate = ["world", "generate", "--out", str(data), "--split", SPLIT, "--image-size", size]
    _artemis(*generate, "--scenes", str(LOGS), "--seed", str(SEED))
    kit = OfficialDevkit(PYTHON, data, SPLIT, workdir / "exp", workdir / "logs")
    kit.cache()
    return kit


@pytest.fixture(scope="module")
def server(workdir: Path):
    yield from serve_until_done(BUNDLE, workdir / "server.log")


def ours(devkit: OfficialDevkit, name: str, *source: str) -> dict[str, dict[str, float]]:
    """``artemis eval`` per token on the devkit's split."""
    out = devkit.exp.parent / "ours" / name
    _artemis(
        "eval",
        "--data",
        str(devkit.data),
        "--split",
        SPLIT,
        "--out",
        str(out),
        "--no-progress",
        *source,
    )
    return json.loads((out / "results.json").read_text())["tokens"]


def test_the_official_loader_opens_every_sensor_of_the_split(devkit, official_human) -> None:
    opened = devkit.open_all_sensors()
    assert opened["tokens"] == len(official_human) > 0
    assert opened["image_shapes"] == [[IMAGE_SIZE[1], IMAGE_SIZE[0], 3]]
    assert opened["lidar_fields"] == [6] and opened["frames"] == 4 * opened["tokens"]


def assert_scores_agree(official: dict, mine: dict) -> None:
    assert official, "the devkit scored no token"
    assert sorted(official) == sorted(mine), "token sets differ"
    bad = []
    for token, row in official.items():
        assert row["valid"] == 1.0, f"{token}: the devkit marks it invalid"
        for column, key in COLUMNS.items():
            want, got = row[column], mine[token][key]
            got = math.nan if got is None else got  # results.json writes NaN as null
            if math.isnan(want) or math.isnan(got):
                if not (math.isnan(want) and math.isnan(got)):
                    bad.append((token, column, got, want))
            elif abs(got - want) > SCORE_TOL:
                bad.append((token, column, got, want))
    assert not bad, f"{len(bad)} values differ (token, column, ours, official): {bad[:10]}"


@pytest.fixture(scope="module")
def official_human(devkit) -> dict[str, dict[str, float]]:
    return devkit.score("human_agent", "agent=human_agent")


@pytest.fixture(scope="module")
def ours_bundle(devkit) -> dict[str, dict[str, float]]:
    return ours(devkit, "bundle", "--bundle", str(BUNDLE))


@pytest.fixture(scope="module")
def agent_plans(devkit) -> dict[str, list[list[float]]]:
    """The in-process agent's plans, from the devkit's own submission script."""
    return devkit.submission("submit_bundle", *artemis_agent(bundle=str(BUNDLE)))


def ours_on(devkit: OfficialDevkit, name: str, plans: dict) -> dict[str, dict[str, float]]:
    """``artemis eval --trajectories``: our scorer on the agent's own plans."""
    path = devkit.exp.parent / f"{name}.json"
    path.write_text(json.dumps(plans))
    return ours(devkit, name, "--trajectories", str(path))


def test_human_agent_agrees_with_artemis_eval(devkit, official_human) -> None:
    assert_scores_agree(official_human, ours(devkit, "human", "--planner", "human"))


def test_constant_velocity_agent_agrees_with_artemis_eval(devkit) -> None:
    official = devkit.score("constant_velocity_agent", "agent=constant_velocity_agent")
    assert_scores_agree(official, ours(devkit, "cv", "--planner", "constant-velocity"))


def test_bundle_agent_agrees_with_artemis_eval(devkit, agent_plans) -> None:
    """The devkit's scores of the agent are ours on the same plans."""
    official = devkit.score("artemis_bundle", *artemis_agent(bundle=str(BUNDLE)))
    assert_scores_agree(official, ours_on(devkit, "bundle_plans", agent_plans))


def test_served_agent_agrees_with_artemis_eval(devkit, server, agent_plans) -> None:
    official = devkit.score("artemis_service", *artemis_agent(url=server.url))
    assert_scores_agree(official, ours_on(devkit, "served_plans", agent_plans))


def test_submission_pickles_hold_the_same_plans_served_and_in_process(
    devkit, server, official_human, ours_bundle, agent_plans
) -> None:
    in_process = agent_plans
    served = devkit.submission("submit_service", *artemis_agent(url=server.url))
    tokens = sorted(official_human)
    assert sorted(in_process) == sorted(served) == tokens
    gaps = [
        float(np.abs(np.asarray(served[t]) - np.asarray(in_process[t]))[:, :2].max())
        for t in tokens
    ]
    assert max(gaps) <= POSE_TOL_M, f"served plans move up to {max(gaps):.2e} m"
    assert all(np.asarray(p).shape == (8, 3) for p in in_process.values())
    # In-process, the agent plans what ``artemis eval --bundle`` plans from the files on disk,
    # but from decoded pixels (block-averaged to the draft size, not draft-decoded).
    offline = np.array(
        [
            float(
                np.abs(np.asarray(in_process[t]) - np.asarray(ours_bundle[t]["trajectory"])).max()
            )
            for t in tokens
        ]
    )
    quantiles = np.quantile(offline, [0.5, 0.9, 1.0]).round(4).tolist()
    assert quantiles[0] <= PIXELS_MEDIAN_M and quantiles[2] <= PIXELS_MAX_M, quantiles
