"""The closed-loop study's charts, from numbers already computed: open-loop PDMS against CLS (one
point per planner) and CLS against the planner's latency, each CLS with its interval (e.g. the
bootstrap 95 % interval over scenarios). Scores are on the scorers' 0-1 scale."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from artemis.sim.pictures import DPI, PictureError

SCATTER_PX = (640, 560)
LATENCY_PX = (640, 420)
#: Marker shapes, the next one once the colours run out, so that no two planners look alike.
SCATTER_MARKERS = ("o", "s", "^", "D")
#: Matplotlib's tab10, one colour per planner or series.
SERIES_COLOURS = (
    "#1f77b4",
    "#ff7f0e",
    "#2ca02c",
    "#d62728",
    "#9467bd",
    "#8c564b",
    "#e377c2",
    "#7f7f7f",
    "#bcbd22",
    "#17becf",
)

#: (planner, pdms, cls, cls_low, cls_high)
ScatterPoint = tuple[str, float, float, float, float]
#: (latency_ms, cls, cls_low, cls_high)
LatencyPoint = tuple[float, float, float, float]


def _check_interval(what: str, value: float, low: float, high: float) -> None:
    for name, v in (("value", value), ("low", low), ("high", high)):
        if not (np.isfinite(v) and 0.0 <= v <= 1.0):
            raise PictureError(f"{what}: {name} {v} is not a score in [0, 1]")
    if not low <= value <= high:
        raise PictureError(f"{what}: the interval [{low}, {high}] does not hold {value}")


def _png(out: str | Path) -> Path:
    out = Path(out)
    if out.suffix.lower() != ".png":
        raise PictureError(f"{out}: charts are written as .png")
    out.parent.mkdir(parents=True, exist_ok=True)
    return out


def _figure(size_px: tuple[int, int]):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt.figure(figsize=(size_px[0] / DPI, size_px[1] / DPI), dpi=DPI)


def _save(fig, out: Path) -> Path:
    import matplotlib.pyplot as plt

    try:
        fig.savefig(out, dpi=DPI)
    finally:
        plt.close(fig)
    return out


def pdms_cls_scatter(
    points: Sequence[ScatterPoint],
    out: str | Path,
    cls_label: str = "CLS-R",
    title: str | None = None,
    note: str | None = None,
) -> Path:
    """Open-loop PDMS (x) against closed-loop score (y) with its interval, one point per planner
    (named in the legend beside the plot, which never overlaps), and the diagonal where the two
    agree; ``note`` (e.g. Spearman's rho) goes under the title. A PNG of ``SCATTER_PX``."""
    out = _png(out)
    if not points:
        raise PictureError("no planners to plot")
    for row in points:
        if len(row) != 5:
            raise PictureError(f"{row!r}: want (planner, pdms, cls, cls_low, cls_high)")
        name, pdms, cls, low, high = row
        _check_interval(f"{name} PDMS", pdms, pdms, pdms)
        _check_interval(f"{name} {cls_label}", cls, low, high)
    fig = _figure(SCATTER_PX)
    ax = fig.add_axes((0.11, 0.1, 0.52, 0.8 if note else 0.83))
    x_low = max(0.0, min(float(p[1]) for p in points) - 0.05)
    ax.plot([0, 1], [0, 1], ls="--", color="0.7", lw=1, zorder=0, label="PDMS = CLS")
    for i, (name, pdms, cls, low, high) in enumerate(points):
        colour = SERIES_COLOURS[i % len(SERIES_COLOURS)]
        marker = SCATTER_MARKERS[(i // len(SERIES_COLOURS)) % len(SCATTER_MARKERS)]
        ax.errorbar(
            pdms, cls, yerr=[[cls - low], [high - cls]], fmt=marker, ms=6, color=colour,
            ecolor=colour, elinewidth=1.2, capsize=3, zorder=3, label=name,
        )  # fmt: skip
    ax.set_xlim(x_low, 1.01)
    ax.set_ylim(0.0, 1.02)
    ax.grid(color="0.92", lw=0.8, zorder=0)
    ax.set_xlabel("open-loop PDMS")
    ax.set_ylabel(f"closed-loop {cls_label} (interval)")
    ax.legend(loc="center left", bbox_to_anchor=(1.02, 0.5), fontsize=8, frameon=False)
    fig.suptitle(title or f"open loop against closed loop: PDMS and {cls_label}", fontsize=11)
    if note:
        fig.text(0.5, 0.915, note, ha="center", va="center", fontsize=8.5, color="0.3")
    return _save(fig, out)


def _check_series(label: str, points: Sequence[LatencyPoint]) -> np.ndarray:
    if not points:
        raise PictureError(f"series {label!r} has no points")
    for row in points:
        if len(row) != 4:
            raise PictureError(f"{label}: {row!r}: want (latency_ms, cls, cls_low, cls_high)")
        latency, cls, low, high = row
        if not (np.isfinite(latency) and latency >= 0):
            raise PictureError(f"{label}: latency {latency} ms is not >= 0")
        _check_interval(f"{label} at {latency:g} ms", cls, low, high)
    return np.array(sorted(points), dtype=float)


def latency_curve(
    points: Sequence[LatencyPoint],
    out: str | Path,
    label: str = "CLS-R",
    second: Sequence[LatencyPoint] | None = None,
    second_label: str = "second series",
    marks: Mapping[str, float] | None = None,
    title: str | None = None,
) -> Path:
    """The closed-loop score (with its interval, shaded) against the planner's latency L [ms],
    optionally a second series, and vertical marks at named latencies (e.g. a model's measured
    ``POST /plan`` time). A PNG of ``LATENCY_PX``."""
    out = _png(out)
    series = [(label, _check_series(label, points))]
    if second is not None:
        series.append((second_label, _check_series(second_label, second)))
    fig = _figure(LATENCY_PX)
    ax = fig.add_axes((0.1, 0.13, 0.86, 0.75))
    for i, (name, data) in enumerate(series):
        colour = SERIES_COLOURS[i % len(SERIES_COLOURS)]
        latency, cls, low, high = data.T
        ax.fill_between(latency, low, high, color=colour, alpha=0.15, lw=0)
        ax.errorbar(
            latency, cls, yerr=[cls - low, high - cls], fmt="o-", ms=5, lw=1.6, color=colour,
            ecolor=colour, elinewidth=1.0, capsize=3, label=name,
        )  # fmt: skip
    for name, latency in (marks or {}).items():
        ax.axvline(latency, color="0.45", ls=":", lw=1.2)
        ax.annotate(
            f"{name} ({latency:g} ms)", (latency, 1.0), xycoords=("data", "axes fraction"),
            xytext=(3, -3), textcoords="offset points", rotation=90, va="top", ha="left",
            fontsize=7.5, color="0.35",
        )  # fmt: skip
    lows = np.concatenate([data[:, 2] for _, data in series])
    ax.set_ylim(max(0.0, float(lows.min()) - 0.05), 1.0)
    ax.set_xlim(left=min(0.0, ax.get_xlim()[0]))
    ax.grid(color="0.92", lw=0.8)
    ax.set_xlabel("latency L: request to plan in force (ms)")
    ax.set_ylabel("closed-loop score (interval)")
    ax.legend(loc="lower left", fontsize=8, frameon=False)
    fig.suptitle(title or "closed-loop score against planner latency", fontsize=11)
    return _save(fig, out)
