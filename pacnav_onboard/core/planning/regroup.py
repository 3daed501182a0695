"""Regroup: an informed drone that has left its neighbours behind waits for them, or turns back.

Beyond the paper (docs/design.md §4, improvements). PACNav's informed drone slows down with the mean
distance of its neighbours but never below V^m (eq. (5)), also when it sees none: under hard sensing it
flies on alone and its followers, having lost it, stay behind. Here, when fewer than
`regroup_min_neighbours` neighbours are within `regroup_distance_m` (below the detector's range, so the
drone reacts before they vanish), it flies back towards where it last saw them at
`regroup_return_speed_m_s` (0 = stops) until enough are within `regroup_rejoin_m` again, for at most
`regroup_wait_s`. The closer rejoin distance matters: a drone that turned round at the edge of the
first one would only dither there, and followers do not pick a target whose path does not persist.
A regroup that runs out of time is followed by at least `regroup_cooldown_s` of going on, so the
drone reaches the goal in bounded time even when its followers are gone for good; if it ran out with
no neighbour in view, the drone also forgets where they were, and regroups again only once it has seen
one: it would otherwise turn back to the same spot after every cooldown, and an informed drone left
behind by a swarm that flew on went back and forth there until the timeout (`dense`, 4 informed,
seed 8026: 36 m from the goal from 30 s to 215 s).
"""

from __future__ import annotations

import numpy as np

from pacnav_onboard.core.planning.cohesion import centroid, last_seen
from pacnav_onboard.core.planning.navigation import informed_navigation
from pacnav_onboard.config.settings import PlannerSettings

GOING, WAITING = "informed", "wait"


class Regroup:
    """An informed drone's memory of its neighbours and of its current regroup."""

    def __init__(self) -> None:
        self._last_seen_enu_m: np.ndarray | None = None
        self.waiting_since_s: float | None = None
        self.going_until_s = -np.inf

    @property
    def last_centroid_enu_m(self) -> np.ndarray | None:
        """The centroid of the neighbours last seen (None before any), taken only when a regroup flies
        back to it."""
        return centroid(self._last_seen_enu_m)

    def navigate(self, t_s: float, position_enu_m: np.ndarray, neighbours_enu_m: np.ndarray,
                 distances_m: np.ndarray, settings: PlannerSettings) -> np.ndarray | None:
        """n back towards the neighbours while regrouping (zero when stopped), or None when the drone
        should go on towards the goal (also when it has never seen a neighbour: a drone flying alone)."""
        s = settings
        # hysteresis: a regroup starts when the neighbours fall beyond regroup_distance_m and ends only
        # when they are back within regroup_rejoin_m, close enough to see the drone lead off again
        radius = s.regroup_distance_m if self.waiting_since_s is None else s.regroup_rejoin_m
        kept = int(np.count_nonzero(distances_m <= radius))
        if len(neighbours_enu_m):
            self._last_seen_enu_m = last_seen(neighbours_enu_m)
        if kept >= s.regroup_min_neighbours or self._last_seen_enu_m is None:   # none ever seen: none to wait for
            self.waiting_since_s = None
            return None
        if self.waiting_since_s is None:
            if t_s < self.going_until_s:
                return None
            self.waiting_since_s = t_s
        if t_s - self.waiting_since_s >= s.regroup_wait_s:
            self.waiting_since_s = None
            self.going_until_s = t_s + s.regroup_cooldown_s
            if not len(neighbours_enu_m):
                self._last_seen_enu_m = None
            return None
        if s.regroup_return_speed_m_s == 0.0:
            return np.zeros(2)
        # K^n (a_n − p_i) towards the centroid, scaled to the return speed at full look-ahead
        scale = s.regroup_return_speed_m_s / (s.navigation_gain * s.lookahead_m)
        return informed_navigation(position_enu_m, self.last_centroid_enu_m, scale, s.navigation_gain, s.lookahead_m)
