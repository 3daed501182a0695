"""Collision avoidance c = K^c Σ_r c_r (paper eq. (6)–(8); DESIGN.md §4), horizontal plane."""

from __future__ import annotations

import math

import numpy as np


def _rotate(vectors: np.ndarray, angles_rad: np.ndarray) -> np.ndarray:
    c, s = np.cos(angles_rad), np.sin(angles_rad)
    return np.stack([c * vectors[:, 0] - s * vectors[:, 1], s * vectors[:, 0] + c * vectors[:, 1]], axis=1)


def avoidance_vector(position_enu_m: np.ndarray, obstacles_enu_m: np.ndarray, previous_command_enu_m_s: np.ndarray,
                     safety_radius_m: float, influence_radius_m: float, avoidance_gain: float,
                     clamp_clearance_m: float, repulsion_below_speed_m_s: float) -> np.ndarray:
    """c = K^c Σ_r max(0, 1/δ_r − 1/R^o) ĉ_r with δ_r = ‖p_i − o_r‖ − r clamped away from zero.

    ĉ_r is the unit vector away from o_r rotated by +α or −α, whichever is closer in angle to
    u_i[k−1] (eq. (7)); α grows from 0 at contact (pure repulsion) to π/2 at the edge of R^o, so the
    drone slides around a trunk instead of bouncing off it (reference behaviour). With u_i[k−1] near
    zero there is no preferred side and ĉ_r is pure repulsion."""
    if obstacles_enu_m.size == 0:
        return np.zeros(2)
    offset = position_enu_m - obstacles_enu_m
    distance = np.hypot(offset[:, 0], offset[:, 1])
    clearance = np.maximum(distance - safety_radius_m, clamp_clearance_m)
    magnitude = np.maximum(0.0, 1.0 / clearance - 1.0 / influence_radius_m)
    active = (magnitude > 0.0) & (distance > 1e-9)
    if not active.any():
        return np.zeros(2)
    away = offset[active] / distance[active, None]
    magnitude = magnitude[active]
    if math.hypot(*previous_command_enu_m_s) < repulsion_below_speed_m_s:
        directions = away
    else:
        alpha = 0.5 * np.pi * np.clip(clearance[active] / influence_radius_m, 0.0, 1.0)
        plus, minus = _rotate(away, alpha), _rotate(away, -alpha)
        choose_plus = (plus @ previous_command_enu_m_s) >= (minus @ previous_command_enu_m_s)
        directions = np.where(choose_plus[:, None], plus, minus)
    return avoidance_gain * (magnitude[:, None] * directions).sum(axis=0)
