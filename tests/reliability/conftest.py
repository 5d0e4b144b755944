"""Reliability suite fixtures: the cached test bundle, a scene, and real server processes."""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "e2e"))

from service_bundle import bundle_files, scene_dir

__all__ = ["bundle_files", "scene_dir"]
