"""OpenScene's driving-command rule and the configured share of disagreeing commands.

Rule ([OS] helpers/driving_command.py): the target point 20 m ahead on
the route centreline, in the current ego frame, gives *left* if its lateral offset is ≥ 2 m,
*right* if ≤ −2 m, else *straight*; *unknown* without a route. The route centreline here is the
path the expert drives (lane changes included, so a lane change reads as left/right like a
turn), which is the driven route the disagreement is measured against.
"""

from __future__ import annotations

import numpy as np

from artemis.world.synthetic import polylines as geo
from artemis.world.synthetic.config import CommandConfig

LEFT, STRAIGHT, RIGHT, UNKNOWN = 0, 1, 2, 3


def route_command(
    route: np.ndarray | None, pose: tuple[float, float, float], config: CommandConfig
) -> int:
    """Command index for an ego pose (x, y, heading) and a route centreline [N, 2] (global)."""
    if route is None or len(route) < 2:
        return UNKNOWN
    s_tab = geo.arc_length(route)
    s, _ = geo.project(route, s_tab, np.array([[pose[0], pose[1]]]))
    target = geo.interpolate(route, s_tab, s[0] + config.lookahead_m)[None]
    lateral = float(geo.to_local(target, pose)[0, 1])
    if lateral >= config.lateral_threshold_m:
        return LEFT
    if lateral <= -config.lateral_threshold_m:
        return RIGHT
    return STRAIGHT


def one_hot(command: int) -> np.ndarray:
    out = np.zeros(4, dtype=np.int64)
    out[command] = 1
    return out


def disagreeing_frames(
    n_frames: int, config: CommandConfig, rng: np.random.Generator
) -> np.ndarray:
    """Boolean mask [n] of one contiguous run of ``floor(share·n + u)`` frames (u ~ U[0,1))."""
    if not 0.0 <= config.disagreement_share <= 1.0:
        raise ValueError(
            f"command disagreement_share must be in [0, 1], got {config.disagreement_share}"
        )
    k = min(int(np.floor(config.disagreement_share * n_frames + rng.random())), n_frames)
    mask = np.zeros(n_frames, dtype=bool)
    if k:
        start = int(rng.integers(0, n_frames - k + 1))
        mask[start : start + k] = True
    return mask


def noisy_commands(
    true: list[int], config: CommandConfig, rng: np.random.Generator
) -> tuple[list[int], np.ndarray]:
    """Commands with the disagreeing run replaced by another of left/straight/right."""
    mask = disagreeing_frames(len(true), config, rng)
    wrong = int(rng.integers(0, 2))
    out = []
    for c, bad in zip(true, mask):
        if bad:
            others = [o for o in (LEFT, STRAIGHT, RIGHT) if o != c]
            c = others[wrong]
        out.append(c)
    return out, mask
