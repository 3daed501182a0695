"""Stall: an informed drone that trunks hold in place is not slowed down.

Beyond the paper (docs/design.md §4, improvements). Eq. (5) slows an informed drone to V^m whenever its
neighbours are on average farther than 2 R^f (0.54 m/s with the defaults), so that they keep up. At that
speed the repulsion of trunks about 2 m away (eq. (6)–(8)) can cancel n, and an informed drone then stays
in the pocket until the timeout (`dense`, 4 informed, seed 9001: two informed drones, 10 m apart and each
the other's only neighbour, from 15 s on). A drone that does not move is waiting already: one that has
stayed within `stall_distance_m` of a point for `stall_window_s` is stalled, and flies unslowed until it
has left that distance.
"""

from __future__ import annotations

import math

import numpy as np

from pacnav_onboard.config.settings import PlannerSettings


class Stall:
    """The point a drone has stayed near, and since when (its local ENU frame, the pipeline's clock)."""

    def __init__(self) -> None:
        self.anchor_enu_m: np.ndarray | None = None
        self.since_s = 0.0

    def stalled(self, t_s: float, position_enu_m: np.ndarray, settings: PlannerSettings) -> bool:
        """Whether the drone has been within `stall_distance_m` of one point for `stall_window_s`; a
        drone farther than that from the point starts anew from where it is."""
        p = position_enu_m
        if self.anchor_enu_m is None or math.hypot(float(p[0] - self.anchor_enu_m[0]),
                                                   float(p[1] - self.anchor_enu_m[1])) > settings.stall_distance_m:
            self.anchor_enu_m, self.since_s = np.array(p[:2], float), t_s
            return False
        return t_s - self.since_s >= settings.stall_window_s
