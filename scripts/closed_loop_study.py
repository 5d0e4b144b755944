"""The closed-loop study (docs/closed-loop.md), regenerable with one command:

    .venv/bin/python scripts/closed_loop_study.py --work runs/closed-loop-study

Stages (``--stages``, all by default), each resumable (finished rollouts are not redone):
  train    the Transfuser-style baseline, ARTEMIS and its component ablations at the paper
           tables' bench schedule (``scripts/paper_tables.py``, one seed; about 15 minutes of
           training each on 2 cores), their checkpoints under ``--tables``
  data     a held-out split no training saw (seed 301; the demo bundle trained on 101-104), of
           80 logs: 184 starts 5 s apart, from which the stratified draw takes 100; and the
           ego-status MLP's training split (80 logs, seed 302, no sensors)
  closed   every planner through the same stratified draw of scenarios, CLS-NR and CLS-R
  open     each planner's PDMS / EPDMS on the same start frames (``artemis eval --tokens``)
  latency  the demo bundle under reactive traffic at fixed latencies, with the paper-size
           bundle's measured ``POST /plan`` latency, and over HTTP with ``--latency measured``
  report   the tables as JSON (``--json``), open against closed loop (Spearman ρ and Kendall τ
           with bootstrap intervals over scenarios, the pairs whose order flips), by scenario

Planners are ``artemis sim`` specs; ``--planners`` replaces the default list, to which the
trained rows' checkpoints are added (``--no-trained`` leaves them out).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import shlex
import subprocess
import sys
from itertools import combinations
from pathlib import Path
from typing import Any

import numpy as np

from artemis.core.provenance import git_commit

ROOT = Path(__file__).resolve().parents[1]
SPLIT, SEED = "cl-heldout", 301
#: The ego-status MLP's own training split (logs only), so that it never sees the held-out one.
MLP_SPLIT, MLP_SEED, MLP_LOGS = "cl-mlp-train", 302, 80
DEMO = "bundles/artemis-demo"
PLANNERS = (
    "expert",
    "log-replay",
    "constant-velocity",
    "constant-turn-rate",
    f"ego-mlp:{MLP_SPLIT}",
    "pdm-closed",
    f"bundle:{DEMO}",
)
#: How the report and the pictures name the planners that are not trained rows.
LABELS = {
    "expert": "expert",
    "log-replay": "log replay",
    "constant-velocity": "constant velocity",
    "constant-turn-rate": "constant turn rate",
    f"ego-mlp:{MLP_SPLIT}": "ego-status MLP",
    "pdm-closed": "PDM-Closed",
    f"bundle:{DEMO}": "ARTEMIS demo bundle",
}
# What each closed-loop planner is open-loop: the logged drivers are the human's trajectory.
OPEN_LOOP = {"expert": ["--planner", "human"], "log-replay": ["--planner", "human"]}
#: Rows of scripts/paper_tables.py trained for the closed-loop table (all on the same data and
#: schedule, so they compare with each other; the demo bundle had a longer schedule).
TRAINED_ROWS = {
    "main-transfuser-s0": "Transfuser-style",
    "main-artemis-s0": "ARTEMIS",
    "components-no-ar-s0": "ARTEMIS −AR",
    "components-no-moe-s0": "ARTEMIS −MoE",
    "components-no-refinement-s0": "ARTEMIS −TR",
    "routing-command-s0": "ARTEMIS, routing by command",
}
LATENCIES_MS = (0, 100, 200, 400, 800)
STAGES = ("train", "data", "closed", "open", "latency", "report")


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--work", type=Path, required=True, help="study folder (resumable)")
    p.add_argument("--logs", type=int, default=80, help="logs of the held-out split")
    p.add_argument("--scenarios", type=int, default=100, help="stratified draw size")
    p.add_argument("--replan-hz", type=float, default=2.0, help="the study's planning rate")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--planners", nargs="+", default=list(PLANNERS))
    p.add_argument("--no-trained", action="store_true", help="leave out the trained rows")
    p.add_argument(
        "--tables",
        type=Path,
        default=ROOT / "runs" / "tables",
        help="scripts/paper_tables.py's work folder (its data and the trained checkpoints)",
    )
    p.add_argument("--stages", nargs="+", choices=STAGES, default=list(STAGES))
    p.add_argument(
        "--paper-latency-ms",
        type=float,
        default=None,
        help="the paper-size bundle's measured POST /plan p50 on this machine (latency stage)",
    )
    p.add_argument("--json", type=Path, default=None, help="write the report here")
    p.add_argument(
        "--pictures",
        type=Path,
        default=None,
        help="report stage: write the PDMS-CLS scatters, the latency curve and a filmstrip here",
    )
    p.add_argument("--bin", type=Path, default=ROOT / ".venv" / "bin")
    return p.parse_args(argv)


def trained_specs(tables: Path) -> dict[str, str]:
    """``{planner spec: label}`` of the trained rows' checkpoints."""
    return {
        f"checkpoint:{tables / key / 'train' / 'checkpoints' / 'end_to_end.pt'}": label
        for key, label in TRAINED_ROWS.items()
    }


def train(args: argparse.Namespace) -> None:
    """Train the rows (resumable: a finished row is kept, an interrupted one resumes); their
    open-loop results on the tables' own test split land beside them, not in docs/."""
    for key in TRAINED_ROWS:
        _run(
            args,
            str(args.bin / "python"),
            str(ROOT / "scripts" / "paper_tables.py"),
            "--work",
            str(args.tables),
            "--results",
            str(args.tables / "results"),
            "run",
            "--rows",
            key,
        )


def _trained_key(spec: str) -> str | None:
    """The row key of a trained row's checkpoint spec (``.../KEY/train/checkpoints/...``)."""
    parts = Path(spec.split(":", 1)[1]).parts if spec.startswith("checkpoint:") else ()
    return parts[-4] if len(parts) >= 4 and parts[-4] in TRAINED_ROWS else None


def _name(spec: str) -> str:
    """The planner's folder and its key in the report."""
    key = _trained_key(spec)
    if key:
        return key
    return spec.replace("bundle:", "bundle-").replace("/", "_").replace(":", "_")


def _missing_checkpoint(spec: str) -> bool:
    return spec.startswith("checkpoint:") and not Path(spec.split(":", 1)[1]).is_file()


def _run(args: argparse.Namespace, *command: str) -> None:
    """Run one stage's command; exit 1 (some rollouts or tokens failed, recorded in their
    results) lets the study go on, anything else stops it."""
    print("$", " ".join(command), flush=True)
    code = subprocess.run(command, check=False, cwd=ROOT).returncode
    if code not in (0, 1):
        raise SystemExit(f"closed_loop_study: {command[1:3]} exited {code}")


def data(args: argparse.Namespace) -> Path:
    root = args.work / "data"
    if not (root / "navsim_logs" / SPLIT).is_dir():
        _run(
            args,
            str(args.bin / "artemis"),
            "world",
            "generate",
            "--out",
            str(root),
            "--split",
            SPLIT,
            "--scenes",
            str(args.logs),
            "--seed",
            str(SEED),
            "--cameras",
            "CAM_F0,CAM_L0,CAM_R0",
            "--workers",
            str(args.workers),
        )
    wanted = f"ego-mlp:{MLP_SPLIT}" in args.planners
    if wanted and not (root / "navsim_logs" / MLP_SPLIT).is_dir():
        _run(
            args, str(args.bin / "artemis"), "world", "generate", "--out", str(root),
            "--split", MLP_SPLIT, "--scenes", str(MLP_LOGS), "--seed", str(MLP_SEED),
            "--no-sensors", "--workers", str(args.workers),
        )  # fmt: skip
    return root


def _scenario_args(args: argparse.Namespace, root: Path) -> list[str]:
    return [
        "--data",
        str(root),
        "--split",
        SPLIT,
        "--scenarios",
        str(args.scenarios),
        "--seed",
        "0",
    ]


def _sim(args: argparse.Namespace, root: Path, planner: str, out: Path, *extra: str) -> None:
    _run(
        args,
        str(args.bin / "artemis"),
        "sim",
        "run",
        *_scenario_args(args, root),
        "--planner",
        planner,
        "--out",
        str(out),
        "--replan-hz",
        str(args.replan_hz),
        "--workers",
        str(args.workers),
        "--no-progress",
        *extra,
    )


def closed(args: argparse.Namespace, root: Path) -> None:
    for planner in args.planners:
        if _missing_checkpoint(planner):
            print(f"skipping {planner}: not trained yet (the train stage makes it)", flush=True)
            continue
        _sim(args, root, planner, args.work / "closed" / _name(planner))


def _tokens(args: argparse.Namespace, root: Path) -> Path:
    path = args.work / "start_tokens.txt"
    listed = subprocess.run(
        [str(args.bin / "artemis"), "sim", "scenarios", *_scenario_args(args, root), "--json"],
        capture_output=True,
        text=True,
        check=True,
        cwd=ROOT,
    )
    path.write_text("\n".join(s["token"] for s in json.loads(listed.stdout)) + "\n")
    return path


def open_loop(args: argparse.Namespace, root: Path) -> None:
    tokens = _tokens(args, root)
    for planner in args.planners:
        out = args.work / "open" / _name(planner)
        if (out / "results.json").exists() or _missing_checkpoint(planner):
            continue
        if planner in OPEN_LOOP:
            source = OPEN_LOOP[planner]
        elif planner.startswith("bundle:"):
            source = ["--bundle", planner.split(":", 1)[1]]
        elif planner.startswith("checkpoint:"):
            source = ["--checkpoint", planner.split(":", 1)[1]]
        elif planner.startswith("ego-mlp:"):
            source = ["--planner", "ego-mlp", "--train-split", planner.split(":", 1)[1]]
        else:
            source = ["--planner", planner]
        _run(
            args,
            str(args.bin / "artemis"),
            "eval",
            "--data",
            str(root),
            "--split",
            SPLIT,
            "--out",
            str(out),
            *source,
            "--tokens",
            str(tokens),
            "--workers",
            str(args.workers),
            "--no-progress",
        )


def latency(args: argparse.Namespace, root: Path) -> None:
    values = [*LATENCIES_MS]
    if args.paper_latency_ms is not None:
        values.append(args.paper_latency_ms)
    for ms in values:
        if ms == 0:
            _reuse_reactive(args, args.work / "latency" / "0ms")
        _sim(
            args,
            root,
            f"bundle:{DEMO}",
            args.work / "latency" / f"{ms:g}ms",
            "--traffic",
            "reactive",
            "--latency",
            f"{ms:g}",
        )
    with _served(args) as url:
        _sim(
            args,
            root,
            f"url:{url}",
            args.work / "latency" / "http-measured",
            "--traffic",
            "reactive",
            "--latency",
            "measured",
        )


def _reuse_reactive(args: argparse.Namespace, out: Path) -> None:
    """L = 0 is the closed stage's reactive run of the demo bundle (same draw, rate and seed,
    and rollouts at L = 0 are deterministic): start from its finished rollouts."""
    import shutil

    source = args.work / "closed" / _name(f"bundle:{DEMO}") / "rollouts"
    (out / "rollouts").mkdir(parents=True, exist_ok=True)
    for path in source.glob("*__reactive.*"):
        if not (out / "rollouts" / path.name).exists():
            shutil.copy2(path, out / "rollouts" / path.name)


@contextlib.contextmanager
def _served(args: argparse.Namespace):
    import socket
    import time
    import urllib.request

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    server = subprocess.Popen(
        [
            str(args.bin / "artemis"),
            "serve",
            "--bundle",
            DEMO,
            "--host",
            "127.0.0.1",
            "--port",
            str(port),
        ],
        cwd=ROOT,
    )
    url = f"http://127.0.0.1:{port}"
    try:
        for _ in range(600):
            with contextlib.suppress(OSError):
                if urllib.request.urlopen(url + "/readyz", timeout=2).status == 200:
                    break
            time.sleep(0.1)
        yield url
    finally:
        server.terminate()
        server.wait(timeout=60)


def _rows(folder: Path) -> list[dict[str, Any]]:
    return [json.loads(p.read_text()) for p in sorted((folder / "rollouts").glob("*.json"))]


def _bootstrap(values: np.ndarray, statistic, resamples: int = 2000, seed: int = 0) -> dict:
    """Percentile interval of ``statistic`` over resampled scenarios (rows of ``values``)."""
    rng = np.random.default_rng(seed)
    n = len(values)
    draws = [statistic(values[rng.integers(0, n, n)]) for _ in range(resamples)]
    draws = [d for d in draws if np.isfinite(d)]
    point = statistic(values)
    if not draws:
        return {"value": point, "low": None, "high": None}
    low, high = np.percentile(draws, [2.5, 97.5])
    return {"value": float(point), "low": float(low), "high": float(high)}


def report(args: argparse.Namespace) -> dict[str, Any]:
    from scipy.stats import kendalltau, spearmanr

    from artemis.sim.report import bootstrap_mean, by_group, per_scenario_summary, throughput

    out: dict[str, Any] = {
        "command": shlex.join(["scripts/closed_loop_study.py", *sys.argv[1:]]),
        "code_commit": git_commit(ROOT) or "unknown",
        "split": SPLIT,
        "seed": SEED,
        "replan_hz": args.replan_hz,
        "closed": {},
        "open": {},
        "latency": {},
    }
    listing = args.work / "start_tokens.txt"
    scenario_scores: dict[str, dict[str, dict[str, float]]] = {}
    token_pdms: dict[str, dict[str, float]] = {}
    labels = {_name(spec): label for spec, label in trained_specs(args.tables).items()}
    for spec in args.planners:
        planner = _name(spec)
        rows = _rows(args.work / "closed" / planner)
        if not rows:
            continue
        entry: dict[str, Any] = {"label": labels.get(planner, LABELS.get(spec, spec))}
        for traffic in ("non_reactive", "reactive"):
            ok = [r for r in rows if r["traffic"] == traffic and r["status"] == "ok"]
            entry[traffic] = bootstrap_mean([r["score"] for r in ok]) | {
                "failed": sum(r["traffic"] == traffic and r["status"] != "ok" for r in rows),
                "per_scenario": per_scenario_summary([r["report"] for r in ok]),
            }
            for r in ok:
                scenario_scores.setdefault(traffic, {}).setdefault(planner, {})[
                    r["scenario_id"]
                ] = r["score"]
            if traffic == "reactive":
                for key in ("layout", "manoeuvre"):
                    entry[f"reactive_by_{key}"] = by_group(ok, key)
        out["closed"][planner] = entry
        results = args.work / "open" / planner / "results.json"
        if results.exists():
            tokens = json.loads(results.read_text())["tokens"]
            valid = [t for t in tokens.values() if t.get("valid")]
            token_pdms[planner] = {k: t["pdms"] * 100 for k, t in tokens.items() if t.get("valid")}
            out["open"][planner] = {
                "pdms": float(np.mean([t["pdms"] for t in valid])) * 100 if valid else None,
                "epdms": float(np.mean([t["score"] for t in valid])) * 100 if valid else None,
                "tokens": len(valid),
            }
    out["open_vs_closed"] = _rank_agreement(out, scenario_scores, spearmanr, kendalltau)
    out["learned_pairs"] = _learned_pairs(out, scenario_scores, token_pdms)
    out["scenario_scores"] = scenario_scores  # {traffic: {planner: {scenario: CLS}}}
    for folder in sorted((args.work / "latency").glob("*")):
        ok = [r for r in _rows(folder) if r["status"] == "ok"]
        out["latency"][folder.name] = bootstrap_mean([r["score"] for r in ok]) | {
            "planner_call_ms_p50": throughput(ok)["planner_call_ms_p50"]
        }
    out["start_tokens"] = len(listing.read_text().split()) if listing.exists() else 0
    return out


def _rank_agreement(out: dict, scores: dict, spearmanr, kendalltau) -> dict[str, Any]:
    """Per traffic kind: ρ and τ between the planners' mean PDMS and mean CLS, each with a
    bootstrap interval over scenarios (the same resampled scenarios for both), and the pairs
    of planners whose order open loop and closed loop disagree on."""
    planners = [p for p in out["closed"] if out["open"].get(p, {}).get("pdms") is not None]
    result: dict[str, Any] = {}
    if len(planners) < 3:
        return result
    pdms = np.array([out["open"][p]["pdms"] for p in planners])
    for traffic, by_planner in scores.items():
        common = sorted(set.intersection(*(set(by_planner.get(p, {})) for p in planners)))
        if not common:
            continue
        table = np.array([[by_planner[p][s] for p in planners] for s in common])

        def rho(rows: np.ndarray) -> float:
            return float(spearmanr(pdms, rows.mean(axis=0)).statistic)

        def tau(rows: np.ndarray) -> float:
            return float(kendalltau(pdms, rows.mean(axis=0)).statistic)

        cls = table.mean(axis=0)
        flips = [
            [a, b]
            for (i, a), (j, b) in combinations(enumerate(planners), 2)
            if (pdms[i] - pdms[j]) * (cls[i] - cls[j]) < 0
        ]
        result[traffic] = {
            "planners": planners,
            "spearman_rho": _bootstrap(table, rho),
            "kendall_tau": _bootstrap(table, tau),
            "flipped_pairs": flips,
            "scenarios": len(common),
        }
    return result


def _paired(a: dict[str, float], b: dict[str, float]) -> dict[str, Any]:
    """Mean of ``a - b`` over their common keys with its bootstrap interval
    (:func:`artemis.sim.report.bootstrap_mean`), and whether the interval leaves out 0 (the
    instrument tells the two apart)."""
    from artemis.sim.report import bootstrap_mean

    result = bootstrap_mean([a[k] - b[k] for k in sorted(set(a) & set(b))])
    return result | {"separated": result["low"] > 0 or result["high"] < 0}  # NaN when empty


def _learned_pairs(out: dict, scenario_scores: dict, token_pdms: dict) -> dict[str, Any]:
    """Every pair of the learned ARTEMIS-family planners (the trained rows and the demo
    bundle), told apart or not by closed loop (paired over scenarios, CLS-NR and CLS-R) and by
    open loop (paired over the same start frames, PDMS): is closed loop the sharper
    instrument?"""
    learned = [p for p in out["closed"] if p in TRAINED_ROWS or p == _name(f"bundle:{DEMO}")]
    pairs = []
    for a, b in combinations(learned, 2):
        pair: dict[str, Any] = {"a": a, "b": b}
        for traffic, label in (("non_reactive", "cls_nr"), ("reactive", "cls_r")):
            by_planner = scenario_scores.get(traffic, {})
            if a in by_planner and b in by_planner:
                pair[label] = _paired(by_planner[a], by_planner[b])
        if a in token_pdms and b in token_pdms:
            pair["pdms"] = _paired(token_pdms[a], token_pdms[b])
        pairs.append(pair)
    separated = {
        label: sum(1 for p in pairs if p.get(label, {}).get("separated"))
        for label in ("cls_nr", "cls_r", "pdms")
    }
    return {"planners": learned, "pairs": pairs, "separated": separated}


def _interval(entry: dict[str, Any]) -> tuple[float, float, float]:
    return entry["mean"], entry["low"], entry["high"]


def pictures(args: argparse.Namespace, result: dict[str, Any]) -> list[Path]:
    """PDMS against CLS-NR and CLS-R (one point per planner with an open-loop score), CLS-R
    against latency (the fixed latencies; the measured ones as marks) and a filmstrip of the
    demo bundle's first reactive rollout."""
    from artemis.sim.charts import latency_curve, pdms_cls_scatter

    folder = args.pictures
    folder.mkdir(parents=True, exist_ok=True)
    written = []
    for traffic, label in (("non_reactive", "CLS-NR"), ("reactive", "CLS-R")):
        points = [
            (entry["label"], result["open"][name]["pdms"] / 100, *_interval(entry[traffic]))
            for name, entry in result["closed"].items()
            if result["open"].get(name, {}).get("pdms") is not None and entry[traffic]["n"]
        ]
        rho = result["open_vs_closed"].get(traffic, {}).get("spearman_rho", {}).get("value")
        note = f"Spearman rho {rho:.2f}" if rho is not None else None
        if len(points) >= 2:
            out = folder / f"closed-loop-pdms-vs-{label.lower()}.png"
            written.append(pdms_cls_scatter(points, out, label, note=note))
    fixed, marks = [], {}
    for name, entry in result["latency"].items():
        if not entry["n"]:
            continue
        if name.endswith("ms") and float(name[:-2]) in LATENCIES_MS:
            fixed.append((float(name[:-2]), *_interval(entry)))
        elif name.endswith("ms"):
            marks["paper-size bundle, measured"] = float(name[:-2])
        elif entry.get("planner_call_ms_p50"):
            marks["demo over HTTP, p50"] = round(entry["planner_call_ms_p50"], 1)
    if len(fixed) >= 2:
        out = folder / "closed-loop-latency.png"
        written.append(latency_curve(sorted(fixed), out, "demo bundle, CLS-R", marks=marks))
    run = args.work / "closed" / _name(f"bundle:{DEMO}")
    histories = sorted((run / "rollouts").glob("*__reactive.npz"))
    if histories:
        scenario = histories[0].name.split("__")[0]
        out = folder / "closed-loop-filmstrip.png"
        _run(
            args, str(args.bin / "artemis"), "sim", "picture", "--run", str(run),
            "--scenario", scenario, "--traffic", "reactive", "--out", str(out), "--filmstrip",
        )  # fmt: skip
        written.append(out)
    return written


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    args.work.mkdir(parents=True, exist_ok=True)
    if not args.no_trained:
        args.planners += [p for p in trained_specs(args.tables) if p not in args.planners]
    if "train" in args.stages:
        train(args)
    root = data(args) if "data" in args.stages else args.work / "data"
    if "closed" in args.stages:
        closed(args, root)
    if "open" in args.stages:
        open_loop(args, root)
    if "latency" in args.stages:
        latency(args, root)
    if "report" in args.stages:
        result = report(args)
        text = json.dumps(result, indent=1, default=float)
        if args.json:
            args.json.write_text(text + "\n")
        print(text[:4000])
        if args.pictures:
            for path in pictures(args, result):
                print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
