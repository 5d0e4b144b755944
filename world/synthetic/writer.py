"""Turn a simulated log into OpenScene frame dicts, camera JPEGs and LiDAR PCDs on disk.

Keys, types and shapes mirror tests/fixtures/navsim-micro (the OpenScene log pickles NAVSIM reads), plus
the 4×4 ``ego2global``/``lidar2ego``/``lidar2global``. Every camera of the rig is listed with
its calibration; those of ``SensorConfig.rendered_cameras`` (all 8 by default) get an image
file, the others ``data_path`` None, so a log never claims a file that was not written.
Tokens and names are hashes of the split, seed and indices, so they are reproducible and
distinct across splits.
"""

from __future__ import annotations

import hashlib
import pickle
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from pyquaternion import Quaternion

from artemis.world.navsim.logs import CAMERA_NAMES
from artemis.world.navsim.pcd import write_pcd
from artemis.world.synthetic import polylines as geo
from artemis.world.synthetic.commands import noisy_commands, one_hot, route_command
from artemis.world.synthetic.config import WorldConfig
from artemis.world.synthetic.lidar import cast
from artemis.world.synthetic.render import (
    WorldPainter,
    camera_rig,
    encode_jpeg,
    object_faces,
    random_look,
    render_camera,
)
from artemis.world.synthetic.simulate import SimResult

BASE_TIME_US = 1_609_459_200_000_000  # 2021-01-01T00:00:00Z


def token(*parts: object) -> str:
    """16-hex token from the given parts (stable across runs and machines)."""
    return hashlib.sha256("/".join(str(p) for p in parts).encode()).hexdigest()[:16]


def _quat(yaw: float) -> np.ndarray:
    return np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])


def _se3(rotation: np.ndarray, translation: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = rotation
    out[:3, 3] = translation
    return out


@dataclass(frozen=True)
class LogIdentity:
    split: str
    seed: int
    index: int
    location: str

    @property
    def log_name(self) -> str:
        h = int(token("log", self.split, self.seed, self.index), 16)
        day = 1 + h % 28
        month = 1 + (h >> 8) % 12
        hour, minute, sec = (h >> 16) % 24, (h >> 24) % 60, (h >> 32) % 60
        return f"2021.{month:02d}.{day:02d}.{hour:02d}.{minute:02d}.{sec:02d}_veh-{(h >> 40) % 60:02d}_{self.index:05d}_{h % 100000:05d}"


@dataclass(frozen=True)
class LogContext:
    """What every frame of one log shares: its names, tokens, route and LiDAR mount."""

    ident: LogIdentity
    log_name: str
    log_token: str
    scene_token: str
    tokens: list[str]
    route: list[str]
    lidar_t: np.ndarray

    @classmethod
    def of(cls, sim: SimResult, ident: LogIdentity, config: WorldConfig) -> LogContext:
        split, seed, index = ident.split, ident.seed, ident.index
        return cls(
            ident=ident,
            log_name=ident.log_name,
            log_token=token("logtoken", split, seed, index),
            scene_token=token("scene", split, seed, index),
            tokens=[token("frame", split, seed, index, k) for k in range(len(sim.keyframes))],
            route=[str(g) for g in dict.fromkeys(sim.plan.route)],
            lidar_t=np.asarray(config.sensors.lidar_translation, float),
        )


class SensorWriter:
    """Renders one log's camera JPEGs and casts its LiDAR PCDs under ``blob_root``; with
    ``sensors=False`` it writes no file but lists the same paths and calibration."""

    def __init__(
        self,
        sim: SimResult,
        config: WorldConfig,
        blob_root: Path,
        sensors: bool,
        rng: np.random.Generator,
    ) -> None:
        self.sim, self.sc, self.blob_root, self.sensors = sim, config.sensors, blob_root, sensors
        self.rig = camera_rig(self.sc)
        self.look = random_look(rng)
        self.painter = WorldPainter(sim.net, self.sc, self.look)
        self.ground = (self.painter.road_union, self.painter.walk_union, self.painter.mark_union)
        self.scenery_faces = []
        for o in sim.scenery:
            self.scenery_faces += object_faces(
                "building",
                np.array([o.x, o.y, o.height / 2, o.length, o.width, o.height, o.yaw]),
                o.color,
            )

    def make_dirs(self, log_name: str) -> None:
        for name in (*self.sc.rendered_cameras, "MergedPointCloud") if self.sensors else ():
            (self.blob_root / log_name / name).mkdir(parents=True, exist_ok=True)

    def cameras(self, kf: Any, log: LogContext, tok: str) -> dict[str, Any]:
        """Every camera's log entry; the rendered ones' images are written."""
        sc = self.sc
        if self.sensors:
            ex, ey = kf.ego_pose[:2]
            faces = list(self.scenery_faces)
            for a in kf.agents:
                if np.hypot(a.box[0] - ex, a.box[1] - ey) < sc.render_range_m:
                    faces += object_faces(a.name, np.array(a.box), a.color)
            ground_polys = self.painter.ground(np.array([ex, ey]))
        cams: dict[str, Any] = {}
        for cam_name in CAMERA_NAMES:
            cam = self.rig[cam_name]
            rel = f"{log.log_name}/{cam_name}/{tok}.jpg"
            rendered = cam_name in sc.rendered_cameras
            if self.sensors and rendered:
                img = render_camera(cam, ground_polys, faces, kf.ego_pose, sc, self.look)
                (self.blob_root / rel).write_bytes(encode_jpeg(img, sc.jpeg_quality))
            cams[cam_name] = {
                # sensors=False (logs for scoring only) keeps the paths files would have.
                "data_path": rel if rendered else None,
                "sensor2lidar_rotation": cam.rotation.copy(),
                "sensor2lidar_translation": cam.translation - log.lidar_t,
                "cam_intrinsic": cam.intrinsic.copy(),
                "distortion": np.zeros(5),
            }
        return cams

    def lidar(self, kf: Any, rel: str, rng: np.random.Generator) -> None:
        if self.sensors:
            local_boxes, materials = _local_boxes(kf, self.sim, kf.ego_pose)
            points = cast(local_boxes, materials, kf.ego_pose, self.ground, self.sc, rng)
            write_pcd(self.blob_root / rel, points)


def write_log(
    sim: SimResult,
    ident: LogIdentity,
    data_root: Path,
    config: WorldConfig,
    rng: np.random.Generator,
    sensors: bool = True,
) -> dict[str, Any]:
    """Write the log pickle and the sensor blobs; return a summary (tokens, command mask).

    ``sensors=False`` writes the pickle only (same content, sensor paths included, no files):
    enough for scoring and for quick checks of the driving, about 10x faster.
    """
    log = LogContext.of(sim, ident, config)
    log_dir = data_root / "navsim_logs" / ident.split
    log_dir.mkdir(parents=True, exist_ok=True)
    writer = SensorWriter(sim, config, data_root / "sensor_blobs" / ident.split, sensors, rng)
    writer.make_dirs(log.log_name)
    true_cmd = [route_command(sim.plan.path, kf.ego_pose, config.command) for kf in sim.keyframes]
    commands, mask = noisy_commands(true_cmd, config.command, rng)
    frames = []
    for k, kf in enumerate(sim.keyframes):
        tok = log.tokens[k]
        cams = writer.cameras(kf, log, tok)
        lidar_rel = f"{log.log_name}/MergedPointCloud/{tok}.pcd"
        writer.lidar(kf, lidar_rel, rng)
        frames.append(frame_record(log, k, kf, commands[k], cams, lidar_rel))
    with open(log_dir / f"{log.log_name}.pkl", "wb") as fh:
        pickle.dump(frames, fh, protocol=4)
    return {
        "log_name": log.log_name,
        "tokens": log.tokens,
        "true_commands": true_cmd,
        "commands": commands,
        "disagree": mask.tolist(),
    }


def frame_record(
    log: LogContext, k: int, kf: Any, command: int, cams: dict[str, Any], lidar_rel: str
) -> dict[str, Any]:
    """One OpenScene frame dict, keys in the order of the reference pickles."""
    ex, ey, eh = kf.ego_pose
    ego_R = Quaternion(_quat(eh)).rotation_matrix
    ego_t = np.array([ex, ey, 0.0])
    lidar_t, tokens, ident = log.lidar_t, log.tokens, log.ident
    anns = _anns(kf, (ex, ey, eh), ident)
    v, a = kf.speed, kf.accel
    return {
        "token": tokens[k],
        "frame_idx": k,
        "timestamp": int(
            BASE_TIME_US + int(token("t", log.log_name), 16) % 10**12 + round(kf.t * 1e6)
        ),
        "log_name": log.log_name,
        "log_token": log.log_token,
        "scene_name": f"log-{ident.index:04d}-scene-0000",
        "scene_token": log.scene_token,
        "map_location": ident.location,
        "vehicle_name": log.log_name.split("_")[1],
        "roadblock_ids": list(log.route),
        "traffic_lights": [(int(c), bool(r)) for c, r in kf.lights],
        "driving_command": one_hot(command),
        "ego2global_translation": ego_t,
        "ego2global_rotation": _quat(eh),
        "ego_dynamic_state": [float(v), 0.0, float(a), float(kf.lateral_accel)],
        "lidar2ego_translation": lidar_t.copy(),
        "lidar2ego_rotation": np.array([1.0, 0.0, 0.0, 0.0]),
        "lidar_path": lidar_rel,
        "cams": cams,
        "sample_prev": tokens[k - 1] if k > 0 else None,
        "sample_next": tokens[k + 1] if k + 1 < len(tokens) else None,
        "can_bus": np.array(
            [
                ex,
                ey,
                0.0,
                *_quat(eh),
                a,
                kf.lateral_accel,
                0.0,
                v,
                0.0,
                0.0,
                0.0,
                0.0,
                kf.yaw_rate,
                0.0,
                0.0,
            ]
        ),
        "anns": anns,
        "ego2global": _se3(ego_R, ego_t),
        "lidar2ego": _se3(np.eye(3), lidar_t),
        "lidar2global": _se3(ego_R, ego_t) @ _se3(np.eye(3), lidar_t),
    }


def _local_boxes(
    kf: Any, sim: SimResult, pose: tuple[float, float, float]
) -> tuple[np.ndarray, list[str]]:
    rows, mats = [], []
    items = [(a.name, a.box) for a in kf.agents]
    items += [
        ("building", (o.x, o.y, o.height / 2, o.length, o.width, o.height, o.yaw))
        for o in sim.scenery
    ]
    for name, (x, y, z, length, w, h, yaw) in items:
        xy = geo.to_local(np.array([[x, y]]), pose)[0]
        if np.hypot(*xy) < 90.0:
            rows.append([xy[0], xy[1], z, length, w, h, yaw - pose[2]])
            mats.append(name if name in ("vehicle", "pedestrian", "building") else "static")
    return np.array(rows).reshape(-1, 7), mats


def _anns(kf: Any, pose: tuple[float, float, float], ident: LogIdentity) -> dict[str, Any]:
    boxes, names, vel, inst, track = [], [], [], [], []
    c, s = np.cos(pose[2]), np.sin(pose[2])
    for a in kf.agents:
        x, y, z, length, w, h, yaw = a.box
        xy = geo.to_local(np.array([[x, y]]), pose)[0]
        boxes.append([xy[0], xy[1], z, length, w, h, yaw - pose[2]])
        names.append(a.name)
        vx, vy = a.velocity
        vel.append([c * vx + s * vy, -s * vx + c * vy, 0.0])
        track.append(token("track", ident.split, ident.seed, ident.index, a.key))
        inst.append(token("instance", ident.split, ident.seed, ident.index, a.key))
    return {
        "gt_boxes": np.array(boxes, dtype=np.float64).reshape(-1, 7),
        "gt_names": names,
        "gt_velocity_3d": np.array(vel, dtype=np.float64).reshape(-1, 3),
        "instance_tokens": inst,
        "track_tokens": track,
    }
