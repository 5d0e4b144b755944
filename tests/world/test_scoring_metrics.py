"""Hand-built scenes with known answers for every scorer metric (small in-memory maps).

A straight road along +x: roadblock y ∈ [-4, 4] holding one on-route lane y ∈ [-4, 4]; the
centerline is y = 0. States are built analytically (10 Hz, 4 s) and fed to the PDM scorer,
except for the human-filter and PDMS cases, which go through the full score_trajectory path.
Objects are observed over 4 s (v2) and 5 s (PDMS v1.1's observation).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import shapely

from artemis.world.scoring.comfort import comfort_checks, two_frame_extended_comfort
from artemis.world.scoring.config import ScoringConfig
from artemis.world.scoring.map_view import LAYER_LANE, LAYER_ROADBLOCK, DrivableMap
from artemis.world.scoring.metric_cache import MetricCache
from artemis.world.scoring.metrics import PDMScorer, ScoreContext
from artemis.world.scoring.observation import (
    RED_LIGHT,
    Observation,
    OccupancyFrame,
    Path,
    TrackedObject,
)
from artemis.world.scoring.pdm_score import score_trajectory
from artemis.world.scoring.states import AX, HEADING, STATE_SIZE, VX, X, Y, box_polygon

CFG = ScoringConfig()
T = np.arange(41) * 0.1
T_V1 = np.arange(51) * 0.1
ROAD = shapely.box(-100.0, -4.0, 300.0, 4.0)


def states(x: np.ndarray, y: np.ndarray | float = 0.0, ax: np.ndarray | float = 0.0) -> np.ndarray:
    """[41, 11] rear-axle states along x (heading 0), speed from the x increments."""
    out = np.zeros((41, STATE_SIZE))
    out[:, X] = x
    out[:, Y] = y
    out[:, VX] = np.gradient(np.asarray(x, dtype=np.float64) * np.ones(41), 0.1)
    out[:, AX] = ax
    return out


def _observation(times: np.ndarray, objects, lights) -> Observation:
    frames = []
    for t in times:
        tokens, polys = [], []
        for token, _, _, length, width, x_of_t in objects:
            tokens.append(token)
            polys.append(box_polygon(x_of_t(t), 0.0, 0.0, length, width))
        for token, poly in lights:
            tokens.append(token)
            polys.append(poly)
        frames.append(OccupancyFrame(tokens, polys))
    tracked = {o[0]: TrackedObject(o[0], o[1], 0.0, o[2]) for o in objects}
    return Observation(frames, tracked)


def context(objects=(), lights=()) -> ScoreContext:
    """``objects``: (token, kind, velocity, length, width, x(t)) moving along y = 0."""
    dmap = DrivableMap(["rb", "lane"], [LAYER_ROADBLOCK, LAYER_LANE], [ROAD, ROAD])
    centerline = Path(np.array([[-100.0, 0.0, 0.0], [300.0, 0.0, 0.0]]))
    return ScoreContext(
        _observation(T, objects, lights),
        centerline,
        ["lane"],
        dmap,
        pdms_observation=_observation(T_V1, objects, lights),
    )


def score(ego: np.ndarray | list[np.ndarray], ctx: ScoreContext, cfg=CFG) -> dict:
    batch = np.stack(ego) if isinstance(ego, list) else ego[None]
    return {k: v[-1] for k, v in PDMScorer(cfg).score(batch, ctx).items()}


CRUISE = states(10.0 * T)


def test_at_fault_frontal_collision_scores_zero():
    lead = ("lead", "vehicle", (2.0, 0.0), 4.5, 2.0, lambda t: 20.0 + 2.0 * t)
    out = score(CRUISE, context([lead]))
    assert out["no_at_fault_collisions"] == 0.0
    assert out["pdm_score"] == 0.0


def test_rear_ended_while_stopped_is_not_at_fault():
    chaser = ("chaser", "vehicle", (10.0, 0.0), 4.5, 2.0, lambda t: -20.0 + 10.0 * t)
    out = score(states(np.zeros(41)), context([chaser]))
    assert out["no_at_fault_collisions"] == 1.0


def test_static_object_hit_scores_half():
    cone = ("cone", "traffic_cone", (0.0, 0.0), 0.5, 0.5, lambda t: 20.0)
    assert score(CRUISE, context([cone]))["no_at_fault_collisions"] == 0.5


def test_leaving_the_drivable_area():
    drift = states(10.0 * T, y=np.clip(T - 1.0, 0.0, None) * 4.0)  # y reaches 12 m
    out = score(drift, context())
    assert out["drivable_area_compliance"] == 0.0
    assert score(CRUISE, context())["drivable_area_compliance"] == 1.0


def test_time_to_collision_violation_without_collision():
    # Braking at 2.5 m/s² from 10 m/s stops the front bumper at 24.05 m, short of a parked
    # car whose rear is at 24.5 m; the box projected 0.9 s ahead at the current speed reaches it.
    braking = states(10.0 * T - 1.25 * T**2)
    parked = ("parked", "vehicle", (0.0, 0.0), 4.0, 2.0, lambda t: 26.5)
    out = score(braking, context([parked]))
    assert out["no_at_fault_collisions"] == 1.0
    assert out["time_to_collision_within_bound"] == 0.0
    far = ("parked", "vehicle", (0.0, 0.0), 4.0, 2.0, lambda t: 30.0)
    assert score(braking, context([far]))["time_to_collision_within_bound"] == 1.0


def test_pdms_ttc_checks_every_step_against_the_5s_observation():
    # Cruising at 10 m/s, the front bumper reaches 44.05 m at 4 s; a car parked with its rear at
    # 48 m is never hit. v2 projects the box 0.9 s ahead from steps 0..31 only (front <= 44.05 m);
    # v1.1 does so from every step 0..40, and from 3.5 s on the projection reaches 48 m.
    parked = ("parked", "vehicle", (0.0, 0.0), 4.0, 2.0, lambda t: 50.0)
    out = score(CRUISE, context([parked]))
    assert out["no_at_fault_collisions"] == 1.0
    assert out["time_to_collision_within_bound"] == 1.0
    assert out["time_to_collision_within_bound_v1"] == 0.0
    cleared = ("parked", "vehicle", (0.0, 0.0), 4.0, 2.0, lambda t: 56.0)  # rear at 54 > 53.05
    assert score(CRUISE, context([cleared]))["time_to_collision_within_bound_v1"] == 1.0
    short = dataclasses.replace(context([parked]), pdms_observation=_observation(T, [parked], []))
    with pytest.raises(ValueError, match="needs an observation of 50 steps, it has 41"):
        score(CRUISE, short)


def test_pdms_columns_use_the_v1_ttc():
    plan = np.column_stack([10.0 * np.arange(1, 9) * 0.5, np.zeros(8), np.zeros(8)])
    parked = ("parked", "vehicle", (0.0, 0.0), 4.0, 2.0, lambda t: 50.0)
    cache = _cache(plan, context([parked]))
    row = score_trajectory(cache, plan, CFG)
    assert row["time_to_collision_within_bound"] == 1.0
    assert row["pdms_time_to_collision_within_bound"] == 0.0
    stale = _cache(plan, dataclasses.replace(context([parked]), pdms_observation=None))
    with pytest.raises(ValueError, match=r"no PDMS v1\.1 observation"):
        score_trajectory(stale, plan, CFG)


def _with_history(ctx: ScoreContext) -> ScoreContext:
    past = states(10.0 * (T - 1.5))[:14]  # cruising over -1.5 .. -0.2 s
    return dataclasses.replace(ctx, history_states=past)


def test_jerk_breaks_comfort():
    # a(t) = 1.55 (t - 2)² - 3.9 stays inside (-4.05, 2.40) m/s² but its slope reaches 6.2 m/s³.
    ax = 1.55 * (T - 2.0) ** 2 - 3.9
    jerky = states(10.0 * T, ax=ax)
    checks = comfort_checks(jerky[None], 0.1, CFG.comfort, CFG.vehicle)[0]
    lon_accel, lat_accel, _, lon_jerk = checks[:4]
    assert lon_accel and lat_accel and not lon_jerk
    ctx = _with_history(context())
    assert score(jerky, ctx)["comfort"] == 0.0  # PDMS v1.1 filters
    assert score(jerky, ctx)["history_comfort"] == 0.0  # EPDMS v2 filters, with the past
    assert score(CRUISE, ctx)["comfort"] == 1.0
    assert score(CRUISE, ctx)["history_comfort"] == 1.0


def test_pdms_comfort_uses_whole_signal_windows():
    # A 0.5 Hz oscillation: v2's short windows see its 2π m/s³ jerk, v1.1's 41-sample one not.
    wobble = states(10.0 * T, ax=2.0 * np.sin(np.pi * T))
    assert score(wobble, context())["comfort"] == 1.0
    v2 = dataclasses.replace(CFG, pdms_comfort=CFG.comfort)
    assert score(wobble, context(), v2)["comfort"] == 0.0


def test_progress_ratio_against_the_reference():
    reference, slow = states(10.0 * T), states(5.0 * T)  # 40 m vs 20 m
    out = PDMScorer(CFG).score(np.stack([reference, slow]), context())
    assert out["ego_progress"][1] == pytest.approx(0.5, abs=1e-9)
    assert out["ego_progress_v1"][1] == pytest.approx(0.5, abs=1e-9)
    assert out["ego_progress"][0] == 1.0


def test_red_light_crossing():
    light = (f"{RED_LIGHT}_7", shapely.box(30.0, -4.0, 34.0, 4.0))
    out = score(CRUISE, context(lights=[light]))
    assert out["traffic_light_compliance"] == 0.0
    assert out["no_at_fault_collisions"] == 1.0  # lights are not collisions
    stop = states(np.minimum(10.0 * T, 20.0))
    assert score(stop, context(lights=[light]))["traffic_light_compliance"] == 1.0


@pytest.mark.parametrize(("steps_off", "expected"), [(19, 1.0), (20, 0.0), (41, 0.0)])
def test_lane_keeping_fails_after_two_seconds_off_centerline(steps_off, expected):
    y = np.where(np.arange(41) < steps_off, 1.0, 0.0)  # 1 m off, > 0.5 m
    assert score(states(10.0 * T, y=y), context())["lane_keeping"] == expected


def test_extended_comfort_on_inconsistent_plans():
    previous = states(10.0 * (T + 0.5))  # plan of 0.5 s earlier, shifted onto the same clock
    consistent = two_frame_extended_comfort(CRUISE, previous, 5, 0.1, CFG.comfort, CFG.vehicle)
    brake = np.where(T > 1.0, -3.0, 0.0)
    braking = states(10.0 * T, ax=brake)
    inconsistent = two_frame_extended_comfort(braking, previous, 5, 0.1, CFG.comfort, CFG.vehicle)
    assert (consistent, inconsistent) == (1.0, 0.0)


def _cache(human_future: np.ndarray, ctx: ScoreContext | None = None) -> MetricCache:
    initial = np.zeros(STATE_SIZE)
    initial[VX] = 10.0
    pdm = np.zeros((51, 3))
    pdm[:, 0] = 10.0 * np.arange(51) * 0.1
    ctx = context() if ctx is None else ctx
    return MetricCache("tok", "log", 0.0, initial, pdm, human_future, ctx)


def test_human_filter_lifts_a_metric_the_human_also_fails():
    steps = np.arange(1, 9) * 0.5
    off_road = np.column_stack([10.0 * steps, np.clip(steps - 1.0, 0, None) * 5.0, 0 * steps])
    on_road = np.column_stack([10.0 * steps, 0 * steps, 0 * steps])
    assert score_trajectory(_cache(on_road), off_road, CFG)["drivable_area_compliance"] == 0.0
    lifted = score_trajectory(_cache(off_road), off_road, CFG)
    assert lifted["drivable_area_compliance"] == 1.0
    assert lifted["pdms_drivable_area_compliance"] == 0.0  # PDMS v1.1 has no human filter
    no_filter = dataclasses.replace(
        CFG, metrics=dataclasses.replace(CFG.metrics, human_penalty_filter=False)
    )
    assert (
        score_trajectory(_cache(off_road), off_road, no_filter)["drivable_area_compliance"] == 0.0
    )


def test_heading_is_the_state_heading():
    # Guard for the helper: every state drives along +x.
    assert np.all(CRUISE[:, HEADING] == 0.0)
