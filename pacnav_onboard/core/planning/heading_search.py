"""Heading search: with no neighbour in view, turn on the spot's yaw to look for them.

Beyond the paper (docs/design.md §4, improvements), whose relative detector (UVDAR) sees all round. A
detector with a limited field of view sees nothing behind the drone; the pipeline's heading already
faces the mean bearing of the neighbours in view (`command.heading`), and this turns the drone at
`search_yaw_rate_rad_s` while it sees none, so that a neighbour in the blind sector comes into view. The
pipeline does not know the sensor's field of view, so the rate is a setting.
"""

from __future__ import annotations

import math

MAX_LEAD_RAD = 0.5 * math.pi   # the setpoint stays this far ahead at most, so it never wraps to the other side


def wrap_angle(angle_rad: float) -> float:
    """The angle in [−π, π)."""
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi


def search_yaw(previous_setpoint_rad: float | None, current_yaw_rad: float, rate_rad_s: float, dt_s: float) -> float:
    """The yaw setpoint of a search turn: the previous one (the current yaw when the search starts)
    advanced counter-clockwise by rate·dt, kept between the current yaw and a quarter turn ahead of it,
    so an autopilot that turns slower than asked is led on, not left a whole turn behind."""
    start = current_yaw_rad if previous_setpoint_rad is None else previous_setpoint_rad
    lead = wrap_angle(start + rate_rad_s * dt_s - current_yaw_rad)
    return wrap_angle(current_yaw_rad + min(max(lead, 0.0), MAX_LEAD_RAD))
