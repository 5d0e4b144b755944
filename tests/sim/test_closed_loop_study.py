"""scripts/closed_loop_study.py end to end on a tiny split: data, closed loop under both kinds
of traffic, open loop on the same start frames, and the report (CLS with intervals, PDMS per
planner, rank agreement, the per-scenario report and the by-layout table); a rerun redoes
nothing."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
from script_loader import load_script

study = load_script("closed_loop_study")
PLANNERS = ["expert", "constant-velocity", "constant-turn-rate"]


def _args(work: Path, *stages: str) -> list[str]:
    return [
        "--work", str(work), "--logs", "2", "--scenarios", "3", "--workers", "1",
        "--bin", str(Path(sys.executable).parent), "--no-trained", "--tables", str(work / "t"),
        "--planners", *PLANNERS, "--stages", *stages, "--json", str(work / "report.json"), "--pictures", str(work / "pictures"),
    ]  # fmt: skip


def test_the_study_runs_resumes_and_reports(tmp_path: Path) -> None:
    assert study.main(_args(tmp_path, "data", "closed", "open", "report")) == 0
    report = json.loads((tmp_path / "report.json").read_text())
    assert sorted(report["closed"]) == sorted(PLANNERS)
    tokens = (tmp_path / "start_tokens.txt").read_text().split()
    assert report["start_tokens"] == len(tokens) == 3
    for planner in PLANNERS:
        entry = report["closed"][planner]
        for traffic in ("non_reactive", "reactive"):
            assert entry[traffic]["n"] == 3 and entry[traffic]["failed"] == 0
            assert entry[traffic]["low"] <= entry[traffic]["mean"] <= entry[traffic]["high"]
            summary = entry[traffic]["per_scenario"]
            assert 0.0 <= summary["route_completion_mean"] <= 1.0
            assert 0.0 <= summary["at_fault_collision_share"] <= 1.0
        assert sum(g["n"] for g in entry["reactive_by_layout"].values()) == 3
        assert report["open"][planner]["tokens"] == 3
    assert report["closed"]["expert"]["reactive"]["mean"] >= 0.9
    for traffic in ("non_reactive", "reactive"):
        agreement = report["open_vs_closed"][traffic]
        assert agreement["scenarios"] == 3 and sorted(agreement["planners"]) == sorted(PLANNERS)
        assert -1.0 <= agreement["spearman_rho"]["value"] <= 1.0
    for label in ("cls-nr", "cls-r"):
        assert (tmp_path / "pictures" / f"closed-loop-pdms-vs-{label}.png").stat().st_size > 1000
    stamps = {p: p.stat().st_mtime_ns for p in tmp_path.glob("closed/*/rollouts/*.json")}
    assert len(stamps) == 3 * 2 * len(PLANNERS)
    assert study.main(_args(tmp_path, "data", "closed", "open")) == 0
    assert {p: p.stat().st_mtime_ns for p in tmp_path.glob("closed/*/rollouts/*.json")} == stamps


def test_trained_rows_are_named_by_their_key_and_skipped_until_trained(tmp_path: Path) -> None:
    specs = study.trained_specs(tmp_path)
    assert set(specs.values()) >= {"Transfuser-style", "ARTEMIS", "ARTEMIS −AR", "ARTEMIS −MoE"}
    for spec in specs:
        key = study._name(spec)
        assert key in study.TRAINED_ROWS and study._missing_checkpoint(spec)
    assert study._name("bundle:bundles/artemis-demo") == "bundle-bundles_artemis-demo"


def test_learned_pairs_say_which_instrument_tells_two_models_apart() -> None:
    """A pair that differs on every scenario is separated; one that differs by noise is not."""
    rng = np.random.default_rng(0)
    scenarios = [f"s{i}" for i in range(60)]
    base = dict(zip(scenarios, rng.uniform(0.2, 0.8, 60), strict=True))
    better = {k: v + 0.1 for k, v in base.items()}
    noisy = {k: v + rng.normal(0.0, 0.1) for k, v in base.items()}
    closed = {"main-artemis-s0": {}, "main-transfuser-s0": {}, "components-no-ar-s0": {}}
    scores = {"reactive": {"main-artemis-s0": better, "main-transfuser-s0": base}}
    scores["reactive"]["components-no-ar-s0"] = noisy
    pdms = {"main-artemis-s0": {k: 80.0 for k in scenarios}, "main-transfuser-s0": {}}
    out = study._learned_pairs({"closed": closed | {"expert": {}}}, scores, pdms)
    assert out["planners"] == list(closed)  # the expert is not a learned model
    first = out["pairs"][0]
    assert (first["a"], first["b"]) == ("main-artemis-s0", "main-transfuser-s0")
    assert first["cls_r"]["separated"] and first["cls_r"]["mean"] == pytest.approx(0.1)
    assert first["cls_r"]["n"] == 60 and "cls_nr" not in first
    assert first["pdms"]["n"] == 0 and not first["pdms"]["separated"]  # nothing in common
    assert out["separated"] == {"cls_nr": 0, "cls_r": 2, "pdms": 0}
