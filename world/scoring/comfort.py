"""Comfort (strict bounds on Savitzky-Golay filtered signals) and two-frame extended comfort."""

from __future__ import annotations

import numpy as np
from scipy.signal import savgol_filter

from artemis.world.scoring.config import ComfortConfig, VehicleConfig
from artemis.world.scoring.states import AX, AY, HEADING, center_states


def _acceleration(
    states: np.ndarray, coordinate: str, config: ComfortConfig, vehicle: VehicleConfig
) -> np.ndarray:
    n_time = states.shape[1]
    if coordinate == "magnitude":
        signal = np.hypot(states[..., AX], states[..., AY])
    else:
        source = center_states(states, vehicle) if config.shift_to_center else states
        signal = source[..., AX if coordinate == "x" else AY]
    window = n_time if config.accel_window is None else min(config.accel_window, n_time)
    filtered = savgol_filter(signal, polyorder=2, window_length=window, axis=-1)
    return np.round(filtered, config.decimals)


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
    states: np.ndarray, coordinate: str, dt: float, config: ComfortConfig, vehicle: VehicleConfig
) -> np.ndarray:
    accel = _acceleration(states, coordinate, config, vehicle)
    return np.round(_derivative(accel, dt, config.jerk_window, 2, 1), config.decimals)


def _unwrap(headings: np.ndarray) -> np.ndarray:
    two_pi = 2.0 * np.pi
    adjust = np.zeros_like(headings)
    adjust[..., 1:] = np.cumsum(np.round(np.diff(headings, axis=-1) / two_pi), axis=-1)
    return headings - two_pi * adjust


def _yaw(states: np.ndarray, dt: float, config: ComfortConfig, deriv: int, poly: int) -> np.ndarray:
    out = _derivative(_unwrap(states[..., HEADING]), dt, config.yaw_window, poly, deriv)
    return np.round(out, config.decimals)


def _within(values: np.ndarray, low: float, high: float) -> np.ndarray:
    return np.all((values > low) & (values < high), axis=-1)


def comfort_checks(
    states: np.ndarray, dt: float, config: ComfortConfig, vehicle: VehicleConfig
) -> np.ndarray:
    """[B, T, 11] states -> [B, 6] booleans: lon accel, lat accel, jerk, lon jerk, yaw acc, yaw rate."""
    return np.stack(
        [
            _within(
                _acceleration(states, "x", config, vehicle),
                config.min_lon_accel,
                config.max_lon_accel,
            ),
            _within(
                _acceleration(states, "y", config, vehicle),
                -config.max_abs_lat_accel,
                config.max_abs_lat_accel,
            ),
            _within(
                _jerk(states, "magnitude", dt, config, vehicle),
                -config.max_abs_mag_jerk,
                config.max_abs_mag_jerk,
            ),
            _within(
                _jerk(states, "x", dt, config, vehicle),
                -config.max_abs_lon_jerk,
                config.max_abs_lon_jerk,
            ),
            _within(
                _yaw(states, dt, config, 2, 3), -config.max_abs_yaw_accel, config.max_abs_yaw_accel
            ),
            _within(
                _yaw(states, dt, config, 1, 2), -config.max_abs_yaw_rate, config.max_abs_yaw_rate
            ),
        ],
        axis=-1,
    )


def is_comfortable(
    states: np.ndarray, dt: float, config: ComfortConfig, vehicle: VehicleConfig
) -> np.ndarray:
    """[B, T, 11] -> [B] float: 1 where every comfort bound holds at every step."""
    return comfort_checks(states, dt, config, vehicle).all(axis=-1).astype(np.float64)


def _features(states: np.ndarray, dt: float, config: ComfortConfig, vehicle: VehicleConfig) -> dict:
    return {
        "acceleration": _acceleration(states, "magnitude", config, vehicle),
        "jerk": _jerk(states, "magnitude", dt, config, vehicle),
        "yaw_rate": _yaw(states, dt, config, 1, 2),
        "yaw_accel": _yaw(states, dt, config, 2, 2),
    }


def two_frame_extended_comfort(
    current: np.ndarray,
    previous: np.ndarray,
    overlap_start: int,
    dt: float,
    config: ComfortConfig,
    vehicle: VehicleConfig,
) -> float:
    """EC: RMS differences of current[:-k] vs previous[k:] (k = overlap_start) within limits."""
    if overlap_start <= 0 or overlap_start >= len(current):
        raise ValueError(f"overlap_start must be in [1, {len(current) - 1}], got {overlap_start}")
    cur = current[None, :-overlap_start]
    prev = previous[None, overlap_start:]
    f1, f2 = _features(cur, dt, config, vehicle), _features(prev, dt, config, vehicle)
    limits = {
        "acceleration": config.ec_acceleration,
        "jerk": config.ec_jerk,
        "yaw_rate": config.ec_yaw_rate,
        "yaw_accel": config.ec_yaw_accel,
    }
    ok = all(
        float(np.sqrt(np.mean((f1[k] - f2[k]) ** 2, axis=-1))[0]) <= limit
        for k, limit in limits.items()
    )
    return 1.0 if ok else 0.0
