"""Overload safety: a drone never covers more than a safe share of its clearance on old data.

A navigating command is computed from inputs captured some time ago (the own state and the scan) and
stays in force until the next one arrives, one control period later, later still when the loop runs
late. Over that *exposure*

    exposure_s = (command time - oldest capture time) + period_s + loop_late_s

the drone moves `v · exposure_s` on what it saw back then. The rule caps the horizontal speed so this
is at most `share` of the clearance seen:

    v ≤ share · clearance_m / exposure_s            (service.stale_share_of_clearance)

where clearance is the distance to the nearest scan return or tracked neighbour. On a healthy loop
(exposure ~0.1 s, share 0.25) the cap is 2.5 m/s per metre of clearance and never binds at the
planner's speeds; on an overloaded machine whose inputs are 0.5 s old it is 0.5 m/s per metre. The
heading and the vertical channel are left as they are. Pure: the service measures the ages.
"""

from __future__ import annotations

import math

import numpy as np

from pacnav_onboard.core.messages import Scan, VelocityCommand


def exposure_s(input_age_s: float, period_s: float, loop_late_s: float) -> float:
    """How long the drone flies on data of age `input_age_s` at the time of the command."""
    return max(input_age_s, 0.0) + period_s + max(loop_late_s, 0.0)


def clearance_m(scan: Scan | None, own_xy_m: np.ndarray | None, neighbours_xy_m: np.ndarray) -> float:
    """Distance to the nearest scan return or tracked neighbour (inf when nothing is seen)."""
    nearest = math.inf
    if scan is not None:
        ranges = scan.ranges_m[np.isfinite(scan.ranges_m)]
        if ranges.size:
            nearest = float(ranges.min())
    if own_xy_m is not None and len(neighbours_xy_m):
        nearest = min(nearest, float(np.min(np.hypot(*(np.asarray(neighbours_xy_m)[:, :2] - own_xy_m[:2]).T))))
    return nearest


def speed_limit_m_s(clearance: float, exposure: float, share: float) -> float:
    """The largest horizontal speed that covers at most `share` of `clearance` in `exposure` seconds."""
    if exposure <= 0.0 or math.isinf(clearance):
        return math.inf
    return share * max(clearance, 0.0) / exposure


def limit(command: VelocityCommand, limit_m_s: float) -> VelocityCommand:
    """`command` with its horizontal speed capped at `limit_m_s` (direction, height rate and yaw kept)."""
    velocity = command.velocity_enu_m_s
    speed = float(np.hypot(velocity[0], velocity[1]))
    if speed <= limit_m_s:
        return command
    scaled = velocity.copy()
    scaled[:2] *= limit_m_s / speed
    return VelocityCommand(scaled, command.yaw_rad)
