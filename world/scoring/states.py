"""State arrays in the devkit's layout (``StateIndex``) and what the scorer computes from them:
the ego's box (corners + centre), centre states, angle helpers and local/global frames."""

from __future__ import annotations

import numpy as np
import shapely

from artemis.world.scoring.config import VehicleConfig

# State array columns (the devkit's StateIndex).
X, Y, HEADING, VX, VY, AX, AY, STEER, STEER_RATE, YAW_RATE, YAW_ACCEL = range(11)
STATE_SIZE = 11
# Ego box coordinates (the devkit's BBCoordsIndex): corners then centre.
FRONT_LEFT, REAR_LEFT, REAR_RIGHT, FRONT_RIGHT, CENTER = range(5)


def normalize_angle(angle: np.ndarray | float) -> np.ndarray:
    """Map angles to [-pi, pi] with arctan2 (the devkit's normalize_angle)."""
    return np.arctan2(np.sin(angle), np.cos(angle))


def principal_value(angle: np.ndarray) -> np.ndarray:
    """Wrap angles to [-pi, pi) (nuPlan's principal_value)."""
    return (np.asarray(angle) + np.pi) % (2.0 * np.pi) - np.pi


def translate_lon_lat(
    centers: np.ndarray, headings: np.ndarray, lon: float, lat: float
) -> np.ndarray:
    """Shift points by ``lon`` along and ``lat`` across their heading."""
    half_pi = np.pi / 2.0
    shift = np.stack(
        [
            lat * np.cos(headings + half_pi) + lon * np.cos(headings),
            lat * np.sin(headings + half_pi) + lon * np.sin(headings),
        ],
        axis=-1,
    )
    return centers + shift


def ego_coords(states: np.ndarray, vehicle: VehicleConfig) -> np.ndarray:
    """[..., 11] rear-axle states -> [..., 5, 2] box corners and centre."""
    headings = states[..., HEADING]
    cos, sin = np.cos(headings), np.sin(headings)
    centers = states[..., [X, Y]] + np.stack(
        [vehicle.rear_axle_to_center * cos, vehicle.rear_axle_to_center * sin], axis=-1
    )
    coords = np.zeros((*states.shape[:-1], 5, 2), dtype=np.float64)
    hl, hw = vehicle.half_length, vehicle.half_width
    coords[..., CENTER, :] = centers
    coords[..., FRONT_LEFT, :] = translate_lon_lat(centers, headings, hl, hw)
    coords[..., FRONT_RIGHT, :] = translate_lon_lat(centers, headings, hl, -hw)
    coords[..., REAR_LEFT, :] = translate_lon_lat(centers, headings, -hl, hw)
    coords[..., REAR_RIGHT, :] = translate_lon_lat(centers, headings, -hl, -hw)
    return coords


def coords_to_polygons(coords: np.ndarray) -> np.ndarray:
    """[..., 5, 2] box coordinates -> shapely polygons (ring closed at the front-left corner)."""
    ring = coords.copy()
    ring[..., CENTER, :] = ring[..., FRONT_LEFT, :]
    return shapely.polygons(ring)


def box_polygon(x: float, y: float, heading: float, length: float, width: float) -> shapely.Polygon:
    """Oriented box around its centre, with the corner order of :func:`ego_coords`."""
    state = np.zeros(STATE_SIZE)
    state[[X, Y, HEADING]] = (x, y, heading)
    coords = np.zeros((5, 2))
    centers = np.array([x, y])
    coords[CENTER] = centers
    coords[FRONT_LEFT] = translate_lon_lat(centers, heading, length / 2, width / 2)
    coords[FRONT_RIGHT] = translate_lon_lat(centers, heading, length / 2, -width / 2)
    coords[REAR_LEFT] = translate_lon_lat(centers, heading, -length / 2, width / 2)
    coords[REAR_RIGHT] = translate_lon_lat(centers, heading, -length / 2, -width / 2)
    return coords_to_polygons(coords)


def center_states(states: np.ndarray, vehicle: VehicleConfig) -> np.ndarray:
    """Rear-axle states -> centre states, with nuPlan's (sign-quirky) acceleration shift."""
    out = states.copy()
    d = vehicle.rear_axle_to_center
    out[..., X] = states[..., X] + d * np.cos(states[..., HEADING])
    out[..., Y] = states[..., Y] + d * np.sin(states[..., HEADING])
    out[..., VY] = states[..., VY] + d * states[..., YAW_RATE]
    out[..., AX] = states[..., AX] + d * states[..., YAW_RATE] ** 2 + d * states[..., YAW_ACCEL]
    return out


def relative_angle(ego_xyh: np.ndarray, agent_xy: np.ndarray) -> float:
    """Angle between ego heading and the vector ego -> agent, as nuPlan's
    ``get_agent_relative_angle`` computes it: the arccos of the *unclipped* dot product.

    So it is NaN, which is neither ahead (< 30°) nor behind (> 150°), where the agent's centre is
    on the ego's heading line and rounding puts the dot product just beyond ±1 (a static
    obstacle dead ahead in the lane), or where the two points coincide. The devkit's TTC then
    ignores the track for the rest of the proposal instead of flagging it as ahead.
    """
    vec = np.array([agent_xy[0] - ego_xyh[0], agent_xy[1] - ego_xyh[1]], dtype=np.float64)
    ego_vec = np.array([np.cos(ego_xyh[2]), np.sin(ego_xyh[2])])
    with np.errstate(invalid="ignore", divide="ignore"):
        return float(np.arccos(np.dot(ego_vec, vec / np.linalg.norm(vec))))


def to_global(origin: np.ndarray, local: np.ndarray) -> np.ndarray:
    """Local [N, 3] poses (x, y, heading) relative to ``origin`` -> global poses."""
    x0, y0, h0 = origin
    c, s = np.cos(h0), np.sin(h0)
    out = np.empty_like(local, dtype=np.float64)
    out[:, 0] = x0 + c * local[:, 0] - s * local[:, 1]
    out[:, 1] = y0 + s * local[:, 0] + c * local[:, 1]
    out[:, 2] = normalize_angle(local[:, 2] + h0)
    return out


def to_local(origin: np.ndarray, poses: np.ndarray) -> np.ndarray:
    """Global [N, 3] poses -> poses relative to ``origin`` (heading normalised)."""
    x0, y0, h0 = origin
    c, s = np.cos(-h0), np.sin(-h0)
    dx, dy = poses[:, 0] - x0, poses[:, 1] - y0
    out = np.empty_like(poses, dtype=np.float64)
    out[:, 0] = c * dx - s * dy
    out[:, 1] = s * dx + c * dy
    out[:, 2] = normalize_angle(poses[:, 2] - h0)
    return out
