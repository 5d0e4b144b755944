"""OpenScene/NAVSIM log pickles: ``navsim_logs/<split>/<log>.pkl``, a list of 2 Hz frame dicts.

``load_log`` validates the keys and shapes navsim reads (its ``SceneLoader``) and converts
the numeric entries to numpy arrays, so later code can trust them. A missing, truncated or
malformed file raises :class:`LogError` naming the file and, where it applies, the frame and key.
"""

from __future__ import annotations

import itertools
import pickle
from pathlib import Path
from typing import Any

import numpy as np

# (key, shape or None for "any length", kind) of the entries navsim reads.
_ARRAY_KEYS: dict[str, tuple[int, ...]] = {
    "ego2global_translation": (3,),
    "ego2global_rotation": (4,),
    "ego_dynamic_state": (4,),
    "driving_command": (4,),
}
_STR_KEYS = ("token", "log_name", "map_location", "lidar_path")
_ANN_KEYS = ("gt_boxes", "gt_names", "gt_velocity_3d", "track_tokens")
CAMERA_NAMES: tuple[str, ...] = (
    "CAM_F0",
    "CAM_L0",
    "CAM_L1",
    "CAM_L2",
    "CAM_R0",
    "CAM_R1",
    "CAM_R2",
    "CAM_B0",
)


class LogError(ValueError):
    """A log pickle is missing, truncated or malformed; the message names the file."""


def logs_dir(data_root: str | Path, split: str) -> Path:
    """``<data_root>/navsim_logs/<split>``; raises if it does not exist."""
    path = Path(data_root) / "navsim_logs" / split
    if not path.is_dir():
        raise LogError(f"{path}: log folder of split {split!r} not found")
    return path


def list_logs(data_root: str | Path, split: str) -> list[Path]:
    """The ``.pkl`` files of a split, sorted by name (navsim iterates the folder unsorted)."""
    return sorted(logs_dir(data_root, split).glob("*.pkl"))


def _validate_frame(frame: Any, index: int, path: Path) -> dict[str, Any]:
    where = f"{path}: frame {index}"
    if not isinstance(frame, dict):
        raise LogError(f"{where} is a {type(frame).__name__}, expected a dict")
    required = (*_STR_KEYS, "timestamp", "roadblock_ids", "traffic_lights", "cams", *_ARRAY_KEYS)
    missing = [k for k in required if k not in frame]
    if missing:
        raise LogError(f"{where} lacks key(s) {missing}")
    out = dict(frame)
    for key in _STR_KEYS:
        if not isinstance(frame[key], str):
            raise LogError(f"{where}: {key!r} must be a str, got {type(frame[key]).__name__}")
    if not isinstance(frame["timestamp"], (int, np.integer)):
        raise LogError(f"{where}: 'timestamp' must be an int (µs)")
    out["timestamp"] = int(frame["timestamp"])
    for key, shape in _ARRAY_KEYS.items():
        try:
            arr = np.asarray(frame[key], dtype=np.float64)
        except (TypeError, ValueError):
            raise LogError(f"{where}: {key!r} is not numeric") from None
        if arr.shape != shape:
            raise LogError(f"{where}: {key!r} has shape {arr.shape}, expected {shape}")
        out[key] = arr
    out["driving_command"] = out["driving_command"].astype(np.int64)
    if not isinstance(frame["roadblock_ids"], (list, tuple)):
        raise LogError(f"{where}: 'roadblock_ids' must be a list of str")
    out["roadblock_ids"] = [str(r) for r in frame["roadblock_ids"]]
    if not isinstance(frame["traffic_lights"], (list, tuple)):
        raise LogError(f"{where}: 'traffic_lights' must be a list of (lane_connector_id, is_red)")
    if not isinstance(frame["cams"], dict):
        raise LogError(f"{where}: 'cams' must be a dict of camera name → info")
    if "anns" in frame:
        out["anns"] = _validate_anns(frame["anns"], where)
    return out


def _validate_anns(anns: Any, where: str) -> dict[str, Any]:
    if not isinstance(anns, dict):
        raise LogError(f"{where}: 'anns' must be a dict")
    missing = [k for k in _ANN_KEYS if k not in anns]
    if missing:
        raise LogError(f"{where}: 'anns' lacks key(s) {missing}")
    out = dict(anns)
    boxes = _float_rows(anns["gt_boxes"], 7)
    if boxes.ndim != 2 or boxes.shape[1] != 7:
        raise LogError(f"{where}: 'anns.gt_boxes' has shape {boxes.shape}, expected (N, 7)")
    n = boxes.shape[0]
    velocity = _float_rows(anns["gt_velocity_3d"], 3)
    if velocity.shape != (n, 3):
        raise LogError(
            f"{where}: 'anns.gt_velocity_3d' has shape {velocity.shape}, expected ({n}, 3)"
        )
    for key in ("gt_names", "track_tokens"):
        if len(anns[key]) != n:
            raise LogError(f"{where}: 'anns.{key}' has {len(anns[key])} entries, gt_boxes has {n}")
    out["gt_boxes"] = boxes
    out["gt_velocity_3d"] = velocity
    out["gt_names"] = [str(v) for v in anns["gt_names"]]
    out["track_tokens"] = [str(v) for v in anns["track_tokens"]]
    return out


def _float_rows(value: Any, width: int) -> np.ndarray:
    """A float64 array; an empty one becomes ``[0, width]``."""
    arr = np.asarray(value, dtype=np.float64)
    return arr.reshape(0, width) if arr.size == 0 else arr


def load_log(path: str | Path) -> list[dict[str, Any]]:
    """Load and validate one log pickle; frames are returned in time order."""
    path = Path(path)
    try:
        with path.open("rb") as fh:
            data = pickle.load(fh)
    except FileNotFoundError:
        raise LogError(f"{path}: log pickle not found") from None
    except (EOFError, pickle.UnpicklingError, ValueError, TypeError) as exc:
        raise LogError(
            f"{path}: truncated or corrupt log pickle ({type(exc).__name__}: {exc})"
        ) from exc
    except OSError as exc:
        raise LogError(f"{path}: cannot read log pickle ({exc})") from exc
    if not isinstance(data, list):
        raise LogError(
            f"{path}: a log pickle holds a list of frame dicts, got {type(data).__name__}"
        )
    frames = [_validate_frame(frame, i, path) for i, frame in enumerate(data)]
    stamps = [f["timestamp"] for f in frames]
    if any(b <= a for a, b in itertools.pairwise(stamps)):
        raise LogError(f"{path}: frame timestamps are not strictly increasing")
    return frames
