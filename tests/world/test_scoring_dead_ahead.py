"""TTC of a track dead ahead (issue 32): nuPlan's relative angle is the arccos of the unclipped
dot product, so where rounding puts it just above 1 the angle is NaN, the track is neither
ahead nor behind, and outside an intersection or a multi-lane position the devkit's TTC adds it
to the proposal's ignored tracks instead of scoring 0.

On a generated token (seed 4, constant velocity into a static object on the lane's centre
line) our scorer clipped the product to 1, called the track ahead and scored TTC 0 where the
devkit scored 1. Matching it takes the same bits at that check, so the scorer also reads the ego
status as float32 and samples references at the devkit's microsecond timestamps, and our
constant-velocity planner plans navsim's agent's float32 poses; that token is regenerated
and scored here (the devkit's values pinned). The other cases are built by hand: a straight
lane along a heading ``h`` with a static box centred on the ego's path; the first (step,
projection) whose projected box touches it decides, and the expected TTC follows from
nuPlan's formula at that check.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely

from artemis.world.navsim.scene import SceneLoader
from artemis.world.scoring.config import ScoringConfig
from artemis.world.scoring.evaluate import NAVTEST_FILTER
from artemis.world.scoring.map_view import LAYER_LANE, LAYER_ROADBLOCK, DrivableMap
from artemis.world.scoring.metric_cache import build_metric_cache
from artemis.world.scoring.metrics import PDMScorer, ScoreContext
from artemis.world.scoring.observation import Observation, OccupancyFrame, Path, TrackedObject
from artemis.world.scoring.pdm_score import score_trajectory
from artemis.world.scoring.planners import ConstantVelocityPlanner
from artemis.world.scoring.states import (
    FRONT_LEFT,
    HEADING,
    STATE_SIZE,
    VX,
    X,
    Y,
    box_polygon,
    ego_coords,
    relative_angle,
)
from artemis.world.synthetic.config import WorldConfig
from artemis.world.synthetic.generate import generate_log, register_split, write_all_maps

CFG = ScoringConfig()
SPEED = 10.0
ORIGIN = (371940.62857749214, 602985.270558245)  # the generated token's map coordinates


def nuplan_dot(ego_xyh, agent_xy) -> float:
    """``get_agent_relative_angle``'s dot product, as nuPlan computes it."""
    agent_vector = np.array([agent_xy[0] - ego_xyh[0], agent_xy[1] - ego_xyh[1]])
    ego_vector = np.array([np.cos(ego_xyh[2]), np.sin(ego_xyh[2])])
    return float(np.dot(ego_vector, agent_vector / np.linalg.norm(agent_vector)))


def test_relative_angle_is_nan_where_nuplans_dot_product_exceeds_one():
    # The decisive check of the generated token: step 18 of constant velocity, the box's centroid.
    ego = np.array([371954.433275552, 602987.3313687132, 0.1481889156094618])
    centroid = np.array([371967.14741005906, 602989.2293762884])
    if nuplan_dot(ego, centroid) <= 1.0:
        pytest.skip("this platform's cos/sin round the token's dot product to <= 1")
    assert math.isnan(relative_angle(ego, centroid))
    assert math.isnan(relative_angle(ego, ego[:2]))  # coincident: 0/0, as nuPlan
    assert relative_angle(np.array([0.0, 0.0, 0.0]), np.array([5.0, 0.0])) == 0.0
    assert relative_angle(np.array([0.0, 0.0, 0.0]), np.array([-5.0, 0.0])) == math.pi


def _case(heading: float, distance: float):
    """Ego states at 10 m/s along ``heading`` and a static 1 m box centred ``distance`` ahead."""
    c, s = math.cos(heading), math.sin(heading)
    t = np.arange(41) * 0.1
    states = np.zeros((1, 41, STATE_SIZE))
    states[0, :, X] = ORIGIN[0] + SPEED * t * c
    states[0, :, Y] = ORIGIN[1] + SPEED * t * s
    states[0, :, HEADING] = heading
    states[0, :, VX] = SPEED
    box = box_polygon(ORIGIN[0] + distance * c, ORIGIN[1] + distance * s, heading, 1.0, 1.0)
    frames = [OccupancyFrame(["box"], [box]) for _ in range(41)]
    observation = Observation(frames, {"box": TrackedObject("box", "barrier", heading, (0, 0))})
    lane = shapely.affinity.rotate(
        shapely.box(-50.0, -4.0, 150.0, 4.0), heading, origin=(0, 0), use_radians=True
    )
    lane = shapely.affinity.translate(lane, *ORIGIN)
    dmap = DrivableMap(["rb", "lane"], [LAYER_ROADBLOCK, LAYER_LANE], [lane, lane])
    line = Path(np.array([[*ORIGIN, heading], [ORIGIN[0] + 150 * c, ORIGIN[1] + 150 * s, heading]]))
    return states, box, ScoreContext(observation, line, ["lane"], dmap)


def _first_check(states: np.ndarray, box: shapely.Polygon) -> tuple[int, int]:
    """The first (step, projection offset) whose projected ego box touches ``box``, in the
    devkit's order (steps outer, offsets 0, 3, 6, 9 inner)."""
    coords = ego_coords(states[0], CFG.vehicle)
    for t in range(32):
        for k in (0, 3, 6, 9):
            ring = coords[t].copy()
            ring[4] = ring[FRONT_LEFT]
            shift = (
                SPEED
                * k
                * 0.1
                * np.array([math.cos(states[0, t, HEADING]), math.sin(states[0, t, HEADING])])
            )
            if shapely.Polygon(ring + shift).intersects(box):
                return t, k
    raise AssertionError("the ego never approaches the box")


def test_ttc_ignores_a_dead_ahead_track_whose_angle_rounds_to_nan():
    outcomes = set()
    for i in range(40):
        heading = 0.1 + 0.0137 * i
        states, box, ctx = _case(heading, 30.0 + 0.37 * i)
        t, _ = _first_check(states, box)
        ego = states[0, t, [X, Y, HEADING]]
        nan = nuplan_dot(ego, np.array(box.centroid.coords[0])) > 1.0
        ttc = PDMScorer(CFG).score(states, ctx)["time_to_collision_within_bound"][0]
        assert ttc == (1.0 if nan else 0.0), (heading, t)
        outcomes.add(nan)
    assert outcomes == {True, False}  # both kinds of rounding occur among the cases


# The generated token, as `artemis world generate --split s4 --seed 4 --scenes 8` writes its
# log 7, and the devkit's sub-metrics for navsim's constant-velocity agent on them.
GENERATED = ("s4", 4, 8, 7)
OFFICIAL = {
    token: {
        "no_at_fault_collisions": 0.0,
        "drivable_area_compliance": 1.0,
        "driving_direction_compliance": 1.0,
        "traffic_light_compliance": 1.0,
        "ego_progress": 1.0,
        "time_to_collision_within_bound": 1.0,
        "lane_keeping": 1.0,
        "history_comfort": 1.0,
    }
    for token in ("e87f46bead3c2706", "c725b8a2edcadee0")
}


def test_generated_tokens_score_as_the_devkit(tmp_path):
    split, seed, scenes, index = GENERATED
    config = WorldConfig()
    registry = register_split(tmp_path, split, seed, scenes, config)
    generate_log(tmp_path, split, seed, index, config, sensors=False)
    write_all_maps(tmp_path, registry)
    loader = SceneLoader(tmp_path, split, NAVTEST_FILTER)
    missing = sorted(set(OFFICIAL) - set(loader.tokens))
    assert not missing, f"the generator no longer writes {missing}: re-pin them from the devkit"
    for token, want in OFFICIAL.items():
        scene = loader.get_scene(token)
        cache = build_metric_cache(scene, CFG)
        row = score_trajectory(cache, ConstantVelocityPlanner(CFG).plan(scene, cache), CFG)
        assert {k: row[k] for k in want} == want, token
