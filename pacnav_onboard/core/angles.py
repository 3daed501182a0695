"""The one angle wrap of the project, compiled for the kernels and arrays; plain Python callers that pass
a single float use `wrap_angle.py_func`, which needs no compiled signature."""

from __future__ import annotations

import math

from pacnav_onboard.core.compiled import kernel


@kernel
def wrap_angle(angle_rad):
    """Angles (a float or an array of them) wrapped into [−π, π), radians."""
    return (angle_rad + math.pi) % (2 * math.pi) - math.pi
