"""Cohesion: a pull towards the centroid of the tracked neighbours, added to the navigation vector n.

Beyond the paper (docs/design.md §4, improvements). PACNav's follower is drawn only to its one target
and its informed drone only slows down; under a limited field of view, missed detections and occlusion
a follower that loses its target drifts off with whoever it follows next, and the swarm splits. A weak
pull towards the neighbours seen keeps the group together. It is zero within R^f of the centroid (the
drones are together; the paper's rules and the avoidance decide there) and grows linearly to full over
`ramp_m` beyond, so it never drives drones into one another; the avoidance vector is added after it.
"""

from __future__ import annotations

import math

import numpy as np

from pacnav_onboard.core.compiled import kernel


def last_seen(neighbours_enu_m: np.ndarray) -> np.ndarray:
    """`neighbours_enu_m` (n, 2) kept to take their centroid later: as it is when read-only (the tracks'
    columns are), else a copy, so that what a caller changes afterwards is not what was seen."""
    return neighbours_enu_m if not neighbours_enu_m.flags.writeable else neighbours_enu_m.copy()


def centroid(neighbours_enu_m: np.ndarray | None) -> np.ndarray | None:
    """p̄ of the neighbours (n ≥ 1, 2) as np.mean computes it (the ufunc's sum, then divide), without its
    wrappers' cost; None for None."""
    return None if neighbours_enu_m is None else np.add.reduce(neighbours_enu_m) / len(neighbours_enu_m)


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
    steer = steer_only_along_enu is not None
    s_x, s_y = (float(steer_only_along_enu[0]), float(steer_only_along_enu[1])) if steer else (0.0, 0.0)
    return np.array(_pull(float(position_enu_m[0]), float(position_enu_m[1]),
                          np.ascontiguousarray(neighbours_enu_m, dtype=float).reshape(-1, 2), float(weight),
                          float(navigation_gain), float(proximity_radius_m), float(ramp_m), float(lookahead_m),
                          steer, s_x, s_y))


@kernel
def _pull(p_x, p_y, neighbours, weight, navigation_gain, proximity_radius_m, ramp_m, lookahead_m, steer, s_x, s_y):
    """`cohesion_pull` as two numbers, the direction of `steer_only_along_enu` as (s_x, s_y) when `steer`."""
    count = neighbours.shape[0]
    if count == 0 or weight == 0.0:
        return 0.0, 0.0
    # p̄ summed row after row from the first, as NumPy reduces the rows of a small array
    c_x, c_y = neighbours[0, 0], neighbours[0, 1]
    for k in range(1, count):
        c_x += neighbours[k, 0]
        c_y += neighbours[k, 1]
    o_x, o_y = c_x / count - p_x, c_y / count - p_y
    distance = math.hypot(o_x, o_y)
    fade = min(max((distance - proximity_radius_m) / ramp_m, 0.0), 1.0)
    if fade == 0.0:
        return 0.0, 0.0
    scale = weight * navigation_gain * fade * min(distance, lookahead_m) / distance
    pull_x, pull_y = scale * o_x, scale * o_y
    if steer:
        norm = math.hypot(s_x, s_y)
        if norm > 1e-9:
            along = (pull_x * s_x + pull_y * s_y) / norm
            if along < 0.0:
                pull_x, pull_y = pull_x - (along / norm) * s_x, pull_y - (along / norm) * s_y
    return pull_x, pull_y
