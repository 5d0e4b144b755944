"""Merged LiDAR: rays of one simulated top sensor cast onto the ground plane and oriented boxes.

Output is nuPlan's 6 fields (x y z intensity ring lidar_info) as float32 [6, N] in the ego
frame (rear axle origin), as NAVSIM's merged cloud. The rig is a single spinning sensor
(``lidar_info`` 0 = top) with ``lidar_rings`` evenly spaced elevations; the 5-sensor merge
of nuPlan is not modelled because the BEV features only see the union. Intensity is by
material (markings > walkway > asphalt > terrain; objects by class); range noise is Gaussian.
"""

from __future__ import annotations

import numpy as np
import shapely

from artemis.world.synthetic.config import SensorConfig

INTENSITY = {
    "terrain": 6.0,
    "asphalt": 14.0,
    "walkway": 30.0,
    "marking": 85.0,
    "vehicle": 45.0,
    "pedestrian": 20.0,
    "building": 25.0,
    "static": 60.0,
}


def ray_directions(config: SensorConfig) -> tuple[np.ndarray, np.ndarray]:
    """Unit ray directions [R, 3] (sensor = ego orientation) and their ring index [R]."""
    el = np.radians(np.linspace(*config.lidar_elevation_deg, config.lidar_rings))
    az = np.linspace(-np.pi, np.pi, config.lidar_azimuth_steps, endpoint=False)
    E, A = np.meshgrid(el, az, indexing="ij")
    d = np.stack([np.cos(E) * np.cos(A), np.cos(E) * np.sin(A), np.sin(E)], axis=-1).reshape(-1, 3)
    ring = np.repeat(np.arange(config.lidar_rings), config.lidar_azimuth_steps)
    return d, ring


def cast(
    boxes: np.ndarray,
    materials: list[str],
    ego_pose: tuple[float, float, float],
    ground: tuple[shapely.Geometry, shapely.Geometry, shapely.Geometry],
    config: SensorConfig,
    rng: np.random.Generator,
) -> np.ndarray:
    """Point cloud [6, N] for boxes [M, 7] (x y z l w h yaw, ego frame) and ground layers.

    ``ground`` = (asphalt, walkway, marking) geometries in global coordinates, used only to
    pick the intensity of ground returns.
    """
    d, ring = ray_directions(config)
    o = np.asarray(config.lidar_translation, float)
    t_best = np.full(len(d), np.inf)
    mat = np.full(len(d), -1)
    down = d[:, 2] < -1e-6
    t_best[down] = -o[2] / d[down, 2]
    for k, b in enumerate(np.asarray(boxes, float).reshape(-1, 7)):
        x, y, z, length, w, h, yaw = b
        c, s = np.cos(yaw), np.sin(yaw)
        R = np.array([[c, s, 0], [-s, c, 0], [0, 0, 1]])
        ol = R @ (o - [x, y, z])
        dl = d @ R.T
        half = np.array([length, w, h]) / 2
        with np.errstate(divide="ignore", invalid="ignore"):
            t1 = (-half - ol) / dl
            t2 = (half - ol) / dl
        tmin = np.nanmax(np.minimum(t1, t2), axis=1)
        tmax = np.nanmin(np.maximum(t1, t2), axis=1)
        hit = (tmax >= tmin) & (tmin > 0) & (tmin < t_best)
        t_best[hit] = tmin[hit]
        mat[hit] = k
    keep = t_best < config.lidar_range_m
    t = t_best[keep] + rng.normal(0.0, config.lidar_noise_m, size=int(keep.sum()))
    pts = o + d[keep] * t[:, None]
    mk = mat[keep]
    intensity = np.empty(len(pts))
    gnd = mk < 0
    if gnd.any():
        ex, ey, eh = ego_pose
        cc, ss = np.cos(eh), np.sin(eh)
        gx = ex + cc * pts[gnd, 0] - ss * pts[gnd, 1]
        gy = ey + ss * pts[gnd, 0] + cc * pts[gnd, 1]
        asphalt, walkway, marking = ground
        val = np.full(len(gx), INTENSITY["terrain"])
        val[shapely.contains_xy(asphalt, gx, gy)] = INTENSITY["asphalt"]
        val[shapely.contains_xy(walkway, gx, gy)] = INTENSITY["walkway"]
        val[shapely.contains_xy(marking, gx, gy)] = INTENSITY["marking"]
        intensity[gnd] = val
        pts[gnd, 2] = np.maximum(pts[gnd, 2], 0.0)
    for k in np.unique(mk[~gnd]):
        intensity[mk == k] = INTENSITY.get(materials[k], INTENSITY["static"])
    out = np.stack(
        [pts[:, 0], pts[:, 1], pts[:, 2], intensity, ring[keep].astype(float), np.zeros(len(pts))]
    )
    return out.astype(np.float32)
