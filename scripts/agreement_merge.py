"""Merge agreement-sweep summaries of disjoint chunks into one, so that a sweep too long for one
sitting (the 3,000-token goal) runs as chunks with distinct ``--seed``\\ s, one at a time:

    .venv/bin/python scripts/agreement_merge.py CHUNK.json [CHUNK.json ...] --out MERGED.json

Every chunk must have the same planners and tolerance and a first generator seed of its own
(``agreement_sweep.py`` gives mix ``k`` seed ``--seed + k``, so chunks ``--seed`` 1,000 apart
never share a world). Max differences are the max over chunks, counts add up, mismatches and
undetermined tokens are concatenated, each chunk's refusal checks are kept, and ``chunks``
lists each chunk's command, tokens and seconds.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

SEED_SPACING = 1000


class MergeError(ValueError):
    """The chunks cannot be merged; the message says why."""


def _seed(chunk: dict[str, Any]) -> int:
    """The chunk's first generator seed, which ``agreement_sweep.py`` writes into its summary."""
    if "seed" not in chunk:
        raise MergeError(f"chunk {chunk.get('command', '?')!r} records no seed: rerun it")
    return int(chunk["seed"])


def _max(a: float | None, b: float | None) -> float | None:
    """Max of two differences; ``None`` stands for an infinite one (NaN on one side)."""
    return None if a is None or b is None else max(a, b)


def _max_tables(tables: Sequence[dict[str, dict[str, float | None]]]) -> dict[str, Any]:
    out: dict[str, dict[str, float | None]] = {}
    for table in tables:
        for comparison, worst in table.items():
            merged = out.setdefault(comparison, {})
            for metric, value in worst.items():
                merged[metric] = _max(merged[metric], value) if metric in merged else value
    return out


def _add_counts(target: dict[str, Any], source: dict[str, Any]) -> None:
    """Add ``source``'s numbers into ``target`` (nested dicts; lists are concatenated)."""
    for key, value in source.items():
        if isinstance(value, dict):
            _add_counts(target.setdefault(key, {}), value)
        elif isinstance(value, list):
            target[key] = sorted({*target.get(key, []), *value})
        else:
            target[key] = target.get(key, 0) + value


def merge(chunks: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """One summary of ``chunks`` (see the module doc); :class:`MergeError` where they differ."""
    if not chunks:
        raise MergeError("no chunk to merge")
    first = chunks[0]
    for chunk in chunks[1:]:
        for key in ("planners", "tolerance"):
            if chunk[key] != first[key]:
                raise MergeError(f"chunks differ in {key}: {first[key]} and {chunk[key]}")
    seeds = [_seed(c) for c in chunks]
    for i, a in enumerate(seeds):
        for b in seeds[i + 1 :]:
            if abs(a - b) < SEED_SPACING:
                raise MergeError(
                    f"seeds {a} and {b} are under {SEED_SPACING} apart: worlds overlap"
                )
    merged: dict[str, Any] = {
        "command": [c["command"] for c in chunks],
        "tolerance": first["tolerance"],
        "planners": first["planners"],
        "comparisons": _max_tables([c["comparisons"] for c in chunks]),
        "comparisons_determined": _max_tables(
            [c.get("comparisons_determined", c["comparisons"]) for c in chunks]
        ),
    }
    if "pdms_v1.1_not_compared" in first:
        merged["pdms_v1.1_not_compared"] = first["pdms_v1.1_not_compared"]
    for key in ("per_planner", "variants", "sub_metrics_below_1", "generated"):
        merged[key] = {}
        for chunk in chunks:
            _add_counts(merged[key], chunk.get(key, {}))
    merged["mismatches"] = [m for c in chunks for m in c["mismatches"]]
    merged["undetermined"] = [m for c in chunks for m in c.get("undetermined", [])]
    merged["refusals"] = [c["refusals"] for c in chunks if "refusals" in c]
    merged["seconds"] = sum(c["seconds"] for c in chunks)
    merged["chunks"] = [
        {
            "command": c["command"],
            "seed": s,
            "tokens": c["generated"]["tokens"],
            "seconds": c["seconds"],
        }
        for c, s in zip(chunks, seeds, strict=True)
    ]
    return merged


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("chunks", nargs="+", type=Path, help="summary JSONs of agreement_sweep.py")
    p.add_argument("--out", type=Path, required=True, help="the merged summary JSON")
    args = p.parse_args(argv)
    try:
        merged = merge([json.loads(path.read_text()) for path in args.chunks])
    except (MergeError, OSError, json.JSONDecodeError, KeyError) as error:
        print(f"agreement_merge: {error}", file=sys.stderr)
        return 2
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(merged, indent=1) + "\n")
    generated = merged["generated"]
    print(
        f"{len(args.chunks)} chunks: {generated['tokens']} tokens, {generated['logs']} logs, "
        f"{len(merged['mismatches'])} mismatches, {len(merged['undetermined'])} undetermined"
        f" -> {args.out}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
