"""Bird's-eye pictures of one closed-loop rollout: an animated GIF and a filmstrip PNG.

Everything is drawn in the map frame (north up), in a window of ``view_m`` metres that follows
the ego (centred ``VIEW_AHEAD_M`` ahead of it, where its plan goes), in the look of
``artemis_client.plot``: nuPlan's drivable area and the lanes' centerlines in greys, walkways
and crosswalks sand. On top:

* the route (its roadblocks' lanes and connectors, lavender) and the lane connectors with a
  signal, red or green at that tick (thin along the connector, thick over its first metres);
* the agents by category, the ego's path so far, the expert's box at the same tick (dashed;
  left out when the ego *is* the expert) and the ego's box;
* the plan in force (solid red: the latest planner call whose ``t_effective`` is past, drawn
  from the ego's pose at its ``t_request``) and, under latency, the newer plan asked for but
  not yet in force (dashed). Until the first call takes effect the loop tracks the log's own
  future, which the history does not record, so no solid plan is drawn then;
* each infraction, marked where it happened from its tick on, its name in a banner for
  ``BANNER_S``: at-fault collisions, leaving the drivable area, red-light runs and driving
  against traffic, at the ticks the score counts them (:mod:`artemis.sim.infractions`). The
  ego's outline turns orange while it is off the drivable area or against traffic.

The title holds the planner, the scenario, the traffic and the rollout's final score (nuPlan's
score needs the whole rollout, so no running score is shown); each frame shows t and the
running tally of infractions.

Animations are GIF only (Pillow): matplotlib's MP4 writer needs an ffmpeg binary, which the
project does not depend on.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import shapely
import shapely.ops

from artemis.sim.history import PlanRecord, RolloutHistory
from artemis.sim.infractions import KINDS, Infractions, find_infractions
from artemis.sim.lane_chart import STRIP_PX, draw_lane_strip, has_lane_frame
from artemis.sim.metrics import rollout_map, score_rollout
from artemis.sim.metrics_config import CLSConfig
from artemis.sim.metrics_map import DRIVABLE_AREA_LAYERS
from artemis.sim.runner import ROLLOUTS, RUN_JSON
from artemis.world.navsim.maps import NuPlanMap
from artemis.world.scoring.states import (
    CENTER,
    FRONT_LEFT,
    FRONT_RIGHT,
    HEADING,
    X,
    Y,
    ego_coords,
    to_global,
)

VIEW_M = 60.0  # width of the window that follows the ego [m]
VIEW_AHEAD_M = 10.0  # the window's centre ahead of the ego's centre [m]
FRAME_PX = 640  # animation frames are FRAME_PX x FRAME_PX
EVERY = 2  # animation: every EVERY-th tick (and the last)
PANELS = 5
PANEL_PX = 320  # filmstrip panels are PANEL_PX x PANEL_PX
MIN_PANELS, MAX_PANELS = 4, 8
# A filmstrip's bands [px]: the title and the panels' times; statuses and the legend; gaps.
FILM_TOP_PX, FILM_BOTTOM_PX, FILM_PAD_PX = 42, 44, 6
DPI = 100
HEADER_PX, FOOTER_PX = 36, 56  # an animation frame's title and legend strips
GIF_COLOURS = 96
SIGNAL_STUB_M = 4.0  # a signal's state is drawn thick over its connector's first metres
BANNER_S = 1.5  # an infraction's name stays on screen this long [s]

ROAD, WALKWAY, CROSSWALK, CENTERLINE = "#dedede", "#efe2c2", "#e3d2a6", "#b9b9b9"
ROUTE = "#d7cdee"
RED_LIGHT, GREEN_LIGHT = "#e31a1c", "#33a02c"
PLAN = "#d62728"
EGO_EDGE, EGO_ALERT = "black", "#ff7f0e"
EXPERT = "#525252"
TRAIL = "#737373"
#: (fill, edge) by nuPlan category; the static ones share one look.
AGENT_STYLE = {
    "vehicle": ("#9ecae1", "#2171b5"),
    "pedestrian": ("#f4a6c8", "#c51b7d"),
    "bicycle": ("#c7e9c0", "#238b45"),
    "static": ("#b08968", "#7f5539"),
}
AGENT_TYPES = ("vehicle", "pedestrian", "bicycle")  # drawn and named each; the rest: object
#: (marker, colour, legend label) by infraction kind.
INFRACTION_STYLE = {
    "collision": ("X", "#b2182b", "at-fault collision"),
    "off_drivable": ("^", "#ff7f0e", "off drivable area"),
    "red_light": ("H", "#e31a1c", "red-light run"),
    "against_traffic": ("v", "#6a3d9a", "against traffic"),
}


class PictureError(ValueError):
    """A picture cannot be made from what was given; the message says why."""


def _style(category: str) -> tuple[str, str]:
    return AGENT_STYLE.get(category, AGENT_STYLE["static"])


def _box_corners(boxes: np.ndarray) -> np.ndarray:
    """[N, 7] boxes (x, y, z, length, width, height, heading) -> [N, 4, 2] corners."""
    c, s = np.cos(boxes[:, 6]), np.sin(boxes[:, 6])
    half = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]], dtype=np.float64) * 0.5
    lon = half[None, :, 0] * boxes[:, 3:4]
    lat = half[None, :, 1] * boxes[:, 4:5]
    x = boxes[:, 0:1] + lon * c[:, None] - lat * s[:, None]
    y = boxes[:, 1:2] + lon * s[:, None] + lat * c[:, None]
    return np.stack([x, y], axis=-1)


def _polygon_paths(geometry: Any) -> list:
    """A (multi)polygon as matplotlib paths, holes included."""
    from matplotlib.path import Path as MplPath

    polygons = getattr(geometry, "geoms", [geometry])
    out = []
    for polygon in polygons:
        if polygon.is_empty or polygon.geom_type != "Polygon":
            continue
        rings = [polygon.exterior, *polygon.interiors]
        out.append(
            MplPath.make_compound_path(*(MplPath(np.asarray(r.coords)[:, :2]) for r in rings))
        )
    return out


def _signal_lines(baseline: shapely.LineString) -> tuple[np.ndarray, np.ndarray]:
    """A connector's baseline and its first ``SIGNAL_STUB_M`` (where its stop line is)."""
    stub = shapely.ops.substring(baseline, 0.0, min(SIGNAL_STUB_M, baseline.length))
    return np.asarray(baseline.coords)[:, :2], np.asarray(stub.coords)[:, :2]


@dataclass
class MapLayers:
    """The map around a rollout, ready to draw: polygons (as paths) and lines by role."""

    road: list
    walkways: list
    crosswalks: list
    route: list
    centerlines: list[np.ndarray]
    connectors: dict[str, tuple[np.ndarray, np.ndarray]]  # id: (baseline, its first metres)

    @classmethod
    def around(
        cls, nuplan_map: NuPlanMap, points: np.ndarray, route_ids: Sequence[str], margin: float
    ) -> MapLayers:
        low, high = points.min(axis=0) - margin, points.max(axis=0) + margin
        centre, radius = (low + high) / 2, float(np.max(high - low) / 2)
        region = shapely.box(*low, *high)

        def polygons(*names: str) -> list:
            return [
                path
                for name in names
                if nuplan_map.has_layer(name)
                for obj in nuplan_map.query(name, centre, radius)
                for path in _polygon_paths(obj.geometry)
            ]

        lanes = [
            lane
            for lane in nuplan_map.lanes() + nuplan_map.lane_connectors()
            if lane.baseline.intersects(region)
        ]
        route = {str(r) for r in route_ids}
        return cls(
            road=polygons(*DRIVABLE_AREA_LAYERS),
            walkways=polygons("walkways"),
            crosswalks=polygons("crosswalks"),
            route=[
                p
                for lane in lanes
                if lane.roadblock_id in route
                for p in _polygon_paths(lane.polygon)
            ],
            centerlines=[np.asarray(lane.baseline.coords)[:, :2] for lane in lanes],
            connectors={
                lane.id: _signal_lines(lane.baseline) for lane in lanes if lane.is_connector
            },
        )

    def draw(self, ax) -> None:
        from matplotlib.collections import LineCollection, PathCollection

        for paths, colour, z in (
            (self.walkways, WALKWAY, -0.2),
            (self.road, ROAD, 0.0),
            (self.crosswalks, CROSSWALK, 0.3),
            (self.route, ROUTE, 0.5),
        ):
            if paths:
                ax.add_collection(
                    PathCollection(paths, facecolors=colour, edgecolors="none", zorder=z)
                )
        ax.add_collection(
            LineCollection(self.centerlines, colors=CENTERLINE, linewidths=0.6, zorder=0.8)
        )


class RolloutScene:
    """One rollout prepared for drawing: its map, boxes, plans, infractions and score."""

    def __init__(
        self,
        history: RolloutHistory,
        nuplan_map: NuPlanMap | None = None,
        score: float | None = None,
        view_m: float = VIEW_M,
        cfg: CLSConfig | None = None,
    ) -> None:
        if len(history.times) < 2:
            raise PictureError(f"{history.scenario.scenario_id}: a rollout of one tick")
        if not view_m > 0:
            raise PictureError(f"view_m must be > 0, got {view_m}")
        cfg = cfg or CLSConfig()
        nuplan_map = nuplan_map if nuplan_map is not None else rollout_map(history)
        self.history, self.view_m = history, float(view_m)
        self.ego = ego_coords(history.ego, cfg.vehicle)
        self.expert = ego_coords(history.expert, cfg.vehicle)
        self.show_expert = not np.allclose(history.ego[:, [X, Y]], history.expert[:, [X, Y]])
        points = np.concatenate([self.ego[:, CENTER], self.expert[:, CENTER]])
        self.map = MapLayers.around(nuplan_map, points, history.route_roadblock_ids, view_m)
        self.infractions: Infractions = find_infractions(history, nuplan_map, cfg)
        self.score = (
            float(score) if score is not None else score_rollout(history, nuplan_map, cfg).score
        )
        self.plans = sorted(history.plans, key=lambda p: p.t_request)

    @property
    def ticks(self) -> int:
        return len(self.history.times)

    def tick_at(self, t: float) -> int:
        return int(np.argmin(np.abs(self.history.times - t)))

    def plans_at(self, tick: int) -> tuple[PlanRecord | None, PlanRecord | None]:
        """(the plan in force, a newer plan asked for but not yet in force) at ``tick``."""
        t = float(self.history.times[tick]) + 1e-6
        in_force = [p for p in self.plans if p.t_effective <= t]
        current = in_force[-1] if in_force else None
        pending = [
            p
            for p in self.plans
            if p.t_request <= t < p.t_effective
            and (current is None or p.t_request > current.t_request)
        ]
        return current, (pending[-1] if pending else None)

    def plan_line(self, plan: PlanRecord) -> np.ndarray:
        """[9, 2] global: the ego's rear axle at ``t_request``, then the plan's 8 poses."""
        origin = self.history.ego[self.tick_at(plan.t_request), [X, Y, HEADING]]
        poses = to_global(origin, np.asarray(plan.poses, dtype=np.float64))
        return np.vstack([origin[:2], poses[:, :2]])

    def view(self, tick: int, aspect: float) -> tuple[tuple[float, float], tuple[float, float]]:
        """x and y limits: ``view_m`` wide, ``view_m * aspect`` high, ahead of the ego."""
        centre = self.ego[tick, CENTER]
        heading = self.history.ego[tick, HEADING]
        cx = centre[0] + VIEW_AHEAD_M * np.cos(heading)
        cy = centre[1] + VIEW_AHEAD_M * np.sin(heading)
        half_w, half_h = self.view_m / 2, self.view_m * aspect / 2
        return (cx - half_w, cx + half_w), (cy - half_h, cy + half_h)

    def title(self) -> str:
        h = self.history
        traffic = h.traffic.replace("_", "-")
        labels = ", ".join(x for x in (h.scenario.layout, h.scenario.manoeuvre) if x)
        return (
            f"{h.planner} · {traffic} traffic · score {self.score:.3f}\n{h.scenario.scenario_id}"
            + (f" ({labels})" if labels else "")
        )

    def status(self, tick: int) -> str:
        """The running infraction tally up to ``tick``."""
        counts = self.infractions.counts(tick)
        dt = self.history.dt
        off = float(self.infractions.off_drivable[: tick + 1].sum()) * dt
        against = float(self.infractions.against_traffic[: tick + 1].sum()) * dt
        return (
            f"collisions {counts['collision']} · red lights {counts['red_light']} · "
            f"off-road {off:.1f} s · wrong way {against:.1f} s"
        )

    def legend_handles(self) -> list:
        from matplotlib.lines import Line2D
        from matplotlib.patches import Patch

        h = self.history
        handles = [
            Patch(facecolor="white", edgecolor=EGO_EDGE, label="ego"),
            Patch(facecolor=ROUTE, label="route"),
        ]
        if self.show_expert:
            handles.append(Patch(fill=False, edgecolor=EXPERT, ls="--", label="expert"))
        if self.plans:
            handles.append(Line2D([], [], color=PLAN, marker="o", ms=3, label="plan"))
        categories = {c for frame in h.agents for c in frame.categories}
        for key in AGENT_TYPES:
            if key in categories:
                fill, edge = AGENT_STYLE[key]
                handles.append(Patch(facecolor=fill, edgecolor=edge, label=key))
        if categories - set(AGENT_TYPES):
            fill, edge = AGENT_STYLE["static"]
            handles.append(Patch(facecolor=fill, edgecolor=edge, label="object"))
        states = {red for frame in h.lights for _, red in frame}
        for red, colour, label in ((True, RED_LIGHT, "red light"), (False, GREEN_LIGHT, "green")):
            if red in states:
                handles.append(Line2D([], [], color=colour, lw=3.5, label=label))
        for kind in KINDS:
            if any(e.kind == kind for e in self.infractions.events):
                marker, colour, label = INFRACTION_STYLE[kind]
                handles.append(
                    Line2D([], [], ls="none", marker=marker, color=colour, mec="white", label=label)
                )
        return handles


class _Frame:
    """The artists of one axes that change with the tick, and their update."""

    def __init__(self, ax, scene: RolloutScene) -> None:
        from matplotlib.collections import LineCollection, PolyCollection
        from matplotlib.patches import Polygon

        self.ax, self.scene = ax, scene
        scene.map.draw(ax)
        self.lights = LineCollection([], linewidths=1.0, alpha=0.6, zorder=1.0)
        self.signals = LineCollection([], linewidths=3.5, capstyle="butt", zorder=1.1)
        self.trail = ax.plot([], [], color=TRAIL, lw=1.0, zorder=1.5)[0]
        self.agents = PolyCollection([], linewidths=0.8, zorder=3.0)
        self.expert = Polygon(
            np.zeros((4, 2)), fill=False, edgecolor=EXPERT, ls="--", lw=1.0, zorder=3.5
        )
        self.ego = Polygon(
            np.zeros((4, 2)), facecolor="white", edgecolor=EGO_EDGE, lw=1.4, zorder=5
        )
        self.nose = Polygon(np.zeros((3, 2)), facecolor=EGO_EDGE, lw=0, zorder=5.1)
        self.plan = ax.plot([], [], "o-", color=PLAN, ms=2.5, lw=1.8, zorder=4.5)[0]
        self.pending = ax.plot([], [], "--", color=PLAN, lw=1.2, alpha=0.55, zorder=4.4)[0]
        self.marks = {
            kind: ax.plot(
                [], [], ls="none", marker=m, color=c, ms=9, mec="white", mew=1.0, zorder=6
            )[0]
            for kind, (m, c, _) in INFRACTION_STYLE.items()
        }
        for artist in (self.lights, self.signals, self.agents, self.expert, self.ego, self.nose):
            ax.add_artist(artist) if isinstance(artist, Polygon) else ax.add_collection(artist)
        self.expert.set_visible(scene.show_expert)
        self.banner = ax.text(
            0.02, 0.98, "", transform=ax.transAxes, ha="left", va="top", fontsize=7.5,
            color="white", zorder=7,
            bbox={"facecolor": "#b2182b", "alpha": 0.85, "pad": 2, "linewidth": 0},
        )  # fmt: skip
        self.banner.set_visible(False)
        ax.set_aspect("equal", adjustable="box")
        ax.set_xticks([])
        ax.set_yticks([])
        for spine in ax.spines.values():
            spine.set_color("0.6")

    def update(self, tick: int) -> None:
        scene, h = self.scene, self.scene.history
        frame = h.agents[tick]
        self.agents.set_verts(list(_box_corners(frame.boxes)))
        styles = [_style(c) for c in frame.categories]
        self.agents.set_facecolors([s[0] for s in styles])
        self.agents.set_edgecolors([s[1] for s in styles])
        lit = [
            (scene.map.connectors[c], red) for c, red in h.lights[tick] if c in scene.map.connectors
        ]
        colours = [RED_LIGHT if red else GREEN_LIGHT for _, red in lit]
        self.lights.set_segments([lines[0] for lines, _ in lit])
        self.signals.set_segments([lines[1] for lines, _ in lit])
        self.lights.set_colors(colours)
        self.signals.set_colors(colours)
        self.trail.set_data(*scene.ego[: tick + 1, CENTER].T)
        self.ego.set_xy(scene.ego[tick, :CENTER])
        self.nose.set_xy(heading_marker(scene.ego[tick]))
        alert = scene.infractions.off_drivable[tick] or scene.infractions.against_traffic[tick]
        self.ego.set_edgecolor(EGO_ALERT if alert else EGO_EDGE)
        self.expert.set_xy(scene.expert[tick, :CENTER])
        current, pending = scene.plans_at(tick)
        for line, plan in ((self.plan, current), (self.pending, pending)):
            line.set_data(*(scene.plan_line(plan).T if plan is not None else ([], [])))
        events = scene.infractions.until(tick)
        for kind, line in self.marks.items():
            xy = np.array([e.xy for e in events if e.kind == kind]).reshape(-1, 2)
            line.set_data(xy[:, 0], xy[:, 1])
        t = h.times[tick]
        recent = [e for e in events if t - h.times[e.tick] < BANNER_S]
        self.banner.set_visible(bool(recent))
        if recent:
            self.banner.set_text(recent[-1].label)
        width, height = self.ax.get_position(original=True).size * self.ax.figure.get_size_inches()
        xlim, ylim = scene.view(tick, height / width)
        self.ax.set_xlim(*xlim)
        self.ax.set_ylim(*ylim)


def heading_marker(coords: np.ndarray) -> np.ndarray:
    """[5, 2] box corners and centre (:func:`ego_coords`' order) -> [3, 2] a triangle from the
    centre to the middle of the front edge: which way the box faces."""
    left, right = coords[FRONT_LEFT], coords[FRONT_RIGHT]
    half_width = (left - right) / 2
    centre = coords[CENTER]
    return np.array([(left + right) / 2, centre + 0.6 * half_width, centre - 0.6 * half_width])


def _scale_bar(ax, metres: float = 10.0) -> None:
    from mpl_toolkits.axes_grid1.anchored_artists import AnchoredSizeBar

    ax.add_artist(
        AnchoredSizeBar(
            ax.transData, metres, f"{metres:g} m", "lower right", pad=0.3, frameon=False,
            size_vertical=0.4, fontproperties={"size": 6.5}, color="0.25",
        )
    )  # fmt: skip


def _figure(width_px: int, height_px: int):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt.figure(figsize=(width_px / DPI, height_px / DPI), dpi=DPI)


def _close(fig) -> None:
    import matplotlib.pyplot as plt

    plt.close(fig)


def animation_ticks(ticks: int, every: int = EVERY) -> list[int]:
    """The ticks an animation shows: every ``every``-th from the first, and the last."""
    if every < 1:
        raise PictureError(f"every must be at least 1, got {every}")
    chosen = list(range(0, ticks, every))
    return [*chosen, ticks - 1] if chosen[-1] != ticks - 1 else chosen


def _check_suffix(out: Path, suffix: str, what: str) -> Path:
    out = Path(out)
    if out.suffix.lower() != suffix:
        hints = {
            ".mp4": "; MP4 needs matplotlib's FFMpegWriter and an ffmpeg binary, which the "
            "project does not depend on",
            ".png": "; a PNG is the filmstrip (add --filmstrip)",
            ".gif": "; a GIF is the animation (leave out --filmstrip)",
        }
        hint = hints.get(out.suffix.lower(), "")
        raise PictureError(f"{out}: {what} is written as {suffix}{hint}")
    out.parent.mkdir(parents=True, exist_ok=True)
    return out


def _pixels(fig) -> np.ndarray:
    fig.canvas.draw()
    return np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()


def _animation_strips(scene: RolloutScene, width: int) -> tuple[np.ndarray, np.ndarray]:
    """The frames' fixed header (the title) and footer (the legend), drawn once: text is most
    of a frame's drawing time."""
    header, footer = _figure(width, HEADER_PX), _figure(width, FOOTER_PX)
    try:
        header.text(0.5, 0.93, scene.title(), ha="center", va="top", fontsize=9)
        footer.legend(
            handles=scene.legend_handles(), loc="center", ncol=6, fontsize=8, frameon=False,
            handlelength=1.6, columnspacing=1.2, handletextpad=0.5,
        )  # fmt: skip
        return _pixels(header), _pixels(footer)
    finally:
        _close(header)
        _close(footer)


def write_animation(
    history: RolloutHistory,
    out: str | Path,
    every: int = EVERY,
    scene: RolloutScene | None = None,
    frame_px: int = FRAME_PX,
) -> Path:
    """The rollout as a GIF of ``frame_px`` square frames at every ``every``-th tick (and the
    last), played in simulated time."""
    from PIL import Image

    out = _check_suffix(Path(out), ".gif", "an animation")
    if frame_px < 2 * (HEADER_PX + FOOTER_PX):
        raise PictureError(f"frame_px must be at least {2 * (HEADER_PX + FOOTER_PX)}")
    scene = scene or RolloutScene(history)
    ticks = animation_ticks(scene.ticks, every)
    header, footer = _animation_strips(scene, frame_px)
    body_px = frame_px - HEADER_PX - FOOTER_PX
    fig = _figure(frame_px, body_px)
    try:
        status_h = 14 / body_px
        strip_h = STRIP_PX / body_px if has_lane_frame(history) else 0.0
        cursor = None
        if strip_h:
            strip = fig.add_axes((0.09, status_h + 14 / body_px, 0.89, strip_h - 16 / body_px))
            cursor = draw_lane_strip(strip, history, [0.0])[0]
        ax = fig.add_axes((0.01, status_h + strip_h, 0.98, 1 - status_h - strip_h - 1 / body_px))
        drawn = _Frame(ax, scene)
        _scale_bar(ax)
        clock = ax.text(
            0.98, 0.98, "", transform=ax.transAxes, ha="right", va="top", fontsize=8,
            zorder=7, bbox={"facecolor": "white", "alpha": 0.8, "pad": 1.5, "linewidth": 0},
        )  # fmt: skip
        status = fig.text(0.5, 0.0, "", ha="center", va="bottom", fontsize=6.5, color="0.2")
        frames = []
        for tick in ticks:
            drawn.update(tick)
            now = float(history.times[tick] - history.times[0])
            if cursor is not None:
                cursor.set_xdata([now, now])
            clock.set_text(f"t = {now:4.1f} s")
            status.set_text(scene.status(tick))
            rgb = np.vstack([header, _pixels(fig), footer])
            frames.append(
                Image.fromarray(rgb).quantize(GIF_COLOURS, method=Image.Quantize.FASTOCTREE)
            )
    finally:
        _close(fig)
    duration_ms = round(1000 * history.dt * every)
    frames[0].save(
        out, save_all=True, append_images=frames[1:], duration=duration_ms, loop=0, optimize=False
    )
    return out


def filmstrip_ticks(scene: RolloutScene, panels: int, times: Sequence[float] | None) -> list[int]:
    """The panels' ticks: at ``times`` [s from the start], else ``panels`` evenly spaced."""
    h = scene.history
    if times is None:
        if not MIN_PANELS <= panels <= MAX_PANELS:
            raise PictureError(f"a filmstrip has {MIN_PANELS} to {MAX_PANELS} panels, got {panels}")
        return [round(i) for i in np.linspace(0, scene.ticks - 1, panels)]
    if not MIN_PANELS <= len(times) <= MAX_PANELS:
        raise PictureError(
            f"a filmstrip has {MIN_PANELS} to {MAX_PANELS} panels, got {len(times)} times"
        )
    start, end = float(h.times[0]), float(h.times[-1])
    outside = [t for t in times if not start - 1e-6 <= start + t <= end + 1e-6]
    if outside:
        raise PictureError(f"times {outside} outside the rollout's 0 to {end - start:.1f} s")
    return [scene.tick_at(start + t) for t in times]


def write_filmstrip(
    history: RolloutHistory,
    out: str | Path,
    panels: int = PANELS,
    times: Sequence[float] | None = None,
    scene: RolloutScene | None = None,
    panel_px: int = PANEL_PX,
) -> Path:
    """``panels`` bird's-eye views side by side (at ``times`` s from the start, or evenly
    spaced), as one PNG of ``filmstrip_size(panels, panel_px)`` pixels."""
    out = _check_suffix(Path(out), ".png", "a filmstrip")
    scene = scene or RolloutScene(history)
    ticks = filmstrip_ticks(scene, panels, times)
    strip = has_lane_frame(history)
    width, height = filmstrip_size(len(ticks), panel_px, strip)
    fig = _figure(width, height)
    try:
        title = scene.title().replace("\n", " · ")
        fig.text(0.5, 1 - 5 / height, title, ha="center", va="top", fontsize=9)
        pad_x = FILM_PAD_PX / width
        bottom = (FILM_BOTTOM_PX + (STRIP_PX if strip else 0)) / height
        panel_w, panel_h = panel_px / width, panel_px / height
        for i, tick in enumerate(ticks):
            left = pad_x + i * (panel_w + pad_x)
            ax = fig.add_axes((left, bottom, panel_w, panel_h))
            _Frame(ax, scene).update(tick)
            _scale_bar(ax)
            ax.set_title(f"t = {history.times[tick] - history.times[0]:.1f} s", fontsize=8, pad=3)
            fig.text(
                left + panel_w / 2, bottom - 3 / height, scene.status(tick), ha="center",
                va="top", fontsize=6, color="0.2",
            )  # fmt: skip
        if strip:
            lane_ax = fig.add_axes(
                (0.05, (FILM_BOTTOM_PX - 14) / height, 0.93, (STRIP_PX - 10) / height)
            )
            draw_lane_strip(lane_ax, history, [history.times[k] - history.times[0] for k in ticks])
        handles = scene.legend_handles()
        fig.legend(
            handles=handles, loc="lower center", bbox_to_anchor=(0.5, 0.0), ncol=len(handles),
            fontsize=7, frameon=False, handlelength=1.5, borderaxespad=0.5,
        )  # fmt: skip
        fig.savefig(out, dpi=DPI)
    finally:
        _close(fig)
    return out


def filmstrip_size(
    panels: int, panel_px: int = PANEL_PX, lane_strip: bool = False
) -> tuple[int, int]:
    """(width, height) in pixels of a filmstrip: square panels, a title and a legend, and the
    lane-offset strip below the panels where the rollout has its lane frame."""
    strip = STRIP_PX if lane_strip else 0
    width = panels * panel_px + FILM_PAD_PX * (panels + 1)
    return width, panel_px + FILM_TOP_PX + FILM_BOTTOM_PX + strip


def load_run_rollout(
    run: str | Path, scenario_id: str, traffic: str
) -> tuple[RolloutHistory, dict]:
    """A rollout of an ``artemis sim run`` folder: its history (``.npz``) and its result row."""
    run = Path(run)
    folder = run / ROLLOUTS
    if not (run / RUN_JSON).is_file() or not folder.is_dir():
        raise PictureError(
            f"{run}: not a run folder of artemis sim run (no {RUN_JSON}, {ROLLOUTS}/)"
        )
    result = folder / f"{scenario_id}__{traffic}.json"
    if not result.is_file():
        known = sorted(p.stem.replace("__", " ") for p in folder.glob("*.json"))
        listing = ", ".join(known[:6]) + (f" and {len(known) - 6} more" if len(known) > 6 else "")
        raise PictureError(
            f"{run}: no rollout of scenario {scenario_id!r} with {traffic} traffic; "
            f"it holds {len(known)}: {listing or 'none'}"
        )
    row = json.loads(result.read_text())
    if row.get("status") != "ok":
        raise PictureError(f"{result}: the rollout failed ({row.get('reason', 'no reason given')})")
    history = result.with_suffix(".npz")
    if not history.is_file():
        raise PictureError(
            f"{result}: no history beside it ({history.name}): the run kept its scores only "
            "(--no-histories); rerun it into a new folder without that flag to draw it"
        )
    return RolloutHistory.load(history), row


def draw_run_rollout(
    run: str | Path,
    scenario_id: str,
    traffic: str,
    out: str | Path,
    filmstrip: bool = False,
    every: int = EVERY,
    panels: int = PANELS,
    times: Sequence[float] | None = None,
    view_m: float = VIEW_M,
) -> Path:
    """``artemis sim picture``: a run's rollout as a GIF, or with ``filmstrip`` a PNG."""
    _check_suffix(
        Path(out), ".png" if filmstrip else ".gif", "a filmstrip" if filmstrip else "an animation"
    )
    history, row = load_run_rollout(run, scenario_id, traffic)
    scene = RolloutScene(history, score=row.get("score"), view_m=view_m)
    if filmstrip:
        return write_filmstrip(history, out, panels, times, scene)
    return write_animation(history, out, every, scene)
