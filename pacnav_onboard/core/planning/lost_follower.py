"""Lost follower: a follower left without a target goes to where it last saw it, then searches.

Beyond the paper (docs/design.md §4, improvements). PACNav's follower holds its position when it has
no target candidate (paper §III-B); in a forest, with a limited field of view and occlusion, the drone
it followed is then usually just behind a trunk, flying on towards the goal, and a drone that holds
loses the swarm for good. This one aims at the target's last position, extrapolated along its last
velocity for `lost_extrapolate_s` (the target was moving on), or at the centroid of the neighbours last
seen when it never had a target, all in its local ENU frame (odometry needs no other reference). Once
there, or after `lost_timeout_s`, it stops and searches: the pipeline turns it to look around. A search
that finds no one within `lost_search_s` ends in a leg of `lost_leg_m` the way the swarm has taken the
follower so far (from where it first had a target to where it is), then another search: the swarm flew
on, and a follower that searched in place for the rest of the run stayed out of its detection range
(`dense`, 4 informed, seed 8022: from 60 s to the timeout, 24 m from the swarm). The way so far, not the
target's last velocity: that is one instant's, and legs along it took the same follower out of the forest.
"""

from __future__ import annotations

import numpy as np

from pacnav_onboard.core.planning.cohesion import centroid, last_seen
from pacnav_onboard.core.planning.navigation import uninformed_navigation
from pacnav_onboard.config.settings import PlannerSettings

FLYING, SEARCHING, HOLDING = "lost", "search", "hold"
LEG_MIN_JOURNEY_M = 2.0   # a follower taken less far than this has no way to fly on along


class LostFollower:
    """What a follower remembers of the swarm it was with, and where it goes once it has lost it."""

    def __init__(self) -> None:
        self.last_target_enu_m: np.ndarray | None = None
        self.last_target_velocity_enu_m_s = np.zeros(2)
        self._last_seen_enu_m: np.ndarray | None = None
        self.aim_enu_m: np.ndarray | None = None
        self.lost_since_s: float | None = None
        self.searching = False
        self.searching_since_s: float | None = None
        self.followed_from_enu_m: np.ndarray | None = None   # where it first had a target

    def observe(self, position_enu_m: np.ndarray, neighbours_enu_m: np.ndarray, target_enu_m: np.ndarray | None,
                target_velocity_enu_m_s: np.ndarray | None) -> None:
        """Remember this tick's target (when there is one), the centroid of the neighbours in view and,
        at the first target, the drone's own position; a target ends any search."""
        if len(neighbours_enu_m):
            self._last_seen_enu_m = last_seen(neighbours_enu_m)
        if target_enu_m is not None:
            if self.followed_from_enu_m is None:
                self.followed_from_enu_m = np.array(position_enu_m, float)
            self.last_target_enu_m = np.array(target_enu_m, float)
            self.last_target_velocity_enu_m_s = np.array(target_velocity_enu_m_s, float)
            self.aim_enu_m, self.lost_since_s, self.searching = None, None, False

    @property
    def last_centroid_enu_m(self) -> np.ndarray | None:
        """The centroid of the neighbours last seen (None before any), taken only when it is asked for:
        a follower observes the neighbours at every tick and needs their centroid rarely."""
        return centroid(self._last_seen_enu_m)

    def navigate(self, t_s: float, position_enu_m: np.ndarray, neighbours_enu_m: np.ndarray,
                 settings: PlannerSettings) -> tuple[np.ndarray, str]:
        """n and the mode of a follower that has no target this tick: "lost" while flying to the aim,
        "search" once there (zero n, as the paper's hold), "hold" while it has never had a target but
        sees neighbours (taking off: their histories are still too short)."""
        s = settings
        if self.last_target_enu_m is None and len(neighbours_enu_m):
            self.lost_since_s, self.searching = None, False   # once they vanish, go to where they were
            return np.zeros(2), HOLDING   # never had a target (taking off): the paper's hold
        if self.lost_since_s is None:
            self.lost_since_s = t_s
            if self.last_target_enu_m is not None:
                self.aim_enu_m = self.last_target_enu_m + s.lost_extrapolate_s * self.last_target_velocity_enu_m_s
            else:
                self.aim_enu_m = self.last_centroid_enu_m
        if not self.searching and (self.aim_enu_m is None or t_s - self.lost_since_s >= s.lost_timeout_s
                                   or float(np.hypot(*(self.aim_enu_m - position_enu_m))) <= s.lost_arrival_m):
            self.searching, self.searching_since_s = True, t_s
        if self.searching and t_s - self.searching_since_s >= s.lost_search_s:
            leg = self._leg_enu_m(position_enu_m, s.lost_leg_m)
            if leg is None:
                self.searching_since_s = t_s   # no heading known: search on
            else:
                self.aim_enu_m, self.lost_since_s, self.searching = position_enu_m + leg, t_s, False
        if self.searching:
            return np.zeros(2), SEARCHING
        n = uninformed_navigation(position_enu_m, self.aim_enu_m, neighbours_enu_m, s.navigation_gain, s.lookahead_m,
                                  s.safety_radius_m, s.proximity_radius_m)
        return n, FLYING

    def _leg_enu_m(self, position_enu_m: np.ndarray, length_m: float) -> np.ndarray | None:
        """The next leg: `length_m` along the way from where the drone first had a target to where it is;
        None when it has come less than LEG_MIN_JOURNEY_M (or legs are off)."""
        if length_m <= 0.0 or self.followed_from_enu_m is None:
            return None
        way = position_enu_m - self.followed_from_enu_m
        travelled = float(np.hypot(*way))
        return None if travelled < LEG_MIN_JOURNEY_M else way * (length_m / travelled)
