"""nuPlan's six comfort signals, their statistics and bounds (the low-level metrics behind
``ego_is_comfortable``).

``ego_lon_acceleration`` / ``ego_lat_acceleration`` are the centre accelerations (nuPlan's
``center_acceleration_2d``, the scorer's :func:`center_states`) smoothed by a Savitzky-Golay
filter (window 8, order 2); ``ego_jerk`` and ``ego_lon_jerk`` the derivative (window 15, order 2)
of the smoothed rear-axle acceleration magnitude and of the smoothed longitudinal centre
acceleration; ``ego_yaw_rate`` / ``ego_yaw_acceleration`` the first/second derivative (window 5,
order 2/3) of the unwrapped heading; all rounded to 8 decimals (``metrics/utils/
state_extractors.py``). Each metric's statistics are max, min, mean and p90 (the closest
observation) of its series (``evaluation_metrics/base/metric_base.py``) and it is within bounds
when every value lies strictly inside them (``within_bound_metric_base.py``). These are the
same filters as the PDM scorer's comfort (:mod:`artemis.world.scoring.comfort`, checked equal
by the tests), written out here because the metrics report the series themselves.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.signal import savgol_filter

from artemis.world.scoring.config import ComfortConfig, VehicleConfig
from artemis.world.scoring.states import AX, AY, HEADING, center_states

#: The low-level metrics, in ``ego_is_comfortable``'s order.
COMFORT_METRICS = (
    "ego_jerk",
    "ego_lat_acceleration",
    "ego_lon_acceleration",
    "ego_lon_jerk",
    "ego_yaw_acceleration",
    "ego_yaw_rate",
)


def _smooth(signal: np.ndarray, window: int | None, poly: int, deriv: int, dt: float) -> np.ndarray:
    window = len(signal) if window is None else min(window, len(signal))
    if poly >= window:
        raise ValueError(
            f"nuPlan's comfort filters need more than {poly} steps, the rollout has {len(signal)}"
        )
    return savgol_filter(signal, window_length=window, polyorder=poly, deriv=deriv, delta=dt)


def comfort_signals(
    states: np.ndarray, dt: float, cfg: ComfortConfig, vehicle: VehicleConfig
) -> dict[str, np.ndarray]:
    """[T, 11] rear-axle states on a clock of step ``dt`` -> each comfort metric's series."""
    center = center_states(states, vehicle) if cfg.shift_to_center else states

    def acceleration(values: np.ndarray) -> np.ndarray:
        return np.round(_smooth(values, cfg.accel_window, 2, 0, dt), cfg.decimals)

    def jerk(values: np.ndarray) -> np.ndarray:
        return np.round(_smooth(acceleration(values), cfg.jerk_window, 2, 1, dt), cfg.decimals)

    heading = states[:, HEADING]
    adjust = np.zeros_like(heading)
    adjust[1:] = np.cumsum(np.round(np.diff(heading) / (2.0 * np.pi)))
    unwrapped = heading - 2.0 * np.pi * adjust
    magnitude = np.hypot(states[:, AX], states[:, AY])
    return {
        "ego_jerk": jerk(magnitude),
        "ego_lat_acceleration": acceleration(center[:, AY]),
        "ego_lon_acceleration": acceleration(center[:, AX]),
        "ego_lon_jerk": jerk(center[:, AX]),
        "ego_yaw_acceleration": np.round(
            _smooth(unwrapped, cfg.yaw_window, 3, 2, dt), cfg.decimals
        ),
        "ego_yaw_rate": np.round(_smooth(unwrapped, cfg.yaw_window, 2, 1, dt), cfg.decimals),
    }


def comfort_bounds(cfg: ComfortConfig) -> dict[str, tuple[float, float]]:
    """Each metric's open interval (the low-level yamls)."""
    return {
        "ego_jerk": (-cfg.max_abs_mag_jerk, cfg.max_abs_mag_jerk),
        "ego_lat_acceleration": (-cfg.max_abs_lat_accel, cfg.max_abs_lat_accel),
        "ego_lon_acceleration": (cfg.min_lon_accel, cfg.max_lon_accel),
        "ego_lon_jerk": (-cfg.max_abs_lon_jerk, cfg.max_abs_lon_jerk),
        "ego_yaw_acceleration": (-cfg.max_abs_yaw_accel, cfg.max_abs_yaw_accel),
        "ego_yaw_rate": (-cfg.max_abs_yaw_rate, cfg.max_abs_yaw_rate),
    }


def closest_observation(values: np.ndarray, q: float) -> float:
    """``np.nanpercentile(values, 100 q, method="closest_observation")`` as the devkit's numpy
    (1.x) computes it: at a tie (virtual index n·q - 1.5 integral) it takes the lower order
    statistic where that index is even; numpy 2 takes it where it is odd."""
    data = np.sort(np.asarray(values, dtype=np.float64)[~np.isnan(values)])
    index = (len(data) * q) - 1 - 0.5
    lower = math.floor(index)
    pick = lower if index == lower and lower % 2 == 0 else lower + 1
    return float(data[min(max(pick, 0), len(data) - 1)])


def series_statistics(name: str, values: np.ndarray) -> dict[str, float]:
    """max_, min_, avg_ and p90_<name> as ``MetricBase._compute_time_series_statistic``."""
    return {
        f"max_{name}": float(np.nanmax(values)),
        f"min_{name}": float(np.nanmin(values)),
        f"avg_{name}": float(np.nanmean(values)),
        f"p90_{name}": closest_observation(values, 0.9),
    }


def within_bounds(values: np.ndarray, bounds: tuple[float, float]) -> bool:
    low, high = bounds
    return bool(np.all((values > low) & (values < high)))
