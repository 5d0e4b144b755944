"""How sure a score difference is: log-level bootstrap intervals of ``artemis eval`` results.

The tokens of one log share its road, traffic and weather, so they are not independent samples:
a 30-log split is 30 draws, not 500. This resamples whole logs with replacement (a cluster
bootstrap) and prints, per metric, the base planner's mean with its 95 % interval and each
other planner's paired difference from it (on the tokens both scored validly) with its 95 %
interval and the share of resamples in which it is ahead.

    python scripts/compare_evals.py --base shipped=EVAL/shipped \
        --eval retrained=EVAL/retrained --eval ctrv=EVAL/ctrv --out compare.json
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

METRICS = ("pdms", "score")  # PDMS (NAVSIM v1.1) and EPDMS (NAVSIM v2, ``score`` in the CSV)
LEVEL = 0.95


class CompareError(ValueError):
    pass


def load_eval(folder: Path) -> dict:
    path = folder / "results.json"
    if not path.is_file():
        raise CompareError(f"{folder} is not an artemis eval folder (no results.json)")
    return json.loads(path.read_text())


def valid_rows(result: dict) -> dict[str, dict]:
    return {token: row for token, row in result["tokens"].items() if row.get("valid")}


def interval(values: np.ndarray) -> tuple[float, float]:
    tail = (1.0 - LEVEL) / 2 * 100
    low, high = np.percentile(values, [tail, 100 - tail])
    return float(low), float(high)


def log_resamples(logs: list[str], resamples: int, seed: int) -> np.ndarray:
    """[resamples, n_logs] indices into ``logs``, drawn with replacement."""
    rng = np.random.default_rng(seed)
    return rng.integers(0, len(logs), size=(resamples, len(logs)))


def resampled_means(
    values: np.ndarray, token_logs: np.ndarray, logs: list[str], draws: np.ndarray
) -> np.ndarray:
    """Token means of each resample, where a drawn log brings all its tokens."""
    index = {log: i for i, log in enumerate(logs)}
    groups = np.array([index[log] for log in token_logs])
    sums = np.bincount(groups, weights=values, minlength=len(logs))
    counts = np.bincount(groups, minlength=len(logs)).astype(float)
    return sums[draws].sum(axis=1) / counts[draws].sum(axis=1)


def compare(
    base: tuple[str, dict],
    others: list[tuple[str, dict]],
    metrics: tuple[str, ...] = METRICS,
    resamples: int = 2000,
    seed: int = 0,
) -> dict:
    base_name, base_result = base
    splits = {base_result.get("split")} | {result.get("split") for _, result in others}
    if len(splits) != 1:
        raise CompareError(f"the evals cover different splits: {sorted(map(str, splits))}")
    base_rows = valid_rows(base_result)
    if not base_rows:
        raise CompareError(f"{base_name} has no validly scored token")
    logs = sorted({row["log_name"] for row in base_rows.values()})
    draws = log_resamples(logs, resamples, seed)
    report: dict = {
        "split": base_result.get("split"),
        "logs": len(logs),
        "resamples": resamples,
        "level": LEVEL,
        "base": {"name": base_name, "tokens": len(base_rows)},
        "others": {},
    }
    tokens = sorted(base_rows)
    token_logs = np.array([base_rows[t]["log_name"] for t in tokens])
    for metric in metrics:
        values = np.array([float(base_rows[t][metric]) for t in tokens])
        means = resampled_means(values, token_logs, logs, draws)
        report["base"][metric] = {"mean": float(values.mean()), "interval": interval(means)}
    for name, result in others:
        rows = valid_rows(result)
        common = sorted(set(rows) & set(base_rows))
        if not common:
            raise CompareError(f"{name} shares no validly scored token with {base_name}")
        common_logs = np.array([base_rows[t]["log_name"] for t in common])
        entry: dict = {"tokens": len(common)}
        for metric in metrics:
            diff = np.array([float(rows[t][metric]) - float(base_rows[t][metric]) for t in common])
            means = resampled_means(diff, common_logs, logs, draws)
            means = means[np.isfinite(means)]  # a resample may draw only logs it lacks
            entry[metric] = {
                "mean": float(np.mean([float(rows[t][metric]) for t in common])),
                "difference": float(diff.mean()),
                "interval": interval(means),
                "ahead_share": float((means > 0).mean()),
            }
        report["others"][name] = entry
    return report


def print_report(report: dict) -> None:
    base = report["base"]
    print(f"{report['split']}: {report['logs']} logs, {report['resamples']} log resamples")
    for metric in (m for m in METRICS if m in base):
        low, high = base[metric]["interval"]
        print(
            f"  {metric:6s} {base['name']}: {100 * base[metric]['mean']:.1f} "
            f"[{100 * low:.1f}, {100 * high:.1f}]"
        )
        for name, entry in report["others"].items():
            row = entry[metric]
            low, high = row["interval"]
            print(
                f"  {metric:6s} {name}: {100 * row['mean']:.1f}, "
                f"{100 * row['difference']:+.1f} [{100 * low:+.1f}, {100 * high:+.1f}], "
                f"ahead in {100 * row['ahead_share']:.0f} %"
            )


def parse_named(value: str) -> tuple[str, Path]:
    name, sep, folder = value.partition("=")
    if not sep or not name or not folder:
        raise argparse.ArgumentTypeError(f"expected NAME=EVAL_DIR, got {value!r}")
    return name, Path(folder)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--base", type=parse_named, required=True, help="NAME=EVAL_DIR")
    p.add_argument("--eval", type=parse_named, action="append", default=[], help="NAME=EVAL_DIR")
    p.add_argument("--resamples", type=int, default=2000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, default=None, help="write the figures as JSON")
    args = p.parse_args(argv)
    if args.resamples < 1:
        p.error("--resamples must be at least 1")
    try:
        base = (args.base[0], load_eval(args.base[1]))
        others = [(name, load_eval(folder)) for name, folder in args.eval]
        report = compare(base, others, resamples=args.resamples, seed=args.seed)
    except CompareError as error:
        print(f"error: {error}")
        return 2
    print_report(report)
    if args.out is not None:
        args.out.write_text(json.dumps(report, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
