"""The expert ego driver: a route through the network and a lane plan that serves it.

The route is a shortest roadblock/connector sequence from an approach to a random exit. The
ego starts in a random lane of the approach among those the route's first connector leaves
from (left turns from the leftmost, right turns from the rightmost), as a driver who changed
lane before the log began: a lane change inside the log fails the scorer's lane keeping (its
centreline follows the lane the ego starts in) on every token that sees it. Where a later
roadblock still needs another lane, the ego changes lane there, blending two parallel lane
centrelines vertex by vertex with a smoothstep, so the path stays C¹. The ego then drives the
path with the same IDM, signal and yield logic as traffic (``traffic.py``), with priority at
unsignalised junctions once due (``simulate._due_first``). Its rear axle follows the path
(``Follower.rear_offset``), so the logged poses are those of a kinematic bicycle, which the
scorer's LQR tracker can follow.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from artemis.world.synthetic import polylines as geo
from artemis.world.synthetic.config import TURNS, EgoConfig
from artemis.world.synthetic.roads import Network, route_groups
from artemis.world.synthetic.traffic import Follower


@dataclass
class EgoPlan:
    """The ego's route (roadblock ids, driving order) and its path from the start pose."""

    route: list[int]
    path: np.ndarray
    lane_at: np.ndarray
    lane_changes: int


def route_turn(net: Network, start: int, goal: int) -> str:
    """left, right or straight: the heading change from the end of ``start`` to the start of
    ``goal`` (beyond ±45° is a turn), as the scenario labels read the manoeuvre."""
    h0 = geo.headings(net.lanes[net.groups[start].lanes[0]].centerline)[-1]
    h1 = geo.headings(net.lanes[net.groups[goal].lanes[0]].centerline)[0]
    change = geo.wrap(float(h1 - h0))
    if change > np.pi / 4:
        return "left"
    return "right" if change < -np.pi / 4 else "straight"


def _pick_goal(
    net: Network,
    start: int,
    goals: list[int],
    rng: np.random.Generator,
    turns: tuple[float, ...] | None,
) -> int:
    """A goal uniformly, or with each turn's weight shared among the goals that make it (a
    junction offering none of the weighted turns falls back to uniform)."""
    if turns is None:
        return goals[int(rng.integers(len(goals)))]
    kinds = [route_turn(net, start, g) for g in goals]
    weights = np.array([turns[TURNS.index(k)] / kinds.count(k) for k in kinds], float)
    if weights.sum() <= 0:
        weights = np.ones(len(goals))
    return goals[int(rng.choice(len(goals), p=weights / weights.sum()))]


def _approach_and_exit(
    net: Network, rng: np.random.Generator, turns: tuple[float, ...] | None = None
) -> tuple[int, int]:
    roadblocks = sorted(g.id for g in net.groups.values() if g.kind == "roadblock")
    junctions = {n.id for n in net.nodes.values() if n.intersection is not None}
    starts = [
        g
        for g in roadblocks
        if net.groups[g].end_node in junctions
        and net.nodes[net.groups[g].start_node].kind == "terminal"
    ]
    if not starts:
        g = roadblocks[int(rng.integers(len(roadblocks)))]
        return g, g
    exits = [g for g in roadblocks if net.nodes[net.groups[g].end_node].kind == "terminal"]
    for _ in range(20):
        start = starts[int(rng.integers(len(starts)))]
        goals = [g for g in exits if net.groups[g].road != net.groups[start].road]
        goal = _pick_goal(net, start, goals, rng, turns)
        try:
            route_groups(net, start, goal)
            return start, goal
        except ValueError:
            continue
    raise ValueError(f"no drivable route in the {net.layout} network")


def _serving_lanes(net: Network, route: list[int]) -> list[int]:
    """Lanes of roadblock ``route[0]`` that the connector group ``route[1]`` leaves from (all
    its lanes when the route ends there)."""
    if len(route) < 2:
        return list(net.groups[route[0]].lanes)
    return sorted({net.lanes[c].predecessors[0] for c in net.groups[route[1]].lanes})


def plan_ego(
    net: Network,
    config: EgoConfig,
    rng: np.random.Generator,
    turns: tuple[float, ...] | None = None,
) -> EgoPlan:
    """Choose a route (its turn weighted by ``turns``, see :class:`MixConfig`) and build the ego
    path from a random start before the junction."""
    start, goal = _approach_and_exit(net, rng, turns)
    route = route_groups(net, start, goal)
    lanes = _serving_lanes(net, route)
    lane = lanes[int(rng.integers(len(lanes)))]
    n_first = len(net.lanes[lane].centerline)
    if len(route) == 1:
        i0 = int(rng.uniform(0.05, 0.35) * n_first)
    else:
        i0 = max(n_first - 1 - int(rng.uniform(40, 110)), 0)
    pieces: list[tuple[np.ndarray, np.ndarray]] = []
    changes = 0
    for k, gid in enumerate(route):
        group = net.groups[gid]
        lo = i0 if k == 0 else 0
        if group.kind == "connector":
            options = sorted(c for c in group.lanes if net.lanes[c].predecessors[0] == lane)
            conn = options[int(rng.integers(len(options)))]
            c = net.lanes[conn].centerline[1:]
            pieces.append((c, np.full(len(c), conn)))
            lane = net.lanes[conn].successors[0]
            continue
        target = lane
        if k + 1 < len(route):
            preds = _serving_lanes(net, route[k:])
            if lane not in preds:
                target = min(preds, key=lambda p: abs(net.lanes[p].index - net.lanes[lane].index))
        a = net.lanes[lane].centerline
        if target != lane:
            b = net.lanes[target].centerline
            span = int(rng.uniform(*config.lane_change_length))
            room = len(a) - 1 - lo - 12
            span = min(span, max(room - 6, 8))
            i1 = lo + 4 + int(rng.integers(0, max(room - span - 4, 1)))
            w = np.clip((np.arange(len(a)) - i1) / span, 0.0, 1.0)
            w = w * w * (3 - 2 * w)
            pts = (1 - w)[:, None] * a + w[:, None] * b
            ids = np.where(w < 0.5, lane, target)
            changes += 1
            lane = target
        else:
            pts, ids = a, np.full(len(a), lane)
        start_i = lo if k == 0 else 1
        pieces.append((pts[start_i:], ids[start_i:]))
    path = np.concatenate([p for p, _ in pieces])
    lane_at = np.concatenate([i for _, i in pieces])
    return EgoPlan(route, path, lane_at.astype(np.int64), changes)


def make_ego(
    plan: EgoPlan, config: EgoConfig, speed_limit: float, rng: np.random.Generator
) -> Follower:
    """The ego as a path follower: index -1, the Pacifica box, a random initial speed."""
    ego = Follower(
        -1,
        plan.path,
        plan.lane_at,
        config.length,
        config.width,
        config.height,
        float(rng.uniform(*config.desired_speed_factor)),
        rear_offset=config.rear_axle_to_center,
    )
    ego.v = float(rng.uniform(*config.initial_speed_factor)) * speed_limit
    ego.s = config.rear_axle_to_center
    return ego


def route_length(plan: EgoPlan) -> float:
    return float(geo.arc_length(plan.path)[-1])
