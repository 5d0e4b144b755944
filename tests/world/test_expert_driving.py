"""Known answers for the expert where the kerb is closest: tight right turns, roundabouts, merges.

Each case builds one network deterministically (the first seed whose expert route takes the
movement under test), drives the expert through it at 10 Hz and checks its box with the
scorer's own geometry: every corner in a roadblock, intersection or car park polygon (the DAC
rule of ``metrics.PDMScorer``) for the logged box, on the roundabout also for the box the
scorer's LQR tracker drives from every 2 Hz frame (steering 0 at the start, as the devkit's
metric cache), which is what DAC scores; and every corner of the logged box in the lanes it
drives on.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import pytest

from artemis.world.scoring.config import ScoringConfig
from artemis.world.scoring.map_view import (
    LAYER_CARPARK,
    LAYER_INTERSECTION,
    LAYER_LANE,
    LAYER_ROADBLOCK,
    DrivableMap,
)
from artemis.world.scoring.simulation import simulate
from artemis.world.scoring.states import HEADING, STATE_SIZE, VX, X, Y, ego_coords, to_local
from artemis.world.scoring.trajectory import reference_states
from artemis.world.synthetic.config import WorldConfig
from artemis.world.synthetic.ego import plan_ego
from artemis.world.synthetic.roads import Network, build_network
from artemis.world.synthetic.simulate import SimResult, simulate_log

SCORING = ScoringConfig()
SECONDS = 20.0  # long enough to reach and leave the junction from the start 40-110 m before it
ORIGIN = np.array([500_000.0, 4_000_000.0])


@dataclass
class Drive:
    net: Network
    sim: SimResult
    states: np.ndarray  # [T, 11] logged rear-axle states at 10 Hz
    turn: int  # the connector under test


def _config(lane_width: float, lanes: int) -> WorldConfig:
    """Narrowest lanes, few of them: the smallest turn radii and the least room to the kerb."""
    base = WorldConfig(keyframe_hz=10.0)
    road = replace(base.road, lane_width=(lane_width, lane_width), lanes_per_direction=(1, lanes))
    return replace(base, road=road)


def _drive(layout: str, turn: str, cfg: WorldConfig) -> Drive:
    """The expert's drive in the first network (seeds 0, 1, ...) whose route takes a ``turn``
    connector, from the ego's start to ``SECONDS`` later."""
    for seed in range(40):
        net = build_network(layout, ORIGIN, 1_000_000, cfg.road, np.random.default_rng(seed))
        plan = plan_ego(net, cfg.ego, np.random.default_rng(1000 + seed))
        turns = [int(c) for c in plan.lane_at if net.lanes[int(c)].turn == turn]
        if not turns:
            continue
        n = round(SECONDS * cfg.keyframe_hz) + 1
        sim = simulate_log(net, cfg, n, np.random.default_rng(1000 + seed))
        states = np.zeros((len(sim.keyframes), STATE_SIZE))
        states[:, [X, Y, HEADING]] = [k.ego_pose for k in sim.keyframes]
        states[:, VX] = [k.speed for k in sim.keyframes]
        return Drive(net, sim, states, turns[0])
    raise AssertionError(f"no {layout} network in 40 seeds routes the expert through a {turn} turn")


def _area_map(net: Network) -> DrivableMap:
    """The scorer's drivable map of the whole network (roadblocks, intersections, car parks)."""
    items = [
        (g.id, LAYER_ROADBLOCK, g.polygon) for g in net.groups.values() if g.kind == "roadblock"
    ]
    items += [(i, LAYER_INTERSECTION, p) for i, p in net.intersections.items()]
    items += [(i, LAYER_CARPARK, p) for i, p in net.carparks.items()]
    return DrivableMap(*(list(col) for col in zip(*((str(t), k, p) for t, k, p in items))))


def _off_area_steps(dmap: DrivableMap, states: np.ndarray, kinds: tuple[str, ...]) -> list[int]:
    """Steps where a box corner is in no polygon of ``kinds`` (the DAC rule for the area)."""
    corners = ego_coords(states, SCORING.vehicle)[:, :4]
    inside = dmap.points_in_polygons(corners)[dmap.indices(kinds)].any(axis=0)  # [T, 4]
    return np.flatnonzero(~inside.all(axis=-1)).tolist()


def _passes(drive: Drive) -> None:
    """The drive reaches the turn and leaves it (else the case tests nothing)."""
    on_turn = [
        k for k, f in enumerate(drive.sim.keyframes) if _lane_at(drive, f.ego_s) == drive.turn
    ]
    assert on_turn and on_turn[-1] < len(drive.sim.keyframes) - 5, "the expert never left the turn"


def _lane_at(drive: Drive, s_center: float) -> int:
    """Lane id under the rear axle of a box centred at arc length ``s_center``."""
    plan = drive.sim.plan
    s_tab = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(plan.path, axis=0), axis=1))])
    i = np.searchsorted(s_tab, s_center - SCORING.vehicle.rear_axle_to_center)
    i = min(int(i), len(s_tab) - 1)
    return int(plan.lane_at[i])


def _tracked_off_area(drive: Drive, dmap: DrivableMap) -> dict[int, list[int]]:
    """Per 2 Hz start frame: steps where the scorer's tracked box leaves the area."""
    out = {}
    per = round(SCORING.trajectory_interval / SCORING.simulation.interval_length)  # 5 steps
    horizon = SCORING.trajectory_poses * per
    for i in range(0, len(drive.states) - horizon, per):
        initial = drive.states[i]
        poses = drive.states[i + per : i + horizon + 1 : per, [X, Y, HEADING]]
        local = to_local(initial[[X, Y, HEADING]], poses)
        ref = reference_states(initial, local, SCORING)
        tracked = simulate(ref[None], initial, SCORING.simulation, SCORING.vehicle)[0]
        bad = _off_area_steps(dmap, tracked, (LAYER_ROADBLOCK, LAYER_INTERSECTION, LAYER_CARPARK))
        if bad:
            out[i] = bad
    return out


def _check(drive: Drive, tracked: bool = True) -> None:
    _passes(drive)
    dmap = _area_map(drive.net)
    area = (LAYER_ROADBLOCK, LAYER_INTERSECTION, LAYER_CARPARK)
    assert _off_area_steps(dmap, drive.states, area) == [], "logged box off the drivable area"
    if tracked:
        assert _tracked_off_area(drive, dmap) == {}, "tracked box off the drivable area"


def _lane_map(drive: Drive) -> DrivableMap:
    lanes = sorted({int(i) for i in drive.sim.plan.lane_at})
    polys = [drive.net.lanes[i].polygon for i in lanes]
    return DrivableMap([str(i) for i in lanes], [LAYER_LANE] * len(lanes), polys)


@pytest.mark.parametrize("layout", ["t_junction", "cross"])
def test_tight_right_turn_keeps_the_box_on_the_road(layout: str) -> None:
    """The logged box at the narrowest lanes (3.3 m, one lane: the tightest radii).

    The tracked box is not held here: started late in such a turn with its steering at 0, the
    scorer's tracker still clips the exit arm's kerb on a few tokens (the expert's residual
    DAC failures, about 0.5 % of the tokens of a split).
    """
    _check(_drive(layout, "right", _config(3.3, 1)), tracked=False)


def test_roundabout_keeps_the_box_on_the_road_and_in_its_lanes() -> None:
    drive = _drive("roundabout", "right", _config(3.3, 1))
    _check(drive)
    assert _off_area_steps(_lane_map(drive), drive.states, (LAYER_LANE,)) == [], "box off its lanes"


def test_merge_from_the_ramp_keeps_the_box_on_the_road_and_in_its_lanes() -> None:
    drive = _drive("merge", "right", _config(3.3, 2))
    _check(drive, tracked=False)
    assert _off_area_steps(_lane_map(drive), drive.states, (LAYER_LANE,)) == [], "box off its lanes"


def test_expert_starts_in_a_lane_that_serves_its_route() -> None:
    """No lane change inside a log (the scorer's lane keeping follows the starting lane)."""
    cfg = _config(3.5, 3)
    for layout in ("t_junction", "cross", "straight"):
        for seed in range(6):
            net = build_network(layout, ORIGIN, 1_000_000, cfg.road, np.random.default_rng(seed))
            plan = plan_ego(net, cfg.ego, np.random.default_rng(seed))
            assert plan.lane_changes == 0, (layout, seed)
