"""From u = n + c to the setpoint sent to the autopilot (paper eq. (3); docs/design.md §4 Command)."""

from __future__ import annotations

import math

import numpy as np

from pacnav_onboard.core.compiled import kernel
from pacnav_onboard.core.planning.avoidance import _avoidance_sum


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
    return _vertical_speed(float(altitude_m), float(target_altitude_m), float(gain_per_s), float(max_speed_m_s))


@kernel
def _vertical_speed(altitude_m, target_altitude_m, gain_per_s, max_speed_m_s):
    speed = gain_per_s * (target_altitude_m - altitude_m)
    return min(max(speed, -max_speed_m_s), max_speed_m_s) if math.isfinite(speed) else 0.0


def heading(mode: str, current_yaw_rad: float, command_enu_m_s: np.ndarray, neighbour_offsets_enu_m: np.ndarray) -> float:
    """Yaw setpoint: towards the mean bearing of visible neighbours (keeps them in a limited camera field
    of view) or along the motion; the current heading when neither defines a direction."""
    return _heading(mode == "neighbours", float(current_yaw_rad), float(command_enu_m_s[0]), float(command_enu_m_s[1]),
                    np.ascontiguousarray(neighbour_offsets_enu_m, dtype=float).reshape(-1, 2))


@kernel
def _heading(towards_neighbours, current_yaw_rad, u_x, u_y, offsets):
    if towards_neighbours and offsets.shape[0]:
        mean_x, mean_y = _mean_bearing(offsets)
        if math.hypot(mean_x, mean_y) > 1e-3:
            return math.atan2(mean_y, mean_x)
    if math.hypot(u_x, u_y) > 0.1:
        return math.atan2(u_y, u_x)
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


@kernel
def setpoint(p_x, p_y, z_m, yaw_rad, n_x, n_y, scan_points_enu_m, neighbours_enu_m, previous_x, previous_y, dt_s,
             constants):
    """One tick's command after the navigation vector n, in one compiled call (the pipeline's; the same as
    `avoidance.avoidance_vector` on the scan points followed by the neighbours, `horizontal_command`,
    `vertical_speed` and `heading` towards the neighbours' offsets, called one by one, which cost more
    in Python between them than their arithmetic). `constants` are the planner's, in this order:
    safety radius r, influence radius R^o, K^c, clamp clearance, repulsion-below speed, maximum speed,
    maximum acceleration, altitude, altitude gain, maximum vertical speed and 1.0 when the heading faces
    the neighbours (0.0: the motion).

    Returns u_x, u_y (eq. (3)), the avoidance vector c_x, c_y, the vertical speed and the heading."""
    (safety_radius_m, influence_radius_m, avoidance_gain, clamp_clearance_m, repulsion_below_speed_m_s,
     max_speed_m_s, max_accel_m_s2, altitude_m, altitude_gain_per_s, max_vertical_speed_m_s,
     towards_neighbours) = constants
    obstacles = np.concatenate((scan_points_enu_m, neighbours_enu_m))
    c_x, c_y = _avoidance_sum(p_x, p_y, obstacles, previous_x, previous_y, safety_radius_m, influence_radius_m,
                              clamp_clearance_m, repulsion_below_speed_m_s)
    c_x, c_y = avoidance_gain * c_x, avoidance_gain * c_y
    u_x, u_y = _horizontal_command(n_x, n_y, c_x, c_y, previous_x, previous_y, max_speed_m_s, max_accel_m_s2, dt_s)
    offsets = np.empty((neighbours_enu_m.shape[0], 2))
    for k in range(neighbours_enu_m.shape[0]):
        offsets[k, 0], offsets[k, 1] = neighbours_enu_m[k, 0] - p_x, neighbours_enu_m[k, 1] - p_y
    yaw = _heading(towards_neighbours != 0.0, yaw_rad, u_x, u_y, offsets)
    vz = _vertical_speed(z_m, altitude_m, altitude_gain_per_s, max_vertical_speed_m_s)
    return u_x, u_y, c_x, c_y, vz, yaw
