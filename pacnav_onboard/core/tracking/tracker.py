"""Multi-target neighbour tracker: body-frame detections → confirmed neighbour tracks in local ENU.

Implements docs/design.md §5. Per accepted frame:

1. validate (time, observer pose, array shapes, staleness of the whole frame, then each detection:
   finite position, usable covariance, range) and count every rejection by reason — data never raises;
2. rotate each detection from the body FLU frame into the local ENU frame with the observer's yaw and
   position *at the frame's timestamp* (docs/design.md §3), rotating and flooring its covariance too;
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

from pacnav_onboard.core.compiled import kernel
from pacnav_onboard.core.messages import NO_TRACKS, DetectionFrame, TrackSet
from pacnav_onboard.config.settings import TrackerSettings

#: Reasons a detection (or a whole frame) is rejected; each is counted as ``rejected_<reason>``.
REJECT_REASONS = ("time", "pose", "shape", "stale_frame", "nonfinite", "covariance", "range")

#: The reasons that reject single detections, in the order `_accept_and_rotate` counts them.
_DETECTION_REASONS = REJECT_REASONS[4:]

#: Observer positions beyond this magnitude are treated as a broken pose, not as a place: no local
#: autopilot frame spans a million kilometres, and the bound keeps every sum below float overflow.
MAX_ABS_POSITION_M = 1e9

#: Cost of a forbidden (gated-out or identity-incompatible) pair. It only has to dominate every allowed
#: cost (d² ≤ gate ≈ 16, |ln det S| ≲ 100); such assignments are discarded after the solver.
_FORBIDDEN_COST = 1e9

#: No answer from the solver (yet), as `_process_frame` takes it: no row, no column. Shared but empty, so
#: there is nothing in it to change; writable, as the solver's arrays are, so that the kernel sees one type.
_UNSOLVED = (np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64))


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
    them to its time and starts new ones there. A frame updates the columns in place (`_process_frame`)
    and replaces them when tracks are deleted or started.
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


class Tracker:
    """Global-nearest-neighbour multi-target tracker with M-of-N confirmation (docs/design.md §5).

    `process` is called once per detection frame with the observer's pose at that frame's time;
    `confirmed` is called whenever the planner needs the neighbours, at its own time.
    """

    def __init__(self, settings: TrackerSettings):
        self._s = settings
        self._gate_d2 = float(chi2.ppf(settings.gate_probability, 3))
        self._min_var = settings.min_position_std_m**2
        self._max_var = settings.max_range_m**2
        self._accel_var = settings.process_accel_std_m_s2**2
        self._speed_var = settings.initial_speed_std_m_s**2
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
        history (docs/design.md §3: detections are rotated with the yaw at their timestamp).

        A frame slightly older than the newest processed one (by at most `max_frame_age_s`) is still
        used: every track is predicted *backwards* to its time. The constant-velocity mean transition is
        exactly invertible, so the late measurement is compared with where the target was then, instead
        of being mistaken for where it is now (a bias of speed × lateness); the process noise added on
        the way back only makes the covariance conservative. Older frames are refused untouched.
        """
        t_s = _as_float(getattr(frame, "t_s", math.nan))
        if not math.isfinite(t_s):
            return self._reject_frame("time", frame)
        pose = _as_pose(position_enu_m, yaw_rad)
        if pose is None:
            return self._reject_frame("pose", frame)
        arrays = _as_arrays(frame)
        if arrays is None:
            return self._reject_frame("shape", frame)
        if t_s < self._newest_s - self._s.max_frame_age_s:
            return self._reject_frame("stale_frame", frame)

        s = self._s
        deleted = self._delete_timed_out(t_s)
        tracks = self._tracks
        # All tracks share the filter time, hence one F and Q; without tracks there is no step to take
        # (and the first one would be infinite).
        step = t_s - self._filter_t_s if len(tracks) else 0.0
        F, Q = self._model(step)
        args = (*arrays, *pose, s.max_range_m, self._max_var, self._min_var, *tracks._columns(), step != 0.0, F, Q,
                t_s, self._next_id, s.confirm_hits, self._gate_d2, self._speed_var)
        (accepted, rejected_counts), problem, (columns, counts) = _process_frame(*args, _UNSOLVED)
        if problem is not None:   # the gated pairs are not one-to-one: again, with the solver's answer
            (accepted, rejected_counts), _, (columns, counts) = _process_frame(*args, linear_sum_assignment(problem))
        if columns is not None:
            self._tracks = _Tracks(*columns)
        assigned, started, dropped, newly_confirmed, suppressed = counts
        self._filter_t_s = t_s
        self._next_id += started
        self._newest_s = max(self._newest_s, t_s)

        rejected = {reason: count for reason, count in zip(_DETECTION_REASONS, rejected_counts) if count}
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
        return FrameReport(accepted=accepted, rejected=rejected, assigned=assigned, started=started,
                           deleted=deleted, confirmed=newly_confirmed)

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
        ids, *columns = _extrapolate(tracks.track_id, tracks.x, tracks.P, tracks.is_confirmed, tracks.identity,
                                     tracks.last_update_s, dt, self._filter_t_s, self._accel_var)
        if ids.size == 0:
            return NO_TRACKS
        # Rows are in track-id order already.
        return TrackSet._of_fresh_arrays(tuple(ids.tolist()), *columns)

    # ------------------------------------------------------------------ validation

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

    # ------------------------------------------------------------------ track management

    def _delete_timed_out(self, t_s: float) -> int:
        """Delete the tracks not updated for more than `delete_after_s` before `t_s`; returns how many."""
        columns, count = _without_timed_out(t_s, self._s.delete_after_s, *self._tracks._columns())
        if columns is not None:
            self._tracks = _Tracks(*columns)
        return count


# ---------------------------------------------------------------------- compiled kernels
#
# filterpy's `KalmanFilter` filters one target per object, and its per-call overhead (≈ 6 µs predict,
# 20 µs update) times every neighbour of every drone is what made the swarm tracker too slow for the
# 20 Hz loop and the Monte Carlo simulator; so did NumPy's per-call overhead on stacks of a few 3×3 and
# 6×6 matrices, and then the Python between a dozen small kernels. These are filterpy's `predict` and
# `update` equations (`KalmanFilter.predict` / `.update`, Joseph form), the gate and the track
# bookkeeping, written as loops over the tracks and compiled (`compiled.kernel`). A frame is one call,
# `_process_frame`, unless its gated pairs are not already one-to-one: then the assignment solver runs
# in Python and the frame is processed again with its answer. (Python calls only kernels that run on
# every frame or every `confirmed`, so `pipeline.warm_up` compiles them all.) Every array a call
# returns to Python costs about a third of a microsecond, which is why the tracks are updated in place
# and new columns come back only when tracks are deleted or started. tests/test_tracker.py checks the
# filter against `filterpy.kalman.KalmanFilter` track by track.


@kernel
def _process_frame(z_flu, cov_flu, detection_ids, p_x, p_y, p_z, yaw, max_range_m, max_var, min_var,
                   track_id, x, P, last_update_s, identity, hits, frames_seen, is_confirmed, predict, F, Q, t_s,
                   next_id, confirm_hits, gate_d2, speed_var, solved):
    """Steps 2 to 6 of the module docstring for one frame: the accepted detections in the local ENU frame
    (`_accept_and_rotate`); the tracks (the columns of `_Tracks`) predicted by F and Q when `predict`
    (`_kf_predict`) and gated (`_gate`); then their update and management (`_update_and_manage`, in
    place) with the gated pairs as the assignment when they are one-to-one (`_sole_pairs`), else with
    the solver's answer for this frame (`solved`, from `linear_sum_assignment` on the problem this
    kernel returned for it; `_UNSOLVED` before that).

    Returns the number of accepted detections with the counts of `_DETECTION_REASONS`; the solver's
    problem (`_allowed_block`) when it has to assign — the tracks are then left as they were — else
    None; and what `_update_and_manage` returned (None and zero counts when the solver has to assign)."""
    z, R, ids, rejected = _accept_and_rotate(z_flu, cov_flu, detection_ids, p_x, p_y, p_z, yaw, max_range_m,
                                             max_var, min_var)
    x_prior, P_prior = _kf_predict(x, P, F, Q) if predict else (x, P)
    allowed, cost = _gate(x_prior, P_prior, z, R, identity, ids, gate_d2)
    if solved[0].shape[0]:
        assignment = _solved_assignment(allowed, solved)
    else:
        assignment, ambiguous = _sole_pairs(allowed)
        if ambiguous:
            return (z.shape[0], rejected), _allowed_block(allowed, cost)[2], (None, (0, 0, 0, 0, 0))
    x[:] = x_prior
    P[:] = P_prior
    return (z.shape[0], rejected), None, _update_and_manage(
        track_id, x, P, last_update_s, identity, hits, frames_seen, is_confirmed, z, R, ids, assignment, allowed,
        t_s, next_id, confirm_hits, gate_d2, speed_var)


@kernel
def _accept_and_rotate(z_flu, cov_flu, ids, p_x, p_y, p_z, yaw, max_range_m, max_var, min_var):
    """The accepted detections moved into the local ENU frame with the observer's pose — positions
    (k, 3), floored covariances (k, 3, 3) and identities (k,), in frame order — and how many were
    rejected for each of `_DETECTION_REASONS`: a non-finite position, an unusable covariance, a
    position beyond `max_range_m`.

    A covariance is usable when it is finite, symmetric to rounding, positive semi-definite, and no
    wider than the sensor range (a wider one carries no information and would only swamp the sums).
    Its spread is floored in every direction (eigenvalues at `min_var`): an over-confident sensor, or a
    zero covariance, must not make the filter trust one detection absolutely, nor make S singular."""
    n = z_flu.shape[0]
    z_enu = np.empty((n, 3))
    r_enu = np.empty((n, 3, 3))
    ids_enu = np.empty(n, dtype=np.int64)
    accepted, nonfinite, unusable, out_of_range = 0, 0, 0, 0
    c, s = math.cos(yaw), math.sin(yaw)
    rotation = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    C = np.empty((3, 3))
    scratch = np.empty((3, 3))
    for k in range(n):
        z0, z1, z2 = z_flu[k, 0], z_flu[k, 1], z_flu[k, 2]
        if not (math.isfinite(z0) and math.isfinite(z1) and math.isfinite(z2)):
            nonfinite += 1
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
            unusable += 1
            continue
        # C − min_var·I positive definite: every eigenvalue is above the floor (so C is PSD and the
        # floor changes nothing), and λmax ≤ tr C. Only otherwise is the eigendecomposition needed.
        above_floor = _positive_definite(C[0, 0] - min_var, C[1, 0], C[1, 1] - min_var, C[2, 0], C[2, 1],
                                         C[2, 2] - min_var)
        if not (above_floor and C[0, 0] + C[1, 1] + C[2, 2] <= max_var):
            w, v = np.linalg.eigh(C)
            if not (np.isfinite(w).all() and w[0] >= -1e-9 * max(w[2], 0.0) - 1e-15 and w[2] <= max_var):
                unusable += 1
                continue
            _sandwich(v, np.diag(np.maximum(w, min_var)), C, scratch)     # C floored: V max(Λ, min_var) Vᵀ
        if math.sqrt(z0 * z0 + z1 * z1 + z2 * z2) > max_range_m:
            out_of_range += 1
            continue
        z_enu[accepted, 0] = c * z0 - s * z1 + p_x
        z_enu[accepted, 1] = s * z0 + c * z1 + p_y
        z_enu[accepted, 2] = z2 + p_z
        r = r_enu[accepted]
        _sandwich(rotation, C, r, scratch)
        for i in range(3):
            for j in range(i):
                r[i, j] = r[j, i] = 0.5 * (r[i, j] + r[j, i])
        ids_enu[accepted] = ids[k]
        accepted += 1
    return z_enu[:accepted], r_enu[:accepted], ids_enu[:accepted], (nonfinite, unusable, out_of_range)


@kernel
def _cholesky(a00, a10, a11, a20, a21, a22):
    """The Cholesky factor L (lower triangular, L Lᵀ = A) of the symmetric 3×3 matrix A with this lower
    triangle, as (l00, l10, l11, l20, l21, l22), written out: for one 3×3 a LAPACK call costs more
    than the arithmetic. A pivot that is not positive (A not positive definite, or NaN) gives NaN,
    which spreads to l22."""
    l00 = math.sqrt(a00) if a00 > 0.0 else math.nan
    l10, l20 = a10 / l00, a20 / l00
    d11 = a11 - l10 * l10
    l11 = math.sqrt(d11) if d11 > 0.0 else math.nan
    l21 = (a21 - l20 * l10) / l11
    d22 = a22 - l20 * l20 - l21 * l21
    l22 = math.sqrt(d22) if d22 > 0.0 else math.nan
    return l00, l10, l11, l20, l21, l22


@kernel
def _whiten(L, v0, v1, v2):
    """w = L⁻¹ v by forward substitution, for a factor L of `_cholesky` (so |w|² = vᵀ A⁻¹ v)."""
    l00, l10, l11, l20, l21, l22 = L
    w0 = v0 / l00
    w1 = (v1 - l10 * w0) / l11
    w2 = (v2 - l20 * w0 - l21 * w1) / l22
    return w0, w1, w2


@kernel
def _positive_definite(a00, a10, a11, a20, a21, a22):
    """Whether the symmetric 3×3 matrix with this lower triangle has a Cholesky factor."""
    return _cholesky(a00, a10, a11, a20, a21, a22)[5] > 0.0


@kernel
def _innovation(x, P, z, R):
    """The innovation ν = z − H x of detection z (covariance R) against a track (x, P), and its covariance
    S = H P Hᵀ + R for H = [I 0], as tuples: ν, and S's lower triangle as `_cholesky` takes it. P is
    symmetrised: the sandwich products leave it asymmetric by rounding, and the gate and the update must
    factorise one and the same S. Only the position entries of x and P are read, so a detection's
    position and covariance stand for the track it would start."""
    nu = (z[0] - x[0], z[1] - x[1], z[2] - x[2])
    S = (P[0, 0] + R[0, 0],
         0.5 * (P[1, 0] + P[0, 1]) + R[1, 0], P[1, 1] + R[1, 1],
         0.5 * (P[2, 0] + P[0, 2]) + R[2, 0], 0.5 * (P[2, 1] + P[1, 2]) + R[2, 1], P[2, 2] + R[2, 2])
    return nu, S


@kernel
def _mahalanobis(nu, S, gate_d2):
    """The squared Mahalanobis distance d² = νᵀ S⁻¹ ν and ln det S of an innovation (`_innovation`).

    A cheap necessary test comes first: d² ≥ |ν|²/λmax(S) and λmax(S) ≤ tr S, so |ν|² > gate · tr S
    cannot pass `gate_d2`; such a ν gets d² = inf. S is factorised by hand (`_cholesky`); one that is
    not positive definite gives NaN. It runs for every pair and takes tuples, not array views: this
    kernel divides, so it may raise and is not inlined, and every view passed to it cost tens of
    nanoseconds a call."""
    nu0, nu1, nu2 = nu
    if not nu0 * nu0 + nu1 * nu1 + nu2 * nu2 <= gate_d2 * (S[0] + S[2] + S[5]):
        return math.inf, math.inf
    L = _cholesky(*S)
    w0, w1, w2 = _whiten(L, nu0, nu1, nu2)
    return w0 * w0 + w1 * w1 + w2 * w2, 2.0 * (math.log(L[0]) + math.log(L[2]) + math.log(L[5]))


@kernel
def _compatible(a, b):
    """Whether two identities may belong to one drone: equal, or either unknown (negative)."""
    return a < 0 or b < 0 or a == b


@kernel
def _gate(x, P, z, R, track_ids, detection_ids, gate_d2):
    """The gate mask (tracks × detections) and the assignment cost of every pair.

    A pair is allowed when its identities are compatible (`_compatible`) and its squared Mahalanobis
    distance d² (`_mahalanobis`) is within the gate; its cost is d² + ln det S, the pair's negative
    log-likelihood up to a constant (so a vague track does not win a detection from a sharp one just
    because its d² is small); forbidden pairs cost `_FORBIDDEN_COST`."""
    n_t, n_d = x.shape[0], z.shape[0]
    allowed = np.zeros((n_t, n_d), dtype=np.bool_)
    cost = np.full((n_t, n_d), _FORBIDDEN_COST)
    for t in range(n_t):
        for d in range(n_d):
            if not _compatible(track_ids[t], detection_ids[d]):
                continue
            d2, logdet = _mahalanobis(*_innovation(x[t], P[t], z[d], R[d]), gate_d2)
            if d2 <= gate_d2 and math.isfinite(logdet):   # a NaN d² fails the comparison
                allowed[t, d] = True
                cost[t, d] = d2 + logdet
    return allowed, cost


@kernel
def _sole_pairs(allowed):
    """Each track's detection (-1 for none) when no track and no detection has a second allowed
    partner: the allowed pairs are then the assignment, since every other one would contain a
    forbidden pair. Also returns whether some track or detection does have two (then the pairs
    returned are not an assignment, and the solver must choose)."""
    n_t, n_d = allowed.shape
    assignment = np.full(n_t, -1, dtype=np.int64)
    partnered = np.zeros(n_d, dtype=np.bool_)
    ambiguous = False
    for t in range(n_t):
        for d in range(n_d):
            if allowed[t, d]:
                ambiguous = ambiguous or assignment[t] >= 0 or partnered[d]
                assignment[t] = d
                partnered[d] = True
    return assignment, ambiguous


@kernel
def _allowed_rows_columns(allowed):
    """The tracks and the detections that have an allowed pair: indices of the gate mask's rows and
    columns with a True."""
    n_t, n_d = allowed.shape
    row_allowed = np.zeros(n_t, dtype=np.bool_)
    column_allowed = np.zeros(n_d, dtype=np.bool_)
    for t in range(n_t):
        for d in range(n_d):
            if allowed[t, d]:
                row_allowed[t] = column_allowed[d] = True
    return np.flatnonzero(row_allowed), np.flatnonzero(column_allowed)


@kernel
def _allowed_block(allowed, cost):
    """The rows and columns of `_allowed_rows_columns` and their block of `cost`: the solver's problem,
    smaller than the whole and with the same answer."""
    rows, columns = _allowed_rows_columns(allowed)
    block = np.empty((rows.shape[0], columns.shape[0]))
    for a in range(rows.shape[0]):
        for b in range(columns.shape[0]):
            block[a, b] = cost[rows[a], columns[b]]
    return rows, columns, block


@kernel
def _solved_assignment(allowed, solved):
    """Each track's detection (-1 for none) in the solver's answer (`solved`: the rows and columns of
    the `_allowed_block` problem it assigned), without the forbidden pairs it had to take."""
    rows, columns = _allowed_rows_columns(allowed)
    assignment = np.full(allowed.shape[0], -1, dtype=np.int64)
    for a, b in zip(solved[0], solved[1]):
        t, d = rows[a], columns[b]
        if allowed[t, d]:
            assignment[t] = d
    return assignment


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
    appears as index ranges. S⁻¹ comes from the Cholesky factor of S (`_innovation`, `_cholesky`) as
    L⁻ᵀ L⁻¹; a track whose S is not positive definite gets a NaN posterior, which `_update_and_manage`
    deletes."""
    n = x.shape[0]
    x_out = x.copy()
    P_out = np.empty((n, 6, 6))
    S_inv = np.empty((3, 3))
    K = np.empty((6, 3))
    I_KH = np.empty((6, 6))
    scratch = np.empty((6, 6))
    for k in range(n):
        y, S = _innovation(x[k], P[k], z[k], R[k])                # y = z - H x, S = H P Hᵀ + R
        L = _cholesky(*S)
        inv_L = (_whiten(L, 1.0, 0.0, 0.0), _whiten(L, 0.0, 1.0, 0.0), _whiten(L, 0.0, 0.0, 1.0))  # by column
        for i in range(3):                                     # S⁻¹ = L⁻ᵀ L⁻¹
            for j in range(3):
                S_inv[i, j] = inv_L[i][0] * inv_L[j][0] + inv_L[i][1] * inv_L[j][1] + inv_L[i][2] * inv_L[j][2]
        for i in range(6):                                     # K = P Hᵀ S⁻¹
            for j in range(3):
                K[i, j] = P[k, i, 0] * S_inv[0, j] + P[k, i, 1] * S_inv[1, j] + P[k, i, 2] * S_inv[2, j]
        for i in range(6):
            x_out[k, i] += K[i, 0] * y[0] + K[i, 1] * y[1] + K[i, 2] * y[2]
            for j in range(6):
                I_KH[i, j] = (1.0 if i == j else 0.0) - (K[i, j] if j < 3 else 0.0)
        _sandwich(I_KH, P[k], P_out[k], scratch)
        _sandwich(K, R[k], P_out[k], scratch, True)
    return x_out, P_out


@kernel
def _sandwich(M, C, out, scratch, accumulate=False):
    """out = M C Mᵀ (or out += M C Mᵀ) for a square C and an M of at most 6×6, written out: the 6×6
    products of one track cost less as loops than as calls. `scratch` holds M C (at least M's shape).
    The loops run to 6, the state's size, and skip what lies outside M: with constant trip counts the
    compiler unrolls them, which halves the time of the 6×6 products."""
    rows, inner = M.shape
    for i in range(6):
        if i < rows:
            for j in range(6):
                if j < inner:
                    total = 0.0
                    for m in range(6):
                        if m < inner:
                            total += M[i, m] * C[m, j]
                    scratch[i, j] = total
    for i in range(6):
        if i < rows:
            for j in range(6):
                if j < rows:
                    total = 0.0
                    for m in range(6):
                        if m < inner:
                            total += scratch[i, m] * M[j, m]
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
def _update_and_manage(track_id, x, P, last_update_s, identity, hits, frames_seen, is_confirmed, z, R, ids,
                       assignment, allowed, t_s, next_id, confirm_hits, gate_d2, speed_var):
    """Step 6 of the module docstring for one frame, on the tracks (the columns of `_Tracks`, x and P
    predicted to the frame time `t_s`), which it updates in place, and the frame's accepted detections
    (z, R, ids), given each track's detection (`assignment`, -1 for none) and the gate mask.

    Assigned tracks are updated (`_kf_update`); an unlabelled track adopts the identity it is seen with.
    Every track records the frame in its M-of-N window (`_record_hits`). Unassigned detections may start
    tentative tracks (`_births`, `_with_new_tracks`). Deleted are the tentative tracks that can no longer
    reach M hits, stale identity duplicates (`_stale_duplicates`) and, as the last line of defence
    against NaN, every filter whose state stopped being finite.

    Returns the new columns (None when every track kept its row and none started) and the counts
    (assigned, started, deleted, newly confirmed, births suppressed)."""
    n = x.shape[0]
    rows = np.flatnonzero(assignment >= 0)
    detections = assignment[rows]
    x_post, P_post = _kf_update(x[rows], P[rows], z[detections], R[detections])
    for a in range(rows.shape[0]):
        t, d = rows[a], detections[a]
        x[t], P[t] = x_post[a], P_post[a]
        last_update_s[t] = max(last_update_s[t], t_s)   # a late frame must not make the track look older
        if identity[t] < 0 and ids[d] >= 0:
            identity[t] = ids[d]
    updated = assignment >= 0
    newly_confirmed, hopeless = _record_hits(hits, frames_seen, is_confirmed, updated, confirm_hits)

    born, suppressed = _births(z, R, ids, assignment, allowed, gate_d2)
    started = born.shape[0]
    if started:
        track_id, x, P, last_update_s, identity, hits, frames_seen, is_confirmed = _with_new_tracks(
            track_id, x, P, last_update_s, identity, hits, frames_seen, is_confirmed, z[born], R[born], ids[born],
            t_s, next_id, confirm_hits, speed_var)
        updated = np.concatenate((updated, np.ones(started, dtype=np.bool_)))
        hopeless = np.concatenate((hopeless, np.zeros(started, dtype=np.bool_)))
        if confirm_hits <= 1:
            newly_confirmed += started

    stale = _stale_duplicates(identity, is_confirmed, updated)
    keep = np.empty(n + started, dtype=np.bool_)
    for k in range(n + started):
        # The sum is non-finite when any term is (or when it overflows, which is just as broken).
        keep[k] = not (hopeless[k] or stale[k]) and math.isfinite(x[k].sum() + P[k].sum())
    deleted = n + started - np.count_nonzero(keep)
    counts = (rows.shape[0], started, deleted, newly_confirmed, suppressed)
    if not (started or deleted):
        return None, counts
    return _select(keep, track_id, x, P, last_update_s, identity, hits, frames_seen, is_confirmed), counts


@kernel
def _select(rows, track_id, x, P, last_update_s, identity, hits, frames_seen, is_confirmed):
    """The columns of `_Tracks` at `rows` (a boolean mask), as copies."""
    return (track_id[rows], x[rows], P[rows], last_update_s[rows], identity[rows], hits[rows], frames_seen[rows],
            is_confirmed[rows])


@kernel
def _with_new_tracks(track_id, x, P, last_update_s, identity, hits, frames_seen, is_confirmed, z, R, ids, t_s,
                     next_id, confirm_hits, speed_var):
    """The columns followed by tentative tracks at the detections (z, R, ids), with the next ids from
    `next_id`: at the filter time `t_s`, at rest, with each detection's position covariance and
    `speed_var` on each velocity component (a neighbour's speed is unknown at first sight, but bounded by
    what drones fly), one hit in the newest frame of their window, confirmed at once when M ≤ 1."""
    k, window = z.shape[0], hits.shape[1]
    x_new = np.zeros((k, 6))
    P_new = np.zeros((k, 6, 6))
    hits_new = np.zeros((k, window), dtype=np.bool_)
    for b in range(k):
        x_new[b, :3] = z[b]
        P_new[b, :3, :3] = R[b]
        for i in range(3, 6):
            P_new[b, i, i] = speed_var
        hits_new[b, window - 1] = True
    return (np.concatenate((track_id, np.arange(next_id, next_id + k))), np.concatenate((x, x_new)),
            np.concatenate((P, P_new)), np.concatenate((last_update_s, np.full(k, t_s))),
            np.concatenate((identity, np.maximum(ids, -1))), np.concatenate((hits, hits_new)),
            np.concatenate((frames_seen, np.ones(k, dtype=np.int64))),
            np.concatenate((is_confirmed, np.full(k, confirm_hits <= 1, dtype=np.bool_))))


@kernel
def _births(z, R, ids, assignment, allowed, gate_d2):
    """The detections that start tentative tracks (indices, ascending) and how many unassigned ones were
    suppressed instead, given each track's detection (`assignment`, -1 for none) and the gate mask.

    An unassigned detection starts a track unless it sits inside the gate of a track that was just
    updated or of a detection that just started one: such a detection is far likelier a duplicate or
    a reflection of that target than a second drone within the gate (drones keep a safety radius
    apart), and starting a track from it would confirm a ghost on top of a real neighbour. Detections
    are taken in frame order; a detection's gate is that of the track it starts (S = R_a + R_b,
    `_innovation`), for compatible identities (`_compatible`)."""
    n_t, n_d = allowed.shape
    free = np.ones(n_d, dtype=np.bool_)
    for t in range(n_t):
        if assignment[t] >= 0:
            free[assignment[t]] = False
    born = np.empty(n_d, dtype=np.int64)
    started, suppressed = 0, 0
    for d in range(n_d):
        if not free[d]:
            continue
        duplicate = False
        for t in range(n_t):
            duplicate = duplicate or (assignment[t] >= 0 and allowed[t, d])
        for b in born[:started]:
            if not duplicate and _compatible(ids[b], ids[d]):
                duplicate = _mahalanobis(*_innovation(z[b], R[b], z[d], R[d]), gate_d2)[0] <= gate_d2
        if duplicate:
            suppressed += 1
        else:
            born[started] = d
            started += 1
    return born[:started], suppressed


@kernel
def _stale_duplicates(identity, is_confirmed, updated):
    """The stale copies among the tracks (a mask). Identities are unique: when a confirmed track with
    identity k was updated in this frame, any other track labelled k that was *not* updated is a stale
    copy (the target was re-acquired after a jump the gate could not follow) and is deleted at once
    rather than coasting as a ghost. Tracks labelled k that were all updated in the same frame are
    kept: the data then really shows two. `updated` marks the tracks updated or started in this frame."""
    n = identity.shape[0]
    stale = np.zeros(n, dtype=np.bool_)
    for a in range(n):
        if updated[a] and is_confirmed[a] and identity[a] >= 0:
            for b in range(n):
                stale[b] = stale[b] or (not updated[b] and identity[b] == identity[a])
    return stale


@kernel
def _without_timed_out(t_s, delete_after_s, track_id, x, P, last_update_s, identity, hits, frames_seen,
                       is_confirmed):
    """The columns of `_Tracks` without the tracks whose last update is more than `delete_after_s` before
    `t_s` (None when there are none), and how many those are."""
    timed_out = t_s - last_update_s > delete_after_s
    count = np.count_nonzero(timed_out)
    if count == 0:
        return None, count
    return _select(~timed_out, track_id, x, P, last_update_s, identity, hits, frames_seen, is_confirmed), count


@kernel
def _extrapolate(track_id, x, P, is_confirmed, identity, last_update_s, dt, filter_t_s, accel_var):
    """The confirmed tracks predicted by `dt`: their ids, and the `TrackSet` columns (time, position,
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
    return track_id[rows], t_s, position, velocity, covariance, identity[rows], last_update_s[rows]


# ---------------------------------------------------------------------- helpers


def _as_float(value) -> float:
    try:
        return float(value)
    except (TypeError, ValueError, OverflowError):
        return math.nan


def _as_pose(position, yaw):
    """The observer pose as four floats (x, y, z, yaw), or None when unusable: not three positions within
    `MAX_ABS_POSITION_M` (a NaN fails the comparison too) or a non-finite yaw."""
    try:
        p_x, p_y, p_z = np.asarray(position, dtype=float).reshape(3).tolist()
        yaw = float(yaw)
    except (TypeError, ValueError, OverflowError):
        return None
    if abs(p_x) <= MAX_ABS_POSITION_M and abs(p_y) <= MAX_ABS_POSITION_M and abs(p_z) <= MAX_ABS_POSITION_M \
            and math.isfinite(yaw):
        return p_x, p_y, p_z, yaw
    return None


def _as_arrays(frame):
    """The frame's arrays as a DetectionFrame holds them (C-contiguous float64 and int64 of the shapes it
    promises, read-only), or None. A DetectionFrame checked them on construction; a frame built by other
    means (duck-typed) is checked by building one from it."""
    if type(frame) is not DetectionFrame:
        try:
            frame = DetectionFrame(frame.t_s, frame.positions_flu_m, frame.covariances_m2, frame.identities)
        except (TypeError, ValueError, OverflowError, AttributeError):
            return None
    return frame.positions_flu_m, frame.covariances_m2, frame.identities
