"""From u = n + c to the setpoint sent to the autopilot (paper eq. (3); DESIGN.md §4 Command)."""

from __future__ import annotations

import math

import numpy as np

from .compiled import kernel


def saturate(vector: np.ndarray, limit: float) -> np.ndarray:
    """Scale `vector` down to norm `limit`; non-finite vectors become zero (never fly on NaN)."""
    norm = math.sqrt(float(vector @ vector))
    if not math.isfinite(norm):
        return np.zeros_like(vector)
    return vector * (limit / norm) if norm > limit else vector


def limit_change(command: np.ndarray, previous: np.ndarray, max_accel_m_s2: float, dt_s: float) -> np.ndarray:
    """Bound ‖u[k] − u[k−1]‖ by a_max·dt (PX4 does not smooth velocity steps); 0 disables it."""
    if max_accel_m_s2 <= 0.0 or dt_s <= 0.0:
        return command
    return previous + saturate(command - previous, max_accel_m_s2 * dt_s)


def vertical_speed(altitude_m: float, target_altitude_m: float, gain_per_s: float, max_speed_m_s: float) -> float:
    """Altitude hold: proportional vertical speed, saturated."""
    speed = gain_per_s * (target_altitude_m - altitude_m)
    return float(min(max(speed, -max_speed_m_s), max_speed_m_s)) if math.isfinite(speed) else 0.0


def heading(mode: str, current_yaw_rad: float, command_enu_m_s: np.ndarray, neighbour_offsets_enu_m: np.ndarray) -> float:
    """Yaw setpoint: towards the mean bearing of visible neighbours (keeps them in a limited camera field
    of view) or along the motion; the current heading when neither defines a direction."""
    if mode == "neighbours" and neighbour_offsets_enu_m.size:
        mean_x, mean_y = _mean_bearing(np.ascontiguousarray(neighbour_offsets_enu_m, dtype=float).reshape(-1, 2))
        if math.hypot(mean_x, mean_y) > 1e-3:
            return math.atan2(mean_y, mean_x)
    if math.hypot(command_enu_m_s[0], command_enu_m_s[1]) > 0.1:
        return math.atan2(command_enu_m_s[1], command_enu_m_s[0])
    return current_yaw_rad


@kernel
def _mean_bearing(offsets):
    """Mean of the unit vectors towards the neighbours not on top of the drone; zero without any."""
    sum_x, sum_y, count = 0.0, 0.0, 0
    for k in range(offsets.shape[0]):
        distance = math.hypot(offsets[k, 0], offsets[k, 1])
        if distance > 1e-6:
            sum_x += offsets[k, 0] / distance
            sum_y += offsets[k, 1] / distance
            count += 1
    if count == 0:
        return 0.0, 0.0
    return sum_x / count, sum_y / count
