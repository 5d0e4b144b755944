"""Drive an existing install of the official NAVSIM devkit from tests (its scripts, our data).

``ARTEMIS_NAVSIM_PYTHON`` names the Python of an environment where ``navsim`` and ``nuplan``
import and this project is installed with ``pip install -e '.[navsim]' -e clients/python``.
Each call runs one of the devkit's hydra scripts on a NAVSIM-format root, one-stage, frame
interval 1, log replay of the other agents, sequentially, as a NAVSIM user would on navtest.
"""

from __future__ import annotations

import csv
import json
import math
import os
import subprocess
from pathlib import Path
from typing import Any

ENV_VAR = "ARTEMIS_NAVSIM_PYTHON"
SKIP_REASON = (
    f"the official NAVSIM devkit is not configured: set {ENV_VAR} to the python of an "
    "environment where navsim and nuplan-devkit import and this project is installed "
    "(pip install -e '.[navsim]' -e clients/python); .ci/run builds one"
)
MAP_VERSION = "nuplan-maps-v1.0"
AGENT_SEARCH_PATH = (
    "hydra.searchpath=[pkg://navsim.planning.script.config.common,"
    "pkg://artemis.navsim_agent.config]"
)
TIMEOUT_S = 600
# Read back a submission pickle with the devkit's own classes: {token: [[x, y, heading] x 8]}.
SUBMISSION_TO_JSON = """
import json, pickle, sys
with open(sys.argv[1], "rb") as handle:
    submission = pickle.load(handle)
poses = {}
for stage in submission["first_stage_predictions"]:
    poses.update({token: t.poses.tolist() for token, t in stage.items()})
json.dump(poses, sys.stdout)
"""

# Open every sensor of every token with the devkit's loader and all 8 cameras requested.
OPEN_ALL_SENSORS = """
import json, sys
from pathlib import Path
from navsim.common.dataclasses import SceneFilter, SensorConfig
from navsim.common.dataloader import SceneLoader
root, split = Path(sys.argv[1]), sys.argv[2]
loader = SceneLoader(
    data_path=root / "navsim_logs" / split,
    original_sensor_path=root / "sensor_blobs" / split,
    scene_filter=SceneFilter(num_history_frames=4, num_future_frames=10, frame_interval=1),
    sensor_config=SensorConfig.build_all_sensors(),
)
names = ("cam_f0", "cam_l0", "cam_l1", "cam_l2", "cam_r0", "cam_r1", "cam_r2", "cam_b0")
shapes, points = set(), []
for token in loader.tokens:
    agent_input = loader.get_agent_input_from_token(token)
    for cameras in agent_input.cameras:
        shapes |= {getattr(cameras, name).image.shape for name in names}
    points += [lidar.lidar_pc.shape for lidar in agent_input.lidars]
json.dump({"tokens": len(loader.tokens), "image_shapes": sorted(shapes),
           "lidar_fields": sorted({p[0] for p in points}), "frames": len(points)}, sys.stdout)
"""


def configured_python() -> Path | None:
    value = os.environ.get(ENV_VAR)
    return Path(value) if value else None


class OfficialDevkit:
    """The devkit's scripts, run by ``python`` with the environment they read."""

    def __init__(self, python: Path, data: Path, split: str, exp: Path, logs: Path) -> None:
        self.python = python
        self.data = data
        self.split = split
        self.exp = exp
        self.logs = logs
        logs.mkdir(parents=True, exist_ok=True)
        found = subprocess.run(
            [
                str(python),
                "-c",
                "import navsim, nuplan, os; print(os.path.dirname(navsim.__file__))",
            ],
            capture_output=True,
            text=True,
            timeout=120,
        )
        if found.returncode != 0:
            raise RuntimeError(f"{ENV_VAR}={python} cannot import navsim/nuplan:\n{found.stderr}")
        self.scripts = Path(found.stdout.strip()) / "planning" / "script"

    def env(self) -> dict[str, str]:
        return {
            **os.environ,
            "NAVSIM_DEVKIT_ROOT": str(self.scripts.parents[2]),
            "OPENSCENE_DATA_ROOT": str(self.data),
            "NUPLAN_MAPS_ROOT": str(self.data / "maps"),
            "NUPLAN_MAP_VERSION": MAP_VERSION,
            "NAVSIM_EXP_ROOT": str(self.exp),
            "HYDRA_FULL_ERROR": "1",
            "OMP_NUM_THREADS": "1",
            "MKL_NUM_THREADS": "1",
        }

    def run(self, script: str, name: str, *overrides: str) -> str:
        """Run ``script`` with the split's overrides; the log goes to ``logs/name.log``."""
        args = [
            str(self.python),
            str(self.scripts / script),
            "train_test_split=mini",
            f"train_test_split.data_split={self.split}",
            "train_test_split.scene_filter.frame_interval=1",
            "worker=sequential",
            *overrides,
        ]
        result = subprocess.run(
            args, capture_output=True, text=True, env=self.env(), timeout=TIMEOUT_S
        )
        log = result.stdout + result.stderr
        (self.logs / f"{name}.log").write_text(log)
        if result.returncode != 0:
            raise RuntimeError(f"{script} ({name}) failed with {result.returncode}:\n{log[-4000:]}")
        return log

    def python_json(self, code: str, *args: str) -> Any:
        """Run ``code`` with the devkit's python and ``args``; parse what it prints as JSON."""
        result = subprocess.run(
            [str(self.python), "-c", code, *args],
            capture_output=True,
            text=True,
            env=self.env(),
            timeout=TIMEOUT_S,
        )
        if result.returncode != 0:
            raise RuntimeError(f"the devkit's python failed:\n{result.stderr[-4000:]}")
        return json.loads(result.stdout)

    def open_all_sensors(self) -> dict:
        """What the devkit's SceneLoader reads with ``SensorConfig.build_all_sensors()``."""
        return self.python_json(OPEN_ALL_SENSORS, str(self.data), self.split)

    def cache(self) -> None:
        self.run("run_metric_caching.py", "metric_caching")

    def score(self, name: str, *agent: str) -> dict[str, dict[str, float]]:
        """One-stage EPDMS of an agent: {token: {column: value}} from the devkit's CSV."""
        self.run(
            "run_pdm_score_one_stage.py",
            name,
            "traffic_agents=non_reactive",
            f"experiment_name={name}",
            *agent,
        )
        (path,) = sorted((self.exp / name).glob("*/*.csv"))
        with path.open() as handle:
            rows = list(csv.DictReader(handle))
        return {
            row["token"]: {k: _number(v) for k, v in row.items() if k not in ("", "token")}
            for row in rows
            if row["token"] != "average_all_frames"
        }

    def submission(self, name: str, *agent: str) -> dict[str, list[list[float]]]:
        """``run_create_submission_pickle.py`` for an agent, read back as {token: poses}.

        navsim 2.0's script expects a two-stage filter; an empty list of synthetic tokens
        makes it one-stage.
        """
        out = self.exp / name
        self.run(
            "run_create_submission_pickle.py",
            name,
            "+train_test_split.scene_filter.reactive_synthetic_initial_tokens=[]",
            f"experiment_name={name}",
            f"output_dir={out}",
            "team_name=artemis-ci",
            "authors=ci",
            "email=ci@example.org",
            "institution=ci",
            "country=ci",
            *agent,
        )
        return self.python_json(SUBMISSION_TO_JSON, str(out / "submission.pkl"))


def artemis_agent(**params: str) -> tuple[str, ...]:
    """The overrides of the ARTEMIS agent from the project's hydra config."""
    return (
        AGENT_SEARCH_PATH,
        "agent=artemis_agent",
        *(f"agent.{k}={v}" for k, v in params.items()),
    )


def _number(value: str) -> float | str:
    if value in ("True", "False"):
        return float(value == "True")
    try:
        return float(value) if value != "" else math.nan
    except ValueError:
        return value
