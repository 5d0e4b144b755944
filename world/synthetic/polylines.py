"""Polyline helpers for the synthetic world: sampling, offsets, Hermite curves, projections."""

from __future__ import annotations

import numpy as np


def arc_length(points: np.ndarray) -> np.ndarray:
    """Cumulative arc length [N] of a polyline [N, 2]."""
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(seg)])


def headings(points: np.ndarray) -> np.ndarray:
    """Tangent heading [N] of a polyline (central differences, one-sided at the ends)."""
    d = np.gradient(points, axis=0)
    return np.arctan2(d[:, 1], d[:, 0])


def normals(points: np.ndarray) -> np.ndarray:
    """Unit left normals [N, 2] of a polyline."""
    h = headings(points)
    return np.stack([-np.sin(h), np.cos(h)], axis=1)


def offset(points: np.ndarray, distance: float) -> np.ndarray:
    """Polyline shifted ``distance`` m to its left (negative: right)."""
    return points + distance * normals(points)


def curvature(points: np.ndarray) -> np.ndarray:
    """Signed curvature [N] (1/m, left turns positive)."""
    h = np.unwrap(headings(points))
    s = arc_length(points)
    if len(points) < 3 or s[-1] <= 0:
        return np.zeros(len(points))
    return np.gradient(h, s)


def resample(points: np.ndarray, step: float) -> np.ndarray:
    """Polyline resampled at (about) equal spacing ``step``, keeping both ends."""
    s = arc_length(points)
    n = max(int(np.ceil(s[-1] / step)), 1) + 1
    t = np.linspace(0.0, s[-1], n)
    return np.stack([np.interp(t, s, points[:, 0]), np.interp(t, s, points[:, 1])], axis=1)


def interpolate(points: np.ndarray, s_table: np.ndarray, s: np.ndarray | float) -> np.ndarray:
    """Points at arc lengths ``s`` (clamped to the polyline)."""
    s = np.clip(s, 0.0, s_table[-1])
    return np.stack([np.interp(s, s_table, points[:, 0]), np.interp(s, s_table, points[:, 1])], -1)


def hermite(p0: np.ndarray, h0: float, p1: np.ndarray, h1: float, n: int) -> np.ndarray:
    """Cubic Hermite curve [n, 2] between two poses, close to a circular arc when one fits.

    The tangent length is that of the cubic matching a circular arc of the turn angle θ,
    ``2·tan(θ/4)/sin(θ/2)·chord`` (1·chord when straight, 1.17·chord at 90°): shorter tangents
    bunch the whole turn into a tight bend in the middle (radius ~2 m for an urban right turn),
    which no car drives and a kinematic bicycle cannot track.
    """
    chord = max(float(np.linalg.norm(p1 - p0)), 1e-3)
    theta = abs(float(wrap(h1 - h0)))
    k = chord * (2 * np.tan(theta / 4) / np.sin(theta / 2) if theta > 1e-3 else 1.0)
    m0 = k * np.array([np.cos(h0), np.sin(h0)])
    m1 = k * np.array([np.cos(h1), np.sin(h1)])
    t = np.linspace(0.0, 1.0, n)[:, None]
    h00, h10 = 2 * t**3 - 3 * t**2 + 1, t**3 - 2 * t**2 + t
    h01, h11 = -2 * t**3 + 3 * t**2, t**3 - t**2
    return h00 * p0 + h10 * m0 + h01 * p1 + h11 * m1


def strip_polygon(left: np.ndarray, right: np.ndarray) -> np.ndarray:
    """Closed ring [2N, 2] of the band between a left and a right polyline."""
    return np.concatenate([left, right[::-1]], axis=0)


def arc(center: np.ndarray, radius: float, a0: float, a1: float, step: float) -> np.ndarray:
    """Circular arc from angle a0 to a1 (counter-clockwise when a1 > a0)."""
    n = max(int(np.ceil(abs(a1 - a0) * radius / step)), 2) + 1
    a = np.linspace(a0, a1, n)
    return center + radius * np.stack([np.cos(a), np.sin(a)], axis=1)


def clothoid_road(
    start: np.ndarray, heading: float, length: float, kappa: list[float], step: float
) -> np.ndarray:
    """Road reference line: piecewise-linear curvature through the given knots, integrated."""
    n = max(int(np.ceil(length / step)), 1) + 1
    s = np.linspace(0.0, length, n)
    knots = np.linspace(0.0, length, len(kappa))
    k = np.interp(s, knots, kappa)
    ds = np.diff(s, prepend=0.0)
    h = heading + np.cumsum(k * ds)
    xy = np.cumsum(np.stack([np.cos(h) * ds, np.sin(h) * ds], axis=1), axis=0)
    return start + xy - xy[0]


def project(
    points: np.ndarray, s_table: np.ndarray, queries: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Arc length and signed lateral offset (left +) of each query [M, 2] on a polyline."""
    a, b = points[:-1], points[1:]
    ab = b - a
    L2 = np.maximum((ab**2).sum(1), 1e-12)
    rel = queries[:, None, :] - a[None]
    t = np.clip((rel * ab[None]).sum(-1) / L2[None], 0.0, 1.0)
    closest = a[None] + t[..., None] * ab[None]
    d2 = ((queries[:, None, :] - closest) ** 2).sum(-1)
    i = np.argmin(d2, axis=1)
    rows = np.arange(len(queries))
    s = s_table[i] + t[rows, i] * np.sqrt(L2[i])
    cross = ab[i, 0] * rel[rows, i, 1] - ab[i, 1] * rel[rows, i, 0]
    lat = np.sign(cross) * np.sqrt(d2[rows, i])
    return s, lat


def project_near(
    points: np.ndarray, s_table: np.ndarray, query: np.ndarray, near: float | None, window: float
) -> tuple[float, float]:
    """Arc length and signed offset of one query [2] on a polyline, searched only within
    ``window`` of arc length ``near`` (the whole line when ``near`` is None), so a line that
    passes close to itself never snaps to its other piece."""
    lo, hi = 0, len(points)
    if near is not None:
        lo = max(int(np.searchsorted(s_table, near - window)) - 1, 0)
        hi = min(int(np.searchsorted(s_table, near + window)) + 2, hi)
    if hi - lo < 2:
        lo, hi = max(hi - 2, 0), max(hi, 2)
    s, lateral = project(
        points[lo:hi], s_table[lo:hi] - s_table[lo], np.asarray(query, dtype=np.float64)[None]
    )
    return float(s[0] + s_table[lo]), float(lateral[0])


def wrap(angle: np.ndarray | float) -> np.ndarray | float:
    """Angle wrapped to [-π, π)."""
    return (np.asarray(angle) + np.pi) % (2 * np.pi) - np.pi


def to_local(points: np.ndarray, pose: tuple[float, float, float]) -> np.ndarray:
    """Global xy [N, 2] into the frame of pose (x, y, heading)."""
    x, y, h = pose
    c, s = np.cos(h), np.sin(h)
    d = points - np.array([x, y])
    return np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]], axis=1)
