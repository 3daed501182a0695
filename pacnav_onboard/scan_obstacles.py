"""Obstacle points O_i[k] from a planar range scan: one point per obstacle (DESIGN.md §4).

Each beam that hits gives a point; consecutive hits closer than the cluster gap are one obstacle, and
the obstacle is represented by its nearest point. Feeding every beam into the avoidance sum would
weight a wide trunk by the number of beams it covers.
"""

from __future__ import annotations

import numpy as np

from .messages import Scan


def scan_obstacles_enu(scan: Scan, position_enu_m: np.ndarray, yaw_rad: float, cluster_gap_m: float) -> np.ndarray:
    """Nearest point of each cluster of returns, in the local ENU plane (m, 2), for the drone pose at
    the scan's time. Beams with inf, NaN, non-positive or beyond-range values are no return."""
    ranges = scan.ranges_m
    hit = np.isfinite(ranges) & (ranges > 0.0) & (ranges < scan.range_max_m)
    if not hit.any():
        return np.zeros((0, 2))
    index = np.flatnonzero(hit)
    angles = scan.angles_rad[index] + yaw_rad
    r = ranges[index]
    points = np.stack([r * np.cos(angles), r * np.sin(angles)], axis=1)
    steps = np.diff(points, axis=0)
    gaps = np.hypot(steps[:, 0], steps[:, 1])
    # a missed beam between two hits also splits: a gap in the scan is open space
    breaks = (gaps > cluster_gap_m) | (np.diff(index) > 1)
    cluster = np.concatenate([[0], np.cumsum(breaks)])
    a = scan.angles_rad
    full_circle = a.size > 1 and abs(a[-1] - a[0]) + abs(a[1] - a[0]) >= 2 * np.pi - 1e-6
    if full_circle and cluster[-1] > 0 and index[0] == 0 and index[-1] == ranges.size - 1 \
            and np.hypot(*(points[0] - points[-1])) <= cluster_gap_m:
        cluster[cluster == cluster[-1]] = 0   # the obstacle straddles the scan's seam
    order = np.lexsort((r, cluster))
    first = np.concatenate([[True], np.diff(cluster[order]) != 0])
    return points[order[first]] + position_enu_m[:2]
