"""What the runner keeps of each drone's pipeline outputs, tick by tick (docs/design.md §6): time spent in
each condition, target switches and losses, and where each drone's target was, for the plots.

Only `Diagnostics` is read, never ground truth: the runner passes each drone's own local position so that
the target can be kept as an offset, which the world frame's true positions turn back into "who followed
whom" afterwards (`metrics.followed_drones`).
"""

from __future__ import annotations

from typing import Iterator

import numpy as np

from pacnav_onboard.core.pipeline import Diagnostics


def conditions(d: Diagnostics) -> Iterator[str]:
    """The named conditions a drone is in at one tick; the run sums each one's time per drone. Time per
    mode would be one more line here (`yield f"mode_{d.mode}"`)."""
    if d.track_count == 0:
        yield "no_track"     # no confirmed tracked neighbour at all


class PipelineRecorder:
    """Per-drone tallies of one episode of `drones` drones over `ticks` ticks of `dt_s`.

    A target loss is counted at tick k when the drone followed track X at k−1 (X its target and one of
    its confirmed tracks), X is not among its confirmed tracks at k (the tracker deleted it or no longer
    reports it), and the navigator did not switch to another track at k (`Diagnostics.target_switched`).
    X vanishing while the navigator picks Y in the same tick is a switch, not a loss, but is counted
    apart as a forced switch (the other switches are the navigator's choice); a target taken up again
    after a loss counts as a switch when it is another track (the pipeline compares with the last
    target it had)."""

    def __init__(self, drones: int, ticks: int, dt_s: float) -> None:
        self.dt_s = dt_s
        self.time_s: dict[str, np.ndarray] = {}
        self.switches = np.zeros(drones, dtype=np.int64)
        self.losses = np.zeros(drones, dtype=np.int64)
        self.forced_switches = np.zeros(drones, dtype=np.int64)
        # (T, N, 2) followed track's position minus the follower's own, local ENU (axes = world's); NaN: none
        self.target_offsets_m = np.full((ticks, drones, 2), np.nan)
        self._followed: list[int | None] = [None] * drones

    def record(self, k: int, drone: int, d: Diagnostics, own_local_enu_m: np.ndarray) -> None:
        for name in conditions(d):
            if name not in self.time_s:
                self.time_s[name] = np.zeros(len(self.switches))
            self.time_s[name][drone] += self.dt_s
        self.switches[drone] += d.target_switched
        ids = d.tracks.track_ids
        previous = self._followed[drone]
        if previous is not None and previous not in ids:
            if d.target_switched:
                self.forced_switches[drone] += 1
            else:
                self.losses[drone] += 1
        tracked = d.target_id is not None and d.target_id in ids
        self._followed[drone] = d.target_id if tracked else None
        if d.target_id is not None:
            # the track's estimate at this tick; target_enu_m (a history sample, up to one sample
            # interval old) only for a target the navigator names without a track
            target = d.tracks.position_enu_m[ids.index(d.target_id)] if tracked else d.target_enu_m
            self.target_offsets_m[k, drone] = target[:2] - own_local_enu_m[:2]

    def times(self) -> dict[str, tuple[float, ...]]:
        return {name: tuple(v.tolist()) for name, v in self.time_s.items()}
