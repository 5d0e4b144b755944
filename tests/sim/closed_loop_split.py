"""A small generated split for the closed-loop tests: 3 logs with the three front cameras."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

from artemis.sim.history import ScenarioRef
from artemis.world.scenarios import list_closed_loop
from artemis.world.synthetic.config import WorldConfig
from artemis.world.synthetic.generate import generate_split

SPLIT, SEED, LOGS = "cl", 77, 3
FRONT = ("CAM_F0", "CAM_L0", "CAM_R0")


def generate(out: Path) -> Path:
    config = WorldConfig()
    config = replace(config, sensors=replace(config.sensors, rendered_cameras=FRONT))
    list(generate_split(out, SPLIT, LOGS, SEED, config))
    return out


def scenario_refs(root: Path) -> list[ScenarioRef]:
    return [
        ScenarioRef(
            str(root), SPLIT, s.log_name, s.start_frame, s.map_location, s.layout, s.manoeuvre
        )
        for s in list_closed_loop(root, SPLIT)
    ]
