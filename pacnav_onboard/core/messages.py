"""Value types that cross the boundary of the decision core.

Frames (docs/design.md §3): the drone's local frame is ENU (x east, y north, z up); the body frame is FLU
(x forward, y left, z up). Yaw is measured in the local ENU frame, 0 = facing east, counter-clockwise
positive. Times are the producer's capture time in UNIX seconds.

Arrays are checked for shape and dtype on construction and frozen (read-only), so a value can be shared
between the tracker, the pipeline and the telemetry without defensive copies.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np


def frozen_array(value, shape: tuple[int | None, ...], name: str, dtype=np.float64) -> np.ndarray:
    """Return `value` as a read-only array of `shape` (None = any length), or raise naming `name`."""
    array = np.array(value, dtype=dtype, copy=True, order="C")   # C order: one layout for the kernels
    # Values are built for every drone at every tick: the exact-match test spares the loop most of the time.
    if array.shape != shape and (array.ndim != len(shape) or any(
            expected is not None and expected != actual for expected, actual in zip(shape, array.shape))):
        expected = "(" + ", ".join("n" if s is None else str(s) for s in shape) + ")"
        raise ValueError(f"{name}: expected shape {expected}, got {array.shape}")
    array.setflags(write=False)
    return array


_set = object.__setattr__   # a frozen value's own methods set its fields


# A value made from fields whose arrays its caller has just allocated, C-ordered, with the shapes and dtypes
# the class checks, and hands over (the tracker's kernels, the simulator's sensors) is built by its
# `_of_fresh_arrays`: the arrays are frozen in place instead of checked and copied again, and the fields are
# set one by one in the method's own code, which costs half of a loop over keyword arguments and less than
# half of a checked construction (an `OwnState`: 1.5 µs against 3.8), at every drone's every tick.
# (`ndarray.setflags(write=False)` is half the cost of setting `flags.writeable`.)
_new = object.__new__


def assembled(cls, **fields):
    """A value of the frozen dataclass `cls` (one without slots) from every one of its fields, which the
    caller has checked: they are stored at once instead of one by one through `object.__setattr__` as
    the generated `__init__` does, 3 µs for the twelve of `pipeline.Diagnostics`, made for every drone at
    every tick."""
    if len(fields) != len(cls.__dataclass_fields__):
        missing = sorted(set(cls.__dataclass_fields__) - set(fields))
        raise TypeError(f"{cls.__name__}: every field is needed, missing {missing}")
    value = _new(cls)
    value.__dict__.update(fields)
    return value


@dataclass(frozen=True, slots=True, eq=False)
class DetectionFrame:
    """One frame of relative detections of other drones (UVDAR-like), all captured at `t_s`.

    `positions_flu_m[k]` is detection k relative to the observer's body (FLU, metres);
    `covariances_m2[k]` its 3×3 covariance; `identities[k]` the detected drone's identity or -1 when
    the sensor gives none (anonymous detections).
    """

    t_s: float
    positions_flu_m: np.ndarray
    covariances_m2: np.ndarray
    identities: np.ndarray

    def __post_init__(self) -> None:
        positions = frozen_array(self.positions_flu_m, (None, 3), "positions_flu_m")
        n = positions.shape[0]
        _set(self, "t_s", float(self.t_s))
        _set(self, "positions_flu_m", positions)
        _set(self, "covariances_m2", frozen_array(self.covariances_m2, (n, 3, 3), "covariances_m2"))
        _set(self, "identities", frozen_array(self.identities, (n,), "identities", dtype=np.int64))

    @classmethod
    def isotropic(cls, t_s: float, positions_flu_m, std_m: float, identities=None) -> DetectionFrame:
        """A frame whose detections share one isotropic position standard deviation."""
        positions = np.asarray(positions_flu_m, dtype=float).reshape(-1, 3)
        n = positions.shape[0]
        covariances = np.broadcast_to(np.eye(3) * std_m**2, (n, 3, 3))
        ids = np.full(n, -1) if identities is None else identities
        return cls(t_s, positions, covariances, ids)

    @classmethod
    def _of_fresh_arrays(cls, t_s: float, positions_flu_m: np.ndarray, covariances_m2: np.ndarray,
                         identities: np.ndarray) -> DetectionFrame:
        """A frame from freshly made arrays, frozen in place (see `_new`)."""
        value = _new(cls)
        positions_flu_m.setflags(write=False)
        covariances_m2.setflags(write=False)
        identities.setflags(write=False)
        _set(value, "t_s", float(t_s))
        _set(value, "positions_flu_m", positions_flu_m)
        _set(value, "covariances_m2", covariances_m2)
        _set(value, "identities", identities)
        return value

    def __len__(self) -> int:
        return self.positions_flu_m.shape[0]


@dataclass(frozen=True, slots=True, eq=False)
class Scan:
    """A planar range scan in the body frame: beam k points at `angles_rad[k]` (0 = forward, CCW
    positive) and measured `ranges_m[k]`; inf or NaN marks a beam without a return."""

    t_s: float
    angles_rad: np.ndarray
    ranges_m: np.ndarray
    range_max_m: float

    def __post_init__(self) -> None:
        angles = frozen_array(self.angles_rad, (None,), "angles_rad")
        _set(self, "t_s", float(self.t_s))
        _set(self, "angles_rad", angles)
        _set(self, "ranges_m", frozen_array(self.ranges_m, (angles.shape[0],), "ranges_m"))
        _set(self, "range_max_m", float(self.range_max_m))
        if not math.isfinite(self.range_max_m) or self.range_max_m <= 0:
            raise ValueError(f"range_max_m: must be finite and > 0, got {self.range_max_m}")

    @classmethod
    def _of_fresh_arrays(cls, t_s: float, angles_rad: np.ndarray, ranges_m: np.ndarray, range_max_m: float) -> Scan:
        """A scan from freshly made arrays, frozen in place (see `_new`), with a `range_max_m` its caller
        has checked."""
        value = _new(cls)
        angles_rad.setflags(write=False)
        ranges_m.setflags(write=False)
        _set(value, "t_s", float(t_s))
        _set(value, "angles_rad", angles_rad)
        _set(value, "ranges_m", ranges_m)
        _set(value, "range_max_m", float(range_max_m))
        return value


@dataclass(frozen=True, slots=True, eq=False)
class OwnState:
    """The drone's own estimate from its autopilot, in its local ENU frame."""

    t_s: float
    position_enu_m: np.ndarray
    velocity_enu_m_s: np.ndarray
    yaw_rad: float

    def __post_init__(self) -> None:
        _set(self, "t_s", float(self.t_s))
        _set(self, "position_enu_m", frozen_array(self.position_enu_m, (3,), "position_enu_m"))
        _set(self, "velocity_enu_m_s", frozen_array(self.velocity_enu_m_s, (3,), "velocity_enu_m_s"))
        _set(self, "yaw_rad", float(self.yaw_rad))

    @classmethod
    def _of_fresh_arrays(cls, t_s: float, position_enu_m: np.ndarray, velocity_enu_m_s: np.ndarray,
                         yaw_rad: float) -> OwnState:
        """A state from freshly made arrays, frozen in place (see `_new`)."""
        value = _new(cls)
        position_enu_m.setflags(write=False)
        velocity_enu_m_s.setflags(write=False)
        _set(value, "t_s", float(t_s))
        _set(value, "position_enu_m", position_enu_m)
        _set(value, "velocity_enu_m_s", velocity_enu_m_s)
        _set(value, "yaw_rad", float(yaw_rad))
        return value


@dataclass(frozen=True, slots=True, eq=False)
class VelocityCommand:
    """A velocity setpoint in the local ENU frame with an explicit heading (docs/design.md §7: ArduPilot
    turns to face its travel direction when yaw is left out, so yaw is always given)."""

    velocity_enu_m_s: np.ndarray
    yaw_rad: float

    def __post_init__(self) -> None:
        _set(self, "velocity_enu_m_s", frozen_array(self.velocity_enu_m_s, (3,), "velocity_enu_m_s"))
        _set(self, "yaw_rad", float(self.yaw_rad))

    @classmethod
    def _of_fresh_arrays(cls, velocity_enu_m_s: np.ndarray, yaw_rad: float) -> VelocityCommand:
        """A command from a freshly made (3,) float array, frozen in place (see `_new`)."""
        value = _new(cls)
        velocity_enu_m_s.setflags(write=False)
        _set(value, "velocity_enu_m_s", velocity_enu_m_s)
        _set(value, "yaw_rad", float(yaw_rad))
        return value

    @classmethod
    def stop(cls, yaw_rad: float) -> VelocityCommand:
        """Zero velocity, keep the heading: the failsafe command."""
        return cls(np.zeros(3), yaw_rad)


@dataclass(frozen=True, slots=True, eq=False)
class Track:
    """A confirmed neighbour track in the observer's local ENU frame, predicted to `t_s`."""

    track_id: int
    t_s: float
    position_enu_m: np.ndarray
    velocity_enu_m_s: np.ndarray
    position_covariance_m2: np.ndarray
    identity: int = -1
    last_update_s: float = field(default=float("nan"))


@dataclass(frozen=True, slots=True, eq=False)
class TrackSet:
    """The confirmed neighbour tracks of one tick, one row per track in ascending track id: what the
    tracker hands the planner. Iterating or indexing gives `Track` values; the planner reads the
    columns, which a 20 Hz loop over every neighbour of every simulated drone cannot afford to rebuild
    from per-track objects."""

    track_ids: tuple[int, ...]
    t_s: np.ndarray                     # (n,) time each row is predicted to
    position_enu_m: np.ndarray          # (n, 3)
    velocity_enu_m_s: np.ndarray        # (n, 3)
    position_covariance_m2: np.ndarray  # (n, 3, 3)
    identities: np.ndarray              # (n,) int64, -1 where unlabelled
    last_update_s: np.ndarray           # (n,)

    def __post_init__(self) -> None:
        ids = tuple(int(i) for i in self.track_ids)
        n = len(ids)
        _set(self, "track_ids", ids)
        _set(self, "t_s", frozen_array(self.t_s, (n,), "t_s"))
        _set(self, "position_enu_m", frozen_array(self.position_enu_m, (n, 3), "position_enu_m"))
        _set(self, "velocity_enu_m_s", frozen_array(self.velocity_enu_m_s, (n, 3), "velocity_enu_m_s"))
        _set(self, "position_covariance_m2",
             frozen_array(self.position_covariance_m2, (n, 3, 3), "position_covariance_m2"))
        _set(self, "identities", frozen_array(self.identities, (n,), "identities", dtype=np.int64))
        _set(self, "last_update_s", frozen_array(self.last_update_s, (n,), "last_update_s"))

    @classmethod
    def _of_fresh_arrays(cls, track_ids: tuple[int, ...], t_s: np.ndarray, position_enu_m: np.ndarray,
                         velocity_enu_m_s: np.ndarray, position_covariance_m2: np.ndarray, identities: np.ndarray,
                         last_update_s: np.ndarray) -> TrackSet:
        """A set from freshly made arrays, frozen in place (see `_new`)."""
        value = _new(cls)
        for array in (t_s, position_enu_m, velocity_enu_m_s, position_covariance_m2, identities, last_update_s):
            array.setflags(write=False)
        _set(value, "track_ids", track_ids)
        _set(value, "t_s", t_s)
        _set(value, "position_enu_m", position_enu_m)
        _set(value, "velocity_enu_m_s", velocity_enu_m_s)
        _set(value, "position_covariance_m2", position_covariance_m2)
        _set(value, "identities", identities)
        _set(value, "last_update_s", last_update_s)
        return value

    def __len__(self) -> int:
        return len(self.track_ids)

    def __getitem__(self, row: int) -> Track:
        return Track(self.track_ids[row], float(self.t_s[row]), self.position_enu_m[row], self.velocity_enu_m_s[row],
                     self.position_covariance_m2[row], int(self.identities[row]), float(self.last_update_s[row]))

    def __iter__(self) -> Iterator[Track]:
        return (self[row] for row in range(len(self)))


#: No confirmed tracks.
NO_TRACKS = TrackSet((), np.zeros(0), np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 3, 3)), np.zeros(0, np.int64),
                     np.zeros(0))


class Request(enum.Enum):
    """Operator requests (from the command key on Zenoh)."""

    START = "start"
    HOLD = "hold"
    LAND = "land"
