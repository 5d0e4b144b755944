"""The lane-frame strip under a rollout's bird's-eye view: the ego's signed offset from its
lane centre over time (left +), the planned 4-second pose's offset at every planner call, and
a cursor at the moment shown (:mod:`artemis.sim.lane_frame` records both in every rollout)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from artemis.sim.history import RolloutHistory

STRIP_PX = 78  # the strip's height in pixels
MAX_REACH_M = 5.0  # the strip shows ±this at most: a lane and a half each side
EGO_COLOUR, PLAN_COLOUR = "#1f4e9e", "#d62728"


def has_lane_frame(history: RolloutHistory) -> bool:
    return "lane_frame" in history.meta


def draw_lane_strip(ax, history: RolloutHistory, cursors: Sequence[float] = ()) -> list:
    """Draw the strip into ``ax``; the cursor lines (one per time in ``cursors``, seconds from
    the start) are returned so an animation can move the first one."""
    lanes = history.meta["lane_frame"]
    t = np.asarray(history.times) - float(history.times[0])
    ax.axhline(0.0, color="0.6", linewidth=0.6)
    ax.plot(t, lanes["tick_offset_m"], color=EGO_COLOUR, linewidth=1.1, label="ego")
    if lanes["call_t"]:
        calls = np.asarray(lanes["call_t"]) - float(history.times[0])
        ax.plot(calls, lanes["plan_offset_m"], "o", color=PLAN_COLOUR, markersize=1.8,
                label="plan at 4 s")  # fmt: skip
    values = np.concatenate([lanes["tick_offset_m"], lanes["plan_offset_m"] or [0.0]])
    reach = float(np.clip(np.nanmax(np.abs(values)) * 1.1, 1.0, MAX_REACH_M))
    ax.set_ylim(-reach, reach)
    ax.set_xlim(0.0, max(float(t[-1]), 1e-3))
    ax.tick_params(labelsize=5.5, length=2, pad=1)
    ax.set_ylabel("lane offset m", fontsize=5.5, labelpad=1)
    ax.legend(loc="upper left", fontsize=5, frameon=False, ncol=2, handlelength=1.0)
    return [ax.axvline(c, color="0.2", linewidth=0.7) for c in cursors]
