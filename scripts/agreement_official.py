"""The official NAVSIM devkit's one-stage EPDMS of many planners in one process, for
``scripts/agreement_sweep.py``. Runs in the devkit's python, never in the project's.

    python agreement_official.py JOB.json OUT.json

``JOB.json``: ``{"split", "planners": {name: trajectories.json}, "filters": [true, false],
"tokens": [...] | null}``; the environment names the data, maps and metric cache as for the
devkit's scripts (``OPENSCENE_DATA_ROOT``, ``NUPLAN_MAPS_ROOT``, ``NAVSIM_EXP_ROOT``).

Per planner and human-filter setting it does what ``run_pdm_score_one_stage.py`` does, with
the devkit's own objects and functions: the hydra config of that script (log-replay traffic,
navtest's frame interval 1), ``pdm_score`` per token, then ``infer_start_adjacent_mapping``,
``create_scene_aggregators`` (two-frame extended comfort) and ``compute_final_scores``. Only
the loop is ours, so that the metric caches and the config are loaded once for all planners.
A token whose scoring raises is reported with the exception (the script would mark it invalid,
then abort the whole run: ``compute_final_scores`` cannot stack an invalid row's metrics); a
planner without a pair of adjacent frames gets no EC (the script would abort on it too).

``OUT.json``: ``{planner: {"filter_on" | "filter_off": {"rows": {token: {column: value}},
"errors": {token: "Type: message"}}}}``; with ``"states": true`` in the job, also ``"states":
{token: [proposal][time][state]}``, the simulated proposals the devkit's scorer scored.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import navsim
import numpy as np
import pandas as pd
from agreement_compare import EPDMS as COLUMNS  # stdlib only: importable in the devkit
from hydra import compose, initialize_config_dir
from hydra.utils import instantiate
from navsim.common.dataclasses import Trajectory
from navsim.common.dataloader import MetricCacheLoader
from navsim.evaluate.pdm_score import pdm_score
from navsim.planning.script.run_pdm_score_one_stage import (
    compute_final_scores,
    create_scene_aggregators,
    infer_start_adjacent_mapping,
)

CONFIG_DIR = Path(navsim.__file__).parent / "planning" / "script" / "config" / "pdm_scoring"


def _config(split: str, human_filter: bool):
    overrides = [
        "train_test_split=mini",
        f"train_test_split.data_split={split}",
        "train_test_split.scene_filter.frame_interval=1",
        "traffic_agents=non_reactive",
        "experiment_name=agreement",
        f"scorer.config.human_penalty_filter={str(human_filter).lower()}",
    ]
    with initialize_config_dir(config_dir=str(CONFIG_DIR), version_base=None):
        return compose("default_run_pdm_score", overrides=overrides)


def _score_planner(cfg, loader, tokens, table, keep_states: bool = False) -> dict:
    simulator = instantiate(cfg.simulator)
    scorer = instantiate(cfg.scorer)
    policy = instantiate(cfg.traffic_agents_policy.non_reactive, simulator.proposal_sampling)
    sampling = Trajectory(np.zeros((8, 3))).trajectory_sampling
    frames, errors, states = [], {}, {}
    scored: list = []
    score_proposals = scorer.score_proposals

    def keeping(proposals, *args, **kwargs):
        scored.append(np.array(proposals))
        return score_proposals(proposals, *args, **kwargs)

    if keep_states:
        scorer.score_proposals = keeping
    for token in tokens:
        scored.clear()
        if token not in table:
            continue
        try:
            cache = loader.get_from_token(token)
            poses = np.asarray(table[token], dtype=np.float64)
            row, ego_states = pdm_score(
                metric_cache=cache,
                model_trajectory=Trajectory(poses, sampling),
                future_sampling=simulator.proposal_sampling,
                simulator=simulator,
                scorer=scorer,
                traffic_agents_policy=policy,
            )
        except Exception as exc:  # reported per token, as the script's warning does
            errors[token] = f"{type(exc).__name__}: {exc}"
            continue
        row["valid"] = True
        row["log_name"] = cache.log_name
        row["frame_type"] = cache.scene_type
        row["start_time"] = cache.timepoint.time_s
        row["ego_simulated_states"] = [ego_states]
        row["token"] = token
        frames.append(row)
        if keep_states:  # the first proposals scored (PDM-Closed's, then the plan's; the human
            states[token] = scored[0].tolist()  # filter's human comes after them)
    rows = {}
    if frames:
        df = pd.concat(frames)
        mapping = infer_start_adjacent_mapping(df)
        if mapping:
            sampling = instantiate(cfg.simulator.proposal_sampling)
            df = create_scene_aggregators(mapping, df, sampling)
        else:  # no adjacent pair: the script's pd.concat of no updates would raise
            df["two_frame_extended_comfort"] = np.nan
        df = compute_final_scores(df)
        for record in df.to_dict("records"):
            rows[record["token"]] = {c: _number(record[c]) for c in COLUMNS}
    return {"rows": rows, "errors": errors, **({"states": states} if keep_states else {})}


def _number(value) -> float | None:
    value = float(value)
    return None if math.isnan(value) else value


def main(job_path: str, out_path: str) -> None:
    job = json.loads(Path(job_path).read_text())
    tables = {name: json.loads(Path(p).read_text()) for name, p in job["planners"].items()}
    out: dict = {name: {} for name in tables}
    for human_filter in job["filters"]:
        cfg = _config(job["split"], human_filter)
        loader = MetricCacheLoader(Path(cfg.metric_cache_path))
        tokens = sorted(set(loader.tokens) & set(job["tokens"] or loader.tokens))
        key = "filter_on" if human_filter else "filter_off"
        for name, table in tables.items():
            out[name][key] = _score_planner(cfg, loader, tokens, table, job.get("states", False))
            print(f"official: {name} {key}: {len(out[name][key]['rows'])} rows", flush=True)
    Path(out_path).write_text(json.dumps(out))


if __name__ == "__main__":
    main(*sys.argv[1:3])
