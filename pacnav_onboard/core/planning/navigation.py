"""Navigation vector n = f_ig n_I + (1 − f_ig) n_U (paper eq. (4)–(5); docs/design.md §4), horizontal plane."""

from __future__ import annotations

import math

import numpy as np

from pacnav_onboard.core.compiled import kernel


@kernel
def _lookahead(p_x, p_y, t_x, t_y, lookahead_m):
    """a_n: the point at most `lookahead_m` from p_i on the straight line to the target.

    Bounding it keeps K^n (a_n − p_i) below the speed limit near the swarm, so the slow-down factor of
    eq. (5) is not hidden by saturation."""
    o_x, o_y = t_x - p_x, t_y - p_y
    distance = math.hypot(o_x, o_y)
    if distance <= lookahead_m or distance == 0.0:
        return t_x, t_y
    return p_x + o_x * (lookahead_m / distance), p_y + o_y * (lookahead_m / distance)


def horizontal_distances(positions_enu_m: np.ndarray, position_enu_m: np.ndarray) -> np.ndarray:
    """Horizontal distance from `position_enu_m` to each row of `positions_enu_m` (n, 2 or 3)."""
    return _horizontal_distances(np.ascontiguousarray(positions_enu_m, dtype=float),
                                 float(position_enu_m[0]), float(position_enu_m[1]))


@kernel
def _horizontal_distances(positions, p_x, p_y):
    distances = np.empty(positions.shape[0])
    for k in range(positions.shape[0]):
        distances[k] = math.hypot(positions[k, 0] - p_x, positions[k, 1] - p_y)
    return distances


def informed_slowdown(neighbour_distances_m: np.ndarray, proximity_radius_m: float,
                      min_normalised_speed: float) -> float:
    """max(V^m, 1 − Σ_j ‖p̌_ij − p_i‖ / (2 R^f |N_i|)) of eq. (5); V^m with no neighbours in view."""
    if neighbour_distances_m.size == 0:
        return min_normalised_speed
    mean_distance = float(neighbour_distances_m.sum()) / neighbour_distances_m.size
    return max(min_normalised_speed, 1.0 - mean_distance / (2.0 * proximity_radius_m))


def informed_navigation(position_enu_m: np.ndarray, goal_enu_m: np.ndarray, slowdown: float,
                        navigation_gain: float, lookahead_m: float) -> np.ndarray:
    """n_I = slowdown · K^n (a_n − p_i), eq. (5)."""
    a_x, a_y = _lookahead(float(position_enu_m[0]), float(position_enu_m[1]), float(goal_enu_m[0]),
                          float(goal_enu_m[1]), float(lookahead_m))
    return slowdown * navigation_gain * np.array([a_x - position_enu_m[0], a_y - position_enu_m[1]])


def uninformed_navigation(position_enu_m: np.ndarray, target_enu_m: np.ndarray, neighbours_enu_m: np.ndarray,
                          navigation_gain: float, lookahead_m: float, safety_radius_m: float,
                          proximity_radius_m: float) -> np.ndarray:
    """n_U = K^n (a_n − p_i) towards d_i[k], with the component pointing at each neighbour whose
    clearance δ = ‖p̌_ij − p_i‖ − r is below R^f scaled by (δ/R^f)^8, so a follower does not run into
    the drone ahead (reference behaviour; docs/design.md §4)."""
    neighbours = np.ascontiguousarray(neighbours_enu_m, dtype=float).reshape(-1, 2)
    return np.array(_uninformed_navigation(
        float(position_enu_m[0]), float(position_enu_m[1]), float(target_enu_m[0]), float(target_enu_m[1]),
        neighbours, float(navigation_gain), float(lookahead_m), float(safety_radius_m), float(proximity_radius_m)))


@kernel
def _uninformed_navigation(p_x, p_y, t_x, t_y, neighbours, navigation_gain, lookahead_m, safety_radius_m,
                           proximity_radius_m):
    a_x, a_y = _lookahead(p_x, p_y, t_x, t_y, lookahead_m)
    return _scale_towards_close(navigation_gain * (a_x - p_x), navigation_gain * (a_y - p_y), p_x, p_y, neighbours,
                                safety_radius_m, proximity_radius_m)


@kernel
def _scale_towards_close(n_x, n_y, p_x, p_y, neighbours, safety_radius_m, proximity_radius_m):
    """n with its component towards each close neighbour scaled by (δ/R^f)^8, neighbour by neighbour:
    each scaling acts on what the previous ones left."""
    for k in range(neighbours.shape[0]):
        o_x, o_y = neighbours[k, 0] - p_x, neighbours[k, 1] - p_y
        distance = math.hypot(o_x, o_y)
        if not (distance > 1e-9 and distance - safety_radius_m < proximity_radius_m):
            continue
        towards_x, towards_y = o_x / distance, o_y / distance
        component = n_x * towards_x + n_y * towards_y
        if component > 0.0:
            scale = (max(distance - safety_radius_m, 0.0) / proximity_radius_m) ** 8
            n_x -= (1.0 - scale) * component * towards_x
            n_y -= (1.0 - scale) * component * towards_y
    return n_x, n_y
