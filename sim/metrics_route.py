"""Which lanes the ego (and each corner of its box) is in, and progress along the expert's route.

Our own code of what nuplan-devkit v1.2's ``planning/metrics/utils/route_extractor.py`` and
``evaluation_metrics/common/ego_progress_along_expert_route.py`` compute, quirks included
(each is marked where it is kept): the driven route (``get_route`` with
``remove_extra_lane_connectors``), the corners' route (``extract_corners_route``), whether the
corners share or connect their lanes (``extract_common_or_connecting_route_objs``), the expert's
simplified route as (roadblock, baseline) pairs, and the per-frame progress along them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely

from artemis.sim.metrics_config import CLSConfig
from artemis.sim.metrics_map import Edge, RouteMap

Route = list[list[Edge]]


def _ids(objects: list[Edge]) -> list[str]:
    return [obj.id for obj in objects]


def _with_candidates(rmap: RouteMap, xy: np.ndarray, candidates: list[Edge]) -> list[Edge]:
    """Candidates containing ``xy``; failing that, and with a single candidate, its outgoing
    edges containing it (``get_route_obj_with_candidates``)."""
    found = [obj for obj in candidates if obj.contains(xy)]
    if not found and len(candidates) == 1:
        found = [obj for obj in rmap.outgoing(candidates[0]) if obj.contains(xy)]
    return found


def _remove_extra_lane_connectors(route: Route) -> Route:
    """Cull steps in several connectors to the one the ego ends up in, walking backwards."""
    reverse = route[::-1]
    for ind, current in enumerate(list(reverse)):
        if ind == 0 or len(current) <= 1:
            continue
        later = reverse[ind - 1]
        if len(current) > len(later):
            current_ids = _ids(current)
            # Kept quirk: all() of an empty later step is True, so the step becomes empty.
            if all(obj.id in current_ids for obj in later):
                reverse[ind] = later
        if later and not later[0].is_connector:
            keep = [obj for obj in current if obj.id in later[0].incoming_ids]
            if keep:
                reverse[ind] = keep
    return reverse[::-1]


def driven_route(rmap: RouteMap, points: np.ndarray, cfg: CLSConfig) -> Route:
    """[T, 2] points -> the lane or connectors of each (``get_route``)."""
    route: Route = []
    current: list[Edge] = []
    for ind, xy in enumerate(points):
        if current:
            current = _with_candidates(rmap, xy, current)
        if not current:
            current = rmap.route_objects_at(xy)
            previous = route[-1] if route else []
            lost_connector = (
                ind > 1
                and previous
                and previous[0].is_connector
                and (
                    (current and current[0].is_connector)
                    or (not current and rmap.in_intersection(xy))
                )
            )
            if lost_connector:
                point = shapely.Point(xy[0], xy[1])
                near = [
                    obj
                    for obj in previous
                    if obj.polygon.distance(point) < cfg.route_connector_proximity
                ]
                if near:
                    current = near
        route.append(current)
    return _remove_extra_lane_connectors(route)


def corners_route(rmap: RouteMap, corners: np.ndarray) -> list[list[list[Edge]]]:
    """[T, 4, 2] corners (FL, RL, RR, FR) -> per step the lanes/connectors of each corner."""
    out = []
    candidates: list[Edge] = []
    for ind, step in enumerate(corners):
        objects: list[list[Edge]] = []
        next_candidates: list[Edge] = []
        for xy in step:
            found: list[Edge] = _with_candidates(rmap, xy, candidates) if candidates else []
            if not found:
                found = rmap.route_objects_at(xy)
                # Kept quirk: only the second step grows the candidate set while it searches.
                if ind == 1:
                    known = _ids(candidates)
                    candidates += [obj for obj in found if obj.id not in known]
            known = _ids(next_candidates)
            next_candidates += [obj for obj in found if obj.id not in known]
            objects.append(found)
        out.append(objects)
        candidates = next_candidates
    return out


def corners_share_or_connect(rmap: RouteMap, corners: list[list[Edge]]) -> bool:
    """Whether all four corners are in one lane/connector or in connected ones (a non-empty
    ``extract_common_or_connecting_route_objs``)."""
    if any(len(objs) == 0 for objs in corners):
        return False
    front_left, rear_left, rear_right, front_right = (set(_ids(objs)) for objs in corners)
    if front_left & rear_left & rear_right & front_right:
        return True

    def outgoing(objs: list[Edge]) -> set[str]:
        return {e.id for obj in objs for e in rmap.outgoing(obj)}

    def incoming(objs: list[Edge]) -> set[str]:
        return {e.id for obj in objs for e in rmap.incoming(obj)}

    rear_right_or_out = rear_right | outgoing(corners[2])
    rear_left_or_out = rear_left | outgoing(corners[1])
    rear_connected = (rear_left & rear_right_or_out) | (rear_right & rear_left_or_out)
    if not rear_connected:
        return False
    front_left_links = (front_left | incoming(corners[0])) & rear_right_or_out
    front_right_links = (front_right | incoming(corners[3])) & rear_left_or_out
    return bool(front_left_links & front_right_links)


def simplified_route(route: Route) -> Route:
    """Drop steps repeating an object of the previous kept step (``get_route_simplified``)."""
    first = next((i for i, objs in enumerate(route) if objs), None)
    if first is None:
        return []
    out = [route[first]]
    for objs in route[first + 1 :]:
        if objs and not set(_ids(out[-1])) & set(_ids(objs)):
            out.append(objs)
    return out


@dataclass
class RoadblockPair:
    """A roadblock (connector) of the expert's route and the baseline ego progress is read on."""

    block_id: str
    is_connector: bool
    baseline: shapely.LineString


def roadblock_pairs(route: Route) -> list[RoadblockPair]:
    """One pair per change of roadblock along a simplified route, on its first object's
    baseline (``get_route_baseline_roadblock_linkedlist``)."""
    pairs: list[RoadblockPair] = []
    previous = None
    for objs in route:
        if not objs:
            continue
        first = objs[0]
        if first.roadblock_id != previous:
            previous = first.roadblock_id
            pairs.append(RoadblockPair(first.roadblock_id, first.is_connector, first.baseline))
    return pairs


def _project(line: shapely.LineString, xy: np.ndarray) -> float:
    return float(line.project(shapely.Point(xy[0], xy[1])))


def _endpoint(line: shapely.LineString, last: bool) -> np.ndarray:
    coords = np.asarray(line.coords)[:, :2]
    return coords[-1] if last else coords[0]


class ProgressAlongRoute:
    """Per-frame progress along the route's baselines (``PerFrameProgressAlongRouteComputer``)."""

    def __init__(self, rmap: RouteMap, pairs: list[RoadblockPair]):
        self.rmap = rmap
        self.pairs = pairs
        self.current = 0
        self.prev_distance = 0.0

    def _in(self, index: int, xy: np.ndarray) -> bool:
        pair = self.pairs[index]
        return self.rmap.block_contains(pair.block_id, pair.is_connector, xy)

    def _skipped_progress(self, skipped: int | None, nxt: int) -> tuple[int, float]:
        """Progress across the skipped roadblock ``nxt``; returns it and the next candidate."""
        source = self.pairs[skipped if skipped is not None else self.current].baseline
        prev_last = _endpoint(source, last=True)
        line = self.pairs[nxt].baseline
        start = _project(line, prev_last)
        following_first = _endpoint(self.pairs[nxt + 1].baseline, last=False)
        return nxt + 1, _project(line, following_first) - start

    def _enter(self, nxt: int, xy: np.ndarray, skipped_progress: float) -> float:
        current = self.pairs[self.current].baseline
        in_previous = current.length - self.prev_distance
        prev_last = _endpoint(current, last=True)
        self.current = nxt
        line = self.pairs[nxt].baseline
        distance = _project(line, xy)
        in_new = distance - _project(line, prev_last)
        self.prev_distance = distance
        return float(in_previous + in_new + skipped_progress)

    def _multi_block(self, xy: np.ndarray) -> float:
        skipped_progress = 0.0
        skipped: int | None = None
        nxt = self.current + 1
        while nxt < len(self.pairs):
            if self._in(nxt, xy):
                return self._enter(nxt, xy, skipped_progress)
            if nxt + 1 >= len(self.pairs):
                break
            skipped_at = nxt
            nxt, progress = self._skipped_progress(skipped, nxt)
            skipped = skipped_at
            skipped_progress += progress
        return 0.0

    def __call__(self, points: np.ndarray) -> np.ndarray:
        """[T, 2] centre points -> [T] progress per frame (the first is 0)."""
        self.prev_distance = _project(self.pairs[self.current].baseline, points[0])
        progress = [0.0]
        for xy in points[1:]:
            if self._in(self.current, xy):
                distance = _project(self.pairs[self.current].baseline, xy)
                progress.append(distance - self.prev_distance)
                self.prev_distance = distance
            else:
                progress.append(self._multi_block(xy))
        return np.asarray(progress, dtype=np.float64)
