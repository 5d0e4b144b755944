"""The tokens of a split, as ``artemis world tokens`` lists them: log, frame, command, layout."""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from artemis.core.config import DRIVING_COMMANDS
from artemis.world.navsim.logs import list_logs, load_log
from artemis.world.navsim.scene import SceneFilter, cut_scenes
from artemis.world.synthetic.generate import log_layouts

NO_LAYOUT = "-"  # data not written by the synthetic world (e.g. real NAVSIM) has no layout


@dataclass(frozen=True)
class TokenRow:
    """One token: its log, its frame index in the log, the driving command, the road layout."""

    token: str
    log: str
    frame: int
    command: str
    layout: str
    speed_mps: float


def list_tokens(
    data_root: str | Path, split: str, scene_filter: SceneFilter | None
) -> list[TokenRow]:
    """The split's scene tokens under ``scene_filter`` (every frame when it is ``None``), in
    log-name order then time order."""
    layouts = log_layouts(Path(data_root), split)
    rows = []
    for path in list_logs(data_root, split):
        frames = load_log(path)
        if scene_filter is None:
            picks = [(frame["token"], i) for i, frame in enumerate(frames)]
        else:
            current = scene_filter.num_history_frames - 1
            picks = [(token, start + current) for token, start in cut_scenes(frames, scene_filter)]
        for token, index in picks:
            frame = frames[index]
            rows.append(
                TokenRow(
                    token=token,
                    log=path.stem,
                    frame=index,
                    command=DRIVING_COMMANDS[int(np.argmax(frame["driving_command"]))],
                    layout=layouts.get(path.stem, NO_LAYOUT),
                    speed_mps=round(float(np.hypot(*frame["ego_dynamic_state"][:2])), 2),
                )
            )
    return rows


def format_table(rows: list[TokenRow]) -> str:
    """An aligned text table with a header line."""
    header = ("token", "log", "frame", "command", "layout", "speed_mps")
    cells = [header] + [
        (r.token, r.log, str(r.frame), r.command, r.layout, f"{r.speed_mps:.1f}") for r in rows
    ]
    widths = [max(len(row[i]) for row in cells) for i in range(len(header))]
    return "\n".join(
        "  ".join(cell.ljust(width) for cell, width in zip(row, widths, strict=True)).rstrip()
        for row in cells
    )


def format_json(rows: list[TokenRow]) -> str:
    return json.dumps([asdict(r) for r in rows], indent=1)
