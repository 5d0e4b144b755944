"""Scenes cut from NAVSIM logs exactly as navsim's ``SceneFilter``/``filter_scenes`` does.

A scene is a window of ``num_history_frames + num_future_frames`` consecutive 2 Hz frames; its
token is the token of the current frame (index ``num_history_frames - 1``). The :class:`Scene`
gives ego poses and status, agents, traffic lights, the route, the map and the sensors.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image, UnidentifiedImageError

from artemis.core import features
from artemis.core.config import CameraConfig
from artemis.core.geometry import (
    global_to_local_poses,
    local_to_global_points,
    rotation_matrix,
    wrap_angle,
    yaw_from_quaternion,
)
from artemis.world.navsim.logs import CAMERA_NAMES, list_logs, load_log
from artemis.world.navsim.maps import NuPlanMap, load_map
from artemis.world.navsim.pcd import read_pcd


class UnknownTokenError(KeyError):
    """A token that is not a scene of the split; prints as its plain message (not a repr)."""

    def __str__(self) -> str:
        return str(self.args[0]) if self.args else ""


class SensorError(ValueError):
    """A sensor file is missing, truncated or unreadable; the message names the file."""


@dataclass(frozen=True)
class SceneFilter:
    """navsim's SceneFilter; ``frame_interval=None`` means non-overlapping windows."""

    num_history_frames: int = 4
    num_future_frames: int = 10
    frame_interval: int | None = None
    has_route: bool = True
    log_names: Sequence[str] | None = None
    tokens: Sequence[str] | None = None
    max_scenes: int | None = None

    def __post_init__(self) -> None:
        if self.num_history_frames < 1:
            raise ValueError(f"num_history_frames must be >= 1, got {self.num_history_frames}")
        if self.num_future_frames < 0:
            raise ValueError(f"num_future_frames must be >= 0, got {self.num_future_frames}")
        if self.frame_interval is not None and self.frame_interval < 1:
            raise ValueError(f"frame_interval must be >= 1 or None, got {self.frame_interval}")

    @property
    def num_frames(self) -> int:
        return self.num_history_frames + self.num_future_frames

    @property
    def interval(self) -> int:
        return self.num_frames if self.frame_interval is None else self.frame_interval


def cut_scenes(frames: list[dict[str, Any]], scene_filter: SceneFilter) -> list[tuple[str, int]]:
    """(token, start index) of every window of ``frames`` that passes the filter."""
    tokens = None if scene_filter.tokens is None else set(scene_filter.tokens)
    current = scene_filter.num_history_frames - 1
    out = []
    for start in range(0, len(frames), scene_filter.interval):
        window = frames[start : start + scene_filter.num_frames]
        if len(window) < scene_filter.num_frames:
            continue
        if scene_filter.has_route and len(window[current]["roadblock_ids"]) == 0:
            continue
        token = window[current]["token"]
        if tokens is not None and token not in tokens:
            continue
        out.append((token, start))
    return out


@dataclass(frozen=True)
class Agents:
    """Annotated boxes of one frame.

    ``boxes`` [N, 7] are x, y, z, length, width, height, yaw in the frame named by the method
    that returned them; ``velocities`` [N, 3] are in the same frame (OpenScene stores them
    rotated into the ego frame).
    """

    boxes: np.ndarray
    names: list[str]
    velocities: np.ndarray
    track_tokens: list[str]

    def __len__(self) -> int:
        return len(self.names)


class Scene:
    """A window of frames around the current one; frame indices are window-relative."""

    def __init__(
        self,
        frames: list[dict[str, Any]],
        num_history_frames: int,
        sensor_root: Path,
        maps_root: Path,
    ) -> None:
        if not 1 <= num_history_frames <= len(frames):
            raise ValueError(f"num_history_frames {num_history_frames} outside 1..{len(frames)}")
        self.frames = frames
        self.current_index = num_history_frames - 1
        self.sensor_root = Path(sensor_root)
        self.maps_root = Path(maps_root)
        current = frames[self.current_index]
        self.token: str = current["token"]
        self.log_name: str = current["log_name"]
        self.map_location: str = current["map_location"]

    @property
    def num_history_frames(self) -> int:
        return self.current_index + 1

    @property
    def num_future_frames(self) -> int:
        return len(self.frames) - self.current_index - 1

    def _frame(self, i: int) -> dict[str, Any]:
        if not -len(self.frames) <= i < len(self.frames):
            raise IndexError(
                f"scene {self.token}: frame {i} outside the window of {len(self.frames)}"
            )
        return self.frames[i]

    # ---- ego -------------------------------------------------------------------------------

    def ego_pose(self, i: int) -> np.ndarray:
        """Global rear-axle pose ``(x, y, heading)`` of frame ``i``."""
        frame = self._frame(i)
        x, y = frame["ego2global_translation"][:2]
        return np.array([x, y, yaw_from_quaternion(frame["ego2global_rotation"])])

    def ego_poses(self) -> np.ndarray:
        """Global poses ``[T, 3]`` of every frame of the window."""
        return np.stack([self.ego_pose(i) for i in range(len(self.frames))])

    def ego_future_trajectory(self, num_poses: int = 8, step: int = 1) -> np.ndarray:
        """The next ``num_poses`` poses (every ``step`` frames), local to the current frame."""
        last = self.current_index + num_poses * step
        if num_poses < 1 or step < 1 or last >= len(self.frames):
            raise ValueError(
                f"scene {self.token}: {num_poses} future poses every {step} frame(s) need "
                f"{num_poses * step} future frames, the window has {self.num_future_frames}"
            )
        idx = range(self.current_index + step, last + 1, step)
        poses = np.stack([self.ego_pose(i) for i in idx])
        return global_to_local_poses(poses, self.ego_pose(self.current_index))

    def ego_history_poses(self) -> np.ndarray:
        """Poses ``[num_history, 3]`` of frames 0..current, local to the current frame."""
        poses = np.stack([self.ego_pose(i) for i in range(self.current_index + 1)])
        return global_to_local_poses(poses, self.ego_pose(self.current_index))

    def ego_status(self, i: int | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(velocity[2], acceleration[2], command[4])`` of frame ``i`` (default: current), ego-local."""
        frame = self._frame(self.current_index if i is None else i)
        dyn = frame["ego_dynamic_state"]
        return dyn[:2].copy(), dyn[2:4].copy(), frame["driving_command"].copy()

    # ---- agents, lights, route -------------------------------------------------------------

    def agents(self, i: int | None = None) -> Agents:
        """Boxes of frame ``i`` (default: current) in that frame's ego frame, as stored."""
        frame = self._frame(self.current_index if i is None else i)
        anns = frame.get("anns")
        if anns is None:
            return Agents(np.zeros((0, 7)), [], np.zeros((0, 3)), [])
        return Agents(
            anns["gt_boxes"].copy(),
            list(anns["gt_names"]),
            anns["gt_velocity_3d"].copy(),
            list(anns["track_tokens"]),
        )

    def agents_global(self, i: int | None = None) -> Agents:
        """Boxes of frame ``i`` with x, y, yaw and velocities in global coordinates."""
        i = self.current_index if i is None else i
        local = self.agents(i)
        pose = self.ego_pose(i)
        boxes = local.boxes.copy()
        boxes[:, :2] = local_to_global_points(local.boxes[:, :2], pose)
        boxes[:, 6] = wrap_angle(local.boxes[:, 6] + pose[2])
        velocities = local.velocities.copy()
        velocities[:, :2] = local.velocities[:, :2] @ rotation_matrix(pose[2]).T
        return Agents(boxes, local.names, velocities, local.track_tokens)

    def traffic_lights(self, i: int | None = None) -> list[tuple[str, bool]]:
        """``(lane_connector_id, is_red)`` of frame ``i``; ids as str, as PDM matches them."""
        frame = self._frame(self.current_index if i is None else i)
        return [(str(cid), bool(red)) for cid, red in frame["traffic_lights"]]

    @property
    def route_roadblock_ids(self) -> list[str]:
        """The current frame's route, duplicates removed in order (as PDM's route loading)."""
        return list(dict.fromkeys(self.frames[self.current_index]["roadblock_ids"]))

    @property
    def map_api(self) -> NuPlanMap:
        return load_map(self.maps_root, self.map_location)

    # ---- sensors ---------------------------------------------------------------------------

    def camera_path(self, i: int, name: str) -> Path:
        key = name.upper()
        if key not in CAMERA_NAMES:
            raise ValueError(f"unknown camera {name!r}; cameras are {list(CAMERA_NAMES)}")
        cams = self._frame(i)["cams"]
        if key not in cams or not cams[key].get("data_path"):
            raise SensorError(f"scene {self.token}: frame {i} has no {key} data_path")
        return self.sensor_root / cams[key]["data_path"]

    def camera_image(self, i: int, name: str) -> np.ndarray:
        """RGB uint8 ``[H, W, 3]`` of camera ``name`` ("CAM_F0" or "cam_f0") at frame ``i``."""
        return read_image(self.camera_path(i, name))

    def camera_images(
        self, i: int, names: Sequence[str], camera: CameraConfig
    ) -> dict[str, np.ndarray]:
        """The cameras ``names`` at frame ``i`` as the features of ``camera`` decode them: at
        one common JPEG reduction (:func:`artemis.core.features.camera_arrays`, as the
        service decodes a request)."""
        paths = {name: self.camera_path(i, name) for name in names}
        opened: dict[str, Image.Image] = {}
        try:
            for name, path in paths.items():
                opened[name] = _open_image(path)
            try:
                return features.camera_arrays(opened, camera)
            except (OSError, SyntaxError) as exc:
                raise SensorError(f"{paths}: truncated or unreadable image ({exc})") from exc
        finally:
            for image in opened.values():
                image.close()

    def lidar_path(self, i: int) -> Path:
        return self.sensor_root / self._frame(i)["lidar_path"]

    def lidar_points(self, i: int | None = None) -> np.ndarray:
        """Merged point cloud ``[6, N]`` of frame ``i`` (default: current), ego frame."""
        return read_pcd(self.lidar_path(self.current_index if i is None else i))


def _open_image(path: Path) -> Image.Image:
    try:
        return Image.open(path)
    except FileNotFoundError:
        raise SensorError(f"{path}: image not found") from None
    except (OSError, UnidentifiedImageError, SyntaxError) as exc:
        raise SensorError(f"{path}: truncated or unreadable image ({exc})") from exc


def read_image(path: Path) -> np.ndarray:
    """Decode an image file to RGB uint8 ``[H, W, 3]``; truncated or missing files name the path."""
    try:
        with Image.open(path) as img:
            img.load()
            return np.asarray(img.convert("RGB"))
    except FileNotFoundError:
        raise SensorError(f"{path}: image not found") from None
    except (OSError, UnidentifiedImageError, SyntaxError) as exc:
        raise SensorError(f"{path}: truncated or unreadable image ({exc})") from exc


class SceneLoader:
    """All scenes of a split that pass a :class:`SceneFilter`, by token.

    Logs are read in sorted name order (navsim iterates the folder unsorted). ``maps_root``
    defaults to ``<data_root>/maps`` and the sensors live under ``<data_root>/sensor_blobs/<split>``.
    """

    def __init__(
        self,
        data_root: str | Path,
        split: str,
        scene_filter: SceneFilter | None = None,
        maps_root: str | Path | None = None,
    ) -> None:
        self.data_root = Path(data_root)
        self.split = split
        self.scene_filter = scene_filter or SceneFilter()
        self.maps_root = Path(maps_root) if maps_root is not None else self.data_root / "maps"
        self.sensor_root = self.data_root / "sensor_blobs" / split
        self._frames: dict[str, list[dict[str, Any]]] = {}
        self._index: dict[str, tuple[str, int]] = {}
        wanted = None if self.scene_filter.log_names is None else set(self.scene_filter.log_names)
        limit = self.scene_filter.max_scenes
        for path in list_logs(self.data_root, split):
            if wanted is not None and path.stem not in wanted:
                continue
            frames = load_log(path)
            self._frames[path.stem] = frames
            for token, start in cut_scenes(frames, self.scene_filter):
                self._index[token] = (path.stem, start)
                if limit is not None and len(self._index) >= limit:
                    break
            if limit is not None and len(self._index) >= limit:
                break

    @property
    def tokens(self) -> list[str]:
        return list(self._index)

    @property
    def log_names(self) -> list[str]:
        return list(self._frames)

    def __len__(self) -> int:
        return len(self._index)

    def get_scene(self, token: str) -> Scene:
        if token not in self._index:
            raise UnknownTokenError(
                f"token {token} is not a scene of split {self.split!r} under {self.data_root} "
                f"(list them with: artemis world tokens --data {self.data_root} "
                f"--split {self.split})"
            )
        log, start = self._index[token]
        window = self._frames[log][start : start + self.scene_filter.num_frames]
        return Scene(window, self.scene_filter.num_history_frames, self.sensor_root, self.maps_root)

    def scenes_in_log(self, log: str) -> list[Scene]:
        """The log's scenes in time order."""
        return [self.get_scene(t) for t, (name, _) in self._index.items() if name == log]
