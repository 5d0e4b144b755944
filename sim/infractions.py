"""Where and when a rollout broke the closed-loop rules, tick by tick (what the pictures mark).

Computed with the metrics' own helpers on the same map queries as :func:`~artemis.sim.metrics.
score_rollout`, so the ticks are those the score and its report count:

* ``collisions``: the at-fault first contacts of ``no_ego_at_fault_collisions``
  (:func:`~artemis.sim.metrics_collisions.find_collisions`: tick, agent token, category);
* ``off_drivable``: the ticks ``ScenarioReport.time_off_drivable_area_s`` counts (a corner of
  the ego in no lane or connector and outside nuPlan's drivable area). The multiplier
  ``drivable_area_compliance`` drops only once a corner is 0.3 m or more out, so a short
  graze is marked here without costing the score;
* ``red_lights``: the ticks ``ScenarioReport.red_light_runs`` counts (the ego's centre enters a
  lane connector of its driven route that is red at that tick);
* ``against_traffic``: the ticks at which the last second of progress along the driven lane is
  ``-driving_direction_compliance`` (2 m) or worse, the windows of
  ``driving_direction_compliance`` recomputed here the way that metric sums them (the metric
  keeps only the worst window): the score's 0.5 (2 m) or 0 (6 m) comes from such ticks.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from artemis.sim.history import RolloutHistory
from artemis.sim.metrics import direction_windows
from artemis.sim.metrics_collisions import Box, find_collisions, frame_tracks
from artemis.sim.metrics_config import CLSConfig
from artemis.sim.metrics_map import RouteMap, route_map
from artemis.sim.metrics_route import Route, corners_route, corners_share_or_connect, driven_route
from artemis.world.navsim.maps import NuPlanMap
from artemis.world.scoring.states import CENTER, HEADING, ego_coords

KINDS = ("collision", "off_drivable", "red_light", "against_traffic")


@dataclass(frozen=True)
class Infraction:
    """One marked event: its first tick, kind (one of :data:`KINDS`), where and what."""

    tick: int
    kind: str
    xy: tuple[float, float]
    label: str


@dataclass(frozen=True)
class Infractions:
    """A rollout's infractions: the events, and per tick [T] whether the ego is off the
    drivable area or going against traffic."""

    events: tuple[Infraction, ...]
    off_drivable: np.ndarray
    against_traffic: np.ndarray

    def until(self, tick: int) -> list[Infraction]:
        return [e for e in self.events if e.tick <= tick]

    def counts(self, tick: int) -> dict[str, int]:
        """Events of each kind up to ``tick`` (an episode off-road or against traffic is one)."""
        out = dict.fromkeys(KINDS, 0)
        for event in self.until(tick):
            out[event.kind] += 1
        return out


def _xy(point: np.ndarray) -> tuple[float, float]:
    return float(point[0]), float(point[1])


def _episode_starts(flags: np.ndarray) -> list[int]:
    before = np.concatenate([[False], flags[:-1]])
    return [int(t) for t in np.flatnonzero(flags & ~before)]


def _off_drivable(rmap: RouteMap, corners: np.ndarray, corner_objects: list) -> np.ndarray:
    return np.array(
        [
            any(not objs and not rmap.in_drivable_area(xy) for xy, objs in zip(step, objects))
            for step, objects in zip(corners, corner_objects)
        ],
        dtype=bool,
    )


def _red_light_ticks(history: RolloutHistory, route: Route) -> list[tuple[int, str]]:
    out = []
    for t in range(1, len(route)):
        before = {obj.id for obj in route[t - 1]}
        entered = {obj.id for obj in route[t] if obj.is_connector} - before
        red = {str(cid) for cid, is_red in history.lights[t] if is_red}
        hits = sorted(entered & red)
        if hits:  # one run per tick, as the report counts them
            out.append((t, hits[0]))
    return out


def _against_traffic(
    centers: np.ndarray, route: Route, times: np.ndarray, cfg: CLSConfig
) -> np.ndarray:
    """[T] the window of ``driving_direction_compliance`` ending at each tick is ≤ -2 m."""
    windows = direction_windows(centers, route, np.round(times * 1e6), cfg)
    return windows <= -cfg.driving_direction_compliance


def find_infractions(
    history: RolloutHistory, nuplan_map: NuPlanMap, cfg: CLSConfig | None = None
) -> Infractions:
    """Every infraction of ``history`` on its map, tick by tick (see the module's docstring)."""
    cfg = cfg or CLSConfig()
    rmap = route_map(nuplan_map)
    states = history.ego
    coords = ego_coords(states, cfg.vehicle)
    centers, corners = coords[:, CENTER], coords[:, :CENTER]
    corner_objects = corners_route(rmap, corners)
    in_common = np.array([corners_share_or_connect(rmap, objs) for objs in corner_objects])
    vehicle = cfg.vehicle
    ego_boxes = [
        Box.at(c[0], c[1], s[HEADING], vehicle.length, vehicle.width)
        for c, s in zip(centers, states)
    ]
    tracks = [frame_tracks(frame) for frame in history.agents]
    collisions = find_collisions(states, ego_boxes, tracks, in_common, cfg)
    center_route = driven_route(rmap, centers, cfg)
    off = _off_drivable(rmap, corners, corner_objects)
    against = _against_traffic(centers, center_route, history.times, cfg)

    events: list[Infraction] = []
    boxes = {t: {tr.token: tr.box for tr in step} for t, step in enumerate(tracks)}
    for t, token, category in collisions.at_fault:
        other = boxes[t][token]
        xy = _xy((centers[t] + (other.x, other.y)) / 2)
        events.append(Infraction(t, "collision", xy, f"at-fault collision: {category}"))
    for t in _episode_starts(off):
        events.append(Infraction(t, "off_drivable", _xy(centers[t]), "off the drivable area"))
    for t, _connector in _red_light_ticks(history, center_route):
        events.append(Infraction(t, "red_light", _xy(centers[t]), "red-light run"))
    for t in _episode_starts(against):
        events.append(Infraction(t, "against_traffic", _xy(centers[t]), "against traffic"))
    events.sort(key=lambda e: (e.tick, KINDS.index(e.kind)))
    return Infractions(tuple(events), off, against)
