"""scripts/agreement_sweep.py (issue 32): its pieces, and a slice of the sweep against the official
NAVSIM devkit.

The slice generates two logs (a cross with a left turn, a merge; their traffic densities
differ), scores the first tokens with human, constant velocity and every adversarial family,
with the human filter on and off, and holds every sub-metric of every token to the devkit's
within 1e-6; non-finite plans must be refused by both, out-of-range ones by ours. It is skipped,
with its reason, where ``ARTEMIS_NAVSIM_PYTHON`` names no devkit python (.ci/run builds one).
"""

from __future__ import annotations

import json
import math
import os
import sys
from pathlib import Path

import numpy as np
import pytest
from script_loader import SCRIPTS, load_script

sys.path.insert(0, str(SCRIPTS))

from artemis.world.layouts import LAYOUTS
from artemis.world.scoring.trajectory import MAX_POSE_M
from artemis.world.synthetic.config import TURNS

compare = load_script("agreement_compare")
planners = load_script("agreement_planners")
sweep = load_script("agreement_sweep")
merging = load_script("agreement_merge")

ENV_VAR = "ARTEMIS_NAVSIM_PYTHON"
SKIP_REASON = (
    f"the official NAVSIM devkit is not configured: set {ENV_VAR} to the python of an "
    "environment where navsim and nuplan-devkit import (scripts/install_navsim_agent.sh adds "
    "this project); .ci/run builds one"
)
PYTHON = os.environ.get(ENV_VAR) or None
SLICE_TOKENS = 12


def test_compare_reports_max_differences_and_every_mismatch():
    ours = {"a": {"m": 1.0, "n": math.nan}, "b": {"m": 0.5, "n": 2.0}, "c": {"m": 1.0, "n": 1.0}}
    official = {"a": {"m": 1.0, "n": None}, "b": {"m": 0.5 + 1e-9, "n": math.nan}}
    worst, found = compare.compare(ours, official, {"m": "m", "n": "n"}, 1e-6)
    assert worst["m"] == pytest.approx(1e-9) and worst["n"] is None  # None: a NaN on one side
    assert {(f["token"], f["metric"]) for f in found} == {("b", "n"), ("c", "valid")}
    running = {"m": 0.0}
    compare.merge_worst(running, worst)
    assert running == {"m": pytest.approx(1e-9), "n": None}


def test_mixes_cover_every_layout_turn_and_density():
    mixes = sweep.plan_mixes(3, LAYOUTS)
    assert {m.layout for m in mixes} == set(LAYOUTS)
    assert {m.turn for m in mixes if m.layout in sweep.JUNCTIONS} == set(TURNS)
    for layout in LAYOUTS:
        assert {m.density for m in mixes if m.layout == layout} == set(sweep.DENSITIES)
    assert sum(mixes.values()) == 3 * (3 + 3 * 3)
    one = sweep.plan_mixes(1, LAYOUTS)  # a log per (layout, turn), densities still spread
    assert {m.density for m in one} == set(sweep.DENSITIES)


class _Cache:
    """The parts of a metric cache the adversarial families read, on a straight road."""

    def __init__(self, token: str):
        from artemis.world.scoring.observation import Observation, OccupancyFrame, Path
        from artemis.world.scoring.states import box_polygon

        self.token = token
        self.initial_state = np.zeros(11)
        self.initial_state[3] = 8.0
        lead = box_polygon(20.0, 0.0, 0.0, 4.5, 2.0)
        side = box_polygon(5.0, 3.5, 0.0, 4.5, 2.0)
        frames = [OccupancyFrame(["lead", "side"], [lead, side]) for _ in range(51)]
        objects = {t: type("Obj", (), {"is_agent": True})() for t in ("lead", "side")}
        centerline = Path(np.array([[-10.0, 0.0, 0.0], [500.0, 0.0, 0.0]]))
        self.context = type(
            "Ctx", (), {"observation": Observation(frames, objects), "centerline": centerline}
        )()


def test_adversarial_plans_are_in_range_float32_and_reach_their_edge_cases():
    config = sweep.ScoringConfig()
    seen: dict[str, set] = {}
    for i in range(200):
        cache = _Cache(f"{i:016x}")
        for family, variants in planners.FAMILIES.items():
            name, poses = planners.adversarial_plan(variants, cache, config)
            seen.setdefault(family, set()).add(name)
            assert poses.shape == (8, 3) and np.isfinite(poses).all()
            assert np.abs(poses[:, :2]).max() <= MAX_POSE_M
            assert np.array_equal(poses, poses.astype(np.float32).astype(np.float64))
    assert seen == {f: {n for n, _ in v} for f, v in planners.FAMILIES.items()}  # all drawn
    cache = _Cache("0")
    rear = dict(planners.FAMILIES["adv-collide"])["rear-end"](cache, config)
    assert np.hypot(rear[-1, 0] - (20.0 + 0.0 - 1.461), rear[-1, 1]) < 0.5  # into the lead car
    side = dict(planners.FAMILIES["adv-collide"])["side"](cache, config)
    assert side[-1, 1] == pytest.approx(3.5, abs=0.1)  # into the neighbour
    back = dict(planners.FAMILIES["adv-stop"])["reverse-2mps"](cache, config)
    assert back[-1, 0] == pytest.approx(-8.0)
    assert (
        planners.pick("abc", planners.FAMILIES["adv-speed"])[0]
        == planners.pick("abc", planners.FAMILIES["adv-speed"])[0]
    )


def test_the_devkit_job_is_dealt_by_planner():
    """The shards hold every planner once, in turn, and the rest of the job unchanged."""
    job = {"split": "s", "filters": [True, False], "tokens": ["a", "b"]}
    job["planners"] = {f"p{i}": f"p{i}.json" for i in range(5)}
    shards = sweep.shard_job(job, 2)
    assert [list(s["planners"]) for s in shards] == [["p0", "p2", "p4"], ["p1", "p3"]]
    assert all(
        {k: v for k, v in s.items() if k != "planners"}
        == {k: v for k, v in job.items() if k != "planners"}
        for s in shards
    )
    assert [list(s["planners"]) for s in sweep.shard_job(job, 9)] == [[f"p{i}"] for i in range(5)]
    assert sweep.shard_job(job, 1) == [job]
    with pytest.raises(ValueError, match="shards"):
        sweep.shard_job(job, 0)


def _chunk(seed: int, tokens: int, worst_ep: float | None, mismatches: list) -> dict:
    per = {"tokens": tokens, "refused_ours": 0, "refused_official": 0, "refused_by_one_side": []}
    return {
        "command": f"scripts/agreement_sweep.py --out /tmp/x --seed {seed}",
        "seed": seed,
        "tolerance": 1e-6,
        "planners": ["human"],
        "comparisons": {"epdms_filter_on": {"ego_progress": worst_ep, "score": 0.0}},
        "per_planner": {"human": {"filter_on": per}},
        "variants": {},
        "sub_metrics_below_1": {"human": {"ego_progress": tokens // 2}},
        "mismatches": mismatches,
        "generated": {
            "logs": 2,
            "tokens": tokens,
            "mixes": {"cross-left-dense": {"logs": 2, "tokens": tokens}},
        },
        "refusals": {"non_finite": {"plans": {}}},
        "seconds": 10,
    }


def test_chunks_merge_into_one_summary(tmp_path: Path):
    """Chunks of the long sweep (distinct seeds) merge: max differences, summed counts, every
    mismatch; chunks whose worlds could overlap, or that differ in planners, are refused."""
    mismatch = {"token": "t", "metric": "ego_progress", "ours": 1.0, "official": 0.5}
    a, b = _chunk(32000, 30, 1e-9, []), _chunk(33000, 20, 3e-9, [mismatch])
    merged = merging.merge([a, b])
    assert merged["comparisons"]["epdms_filter_on"] == {"ego_progress": 3e-9, "score": 0.0}
    assert merged["generated"]["tokens"] == 50 and merged["generated"]["logs"] == 4
    assert merged["generated"]["mixes"]["cross-left-dense"] == {"logs": 4, "tokens": 50}
    assert merged["per_planner"]["human"]["filter_on"]["tokens"] == 50
    assert merged["sub_metrics_below_1"]["human"]["ego_progress"] == 25
    assert merged["mismatches"] == [mismatch] and merged["seconds"] == 20
    assert [c["seed"] for c in merged["chunks"]] == [32000, 33000]
    infinite = merging.merge([a, _chunk(34000, 5, None, [])])
    assert infinite["comparisons"]["epdms_filter_on"]["ego_progress"] is None  # NaN on one side
    with pytest.raises(merging.MergeError, match="overlap"):
        merging.merge([a, _chunk(32500, 5, 0.0, [])])
    with pytest.raises(merging.MergeError, match="records no seed"):
        merging.merge([a, {k: v for k, v in b.items() if k != "seed"}])
    with pytest.raises(merging.MergeError, match="planners"):
        merging.merge([a, _chunk(35000, 5, 0.0, []) | {"planners": ["bundle"]}])
    paths = []
    for i, chunk in enumerate((a, b)):
        paths.append(tmp_path / f"chunk{i}.json")
        paths[-1].write_text(json.dumps(chunk))
    assert merging.main([*map(str, paths), "--out", str(tmp_path / "all.json")]) == 0
    assert json.loads((tmp_path / "all.json").read_text())["generated"]["tokens"] == 50
    assert merging.main([str(paths[0]), str(paths[0]), "--out", str(tmp_path / "x.json")]) == 2


@pytest.mark.slow
@pytest.mark.skipif(PYTHON is None, reason=SKIP_REASON)
def test_slice_agrees_with_the_official_devkit(tmp_path: Path):
    adversarial = ",".join(planners.FAMILIES)
    args = ["--out", str(tmp_path), "--layouts", "cross,merge", "--turns", "left"]
    args += ["--max-tokens", str(SLICE_TOKENS), "--no-sensors", "--no-navsim-agents"]
    args += ["--planners", f"human,constant-velocity,{adversarial}", "--seed", "32100"]
    code = sweep.main(args)
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["mismatches"] == [], summary["mismatches"][:10]
    assert code == 0
    assert summary["generated"]["tokens"] == SLICE_TOKENS
    for comparison, worst in summary["comparisons"].items():
        for metric, value in worst.items():
            assert value is not None and value <= 1e-6, (comparison, metric, value)
    for planner, settings in summary["per_planner"].items():
        for key, setting in settings.items():
            assert setting["tokens"] == SLICE_TOKENS, (planner, key)
            assert not setting["refused_by_one_side"], (planner, key)
    non_finite = summary["refusals"]["non_finite"]
    assert set(non_finite["ours_refused"]) == set(non_finite["plans"])
    assert set(non_finite["official_script"]["tokens_failed"]) == set(non_finite["plans"])
    assert non_finite["official_script"]["exit_code"] != 0  # the devkit's run aborts
    assert non_finite["ours_cli"]["exit_code"] == 2
    assert "non-finite values" in non_finite["ours_cli"]["message"]
    out_of_range = summary["refusals"]["out_of_range"]
    assert set(out_of_range["ours_refused"]) == set(out_of_range["plans"])
    assert "out of range" in out_of_range["ours_cli"]["message"]
    assert out_of_range["official_script"]["tokens_scored"] == sorted(out_of_range["plans"])


# A mismatch the medium sweep found (docs/scoring-agreement.md): the rear-end plan at a dense
# crossing, TTC 1 in ours (one ulp of ego heading) where the devkit scores 0 at any BLAS thread
# count; the devkit's row, pinned.
SWEEP_TOKEN = ("cross", "straight", "dense", 32002, "b632a95083150c6d", "cross-straight-dense")
SWEEP_OFFICIAL = {
    "no_at_fault_collisions": 0.0,
    "drivable_area_compliance": 1.0,
    "driving_direction_compliance": 1.0,
    "traffic_light_compliance": 1.0,
    "ego_progress": 1.0,
    "time_to_collision_within_bound": 0.0,
    "lane_keeping": 1.0,
    "history_comfort": 1.0,
}


# A mismatch of the 3,000-token sweep's third chunk: 40 m/s straight through a sparse crossing,
# DAC and DDC 0 in ours where the devkit scores 1. The plan runs 110 m ahead, out of the drivable
# map's 100 m box: ours was boxed around the rear axle, the devkit's around the ego's centre
# (1.46 m ahead), which takes in six more polygons. The devkit's row, pinned.
FAST_TOKEN = ("cross", "straight", "sparse", 42005, "27ef1563d5eee6f1", "cross-straight-sparse+")
FAST_OFFICIAL = {
    "no_at_fault_collisions": 0.0,
    "drivable_area_compliance": 1.0,
    "driving_direction_compliance": 1.0,
    "traffic_light_compliance": 1.0,
    "ego_progress": 1.0,
    "time_to_collision_within_bound": 0.0,
    "lane_keeping": 1.0,
    "history_comfort": 0.0,
}


def _sweep_token(tmp_path: Path, pinned: tuple, family: str):
    """The metric cache of a pinned sweep token (its mix's split regenerated under the sweep's
    name for it, which sets the map's band) and its family's plan."""
    from artemis.world.navsim.scene import SceneLoader
    from artemis.world.scoring.evaluate import NAVTEST_FILTER
    from artemis.world.scoring.metric_cache import build_metric_cache
    from artemis.world.synthetic.generate import generate_split

    layout, turn, density, seed, token, split = pinned
    mix = sweep.Mix(layout, turn, density)
    list(generate_split(tmp_path, split, 1, seed, sweep.world_config(mix), sensors=False))
    loader = SceneLoader(tmp_path, split, NAVTEST_FILTER)
    assert token in loader.tokens, "the generator changed: re-pin from a sweep run"
    config = sweep.ScoringConfig()
    cache = build_metric_cache(loader.get_scene(token), config)
    variant, poses = planners.adversarial_plan(planners.FAMILIES[family], cache, config)
    return cache, variant, poses, config


def test_the_drivable_map_is_boxed_around_the_ego_centre(tmp_path: Path):
    from artemis.world.scoring.pdm_score import score_trajectory

    cache, variant, poses, config = _sweep_token(tmp_path, FAST_TOKEN, "adv-speed")
    assert variant == "fast-40mps"
    assert len(cache.context.drivable_map.tokens) == 43  # the devkit's map holds 43 polygons
    row = score_trajectory(cache, poses, config)
    assert {k: row[k] for k in FAST_OFFICIAL} == FAST_OFFICIAL


# A mismatch of the fourth chunk that no scoring change can remove: a plan whose first pose is
# 9 km ahead at a dense merge, TTC 1 in ours and 0 in the devkit at either thread count. The two
# simulations of it differ by about 1e-10 m (numpy's pinv in the tracker's fit, numpy 2.4 against
# the devkit's 1.26), and a track at the edge of the TTC projection decides on that. Our scorer
# on the devkit's own simulated proposals (pinned: the .npy) gives the devkit's 0.
TRACKER_TOKEN = ("merge", None, "dense", 43008, "218fddad4c1dbf58", "merge-any-dense")
DEVKIT_STATES = Path(__file__).parents[1] / "fixtures" / "agreement"


def test_a_tracker_bits_token_scores_as_the_devkit_on_its_states(tmp_path: Path):
    from artemis.world.scoring.pdm_score import score_states, score_trajectory

    cache, variant, poses, config = _sweep_token(tmp_path, TRACKER_TOKEN, "adv-extreme")
    row = score_trajectory(cache, poses, config)
    assert row["time_to_collision_within_bound"] == 1.0, variant
    theirs = np.load(DEVKIT_STATES / f"devkit-states-{TRACKER_TOKEN[4]}.npy")
    apart = float(np.abs(row["simulated_states"] - theirs[1]).max())
    assert 0.0 < apart < sweep.STATES_APART_M
    on_theirs = score_states(cache, theirs, config)
    flipped = {"time_to_collision_within_bound", "pdms_time_to_collision_within_bound"}
    assert {k for k in row if k != "simulated_states" and on_theirs[k] != row[k]} == flipped
    assert all(on_theirs[k] == 0.0 for k in flipped)


def test_a_sweep_mismatch_token_scores_as_the_devkit(tmp_path: Path):
    from artemis.world.scoring.pdm_score import score_trajectory

    cache, variant, poses, config = _sweep_token(tmp_path, SWEEP_TOKEN, "adv-collide")
    assert variant == "rear-end"
    row = score_trajectory(cache, poses, config)
    assert {k: row[k] for k in SWEEP_OFFICIAL} == SWEEP_OFFICIAL
