"""The small synthetic world the world tests generate: short logs, small images, a sparse LiDAR.

``tests/world/test_generator_digest.py`` pins the generator's bytes for this config, so a change
here changes its digests.
"""

from __future__ import annotations

from dataclasses import replace

from artemis.world.synthetic.config import WorldConfig


def tiny_config() -> WorldConfig:
    config = WorldConfig(frames_per_log=(15, 16))
    sensors = replace(
        config.sensors, image_width=128, image_height=72, lidar_rings=12, lidar_azimuth_steps=180
    )
    traffic = replace(config.traffic, pedestrians=(1, 3), buildings_per_100m=(0.5, 1.0))
    return replace(config, sensors=sensors, traffic=traffic)
