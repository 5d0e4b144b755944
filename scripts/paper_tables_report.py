"""``paper_tables.py report``: the rows' JSON → markdown tables (mean ± std over seeds) and a
PNG per table in docs/results/, assembled into docs/results.md."""

from __future__ import annotations

import json
from collections import defaultdict
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from artemis.world.scoring.evaluate import EPDMS_TABLE, PDMS_TABLE

PDMS_COLUMNS = PDMS_TABLE
EPDMS_COLUMNS = EPDMS_TABLE
# The full model's rows (main table, seeds shared with the ablations) that a table compares with.
REFERENCE = {
    "components": "ARTEMIS (full)",
    "routing": "learned routing (ARTEMIS)",
    "scale": "ARTEMIS (5 private experts, top-2, 2 refinement layers)",
    "data": "ARTEMIS (240 training logs, 1,800 steps)",
}
TITLES = {
    "main": "Main table (paper Tables I–II)",
    "components": "Components (paper Table III)",
    "routing": "Routing (paper Table IV)",
    "experts": "Each private expert forced alone, no retraining (paper Table V)",
    "scale": "Experts, top-k and refinement depth (paper Tables VI–VII), seeds 0–1",
    "data": "More training data against more steps, seed 0",
}
# docs/results.md's hand-written part (what the tables say, the scorer's and pipeline's checks)
# sits between these lines; a new report keeps it, after its own introduction.
KEEP_BEGIN = "<!-- hand-written: kept by `paper_tables.py report` -->"
KEEP_END = "<!-- end of the hand-written part; below: generated -->"


def kept_part(path: Path) -> list[str]:
    """The hand-written block of an existing report, markers included (none: empty)."""
    text = path.read_text() if path.is_file() else ""
    if KEEP_BEGIN not in text or KEEP_END not in text:
        return []
    block = text[text.index(KEEP_BEGIN) : text.index(KEEP_END) + len(KEEP_END)]
    return [*block.splitlines(), ""]


def _cell(values: list[float]) -> str:
    values = [100 * v for v in values if v is not None and v == v]
    if not values:
        return "–"
    if len(values) == 1:
        return f"{values[0]:.1f}"
    return f"{np.mean(values):.1f} ± {np.std(values, ddof=1):.1f}"


def _grouped(results: list[dict]) -> dict[str, list[dict]]:
    by_label: dict[str, list[dict]] = defaultdict(list)
    for r in results:
        by_label[r["label"]].append(r)
    return by_label


def table_markdown(results: list[dict], columns: tuple[tuple[str, str], ...]) -> str:
    """One row per planner (mean ± std over its seeds) in ``columns``, percent."""
    header = ["planner", "seeds", *(name for name, _ in columns)]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for label, runs in _grouped(results).items():
        seeds = len(runs) if runs[0]["seed"] is not None else "–"
        cells = [_cell([r["means"][k] for r in runs]) for _, k in columns]
        lines.append("| " + " | ".join([label, str(seeds), *cells]) + " |")
    return "\n".join(lines)


def table_png(results: list[dict], title: str, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    grouped = _grouped(results)
    labels = list(grouped)
    fig, ax = plt.subplots(figsize=(max(6, 1.3 * len(labels)), 3.6))
    x = np.arange(len(labels))
    for offset, key in ((-0.2, ("PDMS", "pdms")), (0.2, ("EPDMS", "score"))):
        values = [[100 * r["means"][key[1]] for r in grouped[label]] for label in labels]
        means = [np.mean(v) for v in values]
        errors = [np.std(v, ddof=1) if len(v) > 1 else 0.0 for v in values]
        ax.bar(x + offset, means, 0.4, yerr=errors, capsize=3, label=key[0])
    ax.set_xticks(x, labels, rotation=20, ha="right")
    ax.set_ylabel("score")
    ax.set_ylim(0, 100)
    ax.set_title(title)
    ax.legend(loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def routing_markdown(result: dict) -> str:
    stats = result["routing"]
    experts = [f"expert_{i}" for i in range(stats["experts"])]
    lines = [
        "| tokens of | tokens | " + " | ".join(experts) + " |",
        "|" + "---|" * (2 + len(experts)),
    ]
    lines.append(
        "| all | "
        + str(result["tokens"])
        + " | "
        + " | ".join(f"{100 * s:.0f} %" for s in stats["share"])
        + " |"
    )
    for group, entry in stats["share_by"].items():
        shares = " | ".join(f"{100 * s:.0f} %" for s in entry["share"])
        lines.append(f"| {group} | {entry['tokens']} | {shares} |")
    entropy = ", ".join(f"{e:.2f}" for e in stats["entropy_per_step"])
    lines.append("")
    lines.append(
        f"Router entropy per step (nats; {stats['entropy_max']:.2f} is uniform over "
        f"{stats['experts']} experts): {entropy}."
    )
    return "\n".join(lines)


def _contrasting_tokens(data: Path) -> dict[str, str]:
    """A turn, a stop and a follow of the test split: the first token (in token order) whose
    labels and human future show it (a turn turns over 0.5 rad in 4 s, a stop at a red light
    or stop line ends within 3 m, a follow has a braking lead or drives on past 15 m)."""
    from artemis.world.navsim.scene import SceneLoader
    from artemis.world.scoring.breakdown import split_token_labels
    from artemis.world.scoring.evaluate import NAVTEST_FILTER

    labels = split_token_labels(data, "test", NAVTEST_FILTER)
    loader = SceneLoader(data, "test", NAVTEST_FILTER)

    def future(token: str) -> np.ndarray:
        return loader.get_scene(token).ego_future_trajectory(8)

    wanted = {
        "turn": lambda x, t: x["manoeuvre"] in ("left", "right") and abs(future(t)[-1, 2]) > 0.5,
        "stop": lambda x, t: (
            bool({"red_light", "stop_line"} & set(x["events"])) and future(t)[-1, 0] < 3.0
        ),
        "follow": lambda x, t: (
            "lead_vehicle_braking" in x["events"]
            or (x["manoeuvre"] == "straight" and not x["events"] and future(t)[-1, 0] > 15.0)
        ),
    }
    picks: dict[str, str] = {}
    for name, test in wanted.items():
        token = next(
            (t for t, x in sorted(labels.items()) if t not in picks.values() and test(x, t)), None
        )
        if token is not None:
            picks[name] = token
    return picks


def proposals_png(checkpoint: Path, data: Path, path: Path) -> list[str]:
    """Each private expert's proposal in its own colour, with the plan and the human, on a
    turn, a stop and a follow; returns the tokens drawn."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import torch

    from artemis.model.checkpoint import load_model
    from artemis.model.data.cache import compute_features
    from artemis.world.navsim.scene import SceneLoader
    from artemis.world.scoring.evaluate import NAVTEST_FILTER

    model, config = load_model(checkpoint)
    loader = SceneLoader(data, "test", NAVTEST_FILTER)
    picks = _contrasting_tokens(data)
    fig, axes = plt.subplots(1, len(picks), figsize=(4.2 * len(picks), 4.4), squeeze=False)
    colours = plt.get_cmap("tab10")
    for ax, (name, token) in zip(axes[0], picks.items()):
        scene = loader.get_scene(token)
        f = compute_features(scene, config.features)
        with torch.no_grad():
            out = model.propose(
                *(torch.as_tensor(f[k])[None] for k in ("camera", "lidar", "status"))
            )
        for e, proposal in enumerate(out["proposals"][0].numpy()):
            ax.plot(
                proposal[:, 1], proposal[:, 0], "-o", ms=2, color=colours(e), label=f"expert_{e}"
            )
        plan = out["trajectory"][0].numpy()
        human = scene.ego_future_trajectory(8)
        ax.plot(plan[:, 1], plan[:, 0], "-", lw=3, color="black", alpha=0.5, label="plan")
        ax.plot(human[:, 1], human[:, 0], ":", lw=2, color="grey", label="human")
        ax.set_title(f"{name} ({token})")
        ax.set_xlabel("y (m, left +)")
        ax.invert_xaxis()
        ax.set_aspect("equal", adjustable="datalim")
    axes[0][0].set_ylabel("x (m, forward)")
    axes[0][-1].legend(fontsize=7, loc="best")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return list(picks.values())


def specialisation_summary(stats: dict) -> str:
    """A plain reading of the routing shares: which experts never run, which run always, and
    for the others the layouts where their share is highest and lowest."""
    share, in_steps = stats["share"], stats.get("in_steps", stats["share"])
    experts = range(stats["experts"])
    unused = [f"expert_{e}" for e in experts if share[e] < 0.01]
    always = [f"expert_{e} ({100 * in_steps[e]:.0f} %)" for e in experts if in_steps[e] >= 0.8]
    layouts = {k: v for k, v in stats["share_by"].items() if k.startswith("layout=")}
    lines = []
    if unused:
        lines.append(f"Never chosen: {', '.join(unused)} (under 1 % of the expert runs).")
    if always:
        lines.append(f"Chosen at 80 % of the steps or more: {', '.join(always)}.")
    for e in experts:
        name = f"expert_{e}"
        if name in unused or in_steps[e] >= 0.8 or not layouts:
            continue
        ranked = sorted(layouts.items(), key=lambda kv: kv[1]["share"][e])
        low, high = ranked[0], ranked[-1]
        lines.append(
            f"{name}: {100 * high[1]['share'][e]:.0f} % of the runs on {high[0][7:]}, "
            f"{100 * low[1]['share'][e]:.0f} % on {low[0][7:]}."
        )
    return " ".join(lines)


def write_report(
    results_dir: Path,
    rows: Mapping[str, Any],
    checkpoint: Path | None = None,
    data: Path | None = None,
) -> Path:
    results = {
        key: json.loads((results_dir / f"{key}.json").read_text())
        for key in rows
        if (results_dir / f"{key}.json").is_file()
    }
    parts = [
        "# The paper's evidence on the synthetic benchmark",
        "",
        "Generated by `python scripts/paper_tables.py report` from the per-row JSON beside this",
        "file (`docs/results/<row>.json`, each with the exact commands that produced it).",
        f"Rows done: {len(results)} of {len(rows)}; a missing row is still to be trained",
        "(`python scripts/paper_tables.py status`).",
        "",
        *kept_part(results_dir.parent / "results.md"),
    ]
    for table, title in TITLES.items():
        done = [r for k, r in results.items() if rows[k].table == table]
        if table in REFERENCE and done:
            seeds = {r["seed"] for r in done}
            done = [
                {**r, "label": REFERENCE[table]}
                for k, r in results.items()
                if rows[k].table == "main" and r["label"] == "ARTEMIS" and r["seed"] in seeds
            ] + done
        parts += [f"## {title}", ""]
        if not done:
            parts += ["No row of this table has been run yet.", ""]
            continue
        parts += ["PDMS (NAVSIM v1.1):", "", table_markdown(done, PDMS_COLUMNS), ""]
        parts += ["EPDMS (NAVSIM v2):", "", table_markdown(done, EPDMS_COLUMNS), ""]
        png = results_dir / f"{table}.png"
        table_png(done, title, png)
        parts += [f"![{title}](results/{png.name})", ""]
    routed = [r for r in results.values() if r.get("routing") and r["label"] == "ARTEMIS"]
    if routed:
        parts += ["## Expert specialisation (ARTEMIS, seed " + str(routed[0]["seed"]) + ")", ""]
        parts += [routing_markdown(routed[0]), ""]
        parts += [specialisation_summary(routed[0]["routing"]), ""]
        if checkpoint is not None and checkpoint.is_file() and data is not None:
            png = results_dir / "proposals.png"
            tokens = proposals_png(checkpoint, data, png)
            parts += [
                f"Each expert's forced proposal on a turn, a stop and a follow ({', '.join(tokens)}):",
                "",
                "![proposals](results/proposals.png)",
                "",
            ]
    path = results_dir.parent / "results.md"
    path.write_text("\n".join(parts) + "\n")
    return path
