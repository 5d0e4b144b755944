"""Comfort (strict bounds on Savitzky-Golay filtered signals) and two-frame extended comfort."""

from __future__ import annotations

import numpy as np
from scipy.signal import savgol_filter

from artemis.world.scoring.config import ComfortConfig, VehicleConfig
from artemis.world.scoring.geometry import AX, AY, HEADING, center_states


def _acceleration(
    states: np.ndarray, coordinate: str, cfg: ComfortConfig, vehicle: VehicleConfig
) -> np.ndarray:
    n_time = states.shape[1]
    if coordinate == "magnitude":
        signal = np.hypot(states[..., AX], states[..., AY])
    else:
        source = center_states(states, vehicle) if cfg.shift_to_center else states
        signal = source[..., AX if coordinate == "x" else AY]
    window = n_time if cfg.accel_window is None else min(cfg.accel_window, n_time)
    filtered = savgol_filter(signal, polyorder=2, window_length=window, axis=-1)
    return np.round(filtered, cfg.decimals)


def _derivative(
    signal: np.ndarray, dt: float, window: int | None, poly: int, deriv: int
) -> np.ndarray:
    window = signal.shape[-1] if window is None else min(window, signal.shape[-1])
    if poly >= window:
        raise ValueError(f"polyorder {poly} must be below the window {window}")
    return savgol_filter(
        signal, polyorder=poly, window_length=window, deriv=deriv, delta=dt, axis=-1
    )


def _jerk(
    states: np.ndarray, coordinate: str, dt: float, cfg: ComfortConfig, vehicle: VehicleConfig
) -> np.ndarray:
    accel = _acceleration(states, coordinate, cfg, vehicle)
    return np.round(_derivative(accel, dt, cfg.jerk_window, 2, 1), cfg.decimals)


def _unwrap(headings: np.ndarray) -> np.ndarray:
    two_pi = 2.0 * np.pi
    adjust = np.zeros_like(headings)
    adjust[..., 1:] = np.cumsum(np.round(np.diff(headings, axis=-1) / two_pi), axis=-1)
    return headings - two_pi * adjust


def _yaw(states: np.ndarray, dt: float, cfg: ComfortConfig, deriv: int, poly: int) -> np.ndarray:
    out = _derivative(_unwrap(states[..., HEADING]), dt, cfg.yaw_window, poly, deriv)
    return np.round(out, cfg.decimals)


def _within(values: np.ndarray, low: float, high: float) -> np.ndarray:
    return np.all((values > low) & (values < high), axis=-1)


def comfort_checks(
    states: np.ndarray, dt: float, cfg: ComfortConfig, vehicle: VehicleConfig
) -> np.ndarray:
    """[B, T, 11] states -> [B, 6] booleans: lon accel, lat accel, jerk, lon jerk, yaw acc, yaw rate."""
    return np.stack(
        [
            _within(_acceleration(states, "x", cfg, vehicle), cfg.min_lon_accel, cfg.max_lon_accel),
            _within(
                _acceleration(states, "y", cfg, vehicle),
                -cfg.max_abs_lat_accel,
                cfg.max_abs_lat_accel,
            ),
            _within(
                _jerk(states, "magnitude", dt, cfg, vehicle),
                -cfg.max_abs_mag_jerk,
                cfg.max_abs_mag_jerk,
            ),
            _within(
                _jerk(states, "x", dt, cfg, vehicle), -cfg.max_abs_lon_jerk, cfg.max_abs_lon_jerk
            ),
            _within(_yaw(states, dt, cfg, 2, 3), -cfg.max_abs_yaw_accel, cfg.max_abs_yaw_accel),
            _within(_yaw(states, dt, cfg, 1, 2), -cfg.max_abs_yaw_rate, cfg.max_abs_yaw_rate),
        ],
        axis=-1,
    )


def is_comfortable(
    states: np.ndarray, dt: float, cfg: ComfortConfig, vehicle: VehicleConfig
) -> np.ndarray:
    """[B, T, 11] -> [B] float: 1 where every comfort bound holds at every step."""
    return comfort_checks(states, dt, cfg, vehicle).all(axis=-1).astype(np.float64)


def _features(states: np.ndarray, dt: float, cfg: ComfortConfig, vehicle: VehicleConfig) -> dict:
    return {
        "acceleration": _acceleration(states, "magnitude", cfg, vehicle),
        "jerk": _jerk(states, "magnitude", dt, cfg, vehicle),
        "yaw_rate": _yaw(states, dt, cfg, 1, 2),
        "yaw_accel": _yaw(states, dt, cfg, 2, 2),
    }


def two_frame_extended_comfort(
    current: np.ndarray,
    previous: np.ndarray,
    overlap_start: int,
    dt: float,
    cfg: ComfortConfig,
    vehicle: VehicleConfig,
) -> float:
    """EC: RMS differences of current[:-k] vs previous[k:] (k = overlap_start) within limits."""
    if overlap_start <= 0 or overlap_start >= len(current):
        raise ValueError(f"overlap_start must be in [1, {len(current) - 1}], got {overlap_start}")
    cur = current[None, :-overlap_start]
    prev = previous[None, overlap_start:]
    f1, f2 = _features(cur, dt, cfg, vehicle), _features(prev, dt, cfg, vehicle)
    limits = {
        "acceleration": cfg.ec_acceleration,
        "jerk": cfg.ec_jerk,
        "yaw_rate": cfg.ec_yaw_rate,
        "yaw_accel": cfg.ec_yaw_accel,
    }
    ok = all(
        float(np.sqrt(np.mean((f1[k] - f2[k]) ** 2, axis=-1))[0]) <= limit
        for k, limit in limits.items()
    )
    return 1.0 if ok else 0.0
