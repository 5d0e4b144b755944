"""Label a simulated log with its scenario: layout, the ego's manoeuvre, and the events per frame.

Read from the simulation, not from the images: the network and the ego's route give the
layout and the manoeuvre, and each keyframe's agents, lights and the ego's position along its
path give the events. An event is active at a keyframe when it concerns the ego's path within
:data:`EVENT_RANGE_M` ahead:

- ``red_light``: the next lane connector of the route shows red;
- ``stop_line``: the route crosses a yield/stop line (an unsignalised junction);
- ``pedestrian_crossing``: a pedestrian is on a crosswalk that the path crosses;
- ``lead_vehicle_braking``: the nearest vehicle ahead in the ego's corridor slows at
  :data:`BRAKING_MPS2` or harder since the previous keyframe;
- ``static_obstacle``: a static object or a parked car lies in the corridor;
- ``cut_in``: a vehicle moving the ego's way enters the corridor ahead between two keyframes.

The corridor is the path buffered by half a lane (:data:`CORRIDOR_HALF_WIDTH_M`).
"""

from __future__ import annotations

from itertools import pairwise

import numpy as np
from shapely.geometry import LineString, Point
from shapely.ops import substring

from artemis.world.scenarios import CLOSED_LOOP_HORIZON_FRAMES, ScenarioLabel
from artemis.world.synthetic import polylines as geo
from artemis.world.synthetic.roads import STOP_YIELD
from artemis.world.synthetic.simulate import Keyframe, SimResult

EVENT_RANGE_M = 50.0
CORRIDOR_HALF_WIDTH_M = 1.6
CUT_IN_RANGE_M = 30.0
BRAKING_MPS2 = -1.0
TURN_RAD = np.pi / 4  # heading change across the junction that makes a turn
ALIGNED_RAD = np.pi / 4  # a vehicle heading within this of the path's heading moves its way
MOVING_MPS = 1.0
STATIC_NAMES = ("traffic_cone", "barrier", "czone_sign", "generic_object")


def _connectors_driven(sim: SimResult, s_lo: float, s_hi: float) -> list[tuple[int, int, int]]:
    """(connector id, first vertex, last vertex) of the connectors the path uses in [s_lo, s_hi]."""
    s_tab = geo.arc_length(sim.plan.path)
    out: list[tuple[int, int, int]] = []
    for i, lid in enumerate(sim.plan.lane_at):
        lid = int(lid)
        if sim.net.lanes[lid].kind != "connector" or not s_lo <= s_tab[i] <= s_hi:
            continue
        if out and out[-1][0] == lid:
            out[-1] = (lid, out[-1][1], i)
        else:
            out.append((lid, i, i))
    return out


def manoeuvre(sim: SimResult, s_lo: float, s_hi: float) -> str:
    """merge (from an on-ramp), left or right (net heading change over the junctions driven),
    lane_change (between parallel lanes, no turn), else straight."""
    net, plan = sim.net, sim.plan
    first_group = net.groups[net.lanes[int(plan.lane_at[0])].group]
    road = net.roads.get(first_group.road) if first_group.road is not None else None
    if net.layout == "merge" and road is not None and min(road.n_forward, road.n_backward) == 0:
        return "merge"
    driven = _connectors_driven(sim, s_lo, s_hi)
    if driven:
        headings = np.unwrap(geo.headings(plan.path))
        lo = max(driven[0][1] - 1, 0)
        hi = min(driven[-1][2] + 1, len(headings) - 1)
        turn = float(headings[hi] - headings[lo])
        if turn > TURN_RAD:
            return "left"
        if turn < -TURN_RAD:
            return "right"
    s_tab = geo.arc_length(plan.path)
    lanes = [
        int(lid)
        for i, lid in enumerate(plan.lane_at)
        if s_lo <= s_tab[i] <= s_hi and net.lanes[int(lid)].kind == "lane"
    ]
    for a, b in pairwise(lanes):
        if a != b and net.lanes[a].group == net.lanes[b].group:
            return "lane_change"
    return "straight"


class _PathFrame:
    """The ego path as a line, for projections of agents onto it."""

    def __init__(self, path: np.ndarray) -> None:
        self.line = LineString(path)
        self.headings = np.unwrap(geo.headings(path))
        self.s_tab = geo.arc_length(path)

    def ahead(self, xy: tuple[float, float], ego_s: float, range_m: float) -> tuple[float, float]:
        """(distance along the path from the ego, lateral distance) of a point; the first is
        NaN when it is behind the ego or beyond ``range_m``."""
        point = Point(xy)
        s = float(self.line.project(point))
        lateral = float(self.line.distance(point))
        along = s - ego_s
        return (along if 0.0 < along <= range_m else float("nan")), lateral

    def heading(self, s: float) -> float:
        return float(np.interp(s, self.s_tab, self.headings))

    def window(self, ego_s: float, range_m: float) -> LineString:
        return substring(self.line, ego_s, ego_s + range_m)


def _aligned(frame: _PathFrame, s: float, velocity: tuple[float, float]) -> bool:
    if np.hypot(*velocity) < MOVING_MPS:
        return False
    diff = geo.wrap(float(np.arctan2(velocity[1], velocity[0])) - frame.heading(s))
    return abs(diff) < ALIGNED_RAD


def _in_corridor(frame: _PathFrame, kf: Keyframe, agent_box, range_m: float) -> float:
    along, lateral = frame.ahead((agent_box[0], agent_box[1]), kf.ego_s, range_m)
    return along if lateral < CORRIDOR_HALF_WIDTH_M + agent_box[4] / 2 else float("nan")


def events(sim: SimResult) -> dict[str, list[int]]:
    """The keyframe indices where each event is active."""
    net, plan = sim.net, sim.plan
    frame = _PathFrame(plan.path)
    found: dict[str, list[int]] = {}
    s_tab = frame.s_tab
    entries = [(float(s_tab[i0]), lid) for lid, i0, _ in _connectors_driven(sim, 0.0, s_tab[-1])]
    yield_lines = [
        net.stop_lines[sid].polygon
        for lid in dict.fromkeys(int(x) for x in plan.lane_at)
        for sid in net.lanes[lid].stop_lines
        if net.stop_lines[sid].kind == STOP_YIELD
    ]
    crosswalks = list(net.crosswalks.values())
    previous: dict[str, tuple[float, float]] = {}  # vehicle key → (speed, along) at k-1
    for k, kf in enumerate(sim.keyframes):
        active: set[str] = set()
        window = frame.window(kf.ego_s, EVENT_RANGE_M)
        red = {c for c, is_red in kf.lights if is_red}
        upcoming = [c for s, c in entries if 0.0 < s - kf.ego_s <= EVENT_RANGE_M]
        if upcoming and upcoming[0] in red:
            active.add("red_light")
        if any(window.intersects(line) for line in yield_lines):
            active.add("stop_line")
        walkers = [Point(a.box[0], a.box[1]) for a in kf.agents if a.name == "pedestrian"]
        if any(cw.intersects(window) and any(cw.contains(p) for p in walkers) for cw in crosswalks):
            active.add("pedestrian_crossing")
        lead: tuple[float, str] | None = None
        now: dict[str, tuple[float, float]] = {}
        for agent in kf.agents:
            along = _in_corridor(frame, kf, agent.box, EVENT_RANGE_M)
            speed = float(np.hypot(*agent.velocity))
            parked = agent.key.startswith("obj") and agent.name == "vehicle"
            if agent.name in STATIC_NAMES or parked:
                if not np.isnan(along):
                    active.add("static_obstacle")
                continue
            if agent.name != "vehicle":
                continue
            moving_with = not np.isnan(along) and _aligned(frame, kf.ego_s + along, agent.velocity)
            if not np.isnan(along) and (lead is None or along < lead[0]):
                lead = (along, agent.key)
            now[agent.key] = (speed, along)
            before = previous.get(agent.key)
            if (
                moving_with
                and along <= CUT_IN_RANGE_M
                and before is not None
                and np.isnan(before[1])
            ):
                active.add("cut_in")
        if lead is not None and lead[1] in previous:
            dv = now[lead[1]][0] - previous[lead[1]][0]
            dt = kf.t - sim.keyframes[k - 1].t
            if dt > 0 and dv / dt <= BRAKING_MPS2:
                active.add("lead_vehicle_braking")
        previous = now
        for event in active:
            found.setdefault(event, []).append(k)
    return found


def start_stretches(
    sim: SimResult, horizon_frames: int = CLOSED_LOOP_HORIZON_FRAMES
) -> dict[int, tuple[float, float]]:
    """Frame index → the stretch of path ``(s_lo, s_hi)`` a closed-loop rollout from that frame
    drives in ``horizon_frames``: the log's own progress, then its last speed held past its
    end (the live world drives on along the route)."""
    ego_s = np.array([kf.ego_s for kf in sim.keyframes])
    last = len(ego_s) - 1
    dt = float(sim.keyframes[1].t - sim.keyframes[0].t) if last > 0 else 0.5
    out = {}
    for k in range(len(ego_s)):
        end = min(k + horizon_frames, last)
        beyond = (k + horizon_frames - end) * dt * sim.keyframes[-1].speed
        out[k] = (float(ego_s[k]), float(ego_s[end]) + beyond)
    return out


def label_log(sim: SimResult, log_name: str) -> ScenarioLabel:
    """The scenario of a simulated log (the manoeuvre over the stretch its keyframes drive,
    plus the 4 s after the last one), and each frame's manoeuvre as a closed-loop start."""
    ego_s = [kf.ego_s for kf in sim.keyframes]
    s_hi = ego_s[-1] + 4.0 * sim.keyframes[-1].speed
    starts = {k: manoeuvre(sim, lo, hi) for k, (lo, hi) in start_stretches(sim).items()}
    return ScenarioLabel(
        log_name, sim.net.layout, manoeuvre(sim, ego_s[0], s_hi), events(sim), starts
    )
