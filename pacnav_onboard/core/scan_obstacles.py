"""Obstacle points O_i[k] from a planar range scan: one point per obstacle (docs/design.md §4).

Each beam that hits gives a point; consecutive hits closer than the cluster gap are one obstacle, and
the obstacle is represented by its nearest point. Feeding every beam into the avoidance sum would
weight a wide trunk by the number of beams it covers.
"""

from __future__ import annotations

import math

import numpy as np

from pacnav_onboard.core.compiled import kernel
from pacnav_onboard.core.messages import Scan


def scan_obstacles_enu(scan: Scan, position_enu_m: np.ndarray, yaw_rad: float, cluster_gap_m: float) -> np.ndarray:
    """Nearest point of each cluster of returns, in the local ENU plane (m, 2), for the drone pose at
    the scan's time. Beams with inf, NaN, non-positive or beyond-range values are no return."""
    return _obstacles_enu(scan.angles_rad, scan.ranges_m, float(scan.range_max_m), float(position_enu_m[0]),
                          float(position_enu_m[1]), float(yaw_rad), float(cluster_gap_m))


@kernel
def _obstacles_enu(angles_rad, ranges_m, range_max_m, p_x, p_y, yaw_rad, cluster_gap_m):
    """`scan_obstacles_enu` in one compiled call: whether the beams span a full circle, their clusters
    (`_cluster_nearest`), moved to the drone's position."""
    beams = angles_rad.shape[0]
    full_circle = beams > 1 and (abs(angles_rad[beams - 1] - angles_rad[0]) + abs(angles_rad[1] - angles_rad[0])
                                 >= 2 * math.pi - 1e-6)
    points = _cluster_nearest(angles_rad, ranges_m, range_max_m, yaw_rad, cluster_gap_m, full_circle)
    for k in range(points.shape[0]):
        points[k, 0] += p_x
        points[k, 1] += p_y
    return points


@kernel
def _cluster_nearest(angles_rad, ranges_m, range_max_m, yaw_rad, cluster_gap_m, full_circle):
    """One beam at a time: a cluster ends at a missed beam or a jump wider than the gap, and keeps its
    nearest return (the first one on a tie), body-frame angles rotated by the yaw."""
    beams = ranges_m.shape[0]
    nearest = np.empty((beams, 2))
    nearest_r = np.empty(beams)
    clusters = 0
    last_beam, last_x, last_y = -2, 0.0, 0.0
    first_x, first_y = 0.0, 0.0
    for k in range(beams):
        r = ranges_m[k]
        if not (r > 0.0 and r < range_max_m):   # NaN, inf, non-positive, beyond range: no return
            continue
        angle = angles_rad[k] + yaw_rad
        x, y = r * math.cos(angle), r * math.sin(angle)
        if clusters == 0 or k != last_beam + 1 or math.hypot(x - last_x, y - last_y) > cluster_gap_m:
            nearest[clusters, 0], nearest[clusters, 1], nearest_r[clusters] = x, y, r
            clusters += 1
        elif r < nearest_r[clusters - 1]:
            nearest[clusters - 1, 0], nearest[clusters - 1, 1], nearest_r[clusters - 1] = x, y, r
        if last_beam == -2:
            first_x, first_y = x, y
        last_beam, last_x, last_y = k, x, y
    # A full circle whose first and last beams hit one obstacle: the obstacle straddles the scan's seam,
    # and the last cluster is the first one's other end.
    if (full_circle and clusters > 1 and last_beam == beams - 1 and ranges_m[0] > 0.0
            and ranges_m[0] < range_max_m and math.hypot(first_x - last_x, first_y - last_y) <= cluster_gap_m):
        if nearest_r[clusters - 1] < nearest_r[0]:
            nearest[0, 0], nearest[0, 1] = nearest[clusters - 1, 0], nearest[clusters - 1, 1]
        clusters -= 1
    return nearest[:clusters].copy()
