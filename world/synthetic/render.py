"""Pinhole camera rendering of the synthetic world (painter's algorithm with PIL).

Ground layers (terrain, asphalt, car parks, raised walkways with kerb faces, lane markings,
crosswalk stripes, stop lines) are drawn in that order, then every visible box face (vehicles
with a cabin, pedestrians, static objects, buildings) sorted far to near, flat-shaded by a
per-log sun and ambient light. Polygons are clipped against the near plane in camera space,
so long road polygons project exactly. The rig follows NAVSIM's: 8 cameras at fixed yaws,
f = 1545 px at 1920 px width scaled with the raw image size.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely
from PIL import Image, ImageDraw
from shapely.geometry import Polygon, box

from artemis.world.synthetic import polylines as geo
from artemis.world.synthetic.config import CAMERA_YAW_DEG, SensorConfig
from artemis.world.synthetic.roads import CENTRE, DASHED, SOLID, Network

# Camera axes (x right, y down, z forward) expressed in the vehicle frame (x fwd, y left, z up).
CAM_BASE = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


@dataclass(frozen=True)
class Camera:
    name: str
    rotation: np.ndarray  # sensor → ego rotation (3×3)
    translation: np.ndarray  # sensor position in the ego frame
    intrinsic: np.ndarray


def camera_rig(config: SensorConfig) -> dict[str, Camera]:
    """The 8 NAVSIM cameras with intrinsics scaled to the configured image size."""
    scale = config.image_width / config.reference_width
    f = config.reference_focal * scale
    K = np.array(
        [
            [f, 0, config.image_width / 2],
            [0, f, config.reference_cy * config.image_height / config.reference_height],
            [0, 0, 1.0],
        ]
    )
    rig = {}
    for name, yaw_deg in CAMERA_YAW_DEG.items():
        yaw, pitch = np.radians(yaw_deg), np.radians(config.camera_pitch_deg)
        rz = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
        ry = np.array(
            [[np.cos(pitch), 0, np.sin(pitch)], [0, 1, 0], [-np.sin(pitch), 0, np.cos(pitch)]]
        )
        pos = np.array(
            [
                config.lidar_translation[0] + config.camera_forward * np.cos(yaw),
                config.camera_forward * np.sin(yaw),
                config.camera_height,
            ]
        )
        rig[name] = Camera(name, rz @ ry @ CAM_BASE, pos, K)
    return rig


@dataclass(frozen=True)
class Look:
    """Per-log appearance: colours and light."""

    sky_top: np.ndarray
    sky_horizon: np.ndarray
    terrain: np.ndarray
    asphalt: np.ndarray
    walkway: np.ndarray
    carpark: np.ndarray
    sun: np.ndarray
    ambient: float
    brightness: float


def random_look(rng: np.random.Generator) -> Look:
    sky = [(90, 140, 210), (150, 160, 175), (200, 150, 120), (70, 110, 190)][int(rng.integers(4))]
    az, el = rng.uniform(-np.pi, np.pi), rng.uniform(0.3, 1.2)
    return Look(
        sky_top=np.array(sky, float) * rng.uniform(0.8, 1.0),
        sky_horizon=np.array([215, 220, 225], float) * rng.uniform(0.85, 1.0),
        terrain=np.array(
            [(95, 120, 70), (140, 125, 95), (110, 115, 80)][int(rng.integers(3))], float
        )
        * rng.uniform(0.8, 1.1),
        asphalt=np.full(3, rng.uniform(65, 100)),
        walkway=np.full(3, rng.uniform(150, 185)) * np.array([1.0, 0.98, 0.95]),
        carpark=np.full(3, rng.uniform(80, 110)),
        sun=np.array([np.cos(az) * np.cos(el), np.sin(az) * np.cos(el), np.sin(el)]),
        ambient=float(rng.uniform(0.35, 0.6)),
        brightness=float(rng.uniform(0.75, 1.1)),
    )


class WorldPainter:
    """Static world geometry of one network, prepared once per log."""

    def __init__(self, net: Network, config: SensorConfig, look: Look) -> None:
        self.config, self.look, self.net = config, look, net
        asphalt = list(net.road_segments.values()) + list(net.intersections.values())
        asphalt += [lane.polygon for lane in net.lanes.values() if lane.kind == "connector"]
        self.layers: list[tuple[list[Polygon], np.ndarray, float]] = [
            (asphalt, look.asphalt, 0.0),
            (list(net.carparks.values()), look.carpark, 0.0),
            (list(net.walkways.values()), look.walkway, 0.0),
        ]
        marks, colors = [], []
        for line, kind in net.boundaries.values():
            if kind == DASHED:
                for seg in _dashes(line, config.dash_length, config.dash_gap):
                    marks.append(_thin(seg, config.marking_width))
                    colors.append((235, 235, 230))
            elif kind in (CENTRE, SOLID):
                marks.append(_thin(line, config.marking_width))
                colors.append((230, 190, 60) if kind == CENTRE else (235, 235, 230))
        for poly in net.markings:
            marks.append(poly)
            colors.append((240, 240, 240))
        self.marks = marks
        self.mark_colors = colors
        self.mark_centers = np.array([m.centroid.coords[0] for m in marks]).reshape(-1, 2)
        self.road_union = shapely.union_all(asphalt + list(net.carparks.values()))
        self.walk_union = shapely.union_all(list(net.walkways.values()))
        self.mark_union = shapely.union_all(marks) if marks else Polygon()
        for g in (self.road_union, self.walk_union, self.mark_union):
            shapely.prepare(g)

    def ground(self, center: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
        """(ring [N, 3] global, colour) of every ground polygon near ``center``, in draw order."""
        r = self.config.render_range_m
        clip = box(center[0] - r, center[1] - r, center[0] + r, center[1] + r)
        out = []
        for polys, color, z in self.layers:
            for p in polys:
                for piece in _pieces(p.intersection(clip)):
                    out.append((_ring3(piece, z), color))
        near = (
            np.flatnonzero(np.abs(self.mark_centers - center).max(axis=1) < r)
            if len(self.marks)
            else []
        )
        for i in near:
            out.append((_ring3(self.marks[i], 0.0), np.array(self.mark_colors[i], float)))
        kh = (
            self.config.marking_width
        )  # kerb faces are drawn as thin raised strips at the walkway edge
        for kerb in self.net.kerbs:
            inside = np.abs(kerb - center).max(axis=1) < r
            if inside.sum() >= 2:
                seg = kerb[inside]
                ring = np.concatenate(
                    [np.c_[seg, np.zeros(len(seg))], np.c_[seg[::-1], np.full(len(seg), kh)]]
                )
                out.append((ring, self.look.walkway * 0.8))
        return out


def _dashes(line: np.ndarray, dash: float, gap: float) -> list[np.ndarray]:
    s = geo.arc_length(line)
    out = []
    for a in np.arange(gap / 2, s[-1] - dash, dash + gap):
        out.append(geo.interpolate(line, s, np.linspace(a, a + dash, 3)))
    return out


def _thin(line: np.ndarray, width: float) -> Polygon:
    return Polygon(geo.strip_polygon(geo.offset(line, width / 2), geo.offset(line, -width / 2)))


def _pieces(geom: shapely.Geometry) -> list[Polygon]:
    if geom.is_empty:
        return []
    if isinstance(geom, Polygon):
        return [geom]
    return [g for g in getattr(geom, "geoms", []) if isinstance(g, Polygon)]


def _ring3(poly: Polygon, z: float) -> np.ndarray:
    xy = np.asarray(poly.exterior.coords)[:-1]
    return np.c_[xy, np.full(len(xy), z)]


def box_faces(
    center: np.ndarray, yaw: float, lwh: np.ndarray
) -> list[tuple[np.ndarray, np.ndarray]]:
    """The 5 faces (no bottom) of an oriented box: (corners [4, 3], outward normal)."""
    hl, w, h = lwh / 2
    c, s = np.cos(yaw), np.sin(yaw)
    R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    local = {
        "top": (np.array([[hl, w, h], [hl, -w, h], [-hl, -w, h], [-hl, w, h]]), [0, 0, 1]),
        "front": (np.array([[hl, w, -h], [hl, -w, -h], [hl, -w, h], [hl, w, h]]), [1, 0, 0]),
        "back": (np.array([[-hl, w, -h], [-hl, w, h], [-hl, -w, h], [-hl, -w, -h]]), [-1, 0, 0]),
        "left": (np.array([[hl, w, -h], [hl, w, h], [-hl, w, h], [-hl, w, -h]]), [0, 1, 0]),
        "right": (np.array([[hl, -w, -h], [-hl, -w, -h], [-hl, -w, h], [hl, -w, h]]), [0, -1, 0]),
    }
    return [(pts @ R.T + center, R @ np.array(n, float)) for pts, n in local.values()]


def object_faces(
    name: str, box7: np.ndarray, color: tuple[int, int, int]
) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Faces (corners, normal, colour) of an annotated object or building, global frame."""
    x, y, z, ln, w, h, yaw = box7
    color = np.array(color, float)
    if name == "vehicle":
        body_h = 0.55 * h
        faces = [
            (*f, color)
            for f in box_faces(np.array([x, y, body_h / 2]), yaw, np.array([ln, w, body_h]))
        ]
        cab = np.array(
            [x - 0.08 * ln * np.cos(yaw), y - 0.08 * ln * np.sin(yaw), body_h + 0.45 * h / 2]
        )
        faces += [
            (*f, np.array([40, 50, 60.0]))
            for f in box_faces(cab, yaw, np.array([0.55 * ln, 0.92 * w, 0.45 * h]))
        ]
        return faces
    return [(*f, color) for f in box_faces(np.array([x, y, z]), yaw, np.array([ln, w, h]))]


def _clip_near(pts: np.ndarray, near: float) -> np.ndarray:
    """Sutherland–Hodgman clip of a polygon [N, 3] (camera frame) against z ≥ near."""
    inside = pts[:, 2] >= near
    if inside.all():
        return pts
    if not inside.any():
        return pts[:0]
    out = []
    n = len(pts)
    for i in range(n):
        a, b = pts[i], pts[(i + 1) % n]
        ia, ib = a[2] >= near, b[2] >= near
        if ia:
            out.append(a)
        if ia != ib:
            t = (near - a[2]) / (b[2] - a[2])
            out.append(a + t * (b - a))
    return np.array(out)


def render_camera(
    cam: Camera,
    ground: list[tuple[np.ndarray, np.ndarray]],
    faces: list[tuple[np.ndarray, np.ndarray, np.ndarray]],
    ego_pose: tuple[float, float, float],
    config: SensorConfig,
    look: Look,
) -> np.ndarray:
    """Render one camera (uint8 H×W×3) at an ego rear-axle pose (global)."""
    W, H = config.image_width, config.image_height
    ex, ey, eh = ego_pose
    c, s = np.cos(eh), np.sin(eh)
    ego_R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    world_to_cam = (ego_R @ cam.rotation).T
    cam_pos = ego_R @ cam.translation + np.array([ex, ey, 0.0])
    K = cam.intrinsic
    # Sky gradient above the horizon, terrain below.
    horizon = float(K[1, 2])
    rows = np.arange(H, dtype=float)[:, None]
    t = np.clip(rows / max(horizon, 1.0), 0, 1)
    sky = look.sky_top * (1 - t) + look.sky_horizon * t
    img = np.where((rows < horizon)[..., None], sky[:, None, :], look.terrain * look.brightness)
    img = np.broadcast_to(img, (H, W, 3)).astype(np.uint8)
    pil = Image.fromarray(np.ascontiguousarray(img))
    draw = ImageDraw.Draw(pil)
    near = config.near_plane

    def draw_poly(pts_world: np.ndarray, color: np.ndarray) -> None:
        pc = (pts_world - cam_pos) @ world_to_cam.T
        pc = _clip_near(pc, near)
        if len(pc) < 3:
            return
        uv = pc[:, :2] / pc[:, 2:3] * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]
        if uv[:, 0].max() < 0 or uv[:, 0].min() > W or uv[:, 1].max() < 0 or uv[:, 1].min() > H:
            return
        col = tuple(int(v) for v in np.clip(color, 0, 255))
        draw.polygon([tuple(p) for p in np.clip(uv, -1e5, 1e5).tolist()], fill=col)

    for ring, color in ground:
        draw_poly(ring, color * look.brightness)
    forward = ego_R @ cam.rotation[:, 2]
    visible = []
    for corners, normal, color in faces:
        center = corners.mean(axis=0)
        rel = center - cam_pos
        if normal @ (cam_pos - center) <= 0 or rel @ forward < -2.0:
            continue
        shade = look.ambient + (1 - look.ambient) * max(0.0, float(normal @ look.sun))
        visible.append((float(rel @ rel), corners, color * shade * look.brightness))
    for _, corners, color in sorted(visible, key=lambda v: -v[0]):
        draw_poly(corners, color)
    return np.asarray(pil)


def encode_jpeg(image: np.ndarray, quality: int) -> bytes:
    """Deterministic JPEG bytes (pillow, fixed quality, no metadata)."""
    import io

    buf = io.BytesIO()
    Image.fromarray(image).save(buf, format="JPEG", quality=quality, optimize=False)
    return buf.getvalue()
