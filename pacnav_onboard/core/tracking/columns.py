"""The tracker's state as one structure: every live track's filter and bookkeeping, one row per track
(docs/design.md §5).

`TrackColumns` is a named tuple of arrays, which the compiled kernels take and return as one value.
Rows are in ascending track id: survivors keep their order and new tracks, which get the next ids, are
appended. All tracks share one filter time (kept by the `Tracker`): every frame predicts all of them to
its time and starts new ones there. A frame updates the arrays in place and builds new ones only when
tracks are deleted or started.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from pacnav_onboard.core.compiled import kernel


class TrackColumns(NamedTuple):
    """The columns of the live tracks (n rows; N = the M-of-N window)."""

    track_id: np.ndarray       # (n,) int64
    x: np.ndarray              # (n, 6) state x, y, z, vx, vy, vz in local ENU, m and m/s
    P: np.ndarray              # (n, 6, 6) state covariance
    last_update_s: np.ndarray  # (n,) time of the newest detection the track was updated with
    identity: np.ndarray       # (n,) int64, -1 while unlabelled
    hits: np.ndarray           # (n, N) bool: updated in each of the last N processed frames, newest last
    frames_seen: np.ndarray    # (n,) int64: processed frames since the track started, that one included
    is_confirmed: np.ndarray   # (n,) bool


def no_tracks(window: int) -> TrackColumns:
    """The columns of an empty tracker whose M-of-N window is `window` frames."""
    return TrackColumns(np.zeros(0, dtype=np.int64), np.zeros((0, 6)), np.zeros((0, 6, 6)), np.zeros(0),
                        np.zeros(0, dtype=np.int64), np.zeros((0, window), dtype=bool), np.zeros(0, dtype=np.int64),
                        np.zeros(0, dtype=bool))


@kernel
def select(tracks, rows):
    """The rows of `tracks` where the boolean mask `rows` is set, as copies."""
    return TrackColumns(tracks.track_id[rows], tracks.x[rows], tracks.P[rows], tracks.last_update_s[rows],
                        tracks.identity[rows], tracks.hits[rows], tracks.frames_seen[rows], tracks.is_confirmed[rows])


@kernel
def concatenate(first, then):
    """The rows of `first` followed by those of `then`."""
    return TrackColumns(np.concatenate((first.track_id, then.track_id)), np.concatenate((first.x, then.x)),
                        np.concatenate((first.P, then.P)), np.concatenate((first.last_update_s, then.last_update_s)),
                        np.concatenate((first.identity, then.identity)), np.concatenate((first.hits, then.hits)),
                        np.concatenate((first.frames_seen, then.frames_seen)),
                        np.concatenate((first.is_confirmed, then.is_confirmed)))
