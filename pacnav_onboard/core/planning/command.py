"""From u = n + c to the setpoint sent to the autopilot (paper eq. (3); docs/design.md §4 Command)."""

from __future__ import annotations

import math

import numpy as np

from pacnav_onboard.core.compiled import kernel


def saturate(vector_enu: np.ndarray, limit: float) -> np.ndarray:
    """Scale a horizontal vector (2,) down to norm `limit`; a non-finite one becomes zero (never fly on NaN)."""
    return np.array(_saturated(float(vector_enu[0]), float(vector_enu[1]), float(limit)))


def horizontal_command(navigation_enu_m_s: np.ndarray, avoidance_enu_m_s: np.ndarray, previous_enu_m_s: np.ndarray,
                       max_speed_m_s: float, max_accel_m_s2: float, dt_s: float) -> tuple[float, float]:
    """u[k] = sat(n + c) (eq. (3)), then its change from u[k−1] bounded by a_max·dt (PX4 does not smooth
    velocity steps; a_max = 0 or dt = 0 leaves it unbounded) and saturated again."""
    return _horizontal_command(float(navigation_enu_m_s[0]), float(navigation_enu_m_s[1]),
                               float(avoidance_enu_m_s[0]), float(avoidance_enu_m_s[1]), float(previous_enu_m_s[0]),
                               float(previous_enu_m_s[1]), float(max_speed_m_s), float(max_accel_m_s2), float(dt_s))


@kernel
def _saturated(x, y, limit):
    norm = math.sqrt(x * x + y * y)
    if not math.isfinite(norm):
        return 0.0, 0.0
    if norm > limit:
        return x * (limit / norm), y * (limit / norm)
    return x, y


@kernel
def _horizontal_command(n_x, n_y, c_x, c_y, previous_x, previous_y, max_speed_m_s, max_accel_m_s2, dt_s):
    u_x, u_y = _saturated(n_x + c_x, n_y + c_y, max_speed_m_s)
    if max_accel_m_s2 > 0.0 and dt_s > 0.0:
        change_x, change_y = _saturated(u_x - previous_x, u_y - previous_y, max_accel_m_s2 * dt_s)
        u_x, u_y = previous_x + change_x, previous_y + change_y
    return _saturated(u_x, u_y, max_speed_m_s)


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
