"""Collision avoidance c = K^c Σ_r c_r (paper eq. (6)–(8); docs/design.md §4), horizontal plane."""

from __future__ import annotations

import math

import numpy as np

from pacnav_onboard.core.compiled import kernel


def avoidance_vector(position_enu_m: np.ndarray, obstacles_enu_m: np.ndarray, previous_command_enu_m_s: np.ndarray,
                     safety_radius_m: float, influence_radius_m: float, avoidance_gain: float,
                     clamp_clearance_m: float, repulsion_below_speed_m_s: float) -> np.ndarray:
    """c = K^c Σ_r max(0, 1/δ_r − 1/R^o) ĉ_r with δ_r = ‖p_i − o_r‖ − r clamped away from zero.

    ĉ_r is the unit vector away from o_r rotated by +α or −α, whichever is closer in angle to
    u_i[k−1] (eq. (7)); α grows from 0 at contact (pure repulsion) to π/2 at the edge of R^o, so the
    drone slides around a trunk instead of bouncing off it (reference behaviour). With u_i[k−1] near
    zero there is no preferred side and ĉ_r is pure repulsion."""
    obstacles = np.ascontiguousarray(obstacles_enu_m, dtype=float).reshape(-1, 2)
    c_x, c_y = _avoidance_sum(float(position_enu_m[0]), float(position_enu_m[1]), obstacles,
                              float(previous_command_enu_m_s[0]), float(previous_command_enu_m_s[1]),
                              float(safety_radius_m), float(influence_radius_m), float(clamp_clearance_m),
                              float(repulsion_below_speed_m_s))
    return np.array([avoidance_gain * c_x, avoidance_gain * c_y])


@kernel
def _avoidance_sum(p_x, p_y, obstacles, u_x, u_y, safety_radius_m, influence_radius_m, clamp_clearance_m,
                   repulsion_below_speed_m_s):
    """Σ_r max(0, 1/δ_r − 1/R^o) ĉ_r, eq. (6)–(8), before the gain K^c."""
    sum_x, sum_y = 0.0, 0.0
    pure_repulsion = math.hypot(u_x, u_y) < repulsion_below_speed_m_s
    for k in range(obstacles.shape[0]):
        o_x, o_y = p_x - obstacles[k, 0], p_y - obstacles[k, 1]
        distance = math.hypot(o_x, o_y)
        # written so that a NaN obstacle fails the test and adds nothing
        if not (distance > 1e-9 and distance - safety_radius_m < influence_radius_m):
            continue
        clearance = max(distance - safety_radius_m, clamp_clearance_m)
        if not clearance < influence_radius_m:   # max(0, ·) of eq. (6)
            continue
        magnitude = 1.0 / clearance - 1.0 / influence_radius_m
        away_x, away_y = o_x / distance, o_y / distance
        if pure_repulsion:
            sum_x += magnitude * away_x
            sum_y += magnitude * away_y
            continue
        alpha = 0.5 * math.pi * (clearance / influence_radius_m)
        along, across = magnitude * math.cos(alpha), magnitude * math.sin(alpha)
        # Rotating ĉ by ±α changes its dot product with u by ±sin α (ĉ⊥ · u), ĉ⊥ = ĉ turned +90°:
        # the +α side is the closer one in angle exactly when ĉ⊥ · u ≥ 0.
        if away_x * u_y - away_y * u_x < 0.0:
            across = -across
        sum_x += along * away_x - across * away_y
        sum_y += across * away_x + along * away_y
    return sum_x, sum_y
