"""Baseline navigators to compare PACNav against. Each sits behind the same sensors, tracker, collision
avoidance and command shaping in the pipeline and swaps only the choice of target and navigation vector
n (a desired horizontal velocity in the local ENU frame, capped at `planner.max_speed_m_s` like PACNav's).
They see what PACNav sees: the confirmed tracks (positions and velocities) and, on informed drones, the
goal. Their own weights are settings sections of the onboard config (`[boids]`, `[couzin]`); the registry
in `navigators.py` builds them by name.
"""

from __future__ import annotations

import numpy as np

from pacnav_onboard.core.planning.command import saturate
from pacnav_onboard.core.planning.navigation import informed_navigation, informed_slowdown, uninformed_navigation
from pacnav_onboard.core.planning.navigator import NavigationContext, NavigationDecision
from pacnav_onboard.config.settings import BoidsSettings, CouzinSettings

MOVING_SPEED_M_S = 0.1   # a neighbour slower than this has no heading to align with


def _neighbours(context: NavigationContext) -> tuple[np.ndarray, np.ndarray, tuple[int, ...]]:
    tracks = context.tracks
    return tracks.position_enu_m[:, :2], tracks.velocity_enu_m_s[:, :2], tracks.track_ids


def _unit(vectors: np.ndarray) -> np.ndarray:
    norm = np.linalg.norm(vectors, axis=-1, keepdims=True)
    return np.divide(vectors, norm, out=np.zeros_like(vectors), where=norm > 1e-9)


def _informed_decision(context: NavigationContext, distances_m: np.ndarray) -> NavigationDecision:
    """PACNav's informed rule, eq. (5): head for the goal, slowed down by the neighbours' distance."""
    s = context.settings
    slowdown = informed_slowdown(distances_m, s.proximity_radius_m, s.min_normalised_speed)
    n = informed_navigation(context.position_enu_m, context.goal_enu_m, slowdown, s.navigation_gain, s.lookahead_m)
    return NavigationDecision(saturate(n, s.max_speed_m_s), None, context.goal_enu_m)


class NearestNavigator:
    """Follow the nearest tracked drone beyond the proximity radius R^f; hold when there is none.

    Target: j* = argmin_{j : ‖p̌_ij − p_i‖ > R^f} ‖p̌_ij − p_i‖, d_i = p̌_ij*; n = n_U of PACNav towards d_i
    (the same look-ahead and slow-down behind the drone ahead). Informed drones use PACNav's n_I, so
    against PACNav this isolates the target selection by persistence and similarity."""

    name = "nearest"
    detours = False   # the baselines fly their published rules

    def decide(self, context: NavigationContext) -> NavigationDecision:
        s = context.settings
        positions, _, ids = _neighbours(context)
        distances = context.neighbour_distances_m
        if context.goal_enu_m is not None:
            return _informed_decision(context, distances)
        beyond = np.flatnonzero(distances > s.proximity_radius_m)
        if len(beyond) == 0:
            return NavigationDecision(np.zeros(2))
        row = beyond[np.argmin(distances[beyond])]
        n = uninformed_navigation(context.position_enu_m, positions[row], positions, s.navigation_gain,
                                  s.lookahead_m, s.safety_radius_m, s.proximity_radius_m)
        return NavigationDecision(saturate(n, s.max_speed_m_s), ids[row], positions[row])


class BoidsNavigator:
    """Reynolds' boids (C. W. Reynolds, "Flocks, herds and schools: a distributed behavioral model",
    SIGGRAPH 1987) as a desired velocity over the tracked neighbours N_i:

        separation  s_i = Σ_{j: d_ij < r_s} r_s (p_i − p̌_j) / d_ij²        (d_ij = ‖p̌_j − p_i‖)
        alignment   a_i = (1/|N_i|) Σ_j v̌_j                                 (velocity matching)
        cohesion    c_i = K^n (p̄ − p_i),  p̄ = (1/|N_i|) Σ_j p̌_j             (flock centring)
        goal        g_i = V_max (g − p_i)/‖g − p_i‖                          (informed drones only)
        n_i = sat(w_s s_i + w_a a_i + w_c c_i + w_g g_i, V_max)

    Without neighbours an uninformed drone holds. The weights are `BoidsSettings` (`[boids]`)."""

    name = "boids"
    detours = False   # the baselines fly their published rules

    def __init__(self, params: BoidsSettings = BoidsSettings()) -> None:
        self.params = params

    def decide(self, context: NavigationContext) -> NavigationDecision:
        s, k = context.settings, self.params
        p = context.position_enu_m
        positions, velocities, _ = _neighbours(context)
        n = np.zeros(2)
        if len(positions):
            offsets = positions - p
            distances = np.linalg.norm(offsets, axis=1)
            close = (distances < k.separation_radius_m) & (distances > 1e-9)
            separation = -(k.separation_radius_m * offsets[close] / distances[close, None] ** 2).sum(axis=0)
            alignment = velocities.mean(axis=0)
            cohesion = s.navigation_gain * (positions.mean(axis=0) - p)
            n = k.separation_weight * separation + k.alignment_weight * alignment + k.cohesion_weight * cohesion
        target = None
        if context.goal_enu_m is not None:
            n = n + k.goal_weight * s.max_speed_m_s * _unit(context.goal_enu_m - p)
            target = context.goal_enu_m
        return NavigationDecision(saturate(n, s.max_speed_m_s), None, target)


class CouzinNavigator:
    """Couzin, Krause, Franks & Levin, "Effective leadership and decision-making in animal groups on the
    move", Nature 433:513–516 (2005). With r_ij = (p̌_j − p_i)/‖p̌_j − p_i‖ and v̂_j the unit velocity:

        if any neighbour within α:  d_i = −Σ_{j: d_ij < α} r_ij                       (repulsion first)
        else:                       d_i =  Σ_{j: d_ij < ρ} r_ij + Σ_{j: d_ij < ρ} v̂_j   (attraction + alignment)
        no neighbours:              d_i = v̂_i                                         (keep going)
        informed:                   d'_i = (d̂_i + ω ĝ_i) / ‖d̂_i + ω ĝ_i‖              (eq. 1 of the paper)
        n_i = s d̂'_i

    Individuals move at the constant speed s; the turning-rate limit of the paper is left to the vehicle
    dynamics and the pipeline's acceleration limit. α, ρ, ω and s/V_max are `CouzinSettings` (`[couzin]`)."""

    name = "couzin"
    detours = False   # the baselines fly their published rules

    def __init__(self, params: CouzinSettings = CouzinSettings()) -> None:
        self.params = params

    def decide(self, context: NavigationContext) -> NavigationDecision:
        s, k = context.settings, self.params
        p = context.position_enu_m
        positions, velocities, _ = _neighbours(context)
        offsets = positions - p
        distances = np.linalg.norm(offsets, axis=1)
        r = _unit(offsets)
        repel = distances < k.repulsion_radius_m
        interact = distances < k.interaction_radius_m
        if repel.any():
            d = -r[repel].sum(axis=0)
        elif interact.any():
            moving = interact & (np.linalg.norm(velocities, axis=1) > MOVING_SPEED_M_S)
            d = r[interact].sum(axis=0) + _unit(velocities[moving]).sum(axis=0)
        else:
            d = context.velocity_enu_m_s if np.linalg.norm(context.velocity_enu_m_s) > MOVING_SPEED_M_S else np.zeros(2)
        d = _unit(d)
        target = None
        if context.goal_enu_m is not None:
            d = _unit(d + k.goal_weight * _unit(context.goal_enu_m - p))
            target = context.goal_enu_m
        return NavigationDecision(k.speed_fraction * s.max_speed_m_s * d, None, target)

