"""Path histories H_ij: each neighbour track's filtered positions resampled on a common time grid.

Raw per-tick positions are dominated by detection noise (5 cm flown per tick at 1 m/s and 20 Hz against
0.1 m noise), so PACNav's metrics use the tracker's filtered positions sampled every `sample_s` seconds
(docs/design.md §4). Every track is sampled at the same grid instants t = e·sample_s (e the epoch), which
aligns histories by time for the similarity σ_ijl: slot k of every history is the same instant.

The samples live in one array `positions_enu_m[track, slot, 2]` (slot 0 = newest epoch, NaN where a
track has no sample), so the all-pairs metrics are a few vectorised operations per new epoch.
"""

from __future__ import annotations

import math

import numpy as np

from pacnav_onboard.core.messages import TrackSet


class PathHistories:
    """The H_ij of every confirmed track, newest first. State advances only in `update`."""

    def __init__(self, window_s: float, sample_s: float) -> None:
        self.sample_s = sample_s
        self.slots = int(math.floor(window_s / sample_s + 1e-9)) + 1
        self.epoch: int | None = None
        self._rows: dict[int, int] = {}                       # track id → row in the array
        self._ids: tuple[int, ...] = ()                        # the same ids in row order
        self._positions = np.full((0, self.slots, 2), np.nan)
        # What changed, for a reader that derives values row by row (`pacnav`'s path metrics): the samples
        # move at each new epoch (`sample_version`); between epochs only the set of tracks changes
        # (`membership_version`), and each row is then either a row of before (`carried_rows`, its index
        # then) with the same samples, or a new track with none (−1).
        self.sample_version = 0
        self.membership_version = 0
        self.carried_rows = np.zeros(0, dtype=np.int64)

    @property
    def version(self) -> int:
        """Changes whenever the samples or the set of tracks change."""
        return self.sample_version + self.membership_version

    @property
    def track_ids(self) -> tuple[int, ...]:
        return self._ids

    def update(self, tracks: TrackSet, t_s: float) -> None:
        """Drop the histories of tracks no longer confirmed (a lost track loses its history) and, when a
        new grid instant has passed, shift every history by the elapsed epochs and sample each track."""
        epoch = int(math.floor(t_s / self.sample_s + 1e-9))
        ids = tracks.track_ids
        if self._ids != ids:
            rows = self._rows
            carried = np.array([rows.get(track_id, -1) for track_id in ids], dtype=np.int64)
            kept = carried >= 0
            fresh = np.full((len(ids), self.slots, 2), np.nan)
            fresh[kept] = self._positions[carried[kept]]
            self._rows = {track_id: row for row, track_id in enumerate(ids)}
            self._ids = ids
            self._positions = fresh
            self.carried_rows = carried
            self.membership_version += 1
        if self.epoch is None or epoch > self.epoch:
            shift = self.slots if self.epoch is None else min(epoch - self.epoch, self.slots)
            shifted = np.full_like(self._positions, np.nan)
            shifted[:, shift:] = self._positions[:, :self.slots - shift]
            shifted[:, 0] = tracks.position_enu_m[:, :2]
            self._positions = shifted
            self.epoch = epoch
            self.sample_version += 1

    def positions(self, track_ids: tuple[int, ...] | list[int] | None = None) -> np.ndarray:
        """Samples (len(track_ids), slots, 2), newest slot first, NaN where missing (read-only view)."""
        if track_ids is None or tuple(track_ids) == self._ids:   # every row in order (the planner's call):
            out = self._positions                                  # no copy, the array is never written
        else:
            out = self._positions[[self._rows[i] for i in track_ids]]
        view = out.view()
        view.flags.writeable = False
        return view
