"""End-to-end service fixtures: the cached demo bundle and a scene on disk (tests/service_bundle.py)."""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from service_bundle import bundle_files, scene_dir

__all__ = ["bundle_files", "scene_dir"]
