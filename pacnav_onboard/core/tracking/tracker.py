"""Multi-target neighbour tracker: body-frame detections → confirmed neighbour tracks in local ENU.

Implements docs/design.md §5 by composing one component per step. Per accepted frame:

1. validate (time, observer pose, array shapes, staleness of the whole frame, then each detection:
   finite position, usable covariance, range) and count every rejection by reason — data never raises;
2. rotate each detection from the body FLU frame into the local ENU frame with the observer's yaw and
   position *at the frame's timestamp*, rotating and flooring its covariance too (`measurement`);
3. delete tracks not updated for `delete_after_s` (`maintenance`), then predict every track to the frame
   time with a constant-velocity Kalman filter, all tracks in one call (`kalman`);
4. gate every (track, detection) pair by its squared Mahalanobis distance against the pair's innovation
   covariance at the chi-square quantile of `gate_probability`; identities, when present, forbid pairs
   whose identities differ (`gating`);
5. assign by global nearest neighbour on the gated cost d² + ln det S (`association`);
6. update assigned tracks (`kalman`); start tentative tracks from unassigned detections (`initiation`);
   confirm a track after M hits in its last N frames, drop tentative tracks that can no longer reach M
   within N frames; confirmed tracks coast through dropouts until the deletion timeout (`maintenance`).

Only confirmed tracks leave the tracker (`Tracker.confirmed`), which is what PACNav consumes.

The module is pure: time comes in with the frame and with `confirmed(now_s)`, there is no clock, no
logging and no randomness; diagnostics leave in `FrameReport` and `Tracker.counters`.

Steps 2 to 6 of a frame are one compiled call, `_process_frame`: the Python between a dozen small
kernels cost more than their arithmetic. Only a frame whose gated pairs form a group too large to try
every matching of (`association`) goes back to Python for the assignment solver, with what the frame
has computed so far (the detections in the local frame, the predicted tracks, the gate), and is finished
with its answer (`_finish_frame`) through the same components. Every array a call returns to Python
costs about a third of a microsecond, which is why the tracks are updated in place and new columns come
back only when tracks are deleted or started. (Python
calls only kernels that run on every frame or every `confirmed`, so `pipeline.warm_up` compiles them all.)
The components call each other across files, which numba's on-disk cache does not notice by itself: the
cache directory is named for a digest of the sources (`pacnav_onboard/__init__.py`), so an edit to any
component recompiles every kernel.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType

import numpy as np

from pacnav_onboard.config.settings import TrackerSettings
from pacnav_onboard.core.compiled import kernel
from pacnav_onboard.core.messages import NO_TRACKS, DetectionFrame, TrackSet, assembled
from pacnav_onboard.core.tracking import kalman
from pacnav_onboard.core.tracking.association import assign, solve, solved_assignment
from pacnav_onboard.core.tracking.columns import TrackColumns, concatenate, no_tracks, select
from pacnav_onboard.core.tracking.gating import gate, gate_threshold
from pacnav_onboard.core.tracking.initiation import births, new_tracks
from pacnav_onboard.core.tracking.maintenance import (record_hits, stale_duplicates, survivors, timed_out,
                                                      without_timed_out)
from pacnav_onboard.core.tracking.measurement import (DETECTION_REASONS, REJECT_REASONS, as_arrays, as_float,
                                                      as_pose, to_local_enu)

@dataclass(frozen=True)
class FrameReport:
    """What one call of `Tracker.process` did.

    `accepted + sum(rejected.values()) == len(frame)`. `rejected` maps a reason of `REJECT_REASONS` to
    the number of detections rejected for it (only reasons that occurred; a rejected empty frame still
    lists its reason with 0). `frame_rejected` names the reason when the whole frame was refused.
    `assigned` detections updated existing tracks, `started` tentative tracks were begun, `confirmed`
    tracks became confirmed and `deleted` tracks were removed during this frame.
    """

    accepted: int
    rejected: dict[str, int]
    assigned: int
    started: int
    deleted: int
    confirmed: int = 0
    frame_rejected: str | None = None


class Tracker:
    """Global-nearest-neighbour multi-target tracker with M-of-N confirmation (docs/design.md §5).

    `process` is called once per detection frame with the observer's pose at that frame's time;
    `confirmed` is called whenever the planner needs the neighbours, at its own time.
    """

    def __init__(self, settings: TrackerSettings):
        self._s = settings
        self._gate_d2 = gate_threshold(settings.gate_probability)
        self._accel_var = settings.process_accel_std_m_s2**2
        # What `_process_frame` takes as `constants`, in its order.
        self._constants = (settings.max_range_m, settings.max_range_m**2, settings.min_position_std_m**2,
                           self._gate_d2, settings.confirm_hits, settings.initial_speed_std_m_s**2)
        self._tracks = no_tracks(settings.confirm_window)
        self._filter_t_s = -math.inf  # the time every track's filter state refers to
        self._next_id = 1
        self._newest_s = -math.inf
        self._model_cache: dict[float, np.ndarray] = {}
        self._counters: dict[str, int] = {
            "frames_processed": 0,
            "frames_rejected": 0,
            "accepted": 0,
            **{f"rejected_{r}": 0 for r in REJECT_REASONS},
            "births_suppressed": 0,
            "tracks_started": 0,
            "tracks_confirmed": 0,
            "tracks_deleted": 0,
        }

    # ------------------------------------------------------------------ public API

    @property
    def counters(self) -> Mapping[str, int]:
        """Cumulative counts since construction (a read-only snapshot).

        Detection counts: `accepted` and `rejected_<reason>` for each of `REJECT_REASONS` (they add up to
        every detection ever passed in); frame counts: `frames_processed`, `frames_rejected`; track
        counts: `tracks_started`, `tracks_confirmed`, `tracks_deleted` (tentative deaths included);
        `births_suppressed`: unassigned detections inside the gate of a track updated in the same frame,
        which are taken as duplicates of that target rather than new targets.
        """
        return MappingProxyType(dict(self._counters))

    @property
    def newest_frame_s(self) -> float:
        """Time of the newest processed frame (-inf before the first); staleness is judged against it."""
        return self._newest_s

    @property
    def track_count(self) -> int:
        """Number of live tracks, tentative and confirmed. (A property, not `__len__`, so that an empty
        tracker is still truthy.)"""
        return len(self._tracks.track_id)

    def process(self, frame: DetectionFrame, position_enu_m: np.ndarray, yaw_rad: float) -> FrameReport:
        """Fuse one detection frame; `position_enu_m` (3,) and `yaw_rad` (ENU, 0 = east, CCW positive)
        are the observer's pose at `frame.t_s`, supplied by the caller because only it knows the pose
        history (docs/design.md §3: detections are rotated with the yaw at their timestamp).

        A frame slightly older than the newest processed one (by at most `max_frame_age_s`) is still
        used: every track is predicted *backwards* to its time. The constant-velocity mean transition is
        exactly invertible, so the late measurement is compared with where the target was then, instead
        of being mistaken for where it is now (a bias of speed × lateness); the process noise added on
        the way back only makes the covariance conservative. Older frames are refused untouched.
        """
        t_s = as_float(getattr(frame, "t_s", math.nan))
        if not math.isfinite(t_s):
            return self._reject_frame("time", frame)
        pose = as_pose(position_enu_m, yaw_rad)
        if pose is None:
            return self._reject_frame("pose", frame)
        arrays = as_arrays(frame)
        if arrays is None:
            return self._reject_frame("shape", frame)
        if t_s < self._newest_s - self._s.max_frame_age_s:
            return self._reject_frame("stale_frame", frame)

        deleted = self._delete_timed_out(t_s)
        tracks = self._tracks
        # All tracks share the filter time, hence one step and one Q; without tracks there is no step to
        # take (and the first one would be infinite).
        step = t_s - self._filter_t_s if len(tracks.track_id) else 0.0
        before = tuple(tracks)
        (accepted, rejected_counts), pending, (columns, counts) = _process_frame(
            arrays, pose, before, step, self._process_noise(step), t_s, self._next_id, self._constants)
        if pending is not None:   # a group too large to try: finished with the solver's answer
            problem, *predicted = pending
            columns, counts = _finish_frame(before, *predicted, solve(problem), t_s, self._next_id, self._constants)
        if columns is not None:
            self._tracks = columns
        assigned, started, dropped, newly_confirmed, suppressed = counts
        self._filter_t_s = t_s
        self._next_id += started
        self._newest_s = max(self._newest_s, t_s)

        rejected = ({reason: count for reason, count in zip(DETECTION_REASONS, rejected_counts) if count}
                    if any(rejected_counts) else {})
        deleted += dropped
        counters = self._counters
        counters["frames_processed"] += 1
        counters["accepted"] += accepted
        for reason, count in rejected.items():
            counters[f"rejected_{reason}"] += count
        counters["births_suppressed"] += suppressed
        counters["tracks_started"] += started
        counters["tracks_confirmed"] += newly_confirmed
        counters["tracks_deleted"] += deleted
        return assembled(FrameReport, accepted=accepted, rejected=rejected, assigned=assigned, started=started,
                         deleted=deleted, confirmed=newly_confirmed, frame_rejected=None)

    def confirmed(self, now_s: float) -> TrackSet:
        """Confirmed tracks predicted to `now_s`, ordered by track id.

        The prediction uses copies and leaves every filter as it was; the only state change is that
        tracks whose last update is more than `delete_after_s` before `now_s` are deleted (so a planner
        polling between frames never sees a neighbour that is already lost). The prediction horizon is
        clamped to the window within which the tracker itself ever extrapolates, so an absurd `now_s`
        cannot inflate a track to infinity; a non-finite `now_s` returns the tracks at their own time.
        """
        now = as_float(now_s)
        lo = -(self._s.max_frame_age_s + self._s.delete_after_s)
        hi = self._s.delete_after_s + self._s.max_frame_age_s
        dt = min(max(now - self._filter_t_s, lo), hi) if math.isfinite(now) else 0.0
        remaining, deleted, (ids, *columns) = _confirmed(tuple(self._tracks), now, self._s.delete_after_s, dt,
                                                         self._filter_t_s, self._accel_var)
        if remaining is not None:
            self._tracks = remaining
        self._counters["tracks_deleted"] += deleted
        if ids.size == 0:
            return NO_TRACKS
        # Rows are in track-id order already.
        return TrackSet._of_fresh_arrays(tuple(ids.tolist()), *columns)

    # ------------------------------------------------------------------ internals

    @staticmethod
    def _row_count(frame) -> int:
        """Detections claimed by a frame, for counting rejections even when its arrays are broken."""
        try:
            return int(np.shape(frame.positions_flu_m)[0])
        except Exception:  # noqa: BLE001 - any malformed frame counts as one rejected item
            return 1

    def _reject_frame(self, reason: str, frame) -> FrameReport:
        """Refuse a whole frame: count it and the detections it claims, leave every track as it was."""
        n = self._row_count(frame)
        self._counters["frames_rejected"] += 1
        self._counters[f"rejected_{reason}"] += n
        return FrameReport(accepted=0, rejected={reason: n}, assigned=0, started=0, deleted=0,
                           frame_rejected=reason)

    def _process_noise(self, dt: float) -> np.ndarray:
        """Q of `kalman.constant_velocity_model` for a step of `dt`, cached: frames arrive at a steady
        rate, so a handful of steps recur."""
        cached = self._model_cache.get(dt)
        if cached is not None:
            return cached
        if len(self._model_cache) > 64:
            self._model_cache.clear()
        self._model_cache[dt] = Q = kalman.constant_velocity_model(dt, self._accel_var)[1]
        return Q

    def _delete_timed_out(self, t_s: float) -> int:
        """Delete the tracks not updated for more than `delete_after_s` before `t_s`; returns how many."""
        columns, count = _without_timed_out(tuple(self._tracks), t_s, self._s.delete_after_s)
        if columns is not None:
            self._tracks = columns
        return count


# ---------------------------------------------------------------------- the compiled composition
#
# The kernels Python calls take the track columns as a plain tuple in `TrackColumns` order and name them
# at once: numba types the arguments of a call in C when they are arrays, numbers or plain tuples of
# them, but a named tuple in Python, at about 0.7 µs more a call (measured), three calls a tick.


@kernel
def _without_timed_out(columns, t_s, delete_after_s):
    """`maintenance.without_timed_out` of the tracks with these `columns`."""
    return without_timed_out(TrackColumns(*columns), t_s, delete_after_s)


@kernel
def _process_frame(detections, pose, columns, dt, Q, t_s, next_id, constants):
    """Steps 2 to 6 of the module docstring for one frame: the frame's `detections` (positions,
    covariances, identities in body FLU) moved into the local ENU frame with the observer's `pose`
    (x, y, z, yaw: `measurement.to_local_enu`); the tracks (their `columns`) predicted by a non-zero `dt`
    with the process noise Q (`kalman.predict`) and gated (`gating.gate`); then, unless the
    assignment needs the solver (`association.assign`), their update and maintenance (`_update_and_maintain`,
    in place). `constants` are the tracker's: maximum range, maximum and minimum position variance, gate
    on d², M, velocity variance of a new track.

    Returns the number of accepted detections with the counts of `DETECTION_REASONS`; when the solver has
    to assign, what `_finish_frame` takes after its answer — the solver's problem, the accepted detections
    (z, R, ids), the predicted tracks (x, P) and the gate mask — with the tracks left as they were, else
    None; and what `_update_and_maintain` returned (None and zero counts when the solver has to assign)."""
    tracks = TrackColumns(*columns)
    max_range_m, max_var, min_var, gate_d2, confirm_hits, speed_var = constants
    z, R, ids, rejected = to_local_enu(*detections, *pose, max_range_m, max_var, min_var)
    x_prior, P_prior = kalman.predict(tracks.x, tracks.P, dt, Q) if dt != 0.0 else (tracks.x, tracks.P)
    allowed, cost = gate(x_prior, P_prior, z, R, tracks.identity, ids, gate_d2)
    assignment, problem = assign(allowed, cost)
    if problem is not None:
        return (z.shape[0], rejected), (problem, z, R, ids, x_prior, P_prior, allowed), (None, (0, 0, 0, 0, 0))
    tracks.x[:] = x_prior
    tracks.P[:] = P_prior
    return (z.shape[0], rejected), None, _update_and_maintain(
        tracks, z, R, ids, assignment, allowed, t_s, next_id, confirm_hits, gate_d2, speed_var)


@kernel
def _finish_frame(columns, z, R, ids, x_prior, P_prior, allowed, solved, t_s, next_id, constants):
    """The rest of a frame `_process_frame` left to the solver: its predicted tracks (x_prior, P_prior)
    into the tracks' `columns`, in place, then their update and maintenance (`_update_and_maintain`) with
    the allowed pairs of the solver's answer `solved` (`association.solved_assignment`). Returns what
    `_update_and_maintain` returns."""
    tracks = TrackColumns(*columns)
    _, _, _, gate_d2, confirm_hits, speed_var = constants
    tracks.x[:] = x_prior
    tracks.P[:] = P_prior
    return _update_and_maintain(tracks, z, R, ids, solved_assignment(allowed, solved), allowed, t_s, next_id,
                                confirm_hits, gate_d2, speed_var)


@kernel
def _update_and_maintain(tracks, z, R, ids, assignment, allowed, t_s, next_id, confirm_hits, gate_d2, speed_var):
    """Step 6 of the module docstring for one frame, on the `tracks` (x and P predicted to the frame time
    `t_s`), which it updates in place, and the frame's accepted detections (z, R, ids), given each
    track's detection (`assignment`, -1 for none) and the gate mask.

    Assigned tracks are updated (`kalman.update`); an unlabelled track adopts the identity it is seen
    with. Every track records the frame in its M-of-N window (`maintenance.record_hits`). Unassigned
    detections may start tentative tracks (`initiation`). Deleted are the tentative tracks that can no
    longer reach M hits, stale identity duplicates and filters that stopped being finite
    (`maintenance.survivors`).

    Returns the new columns (None when every track kept its row and none started) and the counts
    (assigned, started, deleted, newly confirmed, births suppressed)."""
    n = tracks.x.shape[0]
    rows = np.flatnonzero(assignment >= 0)
    detections = assignment[rows]
    x_post, P_post = kalman.update(tracks.x[rows], tracks.P[rows], z[detections], R[detections])
    x, P, last_update_s, identity = tracks.x, tracks.P, tracks.last_update_s, tracks.identity
    for a in range(rows.shape[0]):
        t, d = rows[a], detections[a]
        x[t], P[t] = x_post[a], P_post[a]
        last_update_s[t] = max(last_update_s[t], t_s)   # a late frame must not make the track look older
        if identity[t] < 0 and ids[d] >= 0:
            identity[t] = ids[d]
    updated = assignment >= 0
    newly_confirmed, hopeless = record_hits(tracks.hits, tracks.frames_seen, tracks.is_confirmed, updated,
                                            confirm_hits)

    born, suppressed = births(z, R, ids, assignment, allowed, gate_d2)
    started = born.shape[0]
    if started:
        tracks = concatenate(tracks, new_tracks(z[born], R[born], ids[born], t_s, next_id, tracks.hits.shape[1],
                                                confirm_hits, speed_var))
        updated = np.concatenate((updated, np.ones(started, dtype=np.bool_)))
        hopeless = np.concatenate((hopeless, np.zeros(started, dtype=np.bool_)))
        if confirm_hits <= 1:
            newly_confirmed += started

    keep = survivors(tracks.x, tracks.P, hopeless, stale_duplicates(tracks.identity, tracks.is_confirmed, updated))
    deleted = n + started - np.count_nonzero(keep)
    counts = (rows.shape[0], started, deleted, newly_confirmed, suppressed)
    if not (started or deleted):
        return None, counts
    return select(tracks, keep), counts


@kernel
def _confirmed(columns, now_s, delete_after_s, dt, filter_t_s, accel_var):
    """What `Tracker.confirmed` needs, in one call: the tracks (of these `columns`) left after those that
    timed out by a finite `now_s` (`maintenance.timed_out`; None when none did), how many those are,
    and the confirmed ones among the rest predicted by `dt` (`kalman.predict_positions`) as their ids
    and the `TrackSet` columns (time, position, velocity, position covariance, identity, last update).
    A track whose prediction is not finite (impossible with finite filters and a bounded step) is
    shown as it is, at the filter time."""
    tracks = TrackColumns(*columns)
    gone = timed_out(tracks.last_update_s, now_s, delete_after_s) & math.isfinite(now_s)
    deleted = np.count_nonzero(gone)
    remaining = select(tracks, ~gone) if deleted else None
    rows = np.flatnonzero(tracks.is_confirmed & ~gone)
    position, velocity, covariance, finite = kalman.predict_positions(tracks.x, tracks.P, rows, dt, accel_var)
    t = np.full(rows.shape[0], filter_t_s + dt)
    for r in range(rows.shape[0]):
        if not finite[r]:
            position[r] = tracks.x[rows[r], :3]
            covariance[r] = tracks.P[rows[r], :3, :3]
            t[r] = filter_t_s
    return remaining, deleted, (tracks.track_id[rows], t, position, velocity, covariance, tracks.identity[rows],
                                tracks.last_update_s[rows])
