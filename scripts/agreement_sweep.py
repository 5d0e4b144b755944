"""Agreement sweep: our PDMS / EPDMS scorer against the official NAVSIM devkit, per token and per
sub-metric, on generated splits across every road layout, manoeuvre and traffic density, for
the baseline planners, the shipped bundle and adversarial plans.

    ARTEMIS_NAVSIM_PYTHON=/path/to/devkit/bin/python \\
        .venv/bin/python scripts/agreement_sweep.py --out /tmp/agreement --logs-per-mix 1 \\
        --summary docs/results/agreement-medium.json

``ARTEMIS_NAVSIM_PYTHON`` is the python of an environment where navsim and nuplan-devkit import
(``scripts/install_navsim_agent.sh`` adds this project, which the bundle planner needs there).

1. Data: one split per (layout, turn at the junction, traffic density) into one data root, each
   (layout, turn) pair getting ``--logs-per-mix`` logs with the densities cycled over them, then
   every log linked into one combined split (``agreement``) that both scorers read.
2. Metric caches: ours (kept in memory) and the devkit's ``run_metric_caching.py``, side by side.
3. Plans, from our side, written as ``{token: [[x, y, heading] x 8]}`` files: human, constant
   velocity, constant turn rate, PDM-Closed (world/scoring/planners.py), the ego-status MLP and
   the bundle (``artemis eval``'s results.json), and the adversarial families of
   ``agreement_planners.py``.
4. Scores: ours through the scoring API (``score_trajectory``, ``finalize_rows``), the devkit's
   through ``agreement_official.py`` in its python (its ``pdm_score`` and EC aggregation; the
   planners dealt over ``--official-workers`` one-thread processes), each with the human filter
   on and off. navsim's own human and constant-velocity agents also run
   through ``run_pdm_score_one_stage.py`` itself, against our planners of the same name.
5. Refusals: NaN and infinite poses, per token in both scorers, and whole files in
   ``artemis eval --trajectories`` and in the devkit's one-stage script.

The summary holds, per comparison (EPDMS v2 with the human filter on / off, PDMS v1.1's NC and
DAC, navsim's agents), the max absolute difference per sub-metric and every mismatching
(token, planner, metric) beyond ``--tolerance``. Mismatches are looked at twice more: scored again
by the devkit with BLAS on 2 threads instead of 1, and by ours on the devkit's own simulated
proposals. Where either gives the other side's value, the shared numerics do not determine it
(``undetermined``, with its ``cause``; ``comparisons_determined`` leaves those out).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import shlex
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from agreement_compare import (
    EPDMS,
    PDMS_V1_PAIRS,
    PDMS_V1_UNCHECKED,
    compare,
    merge_worst,
)
from agreement_planners import FAMILIES, NON_FINITE, OUT_OF_RANGE, adversarial_plan

from artemis.world.layouts import LAYOUTS
from artemis.world.navsim.scene import SceneLoader
from artemis.world.scoring.cache_store import (
    ScenePool,
    build_caches,
    cache_path,
    load_cache,
)
from artemis.world.scoring.config import ScoringConfig
from artemis.world.scoring.evaluate import NAVTEST_FILTER
from artemis.world.scoring.pdm_score import finalize_rows, score_states, score_trajectory
from artemis.world.scoring.planners import BUILTIN, builtin_planner
from artemis.world.synthetic.config import TURNS, WorldConfig
from artemis.world.synthetic.generate import generate_split, split_key

ENV_VAR = "ARTEMIS_NAVSIM_PYTHON"
SPLIT = "agreement"
JUNCTIONS = ("t_junction", "cross", "roundabout")
DENSITIES: dict[str, dict[str, Any]] = {
    "sparse": {
        "vehicles_per_100m_lane": (0.2, 0.5),
        "pedestrians": (0, 2),
        "parked_cars": (0, 3),
        "static_objects": (0, 1),
    },
    "default": {},
    "dense": {
        "vehicles_per_100m_lane": (1.6, 3.0),
        "pedestrians": (8, 16),
        "crossing_share": 0.6,
        "parked_cars": (8, 16),
        "static_objects": (3, 8),
    },
}
MODEL_PLANNERS = {"ego-mlp": ("--planner", "ego-mlp"), "bundle": ("--bundle",)}
PLANNERS = (*BUILTIN, *MODEL_PLANNERS, *FAMILIES)
NAVSIM_AGENTS = {"human": "human_agent", "constant-velocity": "constant_velocity_agent"}
DEFAULT_BUNDLE = Path(__file__).resolve().parents[1] / "bundles" / "artemis-demo"
MAP_VERSION = "nuplan-maps-v1.0"


@dataclasses.dataclass(frozen=True)
class Mix:
    layout: str
    turn: str | None
    density: str

    @property
    def name(self) -> str:
        return f"{self.layout}-{self.turn or 'any'}-{self.density}"


def plan_mixes(
    logs_per_mix: int, layouts: tuple[str, ...], turns: tuple[str, ...] = TURNS
) -> Counter:
    """Logs per mix: each (layout, turn) pair gets ``logs_per_mix`` logs, the densities cycled
    over them (offset by the pair's index, so a single log per pair still spreads them)."""
    names = tuple(DENSITIES)
    pairs = [(lay, turn) for lay in layouts for turn in (turns if lay in JUNCTIONS else (None,))]
    counts: Counter = Counter()
    for i, (layout, turn) in enumerate(pairs):
        for j in range(logs_per_mix):
            counts[Mix(layout, turn, names[(i + j) % len(names)])] += 1
    return counts


def world_config(mix: Mix) -> WorldConfig:
    base = WorldConfig().with_mix({mix.layout: 1.0}, {mix.turn: 1.0} if mix.turn else None)
    traffic = dataclasses.replace(base.traffic, **DENSITIES[mix.density])
    return dataclasses.replace(base, traffic=traffic)


def generate(root: Path, mixes: Counter, seed: int, sensors: bool, workers: int) -> dict:
    """Generate every mix's split, link all logs into ``SPLIT``; ``{log: mix name}``."""
    taken: set[int] = set()
    logs: dict[str, str] = {}
    combined = {sub: root / sub / SPLIT for sub in ("navsim_logs", "sensor_blobs")}
    for path in combined.values():
        path.mkdir(parents=True, exist_ok=True)
    for k, (mix, count) in enumerate(sorted(mixes.items(), key=lambda m: m[0].name)):
        split = mix.name
        while split_key(split) % 64 in taken:  # the generator's map bands must differ
            split += "+"
        taken.add(split_key(split) % 64)
        for _ in generate_split(root, split, count, seed + k, world_config(mix), workers, sensors):
            pass
        for pkl in sorted((root / "navsim_logs" / split).glob("*.pkl")):
            if pkl.stem in logs:
                raise RuntimeError(f"log {pkl.stem} generated twice ({logs[pkl.stem]}, {split})")
            logs[pkl.stem] = mix.name
            _link(pkl, combined["navsim_logs"] / pkl.name)
            blobs = root / "sensor_blobs" / split / pkl.stem
            if blobs.is_dir():
                _link(blobs, combined["sensor_blobs"] / pkl.stem)
        print(f"[{_clock()}] generated {split}: {count} log(s)", flush=True)
    return logs


def _link(target: Path, link: Path) -> None:
    if link.is_symlink() or link.exists():
        link.unlink()
    link.symlink_to(os.path.relpath(target, link.parent))


class Devkit:
    """The official devkit's python and the environment its scripts read."""

    def __init__(self, python: Path, data: Path, exp: Path, logs: Path) -> None:
        self.python, self.data, self.exp, self.logs = python, data, exp, logs
        logs.mkdir(parents=True, exist_ok=True)
        found = subprocess.run(
            [str(python), "-c", "import navsim, os; print(os.path.dirname(navsim.__file__))"],
            capture_output=True,
            text=True,
            timeout=300,
        )
        if found.returncode != 0:
            raise RuntimeError(f"{python} cannot import navsim:\n{found.stderr[-2000:]}")
        self.scripts = Path(found.stdout.strip()) / "planning" / "script"

    def env(self) -> dict[str, str]:
        here = str(Path(__file__).resolve().parent)
        path = os.environ.get("PYTHONPATH")
        return {
            **os.environ,
            "PYTHONPATH": here + (os.pathsep + path if path else ""),
            "NAVSIM_DEVKIT_ROOT": str(self.scripts.parents[2]),
            "OPENSCENE_DATA_ROOT": str(self.data),
            "NUPLAN_MAPS_ROOT": str(self.data / "maps"),
            "NUPLAN_MAP_VERSION": MAP_VERSION,
            "NAVSIM_EXP_ROOT": str(self.exp),
            "HYDRA_FULL_ERROR": "1",
            "OMP_NUM_THREADS": "1",
            "MKL_NUM_THREADS": "1",
        }

    def start(self, name: str, args: list[str], threads: int = 1) -> subprocess.Popen:
        """Run the devkit's python on ``args``; BLAS (OpenBLAS) with ``threads`` threads."""
        env = {**self.env(), "OMP_NUM_THREADS": str(threads), "OPENBLAS_NUM_THREADS": str(threads)}
        log = (self.logs / f"{name}.log").open("w")
        return subprocess.Popen(
            [str(self.python), *args], stdout=log, stderr=subprocess.STDOUT, env=env
        )

    def script(self, name: str, script: str, *overrides: str) -> subprocess.Popen:
        args = [
            str(self.scripts / script),
            "train_test_split=mini",
            f"train_test_split.data_split={SPLIT}",
            "train_test_split.scene_filter.frame_interval=1",
            "worker=sequential",
            *overrides,
        ]
        return self.start(name, args)

    def log(self, name: str) -> str:
        return (self.logs / f"{name}.log").read_text()


def _wait(proc: subprocess.Popen, devkit: Devkit, name: str) -> None:
    if proc.wait() != 0:
        raise RuntimeError(f"devkit {name} failed ({proc.returncode}):\n{devkit.log(name)[-4000:]}")


def _token_override(tokens: list[str] | None) -> list[str]:
    return [f"train_test_split.scene_filter.tokens=[{','.join(tokens)}]"] if tokens else []


def load_caches(root: Path, cache_dir: Path, tasks: list[tuple[str, str]], config) -> dict:
    build_caches(root, SPLIT, cache_dir, config, NAVTEST_FILTER, [t for _, t in tasks])
    return {t: load_cache(cache_path(cache_dir, log, t)) for log, t in tasks}


def model_trajectories(
    name: str, args: tuple[str, ...], work: Path, cache_dir: Path, max_tokens: int | None
) -> dict[str, list]:
    """A model planner's plans from ``artemis eval``'s results.json."""
    out = work / "eval" / name
    cmd = [sys.executable, "-m", "artemis.cli", "eval", "--data", str(work / "data")]
    cmd += ["--split", SPLIT, "--out", str(out), "--cache", str(cache_dir), "--no-progress"]
    cmd += list(args) + (["--max-tokens", str(max_tokens)] if max_tokens else [])
    done = subprocess.run(cmd, capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(f"{shlex.join(cmd)} failed:\n{done.stdout[-2000:]}{done.stderr[-3000:]}")
    tokens = json.loads((out / "results.json").read_text())["tokens"]
    return {t: row["trajectory"] for t, row in tokens.items() if row.get("valid")}


def plan_all(
    planners: list[str], caches: dict, pool: ScenePool, logs: dict[str, str], args, work: Path
) -> tuple[dict[str, dict[str, list]], dict[str, Counter]]:
    """``{planner: {token: poses}}`` and each adversarial family's variant counts."""
    config = ScoringConfig()
    out: dict[str, dict[str, list]] = {}
    variants: dict[str, Counter] = {}
    for name in planners:
        started = time.monotonic()
        if name in BUILTIN:
            planner = builtin_planner(name, config)
            out[name] = {
                t: np.asarray(planner.plan(pool.scene(logs[t], t), c)).tolist()
                for t, c in caches.items()
            }
        elif name in MODEL_PLANNERS:
            extra = (str(args.bundle),) if name == "bundle" else ()
            table = model_trajectories(
                name, MODEL_PLANNERS[name] + extra, work, args.cache_dir, args.max_tokens
            )
            out[name] = {t: table[t] for t in caches if t in table}
        else:
            variants[name] = Counter()
            out[name] = {}
            for token, cache in caches.items():
                variant, poses = adversarial_plan(FAMILIES[name], cache, config)
                variants[name][variant] += 1
                out[name][token] = poses.tolist()
        print(f"[{_clock()}] planned {name} ({time.monotonic() - started:.0f} s)", flush=True)
    return out, variants


def shard_job(job: dict, shards: int) -> list[dict]:
    """``job`` split by planner into at most ``shards`` jobs, planners dealt in turn. A planner's
    rows (and its EC, which pairs its own adjacent frames) depend on nothing else in the job, so
    the shards' outputs together are the one job's."""
    if shards < 1:
        raise ValueError(f"shards must be >= 1, got {shards}")
    names = list(job["planners"])
    dealt = [names[i::shards] for i in range(min(shards, len(names)))]
    return [{**job, "planners": {n: job["planners"][n] for n in part}} for part in dealt]


def start_official(
    devkit: Devkit, work: Path, job: dict, shards: int
) -> list[tuple[str, subprocess.Popen]]:
    """The devkit's scoring of every planner, in ``shards`` one-thread processes at once (the
    devkit scores serially: one process keeps one core busy)."""
    driver = str(Path(__file__).resolve().parent / "agreement_official.py")
    started = []
    for i, part in enumerate(shard_job(job, shards)):
        name, path = f"official-{i}", work / f"job-{i}.json"
        path.write_text(json.dumps(part))
        started.append((name, devkit.start(name, [driver, str(path), str(work / f"{name}.json")])))
    return started


def wait_official(devkit: Devkit, work: Path, started: list[tuple[str, subprocess.Popen]]) -> dict:
    """The shards' outputs as one ``{planner: ...}`` (also written to ``official.json``)."""
    theirs: dict = {}
    for name, proc in started:
        _wait(proc, devkit, name)
        theirs.update(json.loads((work / f"{name}.json").read_text()))
    (work / "official.json").write_text(json.dumps(theirs))
    return theirs


def score_ours(
    table: dict[str, list], caches: dict, config: ScoringConfig
) -> tuple[dict[str, dict], dict[str, str]]:
    """Our rows ``{token: {column: value}}`` of a planner's plans, and refused tokens' errors."""
    rows, errors = [], {}
    for token, poses in table.items():
        cache = caches[token]
        try:
            row = score_trajectory(cache, poses, config)
        except ValueError as exc:
            errors[token] = f"{type(exc).__name__}: {exc}"
            continue
        row.update(token=token, log_name=cache.log_name, start_time_s=cache.start_time_s)
        rows.append(row)
    finalize_rows(rows, config)
    keep = (*EPDMS, *PDMS_V1_PAIRS, *PDMS_V1_UNCHECKED)
    return {r["token"]: {k: r[k] for k in keep} for r in rows}, errors


def read_official_csv(exp: Path, name: str) -> dict[str, dict[str, float]]:
    import csv

    (path,) = sorted((exp / name).glob("*/*.csv"))
    with path.open() as handle:
        rows = list(csv.DictReader(handle))
    return {
        r["token"]: {c: (float(r[c]) if r[c] != "" else math.nan) for c in EPDMS}
        for r in rows
        if r["token"] != "average_all_frames" and r["valid"] == "True"
    }


def refusals(work: Path, caches: dict, devkit: Devkit) -> dict[str, Any]:
    """Non-finite and out-of-range plans on a few tokens: our scorer per token and
    ``artemis eval --trajectories`` per file, the devkit's one-stage script (its
    ``agreement_replay_agent``) on each kind."""
    config = ScoringConfig()
    out: dict[str, Any] = {}
    chosen = list(caches)  # split order: a log's first frames, so EC has pairs to aggregate
    for kind, variants in (("non_finite", NON_FINITE), ("out_of_range", OUT_OF_RANGE)):
        tokens = chosen[: len(variants)]
        table = {t: v(caches[t], config).tolist() for t, (_, v) in zip(tokens, variants)}
        path = work / "trajectories" / f"{kind}.json"
        path.write_text(json.dumps(table))
        _, ours_errors = score_ours(table, caches, config)
        cmd = [sys.executable, "-m", "artemis.cli", "eval", "--data", str(work / "data")]
        cmd += ["--split", SPLIT, "--out", str(work / "eval" / kind), "--no-progress"]
        cmd += ["--trajectories", str(path), "--cache", str(work / "metric-cache")]
        cli = subprocess.run(cmd, capture_output=True, text=True)
        name = f"{kind}-script"
        proc = devkit.script(
            name,
            "run_pdm_score_one_stage.py",
            "traffic_agents=non_reactive",
            f"experiment_name={name}",
            "agent=constant_velocity_agent",
            "agent._target_=agreement_replay_agent.ReplayAgent",
            f"+agent.json_path={path}",
            *_token_override(tokens),
        )
        proc.wait()
        log = devkit.log(name)
        lines = [line for line in log.strip().splitlines() if line.strip()]
        scored = read_official_csv(devkit.exp, name) if proc.returncode == 0 else {}
        out[kind] = {
            "plans": {t: variant for t, (variant, _) in zip(tokens, variants)},
            "ours_refused": ours_errors,
            "ours_cli": {"exit_code": cli.returncode, "message": cli.stderr.strip()[-500:]},
            "official_script": {
                "exit_code": proc.returncode,
                "tokens_failed": [t for t in tokens if f"Agent failed for token {t}" in log],
                "tokens_scored": sorted(scored),
                "last_line": lines[-1][-300:] if lines else "",
            },
        }
    return out


def _clock() -> str:
    return time.strftime("%H:%M:%S")


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, required=True, help="work folder (data, caches, scores)")
    p.add_argument("--logs-per-mix", type=int, default=1, help="logs per (layout, turn) pair")
    p.add_argument("--layouts", default=",".join(LAYOUTS), help="road layouts to generate")
    p.add_argument("--turns", default=",".join(TURNS), help="turns at the junction layouts")
    p.add_argument("--seed", type=int, default=32000, help="first generator seed")
    p.add_argument("--max-tokens", type=int, default=None, help="score the first N tokens")
    p.add_argument("--planners", default=",".join(PLANNERS), help=f"some of {PLANNERS}")
    p.add_argument("--bundle", type=Path, default=DEFAULT_BUNDLE, help="the bundle planner")
    p.add_argument("--no-sensors", action="store_true", help="logs only (no bundle planner)")
    p.add_argument("--no-navsim-agents", action="store_true", help="skip navsim's own agents")
    p.add_argument("--no-refusals", action="store_true", help="skip the invalid-pose checks")
    p.add_argument("--tolerance", type=float, default=1e-6)
    p.add_argument("--workers", type=int, default=2, help="generation workers")
    p.add_argument(
        "--official-workers", type=int, default=2, help="devkit scoring processes at once"
    )
    p.add_argument("--summary", type=Path, default=None, help="summary JSON (default OUT/)")
    p.add_argument("--official-python", type=Path, default=os.environ.get(ENV_VAR))
    args = p.parse_args(argv)
    args.planners = [x for x in args.planners.split(",") if x]
    unknown = sorted(set(args.planners) - set(PLANNERS))
    if unknown:
        p.error(f"unknown planners {unknown}; known: {list(PLANNERS)}")
    if args.no_sensors and "bundle" in args.planners:
        p.error("the bundle planner needs sensors: drop --no-sensors or the bundle")
    if args.official_workers < 1 or args.workers < 1:
        p.error("--workers and --official-workers must be >= 1")
    if args.official_python is None:
        p.error(f"name the devkit's python with --official-python or {ENV_VAR}")
    args.cache_dir = args.out / "metric-cache"
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    started = time.monotonic()
    work: Path = args.out
    data = work / "data"
    (work / "trajectories").mkdir(parents=True, exist_ok=True)
    devkit = Devkit(args.official_python, data, work / "official", work / "logs")
    mixes = plan_mixes(
        args.logs_per_mix, tuple(args.layouts.split(",")), tuple(args.turns.split(","))
    )
    logs_mix = generate(data, mixes, args.seed, not args.no_sensors, args.workers)

    loader = SceneLoader(data, SPLIT, NAVTEST_FILTER)
    tokens = loader.tokens[: args.max_tokens] if args.max_tokens else loader.tokens
    tasks = [(loader.get_scene(t).log_name, t) for t in tokens]
    logs = dict((t, log) for log, t in tasks)
    subset = tokens if args.max_tokens else None
    caching = devkit.script("metric_caching", "run_metric_caching.py", *_token_override(subset))
    config = ScoringConfig()
    caches = load_caches(data, args.cache_dir, tasks, config)
    print(f"[{_clock()}] our metric caches: {len(caches)} tokens", flush=True)
    plans, variants = plan_all(
        args.planners, caches, ScenePool(data, SPLIT, NAVTEST_FILTER), logs, args, work
    )
    job = {"split": SPLIT, "planners": {}, "filters": [True, False], "tokens": tokens}
    for name, table in plans.items():
        path = work / "trajectories" / f"{name}.json"
        path.write_text(json.dumps(table))
        job["planners"][name] = str(path)
    (work / "job.json").write_text(json.dumps(job))
    _wait(caching, devkit, "metric_caching")
    print(f"[{_clock()}] official metric caches done", flush=True)
    official = start_official(devkit, work, job, args.official_workers)
    filters = {
        "filter_on": config,
        "filter_off": dataclasses.replace(
            config, metrics=dataclasses.replace(config.metrics, human_penalty_filter=False)
        ),
    }
    ours: dict[str, dict[str, tuple[dict, dict]]] = {}
    for name, table in plans.items():
        ours[name] = {key: score_ours(table, caches, cfg) for key, cfg in filters.items()}
        print(f"[{_clock()}] ours scored {name}", flush=True)
    theirs = wait_official(devkit, work, official)
    print(f"[{_clock()}] official scored every planner", flush=True)

    label = {t: logs_mix[log] for t, log in logs.items()}
    agents = {} if args.no_navsim_agents else navsim_agents(devkit, subset, ours)
    summary = summarize(args, ours, theirs, agents, label, variants)
    if summary["mismatches"]:
        undetermined = recheck(
            devkit, work, summary["mismatches"], logs, args.tolerance, caches, filters
        )
        if undetermined:
            skip = {(m["planner_key"], m["setting"], m["token"]) for m in undetermined}
            again = summarize(args, ours, theirs, agents, label, variants, skip)
            summary["comparisons_determined"] = again["comparisons"]
            summary["mismatches"] = again["mismatches"]
        summary["undetermined"] = undetermined
    summary["generated"] = {
        "logs": len(logs_mix),
        "tokens": len(tokens),
        "mixes": {
            m.name: {"logs": n, "tokens": sum(1 for t in label if label[t] == m.name)}
            for m, n in sorted(mixes.items(), key=lambda x: x[0].name)
        },
    }
    if not args.no_refusals:
        summary["refusals"] = refusals(work, caches, devkit)
    summary["seconds"] = round(time.monotonic() - started)
    path = args.summary or work / "summary.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(summary, indent=1) + "\n")
    print(report(summary))
    print(f"summary: {path}")
    return 0 if not summary["mismatches"] else 1


def summarize(
    args,
    ours: dict,
    theirs: dict,
    agents: dict[str, dict],
    label: dict[str, str],
    variants: dict,
    skip: frozenset | set = frozenset(),
) -> dict[str, Any]:
    """Max differences per comparison and sub-metric, per planner, and every mismatch, leaving
    out the (planner, setting, token) triples of ``skip``."""
    pairs_v2 = {c: c for c in EPDMS}
    comparisons: dict[str, dict[str, Any]] = {
        "epdms_filter_on": {},
        "epdms_filter_off": {},
        "pdms_v1.1": {},
    }
    per_planner: dict[str, dict[str, Any]] = {}
    mismatches: list[dict[str, Any]] = []

    def hold(name, key, comparison, rows, official, pairs, shown) -> None:
        kept = [t for t in sorted(set(rows) | set(official)) if (name, key, t) not in skip]
        worst, found = compare(rows, official, pairs, args.tolerance, kept)
        merge_worst(comparisons.setdefault(comparison, {}), worst)
        for m in found:
            m.update(planner=shown, comparison=comparison, mix=label.get(m["token"]))
            m.update(planner_key=name, setting=key)
        mismatches.extend(found)

    for name, settings in ours.items():
        per_planner[name] = {}
        for key, (rows, errors) in settings.items():
            official = theirs[name][key]
            hold(name, key, f"epdms_{key}", rows, official["rows"], pairs_v2, name)
            if key == "filter_off":
                hold(name, key, "pdms_v1.1", rows, official["rows"], PDMS_V1_PAIRS, name)
            per_planner[name][key] = {
                "tokens": len(rows),
                "refused_ours": len(errors),
                "refused_official": len(official["errors"]),
                "refused_by_one_side": sorted(set(errors) ^ set(official["errors"])),
            }
    for name, rows in agents.items():
        shown = f"{name} (navsim's {NAVSIM_AGENTS[name]})"
        hold(name, "filter_on", "navsim_agents", ours[name]["filter_on"][0], rows, pairs_v2, shown)
    return {
        "command": "scripts/agreement_sweep.py " + " ".join(sys.argv[1:]),
        "seed": args.seed,
        "tolerance": args.tolerance,
        "planners": list(ours),
        "comparisons": comparisons,
        "pdms_v1.1_not_compared": {
            "columns": list(PDMS_V1_UNCHECKED),
            "reason": "navsim 2.0 (the devkit here) has no code for v1.1's EP normalisation, "
            "5 s TTC or whole-signal comfort; v1.1's NC and DAC are compared (unfiltered v2's)",
        },
        "per_planner": per_planner,
        "variants": {k: dict(sorted(v.items())) for k, v in variants.items()},
        "sub_metrics_below_1": coverage(theirs),
        "mismatches": mismatches,
    }


def coverage(theirs: dict) -> dict[str, dict[str, int]]:
    """How often each planner fails each sub-metric (the devkit's value below 1, human filter
    off): which edge cases the sweep reaches."""
    out = {}
    for name, settings in theirs.items():
        rows = settings["filter_off"]["rows"].values()
        out[name] = {
            c: sum(1 for r in rows if r[c] is not None and r[c] < 1.0)
            for c in EPDMS
            if c != "score"
        }
    return out


def navsim_agents(devkit: Devkit, tokens: list[str] | None, ours: dict) -> dict[str, dict]:
    """navsim's human and constant-velocity agents through the one-stage script itself (human
    filter on), to be held to our planners of the same name: ``{planner: official rows}``."""
    out = {}
    for planner, agent in NAVSIM_AGENTS.items():
        if planner not in ours:
            continue
        name = f"navsim-{agent}"
        proc = devkit.script(
            name,
            "run_pdm_score_one_stage.py",
            "traffic_agents=non_reactive",
            f"experiment_name={name}",
            f"agent={agent}",
            *_token_override(tokens),
        )
        _wait(proc, devkit, name)
        out[planner] = read_official_csv(devkit.exp, name)
        print(f"[{_clock()}] navsim's {agent} scored", flush=True)
    return out


def _same(a: Any, b: Any, tolerance: float) -> bool:
    a, b = (math.nan if v is None else float(v) for v in (a, b))
    return (math.isnan(a) and math.isnan(b)) or abs(a - b) <= tolerance


#: How far apart (any state component) the two simulations of a plan may be for a mismatch to be
#: put down to the tracker's last bits; seen: about 1e-10.
STATES_APART_M = 1e-6


def recheck(
    devkit: Devkit,
    work: Path,
    mismatches: list[dict],
    logs: dict[str, str],
    tolerance: float,
    caches: dict,
    filters: dict[str, ScoringConfig],
) -> list[dict]:
    """The mismatches that the two scorers' shared numerics do not determine, each with its
    ``cause``: ``blas_threads`` where the devkit's own value moves to ours when its logs are
    scored again with BLAS on 2 threads instead of 1 (a track dead ahead is ahead or ignored by
    the last bit of a dot product, and OpenBLAS's SVD in the tracker's least-squares fit rounds
    differently with the thread count); ``tracker_bits`` where our scorer, given the devkit's
    own simulated proposals instead of ours (they differ by about 1e-10 m: numpy's ``pinv``
    rounds differently between its builds), gives the devkit's value."""
    keys = {(m["planner_key"], m["setting"]) for m in mismatches if m["metric"] != "valid"}
    if not keys:
        return []
    wanted = {logs[m["token"]] for m in mismatches}
    job = {
        "split": SPLIT,
        "planners": {p: str(work / "trajectories" / f"{p}.json") for p, _ in keys},
        "filters": sorted({s == "filter_on" for _, s in keys}),
        "tokens": [t for t, log in logs.items() if log in wanted],
    }
    driver = str(Path(__file__).resolve().parent / "agreement_official.py")
    runs = {"official-2-threads": (job, 2), "official-states": ({**job, "states": True}, 1)}
    started = []
    for name, (part, threads) in runs.items():
        (work / f"{name}-job.json").write_text(json.dumps(part))
        args = [driver, str(work / f"{name}-job.json"), str(work / f"{name}.json")]
        started.append((name, devkit.start(name, args, threads)))
    for name, proc in started:
        _wait(proc, devkit, name)
    other = json.loads((work / "official-2-threads.json").read_text())
    simulated = json.loads((work / "official-states.json").read_text())
    found = []
    for m in mismatches:
        if m["metric"] == "valid":
            continue
        column = PDMS_V1_PAIRS.get(m["metric"], m["metric"])
        row = other[m["planner_key"]][m["setting"]]["rows"].get(m["token"], {})
        alt = row.get(column)
        if column in row and not _same(alt, m["official"], tolerance):
            if _same(alt, m["ours"], tolerance):
                found.append({**m, "cause": "blas_threads", "official_2_threads": alt})
            continue
        states = simulated[m["planner_key"]][m["setting"]].get("states", {}).get(m["token"])
        if states is None:
            continue
        theirs, cache, config = np.asarray(states), caches[m["token"]], filters[m["setting"]]
        plan = json.loads((work / "trajectories" / f"{m['planner_key']}.json").read_text())
        ours = score_trajectory(cache, plan[m["token"]], config)["simulated_states"]
        apart = float(np.abs(ours - theirs[1]).max())
        if apart > STATES_APART_M:  # a real simulation difference, not rounding
            continue
        mine = score_states(cache, theirs, config)
        if m["metric"] in mine and _same(mine[m["metric"]], m["official"], tolerance):
            found.append(
                {
                    **m,
                    "cause": "tracker_bits",
                    "ours_on_devkit_states": mine[m["metric"]],
                    "simulated_states_apart": apart,
                }
            )
    print(f"[{_clock()}] rechecked {len(mismatches)} mismatches: {len(found)} undetermined")
    return found


def report(summary: dict[str, Any]) -> str:
    lines = [f"{summary['generated']['tokens']} tokens x {len(summary['planners'])} planners"]
    for comparison, worst in summary["comparisons"].items():
        shown = ", ".join(f"{k} {'inf' if v is None else f'{v:.1e}'}" for k, v in worst.items())
        lines.append(f"{comparison}: max |diff| {shown}")
    undetermined = summary.get("undetermined", [])
    causes = Counter(m.get("cause", "blas_threads") for m in undetermined)
    lines.append(
        f"undetermined (the devkit's BLAS threads, the tracker's last bits): {len(undetermined)}"
        + (f" {dict(causes)}" if causes else "")
    )
    lines.append(f"mismatches beyond {summary['tolerance']}: {len(summary['mismatches'])}")
    lines += [
        f"  {m['planner']} {m['comparison']} {m['token']} {m['metric']}: "
        f"ours {m['ours']} official {m['official']}"
        for m in summary["mismatches"][:50]
    ]
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
