"""The one place where the project's frames meet MAVLink's (docs/design.md §3).

Project: local ENU (x east, y north, z up), body FLU (x forward, y left, z up), yaw in ENU
(0 = east, counter-clockwise positive). MAVLink: local NED (x north, y east, z down), body FRD
(x forward, y right, z down), yaw in NED (0 = north, clockwise positive).

Each conversion is its own inverse, but both directions are named so call sites say what they hold.
Vectors may be stacked: the last axis is the (x, y, z) axis.
"""

from __future__ import annotations

import math

import numpy as np

from pacnav_onboard.core.angles import wrap_angle

_ENU_NED = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
_FLU_FRD = np.diag([1.0, -1.0, -1.0])


def enu_to_ned(vector_enu) -> np.ndarray:
    """A position or velocity in local ENU → local NED."""
    return np.asarray(vector_enu, dtype=float) @ _ENU_NED.T


def ned_to_enu(vector_ned) -> np.ndarray:
    """A position or velocity in local NED → local ENU."""
    return np.asarray(vector_ned, dtype=float) @ _ENU_NED.T


def flu_to_frd(vector_flu) -> np.ndarray:
    """A body-frame vector in FLU → FRD."""
    return np.asarray(vector_flu, dtype=float) @ _FLU_FRD.T


def frd_to_flu(vector_frd) -> np.ndarray:
    """A body-frame vector in FRD → FLU."""
    return np.asarray(vector_frd, dtype=float) @ _FLU_FRD.T


def yaw_enu_to_ned(yaw_enu_rad: float) -> float:
    """Heading in ENU (0 = east, CCW+) → MAVLink yaw (0 = north, CW+), wrapped to [-π, π)."""
    return wrap_angle.py_func(math.pi / 2.0 - yaw_enu_rad)


def yaw_ned_to_enu(yaw_ned_rad: float) -> float:
    """MAVLink yaw (0 = north, CW+) → heading in ENU (0 = east, CCW+), wrapped to [-π, π)."""
    return wrap_angle.py_func(math.pi / 2.0 - yaw_ned_rad)
