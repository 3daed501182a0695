"""Multi-target neighbour tracker: body-frame detections → confirmed neighbour tracks in local ENU.

Implements DESIGN.md §5. Per accepted frame:

1. validate (time, observer pose, array shapes, staleness of the whole frame, then each detection:
   finite position, usable covariance, range) and count every rejection by reason — data never raises;
2. rotate each detection from the body FLU frame into the local ENU frame with the observer's yaw and
   position *at the frame's timestamp* (DESIGN.md §3), rotating and flooring its covariance too;
3. delete tracks not updated for `delete_after_s`, then predict every track to the frame time with a
   constant-velocity Kalman filter (state x, y, z, vx, vy, vz; discrete white-noise acceleration from
   filterpy), all tracks in one call (filterpy's `KalmanFilter` equations, compiled as loops over the tracks);
4. gate every (track, detection) pair by its squared Mahalanobis distance against the pair's innovation
   covariance S = H P Hᵀ + R, at the chi-square quantile of `gate_probability` with 3 degrees of freedom;
   identities, when present, forbid pairs whose identities differ;
5. assign by global nearest neighbour (`scipy.optimize.linear_sum_assignment`) on the gated cost
   d² + ln det S (the pair's negative log-likelihood up to a constant, so a vague coasting or tentative
   track does not win a detection from a sharp one just because its d² is small);
6. update assigned tracks; start tentative tracks from unassigned detections; confirm a track after
   M hits in its last N frames; drop tentative tracks that can no longer reach M within N frames;
   confirmed tracks coast through dropouts until the deletion timeout.

Only confirmed tracks leave the tracker (`Tracker.confirmed`), which is what PACNav consumes.

The module is pure: time comes in with the frame and with `confirmed(now_s)`, there is no clock, no
logging and no randomness; diagnostics leave in `FrameReport` and `Tracker.counters`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType

import numpy as np
from filterpy.common import Q_discrete_white_noise
from scipy.optimize import linear_sum_assignment
from scipy.stats import chi2

from .compiled import kernel
from .messages import NO_TRACKS, DetectionFrame, TrackSet
from .settings import TrackerSettings

#: Reasons a detection (or a whole frame) is rejected; each is counted as ``rejected_<reason>``.
REJECT_REASONS = ("time", "pose", "shape", "stale_frame", "nonfinite", "covariance", "range")

#: Observer positions beyond this magnitude are treated as a broken pose, not as a place: no local
#: autopilot frame spans a million kilometres, and the bound keeps every sum below float overflow.
MAX_ABS_POSITION_M = 1e9

#: Cost of a forbidden (gated-out or identity-incompatible) pair. It only has to dominate every allowed
#: cost (d² ≤ gate ≈ 16, |ln det S| ≲ 100); such assignments are discarded after the solver.
_FORBIDDEN_COST = 1e9

# Shared, hence read-only: no pairs.
_NO_INDEX = np.zeros(0, dtype=np.intp)
_NO_INDEX.flags.writeable = False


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


@dataclass(eq=False, slots=True)
class _Tracks:
    """Every live track's filter state and bookkeeping, one row per track (internal).

    Rows are in ascending track id: survivors keep their order and new tracks, which get the next ids,
    are appended. All tracks share one filter time (`Tracker._filter_t_s`): every frame predicts all of
    them to its time and starts new ones there.
    """

    track_id: np.ndarray       # (n,) int64
    x: np.ndarray              # (n, 6) state x, y, z, vx, vy, vz
    P: np.ndarray              # (n, 6, 6) state covariance
    last_update_s: np.ndarray  # (n,)
    identity: np.ndarray       # (n,) int64, -1 while unlabelled
    hits: np.ndarray           # (n, N) bool: updated in each of the last N processed frames, newest last
    frames_seen: np.ndarray    # (n,) int64: processed frames since the track started, that one included
    is_confirmed: np.ndarray   # (n,) bool

    @classmethod
    def empty(cls, window: int) -> _Tracks:
        return cls(np.zeros(0, dtype=np.int64), np.zeros((0, 6)), np.zeros((0, 6, 6)), np.zeros(0),
                   np.zeros(0, dtype=np.int64), np.zeros((0, window), dtype=bool), np.zeros(0, dtype=np.int64),
                   np.zeros(0, dtype=bool))

    def __len__(self) -> int:
        return self.track_id.shape[0]

    def _columns(self) -> tuple[np.ndarray, ...]:
        return (self.track_id, self.x, self.P, self.last_update_s, self.identity, self.hits, self.frames_seen,
                self.is_confirmed)

    def select(self, rows: np.ndarray) -> _Tracks:
        """The tracks at `rows` (a boolean mask), as copies."""
        return _Tracks(*(column[rows] for column in self._columns()))

    def extend(self, other: _Tracks) -> _Tracks:
        """These tracks followed by `other`'s."""
        return _Tracks(*(np.concatenate([a, b]) for a, b in zip(self._columns(), other._columns())))


class Tracker:
    """Global-nearest-neighbour multi-target tracker with M-of-N confirmation (DESIGN.md §5).

    `process` is called once per detection frame with the observer's pose at that frame's time;
    `confirmed` is called whenever the planner needs the neighbours, at its own time.
    """

    def __init__(self, settings: TrackerSettings):
        self._s = settings
        self._gate_d2 = float(chi2.ppf(settings.gate_probability, 3))
        self._min_var = settings.min_position_std_m**2
        self._max_var = settings.max_range_m**2
        self._accel_var = settings.process_accel_std_m_s2**2
        self._tracks = _Tracks.empty(settings.confirm_window)
        self._filter_t_s = -math.inf  # the time every track's filter state refers to
        self._next_id = 1
        self._newest_s = -math.inf
        self._model_cache: dict[float, tuple[np.ndarray, np.ndarray]] = {}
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
        return len(self._tracks)

    def process(self, frame: DetectionFrame, position_enu_m: np.ndarray, yaw_rad: float) -> FrameReport:
        """Fuse one detection frame; `position_enu_m` (3,) and `yaw_rad` (ENU, 0 = east, CCW positive)
        are the observer's pose at `frame.t_s`, supplied by the caller because only it knows the pose
        history (DESIGN.md §3: detections are rotated with the yaw at their timestamp).

        A frame slightly older than the newest processed one (by at most `max_frame_age_s`) is still
        used: every track is predicted *backwards* to its time. The constant-velocity mean transition is
        exactly invertible, so the late measurement is compared with where the target was then, instead
        of being mistaken for where it is now (a bias of speed × lateness); the process noise added on
        the way back only makes the covariance conservative. Older frames are refused untouched.
        """
        n = self._row_count(frame)
        t_s = _as_float(getattr(frame, "t_s", math.nan))
        if not math.isfinite(t_s):
            return self._reject_frame("time", n)
        position, yaw = _as_pose(position_enu_m, yaw_rad)
        if position is None:
            return self._reject_frame("pose", n)
        arrays = _as_arrays(frame)
        if arrays is None:
            return self._reject_frame("shape", n)
        if t_s < self._newest_s - self._s.max_frame_age_s:
            return self._reject_frame("stale_frame", n)

        z_enu, r_enu, ids, rejected = self._accept_detections(*arrays, position, yaw)
        accepted = int(z_enu.shape[0])
        self._counters["frames_processed"] += 1
        self._counters["accepted"] += accepted
        for reason, count in rejected.items():
            self._counters[f"rejected_{reason}"] += count

        deleted = self._delete_timed_out(t_s)
        self._predict(t_s)

        tracks = self._tracks
        ti, dj, allowed = self._associate(z_enu, r_enu, ids)
        updated = np.zeros(len(tracks), dtype=bool)
        if ti.size:
            rows = slice(None) if ti.size == len(tracks) else ti  # `ti` is sorted and unique
            tracks.x[rows], tracks.P[rows] = _kf_update(tracks.x[rows], tracks.P[rows], z_enu[dj], r_enu[dj])
            tracks.last_update_s[rows] = np.maximum(tracks.last_update_s[rows], t_s)
            if ids.max() >= 0:  # an unlabelled track adopts the identity it is seen with
                own, seen = tracks.identity[rows], ids[dj]
                tracks.identity[rows] = np.where((own < 0) & (seen >= 0), seen, own)
            updated[rows] = True

        # M-of-N bookkeeping for the tracks that existed before this frame.
        m = self._s.confirm_hits
        newly_confirmed, hopeless = _record_hits(tracks.hits, tracks.frames_seen, tracks.is_confirmed, updated, m)
        if hopeless.any():
            deleted += int(np.count_nonzero(hopeless))
            tracks, updated = tracks.select(~hopeless), updated[~hopeless]

        born = self._births(z_enu, r_enu, ids, ti, dj, allowed)
        started = int(born.size)
        if started:
            tracks = tracks.extend(self._new_tracks(z_enu[born], r_enu[born], ids[born]))
            updated = np.concatenate([updated, np.ones(started, dtype=bool)])
            if m <= 1:
                newly_confirmed += started

        self._tracks = tracks
        deleted += self._resolve_identity_duplicates(updated)
        deleted += self._drop_nonfinite()
        self._newest_s = max(self._newest_s, t_s)

        self._counters["tracks_started"] += started
        self._counters["tracks_confirmed"] += newly_confirmed
        self._counters["tracks_deleted"] += deleted
        return FrameReport(
            accepted=accepted,
            rejected={k: v for k, v in rejected.items() if v},
            assigned=int(ti.size),
            started=started,
            deleted=deleted,
            confirmed=newly_confirmed,
        )

    def confirmed(self, now_s: float) -> TrackSet:
        """Confirmed tracks predicted to `now_s`, ordered by track id.

        The prediction uses copies and leaves every filter as it was; the only state change is that
        tracks whose last update is more than `delete_after_s` before `now_s` are deleted (so a planner
        polling between frames never sees a neighbour that is already lost). The prediction horizon is
        clamped to the window within which the tracker itself ever extrapolates, so an absurd `now_s`
        cannot inflate a track to infinity; a non-finite `now_s` returns the tracks at their own time.
        """
        now = _as_float(now_s)
        if math.isfinite(now):
            self._counters["tracks_deleted"] += self._delete_timed_out(now)
        tracks = self._tracks
        lo = -(self._s.max_frame_age_s + self._s.delete_after_s)
        hi = self._s.delete_after_s + self._s.max_frame_age_s
        dt = min(max(now - self._filter_t_s, lo), hi) if math.isfinite(now) else 0.0
        rows, *columns = _extrapolate(tracks.x, tracks.P, tracks.is_confirmed, tracks.identity, tracks.last_update_s,
                                      dt, self._filter_t_s, self._accel_var)
        if rows.size == 0:
            return NO_TRACKS
        # Rows are in track-id order already.
        return TrackSet._of_fresh_arrays(tuple(tracks.track_id[rows].tolist()), *columns)

    # ------------------------------------------------------------------ validation

    @staticmethod
    def _row_count(frame) -> int:
        """Detections claimed by a frame, for counting rejections even when its arrays are broken."""
        try:
            return int(np.shape(frame.positions_flu_m)[0])
        except Exception:  # noqa: BLE001 - any malformed frame counts as one rejected item
            return 1

    def _reject_frame(self, reason: str, n: int) -> FrameReport:
        """Refuse a whole frame: count it, leave every track as it was."""
        self._counters["frames_rejected"] += 1
        self._counters[f"rejected_{reason}"] += n
        return FrameReport(accepted=0, rejected={reason: n}, assigned=0, started=0, deleted=0,
                           frame_rejected=reason)

    def _accept_detections(self, z_flu, cov_flu, ids, position, yaw):
        """Validate each detection and move the good ones into the local ENU frame.

        Returns ENU positions (k, 3), floored ENU covariances (k, 3, 3), identities (k,) and the
        rejection counts by reason. A covariance is usable when it is finite, symmetric to rounding,
        positive semi-definite, and no wider than the sensor range (a wider one carries no information
        and would only swamp the sums).
        """
        z_enu, r_enu, reason = _accept_and_rotate(
            np.ascontiguousarray(z_flu), np.ascontiguousarray(cov_flu), position[0], position[1], position[2], yaw,
            self._s.max_range_m, self._max_var, self._min_var)
        counts = np.bincount(reason, minlength=4).tolist()
        rejected = {"nonfinite": counts[_NONFINITE], "covariance": counts[_COVARIANCE], "range": counts[_RANGE]}
        if counts[_ACCEPTED] != reason.shape[0]:
            keep = reason == _ACCEPTED
            z_enu, r_enu, ids = z_enu[keep], r_enu[keep], ids[keep]
        return z_enu, r_enu, ids, rejected

    # ------------------------------------------------------------------ filter

    def _model(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """Constant-velocity transition F and discrete white-noise-acceleration Q for a step of `dt`
        (cached: frames arrive at a steady rate, so a handful of steps recur). A negative `dt` predicts
        backwards; Q = G Gᵀ σ² with G = [dt²/2, dt] stays positive semi-definite."""
        cached = self._model_cache.get(dt)
        if cached is not None:
            return cached
        F = np.eye(6)
        F[:3, 3:] = np.eye(3) * dt
        Q = Q_discrete_white_noise(2, dt=dt, var=self._accel_var, block_size=3, order_by_dim=False)
        F, Q = np.ascontiguousarray(F), np.ascontiguousarray(Q)
        if len(self._model_cache) > 64:
            self._model_cache.clear()
        self._model_cache[dt] = (F, Q)
        return F, Q

    def _predict(self, t_s: float) -> None:
        """Predict every track to `t_s` (all tracks share the filter time, hence one F and Q)."""
        dt = t_s - self._filter_t_s
        if len(self._tracks) and dt != 0.0:
            F, Q = self._model(dt)
            self._tracks.x, self._tracks.P = _kf_predict(self._tracks.x, self._tracks.P, F, Q)
        self._filter_t_s = t_s

    def _new_tracks(self, z: np.ndarray, r: np.ndarray, ids: np.ndarray) -> _Tracks:
        """Tentative tracks at the detections (at the filter time), at rest, with each detection's
        position covariance and `initial_speed_std_m_s` on each velocity component (a neighbour's speed
        is unknown at first sight, but bounded by what drones fly)."""
        k = z.shape[0]
        x = np.zeros((k, 6))
        x[:, :3] = z
        P = np.zeros((k, 6, 6))
        P[:, :3, :3] = r
        P[:, 3:, 3:] = np.eye(3) * self._s.initial_speed_std_m_s**2
        hits = np.zeros((k, self._s.confirm_window), dtype=bool)
        hits[:, -1] = True
        track_id = np.arange(self._next_id, self._next_id + k, dtype=np.int64)
        self._next_id += k
        return _Tracks(track_id, x, P, np.full(k, self._filter_t_s), np.where(ids >= 0, ids, -1), hits,
                       np.ones(k, dtype=np.int64), np.full(k, self._s.confirm_hits <= 1))

    # ------------------------------------------------------------------ association

    def _associate(self, z: np.ndarray, r: np.ndarray, ids: np.ndarray):
        """Gate and assign; returns the assigned track and detection indices (two aligned arrays) and
        the gate mask (None when there are no tracks or no detections)."""
        n_t, n_d = len(self._tracks), z.shape[0]
        if n_t == 0 or n_d == 0:
            return _NO_INDEX, _NO_INDEX, None
        allowed, cost = _gate(self._tracks.x, self._tracks.P, z, r, self._tracks.identity, ids, self._gate_d2)
        ti, dj = allowed.nonzero()
        if ti.size == 0:
            return _NO_INDEX, _NO_INDEX, allowed
        # When no track and no detection has a second allowed partner, the allowed pairs are the
        # assignment (every other one would contain a forbidden pair); `ti` is sorted.
        if (ti[1:] != ti[:-1]).all() and np.bincount(dj).max() <= 1:
            return ti, dj, allowed
        # Solve only over the rows and columns that have an allowed pair: a smaller problem, same answer.
        rows, cols = np.unique(ti), np.unique(dj)
        ri, ci = linear_sum_assignment(cost[np.ix_(rows, cols)])
        ti, dj = rows[ri], cols[ci]
        keep = allowed[ti, dj]
        return ti[keep], dj[keep], allowed

    def _births(self, z: np.ndarray, r: np.ndarray, ids: np.ndarray, ti: np.ndarray, dj: np.ndarray,
                allowed: np.ndarray | None) -> np.ndarray:
        """Indices of the detections that start tentative tracks, given the assigned pairs (`ti`, `dj`)
        and the gate mask; counts the suppressed ones.

        An unassigned detection starts a track unless it sits inside the gate of a track that was just
        updated or of a detection that just started one: such a detection is far likelier a duplicate or
        a reflection of that target than a second drone within the gate (drones keep a safety radius
        apart), and starting a track from it would confirm a ghost on top of a real neighbour.
        """
        if dj.size == z.shape[0]:
            return _NO_INDEX
        free = np.ones(z.shape[0], dtype=bool)
        free[dj] = False
        if ti.size:
            near = free & allowed[ti].any(axis=0)
            self._counters["births_suppressed"] += int(np.count_nonzero(near))
            free &= ~near
        candidates = np.flatnonzero(free)
        if candidates.size <= 1:
            return candidates
        # In detection order, each candidate is born unless it is the same target as one born before it.
        same = self._same_targets(z[candidates], r[candidates], ids[candidates]).tolist()
        born: list[int] = []
        for k, row in enumerate(same):
            if not any(row[b] for b in born):
                born.append(k)
        self._counters["births_suppressed"] += candidates.size - len(born)
        return candidates[born]

    def _same_targets(self, z: np.ndarray, r: np.ndarray, ids: np.ndarray) -> np.ndarray:
        """(k, k) mask of the pairs of detections of one frame that fall in each other's gate
        (S = R_a + R_b) with compatible identities, i.e. are better explained as one drone reported
        twice. A singular S (only possible when `min_position_std_m`² underflows) gates nothing."""
        a, b = np.triu_indices(z.shape[0], 1)
        nu = z[b] - z[a]
        s = r[a] + r[b]
        try:
            w = np.linalg.solve(s, nu[:, :, None])[:, :, 0]
        except np.linalg.LinAlgError:
            w = _solve_each(s, nu)
        with np.errstate(invalid="ignore"):
            inside = np.einsum("ki,ki->k", nu, w) <= self._gate_d2
        compatible = (ids[a] < 0) | (ids[b] < 0) | (ids[a] == ids[b])
        same = np.zeros((z.shape[0], z.shape[0]), dtype=bool)
        same[a, b] = inside & compatible
        return same | same.T

    # ------------------------------------------------------------------ track management

    def _delete_timed_out(self, t_s: float) -> int:
        """Delete the tracks not updated for more than `delete_after_s` before `t_s`; returns how many."""
        timed_out = t_s - self._tracks.last_update_s > self._s.delete_after_s
        if not timed_out.any():
            return 0
        self._tracks = self._tracks.select(~timed_out)
        return int(np.count_nonzero(timed_out))

    def _resolve_identity_duplicates(self, updated: np.ndarray) -> int:
        """Identities are unique: when a confirmed track with identity k was updated in this frame, any
        other track labelled k that was *not* updated is a stale copy (the target was re-acquired after a
        jump the gate could not follow) and is deleted at once rather than coasting as a ghost. Tracks
        labelled k that were all updated in the same frame are kept: the data then really shows two.
        `updated` marks the tracks updated or started in this frame."""
        identity = self._tracks.identity
        fresh_confirmed = identity[updated & self._tracks.is_confirmed & (identity >= 0)]
        if fresh_confirmed.size == 0:
            return 0
        stale = ~updated & (identity[:, None] == fresh_confirmed[None, :]).any(axis=1)
        if not stale.any():
            return 0
        self._tracks = self._tracks.select(~stale)
        return int(np.count_nonzero(stale))

    def _drop_nonfinite(self) -> int:
        """Last line of defence against NaN: a filter whose state stopped being finite is deleted."""
        # A sum is non-finite when any term is (or when it overflows, which is just as broken).
        with np.errstate(over="ignore", invalid="ignore"):
            if math.isfinite(self._tracks.x.sum() + self._tracks.P.sum()):
                return 0
            finite = np.isfinite(self._tracks.x.sum(axis=1) + self._tracks.P.sum(axis=(1, 2)))
        self._tracks = self._tracks.select(finite)
        return int(np.count_nonzero(~finite))


# ---------------------------------------------------------------------- compiled kernels
#
# filterpy's `KalmanFilter` filters one target per object, and its per-call overhead (≈ 6 µs predict,
# 20 µs update) times every neighbour of every drone is what made the swarm tracker too slow for the
# 20 Hz loop and the Monte Carlo simulator; so did NumPy's per-call overhead on stacks of a few 3×3 and
# 6×6 matrices. These are filterpy's `predict` and `update` equations (`KalmanFilter.predict` /
# `.update`, Joseph form), and the gate, written as loops over the tracks and compiled
# (`compiled.kernel`). tests/test_tracker.py checks them against `filterpy.kalman.KalmanFilter` track
# by track.

_ACCEPTED, _NONFINITE, _COVARIANCE, _RANGE = 0, 1, 2, 3   # verdicts of `_accept_and_rotate`


@kernel
def _accept_and_rotate(z_flu, cov_flu, p_x, p_y, p_z, yaw, max_range_m, max_var, min_var):
    """Per detection: the verdict (`_ACCEPTED` or the rejection reason), and the position and floored
    covariance rotated into the local ENU frame (meaningful where accepted).

    A covariance is usable when it is finite, symmetric to rounding, positive semi-definite, and no
    wider than the sensor range (a wider one carries no information and would only swamp the sums).
    Its spread is floored in every direction (eigenvalues at `min_var`): an over-confident sensor, or a
    zero covariance, must not make the filter trust one detection absolutely, nor make S singular."""
    n = z_flu.shape[0]
    z_enu = np.empty((n, 3))
    r_enu = np.empty((n, 3, 3))
    verdict = np.zeros(n, dtype=np.int64)
    c, s = math.cos(yaw), math.sin(yaw)
    rotation = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    C = np.empty((3, 3))
    for k in range(n):
        z0, z1, z2 = z_flu[k, 0], z_flu[k, 1], z_flu[k, 2]
        if not (math.isfinite(z0) and math.isfinite(z1) and math.isfinite(z2)):
            verdict[k] = _NONFINITE
            continue
        cov = cov_flu[k]
        scale, asymmetry, finite = 0.0, 0.0, True
        for i in range(3):
            for j in range(3):
                finite = finite and math.isfinite(cov[i, j])
                scale = max(scale, abs(cov[i, j]))
                asymmetry = max(asymmetry, abs(cov[i, j] - cov[j, i]))
                C[i, j] = 0.5 * (cov[i, j] + cov[j, i])
        if not finite or asymmetry > 1e-6 * scale + 1e-12:
            verdict[k] = _COVARIANCE
            continue
        # C − min_var·I positive definite: every eigenvalue is above the floor (so C is PSD and the
        # floor changes nothing), and λmax ≤ tr C. Only otherwise is the eigendecomposition needed.
        above_floor = _positive_definite(C[0, 0] - min_var, C[1, 0], C[1, 1] - min_var, C[2, 0], C[2, 1],
                                         C[2, 2] - min_var)
        if above_floor and C[0, 0] + C[1, 1] + C[2, 2] <= max_var:
            floored = C
        else:
            w, v = np.linalg.eigh(C)
            if not (np.isfinite(w).all() and w[0] >= -1e-9 * max(w[2], 0.0) - 1e-15 and w[2] <= max_var):
                verdict[k] = _COVARIANCE
                continue
            floored = (v * np.maximum(w, min_var)) @ v.T
        if math.sqrt(z0 * z0 + z1 * z1 + z2 * z2) > max_range_m:
            verdict[k] = _RANGE
            continue
        z_enu[k, 0] = c * z0 - s * z1 + p_x
        z_enu[k, 1] = s * z0 + c * z1 + p_y
        z_enu[k, 2] = z2 + p_z
        r = rotation @ floored @ rotation.T
        r_enu[k] = 0.5 * (r + r.T)
    return z_enu, r_enu, verdict


@kernel
def _positive_definite(a00, a10, a11, a20, a21, a22):
    """Whether the symmetric 3×3 matrix with this lower triangle has a Cholesky factor."""
    if not a00 > 0.0:
        return False
    l10, l20 = a10 / math.sqrt(a00), a20 / math.sqrt(a00)
    d11 = a11 - l10 * l10
    if not d11 > 0.0:
        return False
    l21 = (a21 - l20 * l10) / math.sqrt(d11)
    return a22 - l20 * l20 - l21 * l21 > 0.0


@kernel
def _kf_predict(x, P, F, Q):
    """Kalman predict of n tracks sharing one step: x (n, 6), P (n, 6, 6), F and Q (6, 6).
    Returns F x and F P Fᵀ + Q."""
    n = x.shape[0]
    x_out = np.zeros((n, 6))
    P_out = np.empty((n, 6, 6))
    scratch = np.empty((6, 6))
    for k in range(n):
        for i in range(6):
            for j in range(6):
                x_out[k, i] += F[i, j] * x[k, j]
        _sandwich(F, P[k], P_out[k], scratch)
        P_out[k] += Q
    return x_out, P_out


@kernel
def _kf_update(x, P, z, R):
    """Kalman update of n tracks with position measurements H = [I 0]: x (n, 6), P (n, 6, 6), z (n, 3),
    R (n, 3, 3). Returns the posterior x and the Joseph-form P = (I-KH) P (I-KH)ᵀ + K R Kᵀ.
    Multiplying by H = [I 0] only selects (filterpy's products with its zeros and ones are exact), so H
    appears as index ranges."""
    n = x.shape[0]
    x_out = x.copy()
    P_out = np.empty((n, 6, 6))
    K = np.empty((6, 3))
    I_KH = np.empty((6, 6))
    scratch = np.empty((6, 6))
    for k in range(n):
        S_inv = np.linalg.inv(P[k, :3, :3] + R[k])              # (H P Hᵀ + R)⁻¹
        for i in range(6):                                     # K = P Hᵀ S⁻¹
            for j in range(3):
                K[i, j] = P[k, i, 0] * S_inv[0, j] + P[k, i, 1] * S_inv[1, j] + P[k, i, 2] * S_inv[2, j]
        y0, y1, y2 = z[k, 0] - x[k, 0], z[k, 1] - x[k, 1], z[k, 2] - x[k, 2]   # y = z - H x
        for i in range(6):
            x_out[k, i] += K[i, 0] * y0 + K[i, 1] * y1 + K[i, 2] * y2
            for j in range(6):
                I_KH[i, j] = (1.0 if i == j else 0.0) - (K[i, j] if j < 3 else 0.0)
        _sandwich(I_KH, P[k], P_out[k], scratch)
        _sandwich(K, R[k], P_out[k], scratch, True)
    return x_out, P_out


@kernel
def _sandwich(M, C, out, scratch, accumulate=False):
    """out = M C Mᵀ (or out += M C Mᵀ) for a square C, written out: the 6×6 products of one track cost
    less as loops than as calls. `scratch` holds M C (at least M's shape)."""
    rows, inner = M.shape
    MC = scratch[:rows, :inner]
    for i in range(rows):
        for j in range(inner):
            total = 0.0
            for m in range(inner):
                total += M[i, m] * C[m, j]
            MC[i, j] = total
    for i in range(rows):
        for j in range(rows):
            total = 0.0
            for m in range(inner):
                total += MC[i, m] * M[j, m]
            out[i, j] = out[i, j] + total if accumulate else total


@kernel
def _record_hits(hits, frames_seen, is_confirmed, updated, confirm_hits):
    """M-of-N bookkeeping, in place, for one processed frame: shift each track's hit window and record
    whether it was updated; confirm a tentative track with M hits among its last N frames. Returns the
    number confirmed and the tentative tracks that can no longer collect M hits in N frames."""
    n, window = hits.shape
    hopeless = np.zeros(n, dtype=np.bool_)
    confirmed = 0
    for k in range(n):
        count = 0
        for j in range(window - 1):
            hits[k, j] = hits[k, j + 1]
            count += hits[k, j]
        hits[k, window - 1] = updated[k]
        count += updated[k]
        frames_seen[k] += 1
        if is_confirmed[k]:
            continue
        if count >= confirm_hits:
            is_confirmed[k] = True
            confirmed += 1
        elif count + max(0, window - frames_seen[k]) < confirm_hits:
            hopeless[k] = True
    return confirmed, hopeless


@kernel
def _extrapolate(x, P, is_confirmed, identity, last_update_s, dt, filter_t_s, accel_var):
    """The confirmed tracks predicted by `dt`: their rows, and the `TrackSet` columns (time, position,
    velocity, position covariance, identity, last update) in that order. The prediction is the position
    rows of F x and F P Fᵀ + Q for F = [[I, dt I], [0, I]] and the white-acceleration Q; a track whose
    prediction is not finite (impossible with finite filters and a bounded step) is shown as it is, at
    the filter time."""
    rows = np.flatnonzero(is_confirmed)
    m = rows.shape[0]
    t_s = np.full(m, filter_t_s + dt)
    position = np.empty((m, 3))
    velocity = np.empty((m, 3))
    covariance = np.empty((m, 3, 3))
    q = 0.25 * accel_var * dt**4
    for r in range(m):
        k = rows[r]
        finite = True
        for i in range(3):
            position[r, i] = x[k, i] + x[k, 3 + i] * dt
            velocity[r, i] = x[k, 3 + i]
            finite = finite and math.isfinite(position[r, i])
            for j in range(3):
                covariance[r, i, j] = (P[k, i, j] + dt * (P[k, i, 3 + j] + P[k, 3 + i, j]) + dt * dt * P[k, 3 + i, 3 + j]
                                       + (q if i == j else 0.0))
        for i in range(3):
            for j in range(3):
                finite = finite and math.isfinite(covariance[r, i, j])
                if j > i:
                    symmetric = 0.5 * (covariance[r, i, j] + covariance[r, j, i])
                    covariance[r, i, j] = covariance[r, j, i] = symmetric
        if not finite:
            position[r] = x[k, :3]
            covariance[r] = P[k, :3, :3]
            t_s[r] = filter_t_s
    return rows, t_s, position, velocity, covariance, identity[rows], last_update_s[rows]


@kernel
def _gate(x, P, z, R, track_ids, detection_ids, gate_d2):
    """The gate mask (tracks × detections) and the assignment cost of every pair.

    A pair is allowed when its identities do not differ and its squared Mahalanobis distance d² = νᵀ
    S⁻¹ ν, S = H P Hᵀ + R, is within the gate; its cost is d² + ln det S, the pair's negative
    log-likelihood up to a constant (so a vague track does not win a detection from a sharp one just
    because its d² is small); forbidden pairs cost `_FORBIDDEN_COST`. A cheap necessary test comes
    first: d² ≥ |ν|²/λmax(S) and λmax(S) ≤ tr S, so |ν|² > gate · tr S cannot pass. S is factorised by
    hand (3×3 Cholesky); one that is not positive definite gates nothing."""
    n_t, n_d = x.shape[0], z.shape[0]
    allowed = np.zeros((n_t, n_d), dtype=np.bool_)
    cost = np.full((n_t, n_d), _FORBIDDEN_COST)
    S = np.empty((3, 3))
    for t in range(n_t):
        for d in range(n_d):
            if track_ids[t] >= 0 and detection_ids[d] >= 0 and track_ids[t] != detection_ids[d]:
                continue
            nu0, nu1, nu2 = z[d, 0] - x[t, 0], z[d, 1] - x[t, 1], z[d, 2] - x[t, 2]
            for i in range(3):
                for j in range(3):
                    S[i, j] = 0.5 * (P[t, i, j] + P[t, j, i]) + R[d, i, j]
            if not nu0 * nu0 + nu1 * nu1 + nu2 * nu2 <= gate_d2 * (S[0, 0] + S[1, 1] + S[2, 2]):
                continue
            l00 = S[0, 0]
            if not l00 > 0.0:
                continue
            l00 = math.sqrt(l00)
            l10, l20 = S[1, 0] / l00, S[2, 0] / l00
            l11 = S[1, 1] - l10 * l10
            if not l11 > 0.0:
                continue
            l11 = math.sqrt(l11)
            l21 = (S[2, 1] - l20 * l10) / l11
            l22 = S[2, 2] - l20 * l20 - l21 * l21
            if not l22 > 0.0:
                continue
            l22 = math.sqrt(l22)
            # whitened innovation: solve L w = ν; d² = |w|², ln det S = 2 Σ ln diag L
            w0 = nu0 / l00
            w1 = (nu1 - l10 * w0) / l11
            w2 = (nu2 - l20 * w0 - l21 * w1) / l22
            d2 = w0 * w0 + w1 * w1 + w2 * w2
            logdet = 2.0 * (math.log(l00) + math.log(l11) + math.log(l22))
            if d2 <= gate_d2 and math.isfinite(logdet):   # a NaN d² fails the comparison
                allowed[t, d] = True
                cost[t, d] = d2 + logdet
    return allowed, cost


# ---------------------------------------------------------------------- helpers


def _as_float(value) -> float:
    try:
        return float(value)
    except (TypeError, ValueError, OverflowError):
        return math.nan


def _as_pose(position, yaw):
    """The observer pose as a finite (3,) array and a float, or (None, None) when unusable."""
    try:
        p = np.asarray(position, dtype=float).reshape(3)
        y = float(yaw)
    except (TypeError, ValueError, OverflowError):
        return None, None
    if not all(math.isfinite(v) and abs(v) <= MAX_ABS_POSITION_M for v in p.tolist()) or not math.isfinite(y):
        return None, None
    return p, y


def _as_arrays(frame):
    """The frame's arrays with the shapes DetectionFrame promises, or None. DetectionFrame already
    checks them; this guards against frames built by other means (duck-typed or mutated)."""
    try:
        z = np.asarray(frame.positions_flu_m, dtype=float)
        c = np.asarray(frame.covariances_m2, dtype=float)
        ids = np.asarray(frame.identities)
        if z.ndim != 2 or z.shape[1] != 3 or c.shape != (z.shape[0], 3, 3) or ids.shape != (z.shape[0],):
            return None
        ids = ids.astype(np.int64)
    except (TypeError, ValueError, OverflowError, AttributeError):
        return None
    return z, c, ids


def _solve_each(s: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Per-system solve for the rare batch in which one S is singular; its row of the result is NaN."""
    w = np.full(v.shape, math.nan)
    for k in range(s.shape[0]):
        try:
            w[k] = np.linalg.solve(s[k], v[k])
        except np.linalg.LinAlgError:
            pass
    return w
