"""Cohesion: a pull towards the centroid of the tracked neighbours, added to the navigation vector n.

Beyond the paper (docs/design.md §4, improvements). PACNav's follower is drawn only to its one target
and its informed drone only slows down; under a limited field of view, missed detections and occlusion
a follower that loses its target drifts off with whoever it follows next, and the swarm splits. A weak
pull towards the neighbours seen keeps the group together. It is zero within R^f of the centroid (the
drones are together; the paper's rules and the avoidance decide there) and grows linearly to full over
`ramp_m` beyond, so it never drives drones into one another; the avoidance vector is added after it.
"""

from __future__ import annotations

import numpy as np


def cohesion_pull(position_enu_m: np.ndarray, neighbours_enu_m: np.ndarray, weight: float, navigation_gain: float,
                  proximity_radius_m: float, ramp_m: float, lookahead_m: float,
                  steer_only_along_enu: np.ndarray | None = None) -> np.ndarray:
    """w K^n f(d) (a_c − p_i): a_c the point at most `lookahead_m` from p_i towards the centroid p̄ of
    the neighbours (n, 2), d = ‖p̄ − p_i‖ and f(d) = clip((d − R^f)/ramp_m, 0, 1). Zero without
    neighbours. Capping the offset at the look-ahead bounds the pull at w K^n `lookahead_m`, like n.

    With `steer_only_along_enu` (a follower's n), the part of the pull against that direction is
    dropped: the pull steers the follower towards the group but never brakes it, since the drones
    ahead of the group, which the informed drones wait for (eq. (5)), would otherwise slow the whole
    swarm down."""
    if len(neighbours_enu_m) == 0 or weight == 0.0:
        return np.zeros(2)
    # p̄ as np.mean computes it (the ufunc's sum, then divide), without its wrappers' cost at every tick
    offset = np.add.reduce(neighbours_enu_m) / len(neighbours_enu_m) - position_enu_m
    distance = float(np.hypot(offset[0], offset[1]))
    fade = min(max((distance - proximity_radius_m) / ramp_m, 0.0), 1.0)
    if fade == 0.0:
        return np.zeros(2)
    pull = (weight * navigation_gain * fade * min(distance, lookahead_m) / distance) * offset
    if steer_only_along_enu is not None:
        norm = float(np.hypot(steer_only_along_enu[0], steer_only_along_enu[1]))
        if norm > 1e-9:
            along = float(pull @ steer_only_along_enu) / norm
            if along < 0.0:
                pull = pull - (along / norm) * steer_only_along_enu
    return pull
